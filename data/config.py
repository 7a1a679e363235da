"""Validated configuration records shared by the controller, the console and the CLI.

Every record is a frozen pydantic model that refuses unknown fields, NaN and infinity. Files
(YAML or JSON) are read with :func:`load_model`, whose errors name the file and the field.
Units are SI throughout: m, s, N, N/m, N·s/m, kg.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]

STRATEGY_NAMES = ("fla", "fha", "fva", "mpva")
#: The paper's translational virtual mass K_m [kg]: AdmittanceConfig's default, and the mass
#: the strategies scale their damping with before a trial tells them the actual one.
DEFAULT_VIRTUAL_MASS = 4.0


class ConfigError(ValueError):
    """A configuration file or payload that does not validate; the message names file and field."""


class Strict(BaseModel):
    """Base of every config record: immutable, no unknown fields, no NaN/inf."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------------------------
# Control stack
# --------------------------------------------------------------------------------------------


class AdmittanceConfig(Strict):
    """Virtual inertia and the constant rotational admittance (eq. 2); translational K/D come
    from the strategy."""

    mass: Positive = Field(
        DEFAULT_VIRTUAL_MASS, description="K_m, translational virtual inertia [kg]"
    )
    rot_inertia: Positive = Field(0.5, description="rotational virtual inertia [kg m^2]")
    rot_damping: Positive = Field(8.0, description="rotational damping [N m s/rad]")
    rot_stiffness: Positive = Field(20.0, description="rotational stiffness [N m/rad]")
    use_torques: bool = Field(
        False, description="feed measured torques to the rotational admittance (paper: off)"
    )
    max_deviation: Positive = Field(
        0.35, description="cap on |p_d - p_r| [m]; the admittance state is clipped there"
    )


class InterpretationConfig(Strict):
    """Human interpretation (eq. 4): force deadband and the force normalization bounds."""

    force_deadband: NonNegative = Field(
        1.5, description="|f| below this [N] keeps the previous mode and gives f_n = 0"
    )
    f_min: NonNegative = Field(0.0, description="f_min of the normalized force [N]")
    f_max: Positive = Field(25.0, description="f_max of the normalized force [N]")
    min_reference_speed: NonNegative = Field(
        0.04,
        description="below this reference speed [m/s] the mode is held: near a turnaround the "
        "reference gives no direction and a leading hand reverses its force first",
    )

    decision_force: NonNegative = Field(
        1.0,
        description="the force along the path [N] must exceed this for a tick to decide the "
        "mode (above the hand's resting bias along the path, 1-3 N in all directions)",
    )
    mode_dwell: NonNegative = Field(
        0.05,
        description="time [s] of consecutive decisive ticks calling for the other mode before "
        "the mode changes (0: at once)",
    )

    @model_validator(mode="after")
    def _bounds(self) -> InterpretationConfig:
        if self.f_min >= self.f_max:
            raise ValueError(f"f_min ({self.f_min}) must be below f_max ({self.f_max})")
        return self


class ClikConfig(Strict):
    """Closed-loop inverse kinematics and the joint P+FF controller (section 2.A)."""

    k_ik: Positive = Field(20.0, description="K_ik, CLIK pose-error gain [1/s]")
    k_jc: Positive = Field(8.0, description="K_jc, joint position-error gain [1/s]")
    damping: Positive = Field(0.04, description="damped pseudo-inverse lambda at singularity")
    manipulability_threshold: Positive = Field(
        0.02, description="below this manipulability the damping ramps in"
    )
    null_space_gain: NonNegative = Field(1.0, description="posture gain in the null space [1/s]")
    joint_limit_margin: NonNegative = Field(0.05, description="margin kept from joint limits [rad]")


class LoopConfig(Strict):
    """The 100 Hz loop as a whole."""

    rate_hz: Positive = Field(100.0, description="control and F/T rate [Hz]")
    admittance: AdmittanceConfig = AdmittanceConfig()
    interpretation: InterpretationConfig = InterpretationConfig()
    clik: ClikConfig = ClikConfig()
    ft_cutoff_hz: Positive | None = Field(
        None,
        description="cut-off of the low-pass filter on the tared F/T wrench [Hz] (2nd-order "
        "Butterworth; None: unfiltered, as in the paper's rig, whose sensor filters itself)",
    )

    @model_validator(mode="after")
    def _cutoff_below_nyquist(self) -> LoopConfig:
        if self.ft_cutoff_hz is not None and self.ft_cutoff_hz >= self.rate_hz / 2:
            raise ValueError(
                f"ft_cutoff_hz ({self.ft_cutoff_hz:g}) must be below half the loop rate "
                f"({self.rate_hz / 2:g} Hz)"
            )
        return self

    @property
    def dt(self) -> float:
        """Loop period [s]."""
        return 1.0 / self.rate_hz


# --------------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------------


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

#: Fields each MPVA preset sets (data/config.py MPVAParams documents the presets); a field given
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


# --------------------------------------------------------------------------------------------
# Virtual subjects
# --------------------------------------------------------------------------------------------


class TwinProvenance(Strict):
    """Where a twin (a virtual subject fitted to a recorded subject, controller/twin.py) comes
    from: the subject, the trial files and trials it was fitted on, the software that fitted
    it, how well it fits and which parameters the data could not tell (their values are then
    the defaults or bounds the reason names, not estimates)."""

    subject: str = Field(description="the recorded subject's pseudonym")
    sources: list[str] = Field(default_factory=list, description="trial files fitted")
    trials: list[str] = Field(default_factory=list, description="'strategy run N' fitted")
    software: str = Field("", description="phri-console version that fitted it")
    fitted_at: str = Field("", description="UTC time of the fit (ISO 8601)")
    fit_quality: dict[str, float] = Field(
        default_factory=dict, description="R² of force and position error per mode"
    )
    not_identified: dict[str, str] = Field(
        default_factory=dict, description="parameter -> why the data cannot tell it"
    )


class ResistHand(Strict):
    """The hand in resistive cycles where it differs from the one in assistive cycles (a
    person may stiffen when holding the arm back): a hand model per mode."""

    hand_stiffness: float = Field(ge=20, le=800, allow_inf_nan=False, description="K_h [N/m]")
    hand_damping: float = Field(ge=0, le=60, allow_inf_nan=False, description="D_h [N s/m]")
    lateral_offset: Vec3 = Field((0.0, 0.0, 0.0), description="constant hand offset [m]")

    @model_validator(mode="after")
    def _offset(self) -> ResistHand:
        if max(abs(o) for o in self.lateral_offset) > 0.2:
            raise ValueError("lateral_offset components must be within +-0.2 m")
        return self


class SubjectParams(Strict):
    """A seeded virtual subject: the hand as a spring-damper to an intended trajectory."""

    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")
    #: Names earlier versions gave this subject (S01 for V01); still accepted wherever a
    #: virtual subject is named.
    former_names: list[str] = Field(default_factory=list)
    seed: int = Field(ge=0)
    hand_stiffness: float = Field(ge=20, le=800, allow_inf_nan=False, description="K_h [N/m]")
    hand_damping: float = Field(ge=0, le=60, allow_inf_nan=False, description="D_h [N s/m]")
    assist_lead: float = Field(
        ge=0, le=2.0, allow_inf_nan=False, description="assist: intention leads the path by [s]"
    )
    resist_lag: float = Field(
        ge=0, le=2.0, allow_inf_nan=False, description="resist: intention lags the path by [s]"
    )
    lateral_offset: Vec3 = Field((0.0, 0.0, 0.0), description="constant hand offset [m]")
    noise_std: float = Field(0.3, ge=0, le=5, allow_inf_nan=False, description="force noise [N]")
    bias: Vec3 = Field((0.0, 0.0, 0.0), description="F/T sensor bias [N]")
    force_limit: float = Field(40.0, gt=0, le=150, allow_inf_nan=False, description="|f| cap [N]")
    tremor_amplitude: float = Field(0.0, ge=0, le=10, allow_inf_nan=False, description="[N]")
    tremor_frequency: float = Field(8.0, gt=0, le=20, allow_inf_nan=False, description="[Hz]")
    reaction_time: float = Field(
        0.15, ge=0, le=1.0, allow_inf_nan=False, description="minimum-jerk blend at mode change [s]"
    )
    #: The hand in resistive cycles, when it is not the one above (None: one hand, both modes).
    resist_hand: ResistHand | None = None
    #: Set for a twin of a recorded subject: what it was fitted on (None: a made-up subject).
    provenance: TwinProvenance | None = None

    @model_validator(mode="after")
    def _bias(self) -> SubjectParams:
        if max(abs(b) for b in self.bias) > 10:
            raise ValueError("bias components must be within +-10 N")
        if max(abs(o) for o in self.lateral_offset) > 0.2:
            raise ValueError("lateral_offset components must be within +-0.2 m")
        return self


class SubjectSet(Strict):
    """A file of named virtual subjects."""

    subjects: list[SubjectParams] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> SubjectSet:
        names = [n for s in self.subjects for n in (s.name, *s.former_names)]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate subject names: {sorted(dup)}")
        return self

    def get(self, name: str) -> SubjectParams:
        """The subject called `name` (or formerly so); an unknown name lists the known ones."""
        for s in self.subjects:
            if s.name == name or name in s.former_names:
                return s
        raise ConfigError(
            f"unknown subject {name!r}; known: {', '.join(s.name for s in self.subjects)}"
        )


# --------------------------------------------------------------------------------------------
# Protocols
# --------------------------------------------------------------------------------------------


class LinePath(Strict):
    """A periodic straight line: start -> end -> start once per cycle, cosine time law."""

    kind: Literal["line"] = "line"
    start: Vec3
    end: Vec3

    @model_validator(mode="after")
    def _length(self) -> LinePath:
        if math.dist(self.start, self.end) < 0.02:
            raise ValueError("line start and end must be at least 0.02 m apart")
        return self


class PointsPath(Strict):
    """A closed periodic path through points in the robot base frame [m], one lap per cycle."""

    kind: Literal["points"] = "points"
    points: list[Vec3] = Field(min_length=8)
    source: str = Field("", description="where the points came from (provenance)")


class Workspace(Strict):
    """Where a path may go: a shell around the shoulder and a floor [m, base frame]."""

    center: Vec3 = (0.0, 0.0, 0.2755)
    min_radius: NonNegative = 0.25
    max_radius: Positive = 0.85
    min_z: Finite = 0.05

    def contains(self, p: tuple[float, float, float]) -> bool:
        """Whether a point lies inside the workspace."""
        r = math.dist(p, self.center)
        return self.min_radius <= r <= self.max_radius and p[2] >= self.min_z


class ProtocolConfig(Strict):
    """A trial protocol: the path, its period and the cycle modes the subject is asked for."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")
    description: str = ""
    path: LinePath | PointsPath = Field(discriminator="kind")
    period: float = Field(ge=2.0, le=120.0, allow_inf_nan=False, description="one cycle [s]")
    cycles: list[Literal["assist", "resist"]] = Field(min_length=1, max_length=50)
    settle: float = Field(
        1.0, ge=0, le=10, allow_inf_nan=False, description="hold still before the first cycle [s]"
    )
    reference_mode: Literal["timed", "nearest"] = Field(
        "timed",
        description="timed: the reference runs on the clock; nearest: it is the path point "
        "nearest to the end effector, advancing only forward",
    )
    workspace: Workspace = Workspace()
    origin: Literal["base", "home"] = Field(
        "base",
        description="base: path points in the robot base frame; home: relative to the robot's "
        "home point (its description's protocol_origin), placed there for the chosen arm",
    )
    subject_feedback: Literal["none", "path"] = Field(
        "none",
        description="what the subject screen draws besides the prompts: none, or path (the "
        "path, the point the robot follows and the handle, as a simple display)",
    )
    subject_stop: bool = Field(
        False, description="a STOP button on the subject screen (holds the arm, as the dashboard's)"
    )

    @model_validator(mode="after")
    def _inside(self) -> ProtocolConfig:
        if self.origin == "home":
            if self.workspace != Workspace():
                raise ValueError(
                    "a protocol given relative to the home pose (origin: home) takes the "
                    "robot's workspace: give no workspace"
                )
            return self  # checked once placed on an arm (placed_at)
        pts = (
            [self.path.start, self.path.end]
            if isinstance(self.path, LinePath)
            else self.path.points
        )
        for i, p in enumerate(pts):
            if not self.workspace.contains(p):
                raise ValueError(
                    f"path point {i} {tuple(round(c, 3) for c in p)} lies outside the workspace "
                    f"(radius {self.workspace.min_radius}-{self.workspace.max_radius} m "
                    f"around {self.workspace.center}, z >= {self.workspace.min_z} m)"
                )
        return self

    @property
    def duration(self) -> float:
        """Settling plus all cycles [s]."""
        return self.settle + self.period * len(self.cycles)

    def placed_at(self, home: Vec3, workspace: Workspace) -> ProtocolConfig:
        """This protocol in the base frame of an arm whose home point is `home` [m] and whose
        workspace is `workspace`. A protocol already in the base frame is returned as it is (its
        own workspace kept). ValueError if a placed point leaves the workspace."""
        if self.origin == "base":
            return self
        data = self.model_dump()
        data["origin"] = "base"
        data["workspace"] = workspace.model_dump()

        def shift(p: tuple[float, float, float]) -> list[float]:
            return [p[k] + home[k] for k in range(3)]

        if isinstance(self.path, LinePath):
            data["path"] = {
                "kind": "line",
                "start": shift(self.path.start),
                "end": shift(self.path.end),
            }
        else:
            data["path"]["points"] = [shift(p) for p in self.path.points]
        return ProtocolConfig.model_validate(data)


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------

M = TypeVar("M", bound=BaseModel)


def shipped_files(directory: Path) -> dict[str, Path]:
    """The YAML files shipped in `directory`, by name (file stem), sorted."""
    return {p.stem: p for p in sorted(directory.glob("*.yaml"))}


def resolve_shipped(
    name_or_path: str | Path,
    directory: Path,
    what: str,
    error: type[ConfigError] = ConfigError,
) -> Path:
    """A file shipped in `directory` by name, or a path to a file; `error` names `what` was
    asked for and lists the shipped names when it is neither."""
    shipped = shipped_files(directory)
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    path = Path(name_or_path)
    if not path.is_file():
        raise error(
            f"no {what} {str(name_or_path)!r}: not a file, nor a shipped {what} "
            f"({', '.join(shipped)})"
        )
    return path


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per problem: `source: field 'a.b[2]': message`."""
    lines = []
    for err in exc.errors():
        loc = ""
        for part in err["loc"]:
            loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
        if not loc.isprintable() or "'" in loc or "\\" in loc:
            # a key from the input: one line per problem, its quotes and backslashes escaped
            loc = loc.encode("unicode_escape").decode("ascii").replace("'", "\\'")
        msg = err["msg"]
        if err["type"] == "value_error":  # a validator's own message: drop pydantic's prefix
            msg = msg.removeprefix("Value error, ")
            if not loc:  # a rule on the whole record (e.g. two fields that must agree)
                lines.append(f"{source}: {msg}")
                continue
        field = f"field '{loc}'" if loc else "value"
        lines.append(f"{source}: {field}: {msg}")
    return "\n".join(lines)


def parse_text(text: str, source: str) -> object:
    """Parse YAML or JSON text; errors name the source."""
    kind = "JSON" if source.endswith(".json") else "YAML"
    try:
        return yaml.safe_load(text) if kind == "YAML" else json.loads(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{source}: not valid {kind}: {exc}") from None
    except RecursionError:  # both parsers recurse per nesting level
        raise ConfigError(f"{source}: not valid {kind}: nested too deeply") from None


def load_model(model: type[M], path: str | Path) -> M:
    """Read a YAML/JSON file into `model`; every error names the file and the field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    except ValueError as exc:  # e.g. a NUL character in the name
        raise ConfigError(f"{path!r}: cannot read: {exc}") from None
    raw = parse_text(text, str(path))
    return validate_model(model, raw, str(path))


def validate_model(model: type[M], raw: object, source: str) -> M:
    """Validate an already parsed object; errors name the source and the field."""
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None
