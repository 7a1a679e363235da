"""Trial metrics of the paper's Tables I and II, computed with pandas from the time series.

RMSE and MAE of the tracking error |p_r - p| [m]; mean interaction force |f| [N]; mean |dK/dt|
(over time and the three axes) [N/(m s)]; input power p_in and output power p_out, mean and max
[W]; T_comp, mean time per gain update [s]. Only the cycles count (settling and hold are left out).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .timeseries import vector

METRIC_COLUMNS: dict[str, str] = {
    "rmse": "RMSE [m]",
    "mae": "MAE [m]",
    "error_std": "error STD [m]",
    "force": "F [N]",
    "kdot": "|Kdot| [N/(m s)]",
    "p_in_mean": "P_in mean [W]",
    "p_in_max": "P_in max [W]",
    "p_out_mean": "P_out mean [W]",
    "p_out_max": "P_out max [W]",
    "t_comp": "T_comp [s]",
}


def cycle_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows of the assistive and resistive cycles."""
    return frame[frame["phase"].isin(["assist", "resist"])]


def _metrics(rows: pd.DataFrame) -> dict[str, float]:
    if rows.empty:
        return dict.fromkeys(METRIC_COLUMNS, float("nan"))
    err = rows["error"].to_numpy()
    force = np.linalg.norm(rows[vector("f")].to_numpy(), axis=1)
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mae": float(np.mean(np.abs(err))),
        "error_std": float(np.std(err)),
        "force": float(np.mean(force)),
        "kdot": float(np.mean(np.abs(rows[vector("Kdot")].to_numpy()))),
        "p_in_mean": float(rows["p_in"].mean()),
        "p_in_max": float(rows["p_in"].max()),
        "p_out_mean": float(rows["p_out"].mean()),
        "p_out_max": float(rows["p_out"].max()),
        "t_comp": float(rows["t_comp"].mean()),
    }


def trial_metrics(frame: pd.DataFrame) -> dict[str, float]:
    """Table I metrics of one trial's time series."""
    return _metrics(cycle_rows(frame))


def cycle_metrics(frame: pd.DataFrame) -> pd.DataFrame:
    """Metrics per mode asked of the subject (assist, resist): one row each."""
    rows = cycle_rows(frame)
    out = {phase: _metrics(part) for phase, part in rows.groupby("phase", sort=True)}
    return pd.DataFrame.from_dict(out, orient="index").rename_axis("phase")


def summary_table(per_trial: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Means of the metric columns grouped by `by` (e.g. ['strategy'] for Table II)."""
    cols = [c for c in METRIC_COLUMNS if c in per_trial.columns]
    return per_trial.groupby(by, sort=False)[cols].mean()


def to_markdown(table: pd.DataFrame, digits: int = 3) -> str:
    """A metrics table as Markdown with the paper's column names; N/A where not defined.

    |Kdot| is N/A for the fixed-gain strategies, as in the paper's Table I.
    """
    shown = table.rename(columns=METRIC_COLUMNS).copy()
    index_names = [n or "" for n in shown.index.names]
    shown = shown.reset_index()
    lines = []
    header = index_names + [c for c in shown.columns if c not in index_names]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for _, row in shown.iterrows():
        strategy = str(row.get("strategy", "")).lower()
        cells = []
        for name in header:
            value = row[name]
            if name == METRIC_COLUMNS["kdot"] and strategy in ("fla", "fha"):
                cells.append("N/A")
            elif isinstance(value, float):
                cells.append("N/A" if np.isnan(value) else f"{value:.{digits}f}")
            else:
                cells.append(str(value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
