"""The control stack's configuration: admittance, interpretation of the force, CLIK, the loop."""

from __future__ import annotations

from pydantic import Field, model_validator

from .base import NonNegative, Positive, Strict

#: The paper's translational virtual mass K_m [kg]: AdmittanceConfig's default, and the mass
#: the strategies scale their damping with before a trial tells them the actual one.
DEFAULT_VIRTUAL_MASS = 4.0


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
