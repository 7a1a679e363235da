"""The strategies' configuration: fixed gains (FLA, FHA), fuzzy (FVA), MPVA and its presets."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from .base import ConfigError, NonNegative, Positive, Strict, format_validation_error
from .control import DEFAULT_VIRTUAL_MASS

STRATEGY_NAMES = ("fla", "fha", "fva", "mpva")


class FixedGainsParams(Strict):
    """Fixed admittance gains (FLA, FHA)."""

    stiffness: Positive = Field(description="K_k per translational axis [N/m]")
    damping: Positive = Field(description="K_d per translational axis [N s/m]")


FLA_PARAMS = FixedGainsParams(stiffness=40.0, damping=50.0)
FHA_PARAMS = FixedGainsParams(stiffness=400.0, damping=80.0)


class StiffnessBounds(Strict):
    """Stiffness range shared by the adaptive strategies."""

    k_min: Positive = Field(20.0, description="lowest stiffness [N/m]")
    k_max: Positive = Field(300.0, description="highest stiffness [N/m]")

    @model_validator(mode="after")
    def _ordered(self) -> StiffnessBounds:
        if self.k_min >= self.k_max:
            raise ValueError(f"k_min ({self.k_min}) must be below k_max ({self.k_max})")
        return self


class FuzzyParams(StiffnessBounds):
    """Mamdani fuzzy stiffness adaptation (FVA); ranges of the triangular input sets."""

    error_range: Positive = Field(0.08, description="|error| at which 'High' peaks [m]")
    force_range: Positive = Field(20.0, description="|force| at which 'High' peaks [N]")
    resolution: int = Field(101, ge=11, le=2001, description="output universe samples")


MPVAPreset = Literal["intent", "stiff_tracking", "paper_si"]

#: Fields each MPVA preset sets (MPVAParams below documents the presets); a field given
#: explicitly beside the preset wins. "paper_si"'s stiffness and damping weights depend on k_max
#: and are filled in by MPVAParams itself.
MPVA_PRESETS: dict[str, dict[str, float]] = {
    "intent": {
        "q": 0.1,
        "q_n": 0.1,
        "r_k": 0.1,
        "r_d": 0.01,
        "r_rate": 100.0,
        "beta": 5.0,
        "error_scale": 0.05,
        "power_scale": 0.1,
        "target_filter": 0.3,
    },
    "stiff_tracking": {
        "q": 0.1,
        "q_n": 0.1,
        "r_k": 0.01,
        "r_d": 0.01,
        "r_rate": 0.0,
        "beta": 5.0,
        "error_scale": 0.05,
        "power_scale": 0.1,
        "target_filter": 0.0,
    },
    "paper_si": {
        "q": 0.1,
        "q_n": 0.1,
        "r_rate": 0.0,
        "beta": 5.0,
        "error_scale": 1.0,
        "power_scale": 1.0,
        "target_filter": 0.0,
    },
}
#: The fields a preset sets (the union over the presets).
MPVA_PRESET_FIELDS = (
    "q",
    "q_n",
    "r_k",
    "r_d",
    "r_rate",
    "beta",
    "error_scale",
    "power_scale",
    "target_filter",
)


class MPVAParams(StiffnessBounds):
    """Model predictive variable admittance (section 3.B, eqs. 5-11).

    The cost weighs scaled quantities: the error by ``error_scale`` (1 cm is 0.2 at 0.05 m), K
    by k_max, D by the critical damping at k_max, the slack by ``power_scale``. How much
    tracking a stiffness off its target buys is therefore a stated exchange rate, set by a
    preset (explicit fields beside it win):

    * ``intent`` (default): R_k = 0.1 makes 1 cm of predicted deviation worth ≈ 60 N/m of
      stiffness off target; a stiffness-rate weight ``r_rate`` referenced to the applied K keeps
      K̇ small without leaning on the proximal term and the passivity limit; the target's inputs
      (φ, f_n) are low-passed over ``target_filter`` seconds so K_t does not chatter. Compliant
      where the subject leads, stiff where it resists, as the paper's Fig. 3 shows.
    * ``stiff_tracking``: the tuning before ``intent`` (R_k = 0.01, no rate weight, no filter):
      1 cm is worth ≈ 190 N/m, so the optimum runs toward k_max and MPVA tracks like a stiff
      admittance whatever the subject does. A legitimate operating point for accuracy.
    * ``paper_si``: the paper's weights (Q = Q_n = 0.1, R_k = R_d = 0.01, β = 5) on raw SI
      quantities (error in m, K in N/m, D in N s/m, slack in W). 1 cm is then worth ≈ 0.03 N/m:
      tracking does nothing and K follows eq. (11)'s target alone, steps included.
    """

    preset: MPVAPreset = Field(
        "intent", description="weight set: intent (default), stiff_tracking or paper_si"
    )
    horizon: int = Field(20, ge=2, le=200, description="N_p, prediction steps")
    q: Positive = Field(0.1, description="Q, tracking weight (on scaled error)")
    q_n: Positive = Field(0.1, description="Q_n, terminal tracking weight (on scaled error)")
    r_k: Positive = Field(0.1, description="R_k, stiffness-target weight (on scaled K)")
    r_d: Positive = Field(0.01, description="R_d, damping-target weight (on scaled D)")
    r_rate: NonNegative = Field(
        100.0,
        description="stiffness-rate weight on the scaled change of K between consecutive gain "
        "blocks, the first referenced to the applied K; 0: none (eq. 6 as written)",
    )
    beta: Positive = Field(5.0, description="slack weight of the passivity constraint")
    target_filter: NonNegative = Field(
        0.3,
        description="time constant [s] of the low-pass on eq. 11's inputs (phi, f_n); 0: none",
    )
    solve_every: int = Field(1, ge=1, le=100, description="loop ticks between two MPC solves")
    block_size: int = Field(5, ge=1, le=50, description="move blocking: steps per gain block")
    error_scale: Positive = Field(0.05, description="error scale for the cost [m]")
    power_scale: Positive = Field(0.1, description="power scale of the slack [W]")
    max_solve_time: Positive = Field(0.008, description="solves slower than this count late [s]")
    proximal: NonNegative = Field(
        0.1,
        description="rho, proximal weight on the scaled gains' change from the linearization "
        "point (real-time iteration); 0 gives eq. 6 as written",
    )
    damping_cap: float = Field(
        3.0,
        ge=1.0,
        le=100.0,
        allow_inf_nan=False,
        description="damping cap as a multiple of critical damping at k_max",
    )

    @model_validator(mode="before")
    @classmethod
    def _preset(cls, data: object) -> object:
        """Fill the fields the preset sets and the caller did not give."""
        if not isinstance(data, dict):
            return data
        name = data.get("preset", "intent")
        if name not in MPVA_PRESETS:
            return data  # the field's own validation names the valid presets
        values = dict(MPVA_PRESETS[name])
        if name == "paper_si":
            k_max = data.get("k_max", 300.0)
            if isinstance(k_max, int | float) and math.isfinite(k_max) and k_max > 0:
                # Raw SI: R (K/k_max)² = 0.01 K², likewise for D with its scale 2√(m₀ k_max).
                values["r_k"] = 0.01 * float(k_max) ** 2
                values["r_d"] = 0.01 * 4.0 * DEFAULT_VIRTUAL_MASS * float(k_max)
        return {**values, **data}

    @model_validator(mode="after")
    def _blocks(self) -> MPVAParams:
        if self.horizon % self.block_size:
            raise ValueError(
                f"horizon ({self.horizon}) must be a multiple of block_size ({self.block_size})"
            )
        return self


class StrategyConfig(Strict):
    """A strategy by name with its parameters (defaults: the paper's)."""

    name: Literal["fla", "fha", "fva", "mpva"]
    fixed: FixedGainsParams | None = None
    fuzzy: FuzzyParams = FuzzyParams()
    mpva: MPVAParams = MPVAParams()

    @property
    def fixed_gains(self) -> FixedGainsParams:
        """Gains of FLA/FHA: the given ones or the paper's."""
        if self.fixed is not None:
            return self.fixed
        return FHA_PARAMS if self.name == "fha" else FLA_PARAMS


def strategy_config(name: str, /, **params: object) -> StrategyConfig:
    """Validated strategy config; an unknown name lists the valid ones."""
    key = name.strip().lower() if isinstance(name, str) else ""
    if key not in STRATEGY_NAMES:
        raise ConfigError(
            f"unknown strategy {name!r}; valid strategies: {', '.join(STRATEGY_NAMES)}"
        )
    if "name" in params:  # the name is the first argument; a second one would clash
        raise ConfigError(f"strategy {key}: field 'name': the name is not a parameter")
    try:
        return StrategyConfig(name=key, **params)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, f"strategy {key}")) from None


def strategy_with(name: str, values: dict[str, object]) -> StrategyConfig:
    """Strategy `name` with ``GROUP.FIELD`` values (groups fixed, fuzzy, mpva) applied over its
    defaults. An MPVA preset among the values sets its own fields first; fields given beside it
    win."""
    groups: dict[str, dict[str, object]] = {}
    for key, value in values.items():
        group, dot, field = key.strip().partition(".")
        if not dot or group not in ("fixed", "fuzzy", "mpva") or not field:
            raise ConfigError(f"{key!r}: expected GROUP.FIELD with GROUP one of fixed, fuzzy, mpva")
        groups.setdefault(group, {})[field] = value
    base = strategy_config(name)
    params: dict[str, object] = {}
    for group, fields in groups.items():
        current = (base.fixed_gains if group == "fixed" else getattr(base, group)).model_dump()
        if group == "mpva" and "preset" in fields:
            current = {k: v for k, v in current.items() if k not in MPVA_PRESET_FIELDS}
        params[group] = {**current, **fields}
    return strategy_config(name, **params)
