"""Parameter sweeps: strategy settings × virtual subjects, cached by trial key, on any engine.

A sweep expands ``--grid GROUP.FIELD=v1,v2`` options (their Cartesian product) and, with
``--random N``, N seeded random draws over ``--range GROUP.FIELD=LO:HI[:log]`` options (each draw
combined with every grid point) into settings; the strategy's defaults are always setting 0.
Every setting runs on every subject, and each baseline strategy (defaults) once per subject.
Each finished trial's metrics are written at once to ``DIR/results/<key>.parquet``; a rerun (or
a sweep interrupted by Ctrl-C or a kill) finds them there and runs only what is missing.
"""

from __future__ import annotations

import itertools
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import pandas as pd
from pydantic import BaseModel

from data.analysis.metrics import cycle_metrics, intent_shares, trial_metrics
from data.config import (
    ConfigError,
    FixedGainsParams,
    FuzzyParams,
    MPVAParams,
    ProtocolConfig,
    StrategyConfig,
    SubjectParams,
    parse_text,
    strategy_config,
    strategy_with,
)

from .runner import Engine, TrialOutcome, TrialSpec, run_trials, software_version

#: The parameter group of each strategy (the GROUP of GROUP.FIELD).
GROUP_OF = {"fla": "fixed", "fha": "fixed", "fva": "fuzzy", "mpva": "mpva"}
GROUP_MODELS: dict[str, type[BaseModel]] = {
    "fixed": FixedGainsParams,
    "fuzzy": FuzzyParams,
    "mpva": MPVAParams,
}


@dataclass(frozen=True)
class Setting:
    """One point of the sweep: parameter values by ``GROUP.FIELD`` (empty: the defaults)."""

    index: int
    params: dict[str, object]

    @property
    def is_default(self) -> bool:
        """Whether this is the strategy's default setting."""
        return not self.params

    def label(self) -> str:
        """Short text for tables and plots."""
        if not self.params:
            return "default"
        return " ".join(f"{k.split('.', 1)[1]}={v}" for k, v in self.params.items())


def valid_parameters(strategy: str) -> list[str]:
    """The GROUP.FIELD names a strategy's sweep may vary."""
    group = GROUP_OF[strategy]
    return [f"{group}.{name}" for name in GROUP_MODELS[group].model_fields]


def _check_name(option: str, name: str, strategy: str) -> None:
    valid = valid_parameters(strategy)
    if name not in valid:
        raise ConfigError(
            f"{option}: unknown parameter {name!r} for strategy {strategy}; valid: "
            + ", ".join(valid)
        )


def parse_grid(items: list[str], strategy: str) -> dict[str, list[object]]:
    """``GROUP.FIELD=v1,v2,...`` options into value lists; refuses unknown names and empty
    lists, naming the option."""
    grid: dict[str, list[object]] = {}
    for item in items:
        name, sep, values = item.partition("=")
        name = name.strip()
        option = f"--grid {item!r}"
        if not sep:
            raise ConfigError(f"{option}: expected GROUP.FIELD=V1,V2,...")
        _check_name(option, name, strategy)
        parts = [v.strip() for v in values.split(",") if v.strip()]
        if not parts:
            raise ConfigError(f"{option}: no values given")
        if name in grid:
            raise ConfigError(f"{option}: {name} is given twice")
        grid[name] = [parse_text(v, "--grid") for v in parts]
    return grid


def parse_ranges(items: list[str], strategy: str) -> dict[str, tuple[float, float, bool]]:
    """``GROUP.FIELD=LO:HI[:log]`` options into (lo, hi, log-uniform) per name."""
    ranges: dict[str, tuple[float, float, bool]] = {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        option = f"--range {item!r}"
        parts = spec.split(":")
        if not sep or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "log"):
            raise ConfigError(f"{option}: expected GROUP.FIELD=LO:HI or GROUP.FIELD=LO:HI:log")
        _check_name(option, name, strategy)
        try:
            lo, hi = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError(f"{option}: LO and HI must be numbers") from None
        log = len(parts) == 3
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ConfigError(f"{option}: need finite LO < HI")
        if log and lo <= 0:
            raise ConfigError(f"{option}: a log range needs LO > 0")
        ranges[name] = (lo, hi, log)
    return ranges


def expand(
    strategy: str,
    grid: dict[str, list[object]],
    ranges: dict[str, tuple[float, float, bool]],
    n_random: int = 0,
    seed: int = 0,
) -> list[Setting]:
    """The settings: the defaults first, then the grid's product (× the random draws)."""
    if n_random < 0:
        raise ConfigError("--random must be 0 or more")
    if ranges and not n_random:
        raise ConfigError("--range needs --random N (how many draws)")
    if n_random and not ranges:
        raise ConfigError("--random needs at least one --range")
    overlap = set(grid) & set(ranges)
    if overlap:
        raise ConfigError(f"{', '.join(sorted(overlap))}: given both as --grid and --range")
    group = GROUP_OF[strategy]
    model = GROUP_MODELS[group]
    rng = np.random.default_rng(seed)
    draws: list[dict[str, object]] = [{}]
    if n_random:
        draws = []
        for _ in range(n_random):
            draw: dict[str, object] = {}
            for name, (lo, hi, log) in ranges.items():
                x = float(
                    np.exp(rng.uniform(np.log(lo), np.log(hi))) if log else rng.uniform(lo, hi)
                )
                field = model.model_fields[name.split(".", 1)[1]]
                draw[name] = int(round(x)) if field.annotation is int else round(x, 6)
            draws.append(draw)
    names = list(grid)
    points = [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grid.values())]
    settings = [Setting(0, {})]
    seen: set[tuple[tuple[str, object], ...]] = {()}
    for point in points:
        for draw in draws:
            params = {**point, **draw}
            frozen = tuple(sorted(params.items()))
            if frozen in seen:
                continue
            seen.add(frozen)
            settings.append(Setting(len(settings), params))
    return settings


@dataclass(frozen=True)
class SweepPlan:
    """Everything a sweep runs: its settings and the specs of every trial."""

    strategy: str
    settings: list[Setting]
    baselines: list[str]
    specs: list[TrialSpec]


def plan_sweep(
    strategy: str,
    settings: list[Setting],
    subjects: list[SubjectParams],
    protocol: ProtocolConfig,
    baselines: list[str],
    ft_noise_std: float = 0.0,
    robot: str = "jaco2",
) -> SweepPlan:
    """Validate every setting (before any trial runs) and list the trials on `robot` (a name
    or description file). A setting equal to an earlier one (e.g. a grid point at the
    defaults) is dropped."""
    specs: list[TrialSpec] = []
    kept: list[Setting] = []
    configs: list[StrategyConfig] = []
    for setting in settings:
        try:
            config = strategy_with(strategy, setting.params)
        except ConfigError as exc:
            raise ConfigError(f"--grid/--range setting {setting.label()}: {exc}") from None
        if config in configs:
            continue
        configs.append(config)
        kept.append(setting)
        for subject in subjects:
            labels = {"setting": setting.index, "role": "sweep", "label": setting.label()}
            specs.append(TrialSpec(protocol, config, subject, ft_noise_std, labels, robot))
    for name in baselines:
        config = strategy_config(name)
        for subject in subjects:
            labels = {"setting": -1, "role": "baseline", "label": name.upper()}
            specs.append(TrialSpec(protocol, config, subject, ft_noise_std, labels, robot))
    return SweepPlan(strategy, kept, baselines, specs)


def trial_row(outcome: TrialOutcome) -> dict[str, object]:
    """One trial's row: identification, parameters, metrics, per-mode K and intent shares."""
    spec = outcome.spec
    frame = outcome.frame
    row: dict[str, object] = {
        "key": outcome.key,
        "strategy": spec.strategy.name,
        "setting": spec.labels.get("setting", -1),
        "role": spec.labels.get("role", "sweep"),
        "label": spec.labels.get("label", ""),
        "subject": spec.subject.name,
        "seed": spec.subject.seed,
        "protocol": spec.protocol.name,
        "ft_noise_std": spec.ft_noise_std,
        "software": software_version(),
    }
    row.update(trial_metrics(frame))
    per_mode = cycle_metrics(frame)
    for phase in ("assist", "resist"):
        k = cast(float, per_mode.loc[phase, "k_path"]) if phase in per_mode.index else float("nan")
        row[f"k_{phase}"] = float(k)
    row.update(intent_shares(frame))
    row["failures"] = outcome.failures
    row["late"] = outcome.late
    return row


class ResultStore:
    """Trial rows kept as one Parquet file each under ``DIR/results`` (written atomically)."""

    def __init__(self, out_dir: str | Path) -> None:
        self.dir = Path(out_dir) / "results"
        self.dir.mkdir(parents=True, exist_ok=True)

    def keys(self) -> set[str]:
        """Keys of the trials already stored."""
        return {p.stem for p in self.dir.glob("trial-*.parquet")}

    def write(self, row: dict[str, object]) -> None:
        """Store one trial's row (a temporary file renamed into place: never half-written)."""
        frame = pd.DataFrame([row])
        fd, tmp = tempfile.mkstemp(dir=self.dir, suffix=".tmp")
        os.close(fd)
        try:
            frame.to_parquet(tmp, index=False)
            os.replace(tmp, self.dir / f"{row['key']}.parquet")
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)

    def load(self, keys: set[str] | None = None) -> pd.DataFrame:
        """The stored rows (of `keys` only, when given)."""
        files = sorted(self.dir.glob("trial-*.parquet"))
        if keys is not None:
            files = [f for f in files if f.stem in keys]
        if not files:
            return pd.DataFrame()
        return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


def run_sweep(
    plan: SweepPlan,
    out_dir: str | Path,
    engine: Engine | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[pd.DataFrame, int]:
    """Run the plan's missing trials, storing each as it finishes; returns the table of all
    the plan's trials (one row each, labels from the plan) and how many trials ran now.
    `progress(done, total)` is called as trials finish (total: the trials to run now)."""
    store = ResultStore(out_dir)
    have = store.keys()
    keyed = [(spec.key(), spec) for spec in plan.specs]
    missing = [spec for key, spec in keyed if key not in have]
    missing_unique = list({spec.key(): spec for spec in missing}.values())
    count = 0

    def finished(outcome: TrialOutcome) -> None:
        nonlocal count
        store.write(trial_row(outcome))
        count += 1
        if progress is not None:
            progress(count, len(missing_unique))

    if missing_unique:
        run_trials(missing_unique, engine, on_result=finished)
    stored = store.load({key for key, _ in keyed}).set_index("key")
    rows = []
    settings = {s.index: s for s in plan.settings}
    for key, spec in keyed:
        row = stored.loc[key].to_dict()
        row["key"] = key
        row.update(
            setting=spec.labels["setting"], role=spec.labels["role"], label=spec.labels["label"]
        )
        # The plan labels each spec with its setting's index (an int; -1 for a baseline).
        setting = settings.get(int(cast(int, spec.labels["setting"])))
        for name in {n for s in plan.settings for n in s.params}:
            value = setting.params.get(name) if setting is not None else None
            row[name] = value if value is not None else _default_value(spec.strategy, name)
        rows.append(row)
    return pd.DataFrame(rows), count


def _default_value(config: StrategyConfig, name: str) -> object:
    group, _, field = name.partition(".")
    if GROUP_OF.get(config.name) != group:
        return None
    params = config.fixed_gains if group == "fixed" else getattr(config, group)
    return getattr(params, field)
