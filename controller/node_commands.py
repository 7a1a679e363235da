"""The controller's commands: what each one prepares off the loop and applies on it.

Every command served under ``controller/cmd/<name>`` has an apply step, run on the loop thread
between ticks, and may have a prepare step, run in order on the node's preparation thread, that
builds what the apply step only swaps in (a strategy and its solver, a path table, a virtual
subject). :data:`PREPARE` and :data:`APPLY` map each command name to its steps; the node
(controller/node.py) dispatches through them. An apply step returns the reply's message or
raises :class:`CommandError` (refused, with the reason) or :class:`RetryLaterError`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from data.config import ConfigError, ProtocolConfig, SubjectParams, SubjectSet, strategy_config
from data.wire.commands import (
    ConfigureRequest,
    DryRunRequest,
    ForceSourceRequest,
    FtFilterRequest,
    HoldRequest,
    IdentifyPayloadRequest,
    LoadProtocolRequest,
)
from data.wire.events import SafetyEvent
from data.wire.keys import Keys
from data.wire.records import Request, now_ns

from .dry_run import PathRehearsal
from .force import ForceSource, NoForce, SpringForce
from .loop import ControlLoop
from .payload import MAX_SPEED, WRIST_POSES, PayloadExcursion, excursion_poses
from .plant import Plant
from .reach import Placement
from .reference import ReferenceGenerator
from .safety import SafetyMonitor
from .strategies import Strategy, make_strategy


class CommandError(Exception):
    """A command that cannot be carried out now; the message says why."""


class RetryLaterError(Exception):
    """A command that can be carried out in a few ticks (e.g. once a tare has finished)."""


@dataclass
class Pending:
    name: str
    request: Request | None
    query: zenoh.Query | None
    prepared: Any = None
    arrival: int = 0  #: order of arrival among all commands (0: made by the node itself)
    result: dict[str, Any] = field(default_factory=dict)
    first_try: float | None = None


@dataclass
class PreparedProtocol:
    """What load_protocol builds off the loop: the path table, and the virtual subject (built
    for `subject_params`, the subject active then) on the new protocol."""

    reference: ReferenceGenerator
    subject_params: SubjectParams | None
    subject: ForceSource | None


@dataclass
class PreparedSubject:
    """What force_source builds off the loop: the virtual subject on `protocol`."""

    params: SubjectParams
    protocol: ProtocolConfig
    subject: ForceSource


class CommandHandlers:
    """The prepare and apply steps of every command, on the node's state (a mixin of
    controller.node.ControllerNode, which holds the attributes declared here)."""

    loop: ControlLoop
    plant: Plant
    safety: SafetyMonitor
    keys: Keys
    subjects: SubjectSet | None
    subject_factory: Callable[[SubjectParams, ProtocolConfig], ForceSource] | None
    strategy_name: str
    force_source_name: str
    _subject_params: SubjectParams | None
    placement: Placement | None
    _planned_protocol: ProtocolConfig
    _planned_subject: SubjectParams | None
    _last_reason: str
    _seq: dict[str, int]
    _safety_pub: Any
    _cause: str
    # The node's own (annotations only: a stub here would shadow them in the node's MRO).
    _console_alive: Callable[[float], bool]
    _put_event: Callable[[Any, bytes], None]

    def prepare_configure(self, pending: Pending) -> None:
        req = pending.request
        assert isinstance(req, ConfigureRequest)
        try:
            config = strategy_config(req.strategy, **req.params)
        except (ConfigError, ValueError, TypeError) as exc:
            raise CommandError(str(exc)) from exc
        pending.prepared = (config.name, make_strategy(config))

    def prepare_load_protocol(self, pending: Pending) -> None:
        req = pending.request
        assert isinstance(req, LoadProtocolRequest)
        protocol = req.protocol
        if self.placement is not None:  # on this arm: placed at its home point, reach checked
            try:
                protocol = self.placement.place(protocol)
            except ConfigError as exc:
                raise CommandError(str(exc)) from exc
        elif protocol.origin == "home":
            raise CommandError(
                f"protocol {protocol.name} is given relative to the home pose and this "
                "controller has no robot description to place it"
            )
        params = self._planned_subject  # the virtual subject follows the new protocol too
        subject = None
        if params is not None and self.subject_factory is not None:
            subject = self.subject_factory(params, protocol)
        pending.prepared = PreparedProtocol(ReferenceGenerator(protocol), params, subject)
        self._planned_protocol = protocol

    def prepare_force_source(self, pending: Pending) -> None:
        req = pending.request
        assert isinstance(req, ForceSourceRequest)
        if req.kind != "subject":
            self._planned_subject = None
            return  # a spring or nothing: nothing worth preparing
        if self.subject_factory is None:
            raise CommandError("this controller has no virtual subjects")
        params = req.subject_params
        if params is None:
            if self.subjects is None:
                raise CommandError("no subjects file loaded: give subject_params")
            params = self.subjects.get(str(req.subject))
        protocol = self._planned_protocol
        subject = self.subject_factory(params, protocol)
        pending.prepared = PreparedSubject(params, protocol, subject)
        self._planned_subject = params

    def not_in_trial(self, what: str) -> None:
        state = self.loop.trial_state
        if state in ("running", "paused"):
            raise CommandError(f"cannot {what} while a trial is {state}; stop it first")

    def apply_status(self, p: Pending) -> str:
        return "status"

    def apply_configure(self, p: Pending) -> str:
        self.not_in_trial("change the strategy")
        name, strategy = p.prepared
        assert isinstance(strategy, Strategy)
        self.loop.set_strategy(strategy)
        self.strategy_name = name
        return f"strategy {name} set"

    def apply_load_protocol(self, p: Pending) -> str:
        req = p.request
        assert isinstance(req, LoadProtocolRequest)
        prepared = p.prepared
        assert isinstance(prepared, PreparedProtocol)
        self.not_in_trial("load a protocol")
        protocol = prepared.reference.protocol  # as placed on the arm
        self.loop.set_protocol(protocol, prepared.reference)
        self.safety.set_workspace(protocol.workspace)
        params = self._subject_params
        if params is not None and self.subject_factory is not None:
            subject = prepared.subject
            if subject is None or prepared.subject_params is not params:
                # the subject changed while this was prepared: build it here (rare, slower)
                subject = self.subject_factory(params, protocol)
            self.loop.set_force_source(subject)
        return (
            f"protocol {protocol.name} loaded: {len(protocol.cycles)} cycles of "
            f"{protocol.period:g} s ({protocol.duration:g} s)"
        )

    def apply_force_source(self, p: Pending) -> str:
        req = p.request
        assert isinstance(req, ForceSourceRequest)
        self.not_in_trial("change the force source")
        if req.kind == "subject":
            prepared = p.prepared
            assert isinstance(prepared, PreparedSubject) and self.subject_factory is not None
            params, source = prepared.params, prepared.subject
            if prepared.protocol is not self.loop.protocol:
                # a protocol arrived while this was prepared: build it here (rare, slower)
                source = self.subject_factory(params, self.loop.protocol)
            self._subject_params = params
            name = f"subject:{params.name}"
        elif req.kind == "mouse":
            source = SpringForce(req.stiffness, req.damping, req.limit)
            self._subject_params = None
            name = "mouse"
        else:
            source = NoForce()
            self._subject_params = None
            name = "none"
        self.loop.set_force_source(source)
        self.force_source_name = name
        return f"force source {name}"

    def apply_start(self, p: Pending) -> str:
        loop = self.loop
        if loop.trial_state == "holding":
            raise CommandError(f"a safety hold is active ({loop.hold_reason}); release it first")
        if self.safety.limits.console_watchdog and not self._console_alive(time.perf_counter()):
            raise CommandError(
                f"no console presence on {self.keys.console_alive}; a trial needs the console "
                "(or run the controller with --no-console-watchdog)"
            )
        age = self.plant.age()
        if age is not None and age > self.safety.limits.plant_timeout:
            raise CommandError("the remote plant's state is not arriving")
        if loop.tare_pending:
            raise RetryLaterError("a tare is still collecting samples (keep hands off the handle)")
        loop.start()
        self.safety.reset()
        loop.force_passive(False)
        return f"trial started: {loop.protocol.name} with {self.strategy_name}"

    def apply_pause(self, p: Pending) -> str:
        if self.loop.trial_state != "running":
            raise CommandError(f"no running trial to pause (trial is {self.loop.trial_state})")
        self.loop.pause()
        return "trial paused"

    def apply_resume(self, p: Pending) -> str:
        if self.loop.trial_state != "paused":
            raise CommandError(f"no paused trial to resume (trial is {self.loop.trial_state})")
        self.loop.resume()
        return "trial resumed"

    def apply_stop(self, p: Pending) -> str:
        loop = self.loop
        state = loop.trial_state
        loop.stop()
        if state in ("running", "paused"):
            return f"trial stopped at t={loop.t:.2f} s"
        if state == "holding":
            return "stopped; the safety hold stays until release"
        return f"nothing to stop (trial is {state})"

    def apply_hold(self, p: Pending) -> str:
        """A person's STOP: the safety hold now, whatever the trial state; reported as a
        safety event (kind operator_stop) with the delay from the click, when given [s]."""
        req = p.request
        assert isinstance(req, HoldRequest)
        loop = self.loop
        was = loop.trial_state
        reason = f"STOP pressed on the {req.source}"
        if was == "holding":
            reason += f" (already holding: {loop.hold_reason})"
        else:
            loop.hold(f"operator_stop: {reason}")
            self._cause = "operator stop"
        now = now_ns()
        delay = None if req.clicked_ns is None else max(0.0, (now - req.clicked_ns) / 1e9)
        self._seq["safety"] += 1
        ev = SafetyEvent(
            t_ns=now,
            seq=self._seq["safety"],
            kind="operator_stop",
            reason=reason,
            value=delay,
            holding=True,
            passive=loop.passive_only,
        )
        self._put_event(self._safety_pub, ev.to_json())
        if was == "holding":
            return "already holding; release it from the dashboard"
        return f"holding ({reason}, trial was {was}); release it from the dashboard"

    def apply_tare(self, p: Pending) -> str:
        self.not_in_trial("tare the F/T sensor")
        self.loop.tare()
        return "tare: averaging the next F/T samples (keep hands off the handle)"

    def apply_reset(self, p: Pending) -> str:
        self.not_in_trial("reset")
        self.loop.reset()
        self.loop.force_passive(False)
        self.safety.reset()
        self._last_reason = ""
        return "plant at home, tare pending, idle"

    def apply_identify_payload(self, p: Pending) -> str:
        req = p.request
        assert isinstance(req, IdentifyPayloadRequest)
        loop = self.loop
        if loop.excursion is not None:
            return loop.payload_message
        if loop.rehearsal is not None:
            raise CommandError("the dry run of the path is moving the arm")
        if loop.trial_state != "idle":
            raise CommandError(
                f"the payload is identified only when idle (trial is {loop.trial_state})"
            )
        reading = loop.reading
        if reading is None:
            raise CommandError("no plant reading yet")
        kin = loop.kinematics
        targets = excursion_poses(reading.q, kin.q_lower, kin.q_upper)
        excursion = PayloadExcursion(targets)
        reach = max(abs(x) for pose in WRIST_POSES for x in pose)
        plan = (
            f"the wrist's last 3 joints move through {len(WRIST_POSES)} poses (up to "
            f"{reach:.2f} rad from now, at most {MAX_SPEED:g} rad/s, about "
            f"{excursion.duration(reading.q):.0f} s) and back; nobody may touch the handle"
        )
        if not req.confirm:
            raise CommandError(f"not started: {plan}; send identify_payload with confirm: true")
        loop.identify_payload(excursion)
        return f"identifying the payload: {plan}"

    def apply_dry_run(self, p: Pending) -> str:
        req = p.request
        assert isinstance(req, DryRunRequest)
        loop = self.loop
        if loop.rehearsal is not None:
            return loop.dry_run_message
        if loop.excursion is not None:
            raise CommandError("the payload identification is moving the arm")
        if loop.trial_state != "idle":
            raise CommandError(
                f"the dry run starts only when idle (trial is {loop.trial_state}); "
                "a finished trial is left with reset"
            )
        if not loop.protocol.name:
            raise CommandError("no protocol loaded")
        kin = loop.kinematics
        start = loop.hold_point
        rehearsal = PathRehearsal(loop.protocol, start, kin.q_lower, kin.q_upper)
        plan = rehearsal.plan()
        if not req.confirm:
            raise CommandError(f"not started: {plan}; send dry_run with confirm: true")
        loop.start_dry_run(rehearsal)
        return f"dry run started: {plan}"

    def apply_ft_filter(self, p: Pending) -> str:
        req = p.request
        assert isinstance(req, FtFilterRequest)
        self.not_in_trial("change the F/T filter")
        self.loop.set_ft_cutoff(req.cutoff_hz)
        return f"F/T filter: {self.loop.ft_filter.describe()}"

    def apply_release(self, p: Pending) -> str:
        loop = self.loop
        if loop.trial_state != "holding":
            raise CommandError(f"no safety hold to release (trial is {loop.trial_state})")
        age = self.plant.age()
        if age is not None and age > self.safety.limits.plant_timeout:
            raise CommandError("cannot release: the remote plant's state is still not arriving")
        reason = loop.hold_reason
        loop.release()
        self.safety.reset()
        self._last_reason = ""
        self._seq["safety"] += 1
        ev = SafetyEvent(
            t_ns=now_ns(),
            seq=self._seq["safety"],
            kind="released",
            reason=f"hold released ({reason})",
            holding=False,
            passive=loop.passive_only,
        )
        self._put_event(self._safety_pub, ev.to_json())
        return "hold released; the arm idles"


#: Prepare steps by command name (commands without one need nothing built).
PREPARE: dict[str, Callable[[CommandHandlers, Pending], None]] = {
    "configure": CommandHandlers.prepare_configure,
    "load_protocol": CommandHandlers.prepare_load_protocol,
    "force_source": CommandHandlers.prepare_force_source,
}
#: Apply steps by command name: every command the node serves.
APPLY: dict[str, Callable[[CommandHandlers, Pending], str]] = {
    "status": CommandHandlers.apply_status,
    "configure": CommandHandlers.apply_configure,
    "load_protocol": CommandHandlers.apply_load_protocol,
    "force_source": CommandHandlers.apply_force_source,
    "start": CommandHandlers.apply_start,
    "pause": CommandHandlers.apply_pause,
    "resume": CommandHandlers.apply_resume,
    "stop": CommandHandlers.apply_stop,
    "hold": CommandHandlers.apply_hold,
    "tare": CommandHandlers.apply_tare,
    "reset": CommandHandlers.apply_reset,
    "release": CommandHandlers.apply_release,
    "identify_payload": CommandHandlers.apply_identify_payload,
    "dry_run": CommandHandlers.apply_dry_run,
    "ft_filter": CommandHandlers.apply_ft_filter,
}
