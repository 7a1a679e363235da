"""The 100 Hz control loop: plant -> interpretation -> adaptation -> admittance -> CLIK -> plant.

One `tick()` reads the plant, interprets the human's force (eq. 4), asks the strategy for gains,
integrates the admittance (eqs. 2-3), runs the CLIK and the joint controller (section 2.A) and
commands joint velocities. The caller advances the plant (`plant.step(dt)`): a simulator
integrates, a real driver returns at once. The loop runs without Zenoh or a browser.

Trial states: idle (holding the current pose), running (the protocol clock runs, the strategy
adapts), paused (reference frozen), done (all cycles over, holding at the path start), holding (a
safety hold: the motion ramps to a high-damping stand-still). Outside `running` the gains stay
frozen at their last values, so no stiffness change stores energy, and the arm moves only as the
trial's own ending or the hold asks: the admittance takes no external force (neither the force
source's nor the F/T sensor's: a hand on a real handle cannot move the arm between trials), it
only comes to rest where it is, and the mouse spring is let go. A virtual hand may still rest on
the simulated handle (the joint servos hold the arm against it, as a real arm's do).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np
import pinocchio as pin

from data.config import LoopConfig, ProtocolConfig
from data.dry_run import DryRunResult
from data.payload import PayloadFit
from data.timeseries import TickRecord

from .admittance import Admittance, power_terms
from .clik import Clik, KinematicModel
from .dry_run import MAX_FORCE as DRY_RUN_MAX_FORCE
from .dry_run import PathRehearsal
from .force import ForceSource, NoForce
from .ft_filter import WrenchFilter
from .interpretation import Interpreter
from .payload import PayloadExcursion, payload_wrench
from .plant import Plant, PlantReading
from .reference import ReferenceGenerator, ReferenceSample
from .strategies.base import Gains, Interpretation, Observation, Strategy
from .strategies.target import critical_damping
from .vectors import all_finite, norm

TrialState = Literal["idle", "running", "paused", "done", "holding"]

TARE_SAMPLES = 20  # F/T readings averaged by a tare
HOLD_STIFFNESS = 400.0  # N/m to the hold point
HOLD_DAMPING = 2000.0  # N s/m reached by the end of the hold ramp
HOLD_RAMP = 0.1  # s to ramp the damping up to HOLD_DAMPING
#: Ticks with no simulated hand on the handle before a dry run's tare (the plant's reading
#: lags its force by a tick or two).
DRY_RUN_QUIET_TICKS = 10
ZERO3 = np.zeros(3)
ZERO3.flags.writeable = False  # shared: the torque the admittance takes outside a running trial


def _matrix_wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation matrix, w ≥ 0 (Pinocchio's conversion: a few µs, where
    scipy's Rotation.from_matrix costs ≈ 0.2 ms a tick)."""
    x, y, z, w = pin.Quaternion(R).coeffs().tolist()
    if w < 0:
        return (-w, -x, -y, -z)
    return (w, x, y, z)


class ControlLoop:
    """The control stack of the paper around one plant, one strategy and one protocol."""

    def __init__(
        self,
        plant: Plant,
        kinematics: KinematicModel,
        strategy: Strategy,
        protocol: ProtocolConfig,
        config: LoopConfig | None = None,
        force_source: ForceSource | None = None,
        q_home: np.ndarray | None = None,
        draw_links: bool = True,
        link_frames: Sequence[str] = (),
    ) -> None:
        self.plant = plant
        self.kinematics = kinematics
        self.strategy = strategy
        self.protocol = protocol
        self.config = config or LoopConfig()
        self.force_source: ForceSource = force_source or NoForce()
        #: Whether tick records carry the arm's joint positions (``links``, for drawing it); a
        #: simulated trial draws nothing and saves their cost.
        self.draw_links = draw_links
        #: Frames whose poses tick records carry (``link_poses``, with ``draw_links``): the
        #: links of the robot geometry the console draws (data/wire/geometry.py).
        self.link_frames: tuple[str, ...] = tuple(link_frames)
        self.q_home = np.asarray(q_home if q_home is not None else kinematics.q_home, dtype=float)
        self.dt = self.config.dt
        self.mass = self.config.admittance.mass
        self.admittance = Admittance(self.config.admittance)
        self.interpreter = Interpreter(self.config.interpretation, self.dt)
        self.clik = Clik(kinematics, self.config.clik, self.q_home)
        self.reference = ReferenceGenerator(protocol)
        self.trial_state: TrialState = "idle"
        self.hold_reason = ""
        self.passive_only = False
        self.t = 0.0
        self.ticks = 0
        self._tare = np.zeros(6)
        self._tare_buffer: deque[np.ndarray] = deque(maxlen=TARE_SAMPLES)
        self._tare_pending = False
        self._reading: PlantReading | None = None
        self._rebase_velocity = False
        #: The handle's identified load (controller/payload.py), subtracted before the tare.
        self.payload: PayloadFit | None = None
        #: The payload identification motion while it runs (idle only), and its last outcome.
        self.excursion: PayloadExcursion | None = None
        self.payload_message = ""
        #: Called with each new fit (e.g. to store it with the rig).
        self.on_payload: Callable[[PayloadFit], None] | None = None
        #: The low-pass filter on the tared wrench (controller/ft_filter.py).
        self.ft_filter = WrenchFilter(self.config.ft_cutoff_hz, self.config.rate_hz)
        #: The dry run of the path while it runs (idle only), its last result and message.
        self.rehearsal: PathRehearsal | None = None
        self.dry_run: DryRunResult | None = None
        self.dry_run_message = ""
        self._dry_run_quiet = 0

    # ----------------------------------------------------------------------------------------
    # Commands (call between ticks, from the loop's own thread)
    # ----------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Put the plant at home, tare on the next samples and idle there."""
        if self.rehearsal is not None:
            self._end_dry_run(self.rehearsal.result("stopped (reset)"))
        reading = self.plant.reset(self.q_home)
        self._reading = reading
        self.ft_filter.reset()
        self.clik.reset(reading.q)
        self.admittance.reset()
        self.interpreter.reset()
        p, R = self.kinematics.fk(reading.q)
        self._hold_point = p
        self._R_ref = R
        self._quat_ref = _matrix_wxyz(R)
        self.trial_state = "idle"
        self.hold_reason = ""
        self.t = 0.0
        self._gains = self.strategy.reset(self._observation(reading, p, np.zeros(3)))
        self._K_prev = self._gains.stiffness.copy()
        self.tare()

    def tare(self) -> None:
        """Zero the F/T sensor on the mean of the next TARE_SAMPLES readings (nobody touching)."""
        self._tare_buffer.clear()
        self._tare_pending = True

    def start(self) -> None:
        """Start the protocol from the current pose (idle or done only)."""
        if self.trial_state not in ("idle", "done"):
            raise RuntimeError(f"cannot start a trial while {self.trial_state}")
        if self.rehearsal is not None or self.excursion is not None:
            raise RuntimeError("cannot start a trial while the rig check moves the arm")
        reading = self.plant.read()
        p, _ = self.kinematics.fk(reading.q)
        p_d = self._hold_point + self.admittance.deviation
        self.reference.begin(p_d)
        self.admittance.deviation = p_d - self.reference.timed(0.0)[0]
        self.interpreter.reset()
        self.force_source.begin_trial(p)
        self._gains = self.strategy.reset(self._observation(reading, p, np.zeros(3)))
        self._K_prev = self._gains.stiffness.copy()
        self.t = 0.0
        self.trial_state = "running"

    def pause(self) -> None:
        """Freeze the reference where it is; the arm stays compliant."""
        if self.trial_state == "running":
            self.trial_state = "paused"
            self._rebase_velocity = True

    def resume(self) -> None:
        """Let the reference run again after a pause."""
        if self.trial_state == "paused":
            self.trial_state = "running"
            self._rebase_velocity = True

    def stop(self) -> None:
        """End the trial where it is and hold there."""
        if self.trial_state in ("running", "paused"):
            self._freeze_reference()
            self.trial_state = "done"

    def hold(self, reason: str) -> None:
        """Safety hold: freeze the reference and ramp to a high-damping stand-still (< 0.2 s)."""
        if self.trial_state != "holding":
            self._freeze_reference()
            self._hold_since = self.t_wall()
            self._hold_D0 = self._gains.damping.copy()
            self.trial_state = "holding"
        self.hold_reason = reason

    def release(self) -> None:
        """Leave a safety hold; the trial does not resume (it is over), the arm idles."""
        if self.trial_state == "holding":
            self.trial_state = "idle"
            self.hold_reason = ""

    def force_passive(self, on: bool) -> None:
        """While on, stiffness is frozen (dK/dt = 0) and damping at least critical."""
        self.passive_only = on

    def set_strategy(self, strategy: Strategy) -> None:
        """Swap the strategy (not while a trial runs)."""
        self._require_not_running("change the strategy")
        self.strategy.close()
        self.strategy = strategy

    def set_protocol(
        self, protocol: ProtocolConfig, reference: ReferenceGenerator | None = None
    ) -> None:
        """Swap the protocol (not while a trial runs). `reference`: its ReferenceGenerator if
        already built (building one tabulates the path, which a caller can do off the loop)."""
        self._require_not_running("change the protocol")
        if reference is not None and reference.protocol is not protocol:
            raise ValueError("the reference given was built for another protocol")
        self.protocol = protocol
        self.reference = reference or ReferenceGenerator(protocol)

    def set_force_source(self, source: ForceSource) -> None:
        """Who pushes the handle: a virtual subject, the mouse spring, or nobody."""
        self.force_source = source

    # ----------------------------------------------------------------------------------------
    # The tick
    # ----------------------------------------------------------------------------------------

    def tick(self) -> TickRecord:
        """One loop period; returns its record (data/timeseries.py)."""
        dt = self.dt
        reading = self.plant.read()
        self._reading = reading
        q, dq = reading.q, reading.dq
        p, R, J = self.kinematics.fk_jacobian(q)
        v_ee = J[:3] @ dq
        raw = np.asarray(reading.wrench, dtype=float)
        loaded = raw if self.payload is None else raw - payload_wrench(self.payload, R)
        self._update_tare(loaded)
        wrench = self.ft_filter.apply(loaded - self._tare)
        force = R @ wrench[:3]
        torque = R @ wrench[3:]

        if self.trial_state == "running":
            self.t += dt
            if self.t >= self.reference.duration:
                self._freeze_reference()
                self.trial_state = "done"
        running = self.trial_state == "running"
        if not running:
            self.force_source.let_go()
        ref = self._reference_sample(p, v_ee)
        if self.rehearsal is not None:
            ref = self._rehearsal_sample(self.rehearsal, q, p, force) or ref
        interp = self.interpreter.interpret(force, ref.v_nearest, ref.v)

        t_comp = 0.0
        if running:
            obs = self._observation(reading, p, force, ref, interp)
            t0 = time.perf_counter()
            gains = self.strategy.update(obs)
            t_comp = time.perf_counter() - t0
            gains = self._sanitize(gains)
        elif self.trial_state == "holding":
            gains = self._hold_gains()
        else:
            gains = self._gains
        if self.passive_only and self.trial_state != "holding":
            K = self._K_prev.copy()
            gains = Gains(K, np.maximum(gains.damping, critical_damping(K, self.mass)))
        K_dot = (gains.stiffness - self._K_prev) / dt
        adm = self.admittance
        # Outside a running trial the admittance's input is its own spring's pull on the current
        # deviation (it stops where it is), never a measured force.
        f_adm = force if running else gains.stiffness * adm.deviation
        tau_adm = torque if running else ZERO3
        power = power_terms(
            self.mass, adm.deviation, adm.rate, f_adm, gains.stiffness, gains.damping, K_dot
        )
        adm.step(dt, f_adm, tau_adm, gains.stiffness, gains.damping)
        self._gains = gains
        self._K_prev = gains.stiffness.copy()

        p_d = ref.p + adm.deviation
        v_d = ref.v + adm.rate
        R_d = adm.desired_orientation(self._R_ref)
        w_d = self._R_ref @ adm.rot_rate
        dq_cmd = self.clik.step(dt, p_d, R_d, v_d, w_d, q)
        if self.excursion is not None:
            dq_cmd = self._excursion_step(self.excursion, q, dq, R, raw)
        self.plant.command(dq_cmd)
        # A simulated hand may rest on the handle between trials (as a person's does, and the
        # tare then sees it); the admittance above takes no part of it outside `running`.
        # Nobody holds the handle in a dry run (the simulated hand too lets go).
        f_human = ZERO3 if self.rehearsal is not None else self.force_source.force(self.t, p, v_ee)
        self.plant.apply_human_force(f_human)
        self.ticks += 1

        k_t = self.strategy.last_target
        error = ref.p - p
        return TickRecord(
            t=self.t,
            cycle=ref.cycle,
            phase=ref.phase if self.trial_state in ("running", "paused") else self.trial_state,
            holding=self.trial_state == "holding",
            q=q.copy(),
            dq=dq.copy(),
            dq_cmd=np.asarray(dq_cmd, dtype=float).copy(),
            p=p.copy(),
            quat=_matrix_wxyz(R),
            p_r=ref.p.copy(),
            v_r=ref.v.copy(),
            quat_r=self._quat_ref,
            p_d=p_d,
            v_d=v_d,
            quat_d=self._quat_ref if adm.rotation_at_rest else _matrix_wxyz(R_d),
            f=force,
            f_raw=raw[:3].copy(),
            tau_raw=raw[3:].copy(),
            K=gains.stiffness.copy(),
            D=gains.damping.copy(),
            Kdot=K_dot,
            K_t=(k_t if k_t is not None else gains.stiffness).copy(),
            f_n=np.asarray(interp.force_norm, dtype=float).copy(),
            cos_theta=interp.cos_theta,
            assist=interp.mode == "assist",
            error=norm(error),
            p_in=power.p_in,
            p_store=power.p_store,
            p_diss=power.p_diss,
            p_out=power.p_out,
            storage=power.storage,
            t_comp=t_comp,
            links=self.kinematics.chain_points(q) if self.draw_links else None,
            link_poses=(
                self.kinematics.frame_poses(q, self.link_frames)
                if self.draw_links and self.link_frames
                else None
            ),
        )

    # ----------------------------------------------------------------------------------------

    def t_wall(self) -> float:
        """Monotonic loop time [s]: ticks times the period."""
        return self.ticks * self.dt

    @property
    def reading(self) -> PlantReading | None:
        """The plant sample of the last tick."""
        return self._reading

    @property
    def hold_point(self) -> np.ndarray:
        """Where the arm rests outside a trial (the desired position) [m]."""
        return self._hold_point + self.admittance.deviation

    @property
    def gains(self) -> Gains:
        """Gains applied at the last tick."""
        return self._gains

    def _require_not_running(self, what: str) -> None:
        if self.trial_state in ("running", "paused"):
            raise RuntimeError(f"cannot {what} while a trial is {self.trial_state}")

    def identify_payload(self, excursion: PayloadExcursion) -> None:
        """Start the payload identification motion (idle only; nobody touching the handle)."""
        if self.trial_state != "idle":
            raise RuntimeError(
                f"the payload is identified only when idle (trial is {self.trial_state})"
            )
        if self.rehearsal is not None:
            raise RuntimeError("the dry run of the path is moving the arm")
        self.excursion = excursion
        self.payload_message = f"identifying the payload: {excursion.progress}"

    def _excursion_step(
        self, ex: PayloadExcursion, q: np.ndarray, dq: np.ndarray, R: np.ndarray, raw: np.ndarray
    ) -> np.ndarray:
        if self.trial_state != "idle":  # a hold (or anything else) ends the motion at once
            self.excursion = None
            self.payload_message = f"payload identification stopped ({self.trial_state})"
            return np.zeros_like(q)
        cmd = ex.step(self.dt, q, dq, R, raw)
        self.payload_message = f"identifying the payload: {ex.progress}"
        if ex.done:
            self.excursion = None
            try:
                fit = ex.fit()
            except ValueError as exc:
                self.payload_message = str(exc)
            else:
                self.payload = fit
                self.payload_message = (
                    f"payload: {fit.mass:.3f} kg at ({fit.com[0]:.3f}, {fit.com[1]:.3f}, "
                    f"{fit.com[2]:.3f}) m, residual {fit.residual_force:.2f} N"
                )
                if self.on_payload is not None:
                    self.on_payload(fit)
            # Idle again from here: the CLIK and the admittance start afresh, the tare anew.
            self.clik.reset(q)
            self.admittance.reset()
            self.tare()
        return cmd

    def set_ft_cutoff(self, cutoff_hz: float | None) -> None:
        """Set the F/T filter's cut-off [Hz] (None: unfiltered); not while a trial runs."""
        self._require_not_running("change the F/T filter")
        self.ft_filter = WrenchFilter(cutoff_hz, self.config.rate_hz)

    def start_dry_run(self, rehearsal: PathRehearsal) -> None:
        """Start the dry run of the path (idle only; nobody holding the handle): a moment with
        no hand on the handle, a tare, then the path."""
        if self.trial_state != "idle":
            raise RuntimeError(f"the dry run starts only when idle (trial is {self.trial_state})")
        if self.excursion is not None:
            raise RuntimeError("the payload identification is moving the arm")
        self.rehearsal = rehearsal
        self._dry_run_quiet = DRY_RUN_QUIET_TICKS
        self.dry_run_message = "dry run: taring (hands off the handle)"

    def _rehearsal_sample(
        self, rh: PathRehearsal, q: np.ndarray, p: np.ndarray, force: np.ndarray
    ) -> ReferenceSample | None:
        """This tick's reference in a dry run: the path's, then the hold point where it ended
        (the path start, or where a touch held the arm); None when a hold ended it between
        ticks (the hold's own reference stands)."""
        zero = np.zeros(3)
        if self.trial_state != "idle":  # a hold (a STOP, a safety limit) ends it at once
            reason = self.hold_reason or self.trial_state
            self._end_dry_run(rh.result(f"stopped ({reason})"))
            return None
        if self._dry_run_quiet > 0 or self._tare_pending:
            if self._dry_run_quiet > 0:
                self._dry_run_quiet -= 1
                if self._dry_run_quiet == 0:
                    self.tare()
            return ReferenceSample(rh.p_start.copy(), zero, zero, zero, -1, "hold")
        p_r, v_r = rh.step(self.dt, p, force, q)
        sample = ReferenceSample(p_r, v_r, zero, zero, -1, "hold")
        self._last_ref: ReferenceSample = (
            sample  # a hold from here freezes the arm where the dry run is
        )
        if rh.touched:
            reason = (
                f"{rh.max_force:.1f} N on the handle at {rh.t:.1f} s (limit "
                f"{DRY_RUN_MAX_FORCE:g} N): someone or something touched it"
            )
            self._end_dry_run(rh.result(reason))
            self.hold(f"dry_run_touch: {reason}")  # frozen where the dry run is
        elif rh.done:
            self._end_dry_run(rh.result())
            self._freeze_reference()  # idle at the path start, v_d continuous
            self.tare()  # a simulated hand rests on the handle again
        if self.rehearsal is None:
            sample = ReferenceSample(self._hold_point.copy(), zero, zero, zero, -1, "hold")
            self._last_ref = sample
            return sample
        self.dry_run_message = f"dry run: {rh.progress}"
        return sample

    def _end_dry_run(self, result: DryRunResult) -> None:
        self.rehearsal = None
        self.dry_run = result
        if result.completed:
            self.dry_run_message = (
                f"dry run done: {result.duration:.0f} s, error up to "
                f"{result.max_error * 1000:.1f} mm, force up to {result.max_force:.2f} N, "
                f"joint {result.closest_joint} within {result.min_joint_margin:.2f} rad of "
                "its limit"
            )
        else:
            self.dry_run_message = f"dry run stopped: {result.reason}"

    def _update_tare(self, raw: np.ndarray) -> None:
        if not self._tare_pending:
            return
        self._tare_buffer.append(raw.copy())
        if len(self._tare_buffer) >= TARE_SAMPLES:
            self._tare = np.mean(self._tare_buffer, axis=0)
            self._tare_pending = False
            self.ft_filter.reset()  # the tared wrench jumped: no transient from the old tare

    @property
    def tare_pending(self) -> bool:
        """Whether a tare is still collecting samples."""
        return self._tare_pending

    def _freeze_reference(self) -> None:
        """Make the current desired position the hold point; keep v_d continuous."""
        ref = self._last_ref
        self._hold_point = ref.p + self.admittance.deviation
        self.admittance.deviation = np.zeros(3)
        self.admittance.rate = self.admittance.rate + ref.v

    def _reference_sample(self, p: np.ndarray, v: np.ndarray) -> ReferenceSample:
        zero = np.zeros(3)
        if self.trial_state in ("running", "paused"):
            ref = self.reference.sample(self.t, p, v)
            if self.trial_state == "paused":
                ref = ReferenceSample(ref.p, zero, zero, ref.v_nearest, ref.cycle, ref.phase)
            if self._rebase_velocity:
                # Keep v_d continuous where a pause stops the reference or a resume restarts it.
                self.admittance.rate = self.admittance.rate + self._last_ref.v - ref.v
                self._rebase_velocity = False
        else:
            cycle = -1 if self.trial_state == "idle" else len(self.protocol.cycles)
            ref = ReferenceSample(self._hold_point.copy(), zero, zero, zero, cycle, "hold")
        self._last_ref = ref
        return ref

    def _observation(
        self,
        reading: PlantReading,
        p: np.ndarray,
        force: np.ndarray,
        ref: ReferenceSample | None = None,
        interp: Interpretation | None = None,
    ) -> Observation:
        if ref is None:
            zero = np.zeros(3)
            ref = ReferenceSample(p, zero, zero, zero, -1, "settle")
            self._last_ref = ref
        if interp is None:
            interp = Interpretation(0.0, 0.0, np.zeros(3), "assist", False)
        return Observation(
            t=self.t,
            dt=self.dt,
            deviation=self.admittance.deviation.copy(),
            deviation_rate=self.admittance.rate.copy(),
            force=force,
            v_ref=ref.v,
            interpretation=interp,
            mass=self.mass,
        )

    def _sanitize(self, gains: Gains) -> Gains:
        """Refuse non-finite or non-positive gains from a strategy: keep the last ones."""
        K, D = gains.stiffness, gains.damping
        if K.shape != (3,) or D.shape != (3,):
            return self._gains
        if not all_finite(K, D) or min(np.minimum.reduce(K), np.minimum.reduce(D)) <= 0:
            return self._gains
        return gains

    def _hold_gains(self) -> Gains:
        x = min((self.t_wall() - self._hold_since) / HOLD_RAMP, 1.0)
        D = self._hold_D0 + (HOLD_DAMPING - self._hold_D0) * x
        K = self._K_prev + (HOLD_STIFFNESS - self._K_prev) * x
        return Gains(K, D)
