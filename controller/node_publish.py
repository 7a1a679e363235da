"""What the controller's node puts on Zenoh: a StateFrame per tick (serialized by the sender
thread), the trial and phase events when they change (after the frames before them), and the
Status (2 Hz, and in every command reply).

A mixin of controller.node.ControllerNode, which holds the attributes declared here and calls
these from its loop thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from data.timeseries import TickRecord
from data.wire.events import PhaseEvent, Status, TrialEvent
from data.wire.frames import frame_payload
from data.wire.keys import Keys
from data.wire.records import MessageError, now_ns

from .loop import ControlLoop
from .periodic import Sender, Ticker
from .plant import Plant
from .reach import Placement
from .safety import SafetyMonitor, SafetyTrip


class NodePublishing:
    """The node's state frames, events and status (a mixin of ControllerNode)."""

    loop: ControlLoop
    plant: Plant
    plant_kind: str
    safety: SafetyMonitor
    keys: Keys
    ticker: Ticker
    realtime: bool
    placement: Placement | None
    strategy_name: str
    force_source_name: str
    frames_published: int
    _sender: Sender
    _seq: dict[str, int]
    _state_pub: Any
    _status_pub: Any
    _trial_pub: Any
    _phase_pub: Any
    _last_reason: str
    _last_state: str
    _last_phase: tuple[str, int] | None
    _frame_phase: tuple[str, int] | None
    _plant_age: float | None
    _cause: str
    # The node's own (annotations only: a stub here would shadow them in the node's MRO).
    _console_alive: Callable[[float], bool]
    _act: Callable[[SafetyTrip], None]

    def _publish(self, record: TickRecord, work: float) -> None:
        t = self.ticker
        self._seq["state"] += 1
        seq = self._seq["state"]
        timing = {
            "period": t.period,
            "jitter": t.jitter,
            "duration": work,
            "overruns": t.overruns,
            "missed": t.missed,
            "plant_age": self._plant_age,
            "plant_latency": self.plant.latency(),
        }
        try:
            # Checked here, serialized by the sender (its thread's time, not the tick's).
            payload = frame_payload(
                record,
                t_ns=now_ns(),
                seq=seq,
                trial_state=self.loop.trial_state,
                timing=timing,
                t_loop=self.loop.t_wall(),
            )
        except MessageError as exc:
            if "invalid_state" not in self._last_reason:
                self._last_reason = "invalid_state"
                self._act(SafetyTrip("invalid_state", f"state frame invalid: {exc}"))
            return
        self._frame_phase = (record.phase, int(record.cycle))
        if self._sender.put(self._state_pub, payload):
            self.frames_published += 1

    def _put_event(self, publisher: Any, payload: bytes) -> None:
        """Put an event after the frames handed to the sender before it: the console ends a
        trial's recording on its trial event, and a frame that overtook it (a safety hold's
        first frame) would be lost from the file."""
        self._sender.flush()
        publisher.put(payload)

    def _events(self) -> None:
        self._trial_event()
        self._phase_event()

    def _trial_event(self) -> None:
        """Publish a TrialEvent if the trial state changed since the last call."""
        loop = self.loop
        state = loop.trial_state
        if state != self._last_state:
            self._seq["trial"] += 1
            ev = TrialEvent(
                t_ns=now_ns(),
                seq=self._seq["trial"],
                t=loop.t,
                state=state,
                previous=self._last_state,
                reason=loop.hold_reason if state == "holding" else self._cause,
                strategy=self.strategy_name,
                protocol=loop.protocol.name,
            )
            self._put_event(self._trial_pub, ev.to_json())
            self._last_state = state
            self._cause = ""
            self._sender.put(self._status_pub, self._status_payload())

    def _phase_event(self) -> None:
        """Publish a PhaseEvent if the last frame's phase or cycle changed."""
        loop = self.loop
        key = self._frame_phase
        if key is None:
            return
        if key != self._last_phase:
            self._last_phase = key
            self._seq["phase"] += 1
            phase, cycle = key
            mode = phase if phase in ("assist", "resist") else None
            ev2 = PhaseEvent(
                t_ns=now_ns(),
                seq=self._seq["phase"],
                t=loop.t,
                phase=phase,
                cycle=cycle,
                mode=mode,
                time_left=max(0.0, loop.protocol.duration - loop.t),
            )
            self._put_event(self._phase_pub, ev2.to_json())

    def _make_status(self) -> Status:
        return self._status_job()()

    def _status_job(self) -> Callable[[], Status]:
        """The Status of now as a function that makes it: what it reports is read here, the
        loop statistics (a sort of each window) and the validated record are made by the
        call, on the sender's thread for the status key (a reply's is made at once)."""
        loop = self.loop
        age = self.plant.age()
        plant_ok = True if age is None else age <= self.safety.limits.plant_timeout
        self._seq["status"] += 1
        fields = {
            "t_ns": now_ns(),
            "seq": self._seq["status"],
            "rig": self.keys.rig,
            "trial_state": loop.trial_state,
            "t": loop.t,
            "holding": loop.trial_state == "holding",
            "hold_reason": loop.hold_reason,
            "passive": loop.passive_only,
            "strategy": self.strategy_name,
            "protocol": loop.protocol.name,
            "force_source": self.force_source_name,
            "plant": self.plant_kind,
            "plant_ok": plant_ok,
            "console_present": self._console_alive(time.perf_counter()),
            "console_watchdog": self.safety.limits.console_watchdog,
            "realtime": self.realtime,
            "robot": self.placement.robot if self.placement is not None else "",
            "home_point": self.placement.home_point if self.placement is not None else None,
            "payload": loop.payload,
            "payload_message": loop.payload_message,
            "ft_cutoff_hz": loop.ft_filter.cutoff_hz,
            "ft_filter": loop.ft_filter.describe(),
            "ft_filter_delay": loop.ft_filter.delay,
            "dry_run": loop.dry_run,
            "dry_run_message": loop.dry_run_message,
            "driver": self.plant.driver_stats(),
        }
        stats = self.ticker.snapshot()
        return lambda: Status.model_validate({**fields, "loop": stats()})

    def _status_payload(self) -> Callable[[], bytes]:
        """The Status of now for the sender, which makes it and its JSON on its thread."""
        job = self._status_job()
        return lambda: job().to_json()
