"""Virtual subjects: a seeded hand model per subject, and the provenance of a fitted twin."""

from __future__ import annotations

from pydantic import Field, model_validator

from .base import ConfigError, Strict, Vec3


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
