"""The controller's Zenoh node: the loop in its own thread at 100 Hz, state out, commands in.

Threads. The loop thread owns the ControlLoop and the plant: it waits for each absolute deadline
(``time.perf_counter``: sleep, then a short spin that releases the GIL), drains the command queue,
polls the latest-value keys (RingChannel(1)), runs the safety watchdogs, ticks the loop, steps the
plant, checks the tick against the limits and checks the StateFrame. A sender thread makes the
frame's JSON and puts it, and the periodic Status, half a period after the tick's deadline
(periodic.Sender); an event is put on the loop thread after the frames still waiting, in their
order. Zenoh's threads only validate requests and hand them on (queryables), or set
a flag (liveliness). Commands other than stop and status pass, in order, through one preparation
thread that builds what they need (a strategy and its solver, a path table, a virtual subject),
so they reach the loop thread as prepared objects it only swaps in. Nothing in the loop thread
waits on the network except a plant reset (an explicit command outside trials).

Deadline accounting (controller/periodic.py's Ticker) goes into each frame (TickTiming) and into
the 2 Hz Status. The commands' prepare and apply steps are in controller/node_commands.py, what
goes out on Zenoh (frames, events, status) in controller/node_publish.py.

A stop always wins: a stop request (stop, or hold: a person's STOP) sets a flag read first in
every tick, any other command queued in the same tick is refused, and so is every command that
arrived before the stop and was still being prepared (commands are numbered as they arrive).
"""

from __future__ import annotations

import gc
import itertools
import logging
import math
import queue
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import zenoh

from data.config import ConfigError, ProtocolConfig, SubjectParams, SubjectSet
from data.wire.commands import CommandReply, MouseTarget, decode_request
from data.wire.events import SafetyEvent, Status
from data.wire.geometry import RobotGeometry
from data.wire.keys import Keys, command_name
from data.wire.records import MessageError, decode, now_ns

from .force import ForceSource, SpringForce
from .node_commands import (
    APPLY,
    PREPARE,
    CommandError,
    CommandHandlers,
    Pending,
    RetryLaterError,
)
from .node_publish import NodePublishing
from .periodic import PeriodicService, Sender, normal_priority
from .reach import Placement
from .safety import SafetyMonitor, SafetyTrip

log = logging.getLogger("phri.controller")

GIL_SWITCH_INTERVAL = 0.0005  # s; see ControllerNode.start
RETRY_FOR = 1.0  # s a deferred command waits before it is refused
#: Commands that skip the preparation thread and win over everything queued with them: a stop,
#: and a person's STOP (hold).
URGENT = ("stop", "hold")


# --------------------------------------------------------------------------------------------
# The node
# --------------------------------------------------------------------------------------------


class ControllerNode(CommandHandlers, NodePublishing, PeriodicService):
    """Runs a ControlLoop at its rate and serves it over Zenoh for one rig.

    loop: a ControlLoop (already built around its plant); plant_kind: 'mujoco' or 'zenoh'
    (reported in the status); safety: the monitor; subjects: the named virtual subjects the
    'force_source' command can pick; subject_factory(params, protocol): builds a virtual subject
    (controller.subject.VirtualSubject); strategy_name: the loop's strategy at start.
    realtime_priority: SCHED_FIFO priority of the loop thread (0: normal scheduling).
    robot_model: the arm's MJCF text, served by the robot_model command; placement: places
    and checks protocols on the arm (controller/reach.py); robot_description: the arm's
    description as JSON, served by the robot_description command.
    """

    thread_name = "phri-loop"

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        loop: Any,
        *,
        plant_kind: str,
        safety: SafetyMonitor,
        subjects: SubjectSet | None = None,
        subject_factory: Callable[[SubjectParams, ProtocolConfig], ForceSource] | None = None,
        strategy_name: str = "",
        force_source_name: str = "none",
        subject_params: SubjectParams | None = None,
        status_period: float = 0.5,
        realtime_priority: int = 0,
        robot_model: str = "",
        placement: Placement | None = None,
        robot_description: str = "",
        robot_geometry: RobotGeometry | None = None,
    ) -> None:
        super().__init__(session, keys, loop.dt, realtime_priority)
        self.robot_model = robot_model  # MJCF text of the arm, served by robot_model
        #: The arm's robot description as JSON (data/robot_description.py), served by
        #: robot_description for the trial files.
        self.robot_description = robot_description
        #: Places the protocols load_protocol brings on the arm and checks their reach (its own
        #: kinematics: it runs on the preparation thread); its robot and home point are in the
        #: status. None: protocols are taken as given, in the base frame.
        self.placement = placement
        # The arm's links and meshes, served by robot_geometry (JSON, encoded once).
        self._geometry_json = "" if robot_geometry is None else robot_geometry.model_dump_json()
        self.loop = loop
        self.plant = loop.plant
        self.plant_kind = plant_kind
        self.safety = safety
        self.subjects = subjects
        self.subject_factory = subject_factory
        self.strategy_name = strategy_name or loop.strategy.name
        self.force_source_name = force_source_name
        self._subject_params: SubjectParams | None = subject_params
        self.status_period = status_period
        self._queue: queue.SimpleQueue[Pending] = queue.SimpleQueue()
        self._retry: list[Pending] = []
        self._stop_requested = threading.Event()
        self._worker = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="phri-prepare", initializer=normal_priority
        )
        # Arrival numbers: a stop refuses every command that arrived before it and is not done.
        self._arrivals = itertools.count(1)
        self._arrival_lock = threading.Lock()
        self._last_stop = 0
        # What the commands already handed to the preparation thread will have made of the
        # loop, so each one is built for the state it will meet. The preparation thread keeps
        # it; the loop thread puts it back to the loop's own state when such a command fails.
        self._planned_protocol: ProtocolConfig = loop.protocol
        self._planned_subject: SubjectParams | None = subject_params
        self._switch_interval = sys.getswitchinterval()
        self.console_present = False
        self._console_beat: float | None = None
        self._seq = {"state": 0, "phase": 0, "trial": 0, "safety": 0, "status": 0}
        self._reply_seq = itertools.count(1)
        self._last_phase: tuple[str, int] | None = None
        #: Phase and cycle of the last frame published (the phase events follow them).
        self._frame_phase: tuple[str, int] | None = None
        self._last_state = loop.trial_state
        self._last_reason = ""
        self._plant_age: float | None = None
        self._cause = ""
        self._last_status_at = 0.0
        self.frames_published = 0
        #: The state and status puts go out from this thread; events and replies stay on the
        #: loop thread, which first puts the frames still waiting (_put_event), so an event
        #: never waits half a period and never overtakes the frames before it.
        self._sender = Sender("phri-send")
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Declare the keys and start the loop thread."""
        # The loop thread shares the GIL with the preparation thread and Zenoh's callbacks; a
        # thread that wants the GIL waits up to the switch interval (5 ms by default) for it,
        # half a tick. A shorter interval bounds what another thread's Python work can cost a
        # tick at the price of a little switching overhead.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL)
        super().start()

    def _declare(self) -> list[Any]:
        s, k = self.session, self.keys
        # Here, so that it runs at the priority of Zenoh's threads, on the loop's ticker.
        self._sender.start(self.ticker)
        self._state_pub = s.declare_publisher(
            k.state, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        # Nothing the loop thread puts may block it (a stuck peer fills its queue until the
        # lease ends): every publisher drops on congestion. Events go at higher priorities,
        # which Zenoh queues apart from the 100 Hz state, so a backed-up stream does not drop them.
        drop = zenoh.CongestionControl.DROP
        self._status_pub = s.declare_publisher(k.status, congestion_control=drop)
        self._phase_pub = s.declare_publisher(
            k.phase_events, congestion_control=drop, priority=zenoh.Priority.INTERACTIVE_HIGH
        )
        self._trial_pub = s.declare_publisher(
            k.trial_events, congestion_control=drop, priority=zenoh.Priority.INTERACTIVE_HIGH
        )
        self._safety_pub = s.declare_publisher(
            k.safety_events, congestion_control=drop, priority=zenoh.Priority.REAL_TIME
        )
        self._mouse_sub = s.declare_subscriber(k.mouse, zenoh.handlers.RingChannel(1))
        self._console_sub = s.liveliness().declare_subscriber(
            k.console_alive, self._on_console, history=True
        )
        self._heartbeat_sub = s.declare_subscriber(k.console_heartbeat, self._on_heartbeat)
        self._queryable = s.declare_queryable(k.cmd_wildcard, self._on_query)
        self._token = s.liveliness().declare_token(k.controller_alive)
        return [
            self._state_pub,
            self._status_pub,
            self._phase_pub,
            self._trial_pub,
            self._safety_pub,
            self._mouse_sub,
            self._console_sub,
            self._heartbeat_sub,
            self._queryable,
            self._token,
        ]

    def _stopped(self) -> None:
        """close, once the loop thread has ended: drop what waits to be prepared, command a
        stand-still (the keys are undeclared next)."""
        self._worker.shutdown(wait=False, cancel_futures=True)
        self._sender.close()
        sys.setswitchinterval(self._switch_interval)
        try:
            self.plant.command(np.zeros(self.plant.dof))
        except Exception:
            pass

    # ------------------------------------------------------------------ Zenoh callbacks
    def _on_console(self, sample: zenoh.Sample) -> None:
        # Zenoh merges tokens on one key: PUT when the first appears, DELETE when the last goes.
        self.console_present = sample.kind == zenoh.SampleKind.PUT
        if not self.console_present:
            self._console_beat = None  # a console that comes back may not beat

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        self._console_beat = time.perf_counter()  # the loop's clock

    def _console_alive(self, now: float) -> bool:
        """The console's token is alive and, once it has beaten, its heartbeat is recent."""
        beat = self._console_beat
        timeout = self.safety.limits.console_timeout
        return self.console_present and (beat is None or now - beat <= timeout)

    def _on_query(self, query: zenoh.Query) -> None:
        name = command_name(str(query.key_expr))
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = decode_request(name, payload)
        except MessageError as exc:
            self._reply(query, name, error=str(exc))
            query.drop()  # type: ignore[no-untyped-call]  # zenoh leaves Query.drop unannotated
            return
        if name in ("robot_model", "robot_description"):  # read-only: answered off the loop
            text = self.robot_model if name == "robot_model" else self.robot_description
            if text:
                self._reply(query, name, message=text)
            else:
                self._reply(query, name, error=f"{name}: this controller has none")
            query.drop()  # type: ignore[no-untyped-call]  # zenoh leaves Query.drop unannotated
            return
        if name == "robot_geometry":  # read-only, like robot_model
            if self._geometry_json:
                self._reply(query, name, message=self._geometry_json)
            else:
                self._reply(query, name, error="robot_geometry: this controller has no geometry")
            query.drop()  # type: ignore[no-untyped-call]  # zenoh leaves Query.drop unannotated
            return
        pending = Pending(name, request, query)
        with self._arrival_lock:
            pending.arrival = next(self._arrivals)
            if name in URGENT:
                self._last_stop = pending.arrival
        if name in (*URGENT, "status"):  # a stop overtakes whatever is being prepared
            if name in URGENT:
                self._stop_requested.set()
            self._queue.put(pending)
            return
        # Everything else goes through the one preparation thread, in the order it came: what a
        # command builds (a strategy and its solver, a path table, a virtual subject) is built
        # there, so the loop thread only swaps prepared objects in.
        self._worker.submit(self._prepare, pending)

    def _prepare(self, pending: Pending) -> None:
        preparer = PREPARE.get(pending.name)
        try:
            if preparer is not None:
                preparer(self, pending)
        except (CommandError, ConfigError, ValueError, TypeError) as exc:
            pending.result["error"] = f"{pending.name}: {exc}"
        except Exception as exc:  # e.g. a solver that fails to build
            log.exception("preparing %s failed", pending.name)
            pending.result["error"] = f"{pending.name} failed: {type(exc).__name__}: {exc}"
        self._queue.put(pending)

    def _reply(
        self,
        query: zenoh.Query,
        name: str,
        message: str = "",
        error: str = "",
        status: Status | None = None,
    ) -> None:
        rep = CommandReply(
            t_ns=now_ns(),
            seq=next(self._reply_seq),  # replies come from Zenoh's threads and the loop's
            command=name,
            ok=not error,
            message=message,
            error=error,
            status=status,
        )
        try:
            if error:
                query.reply_err(rep.to_json())
            else:
                query.reply(query.key_expr, rep.to_json())
        except Exception as exc:  # the querier may have timed out and gone
            log.warning("reply to %s failed: %s", name, exc)

    # ------------------------------------------------------------------ the loop thread
    def _thread_started(self) -> None:
        gc.collect()
        gc.freeze()  # keep the setup's objects out of the collector's way

    def _tick(self, start: float) -> None:
        loop = self.loop
        self._drain_commands()
        self._poll_mouse()
        self._watchdogs(start)
        record = None
        try:
            record = loop.tick()
            self.plant.step(loop.dt)
        except Exception as exc:
            self._plant_failure(exc)
        if record is not None:
            sample = loop.reading
            sample_t = sample.t if sample is not None else None
            for trip in self.safety.check_tick(record, loop.trial_state, sample_t):
                self._act(trip)
            work = time.perf_counter() - start
            self._publish(record, work)
        self._events()
        if start - self._last_status_at >= self.status_period:
            self._last_status_at = start
            self._sender.put(self._status_pub, self._status_payload())

    def _tick_failed(self, exc: Exception) -> None:
        # keep the process up; report (once per cause) and hold
        if repr(exc) != repr(self.error):
            log.exception("loop tick failed")
        self.error = exc
        try:
            self.loop.hold(f"internal error: {exc}")
        except Exception:
            pass

    def _plant_failure(self, exc: Exception) -> None:
        """The plant or the loop raised inside a tick: hold and say why (once per cause)."""
        reason = f"{type(exc).__name__}: {exc}"
        if reason != self._last_reason:
            self._last_reason = reason
            log.error("tick failed: %s", reason)
            self._act(SafetyTrip("plant_error", reason))
        elif self.loop.trial_state != "holding":
            self.loop.hold(f"plant_error: {reason}")

    def _watchdogs(self, now: float) -> None:
        age = self.plant.age()
        # Recorded with each frame (its timing): how stale the plant's sample was this tick.
        self._plant_age = age if age is not None and math.isfinite(age) else None
        for trip in self.safety.check_watchdogs(
            self.loop.trial_state, self._console_alive(now), age, now
        ):
            self._act(trip)

    def _act(self, trip: SafetyTrip) -> None:
        loop = self.loop
        if trip.hold:
            loop.hold(f"{trip.kind}: {trip.reason}")
            self._cause = f"safety {trip.kind}"
        if trip.passive:
            loop.force_passive(True)
        self._seq["safety"] += 1
        ev = SafetyEvent(
            t_ns=now_ns(),
            seq=self._seq["safety"],
            kind=trip.kind,
            reason=trip.reason,
            value=trip.value,
            limit=trip.limit,
            holding=loop.trial_state == "holding",
            passive=loop.passive_only,
        )
        log.warning("safety %s: %s", trip.kind, trip.reason)
        self._put_event(self._safety_pub, ev.to_json())

    def _poll_mouse(self) -> None:
        sample = self._mouse_sub.try_recv()
        if sample is None:
            return
        src = self.loop.force_source
        try:
            msg = decode(MouseTarget, sample.payload.to_bytes(), self.keys.mouse)
        except MessageError as exc:
            log.warning("%s", exc)
            return
        if isinstance(src, SpringForce):
            # A drag outside a running trial is refused: it would pull the arm the moment the
            # next trial starts (the loop lets go of the spring whenever no trial runs).
            running = self.loop.trial_state == "running"
            src.set_target(None if msg.target is None or not running else np.array(msg.target))

    # ------------------------------------------------------------------ commands
    def _drain_commands(self) -> None:
        # Nearly every tick has nothing to do here: say so without raising queue.Empty. A stop
        # sets its flag before it is queued, so one that comes meanwhile is seen next tick.
        if self._queue.empty() and not self._retry and not self._stop_requested.is_set():
            return
        batch: list[Pending] = []
        while True:
            try:
                batch.append(self._queue.get_nowait())
            except queue.Empty:
                break
        stop = self._stop_requested.is_set()
        if stop:
            self._stop_requested.clear()
            # A stop wins: carry it out first, refuse what arrived with it.
            stops = [p for p in batch if p.name in URGENT]
            others = [p for p in batch if p.name not in URGENT]
            others = self._retry + others
            self._retry = []
            for p in stops or [Pending("stop", None, None)]:
                self._execute(p)
            for p in others:
                if p.name == "status":
                    self._execute(p)
                else:
                    self._finish(p, error=f"{p.name} refused: a stop arrived at the same time")
            return
        retry, self._retry = self._retry, []
        for p in retry + batch:
            self._execute(p)

    def _finish(self, p: Pending, message: str = "", error: str = "") -> None:
        if error and p.name in ("load_protocol", "force_source"):
            # Not carried out: what was planned on it is off; plan on what the loop has (a
            # command prepared meanwhile on the plan is rebuilt here when it comes).
            self._planned_protocol = self.loop.protocol
            self._planned_subject = self._subject_params
        if p.query is None:
            return
        if not error:
            self._cause = f"command {p.name}"
            self._trial_event()  # the event goes out before the reply
        status = self._make_status()
        self._reply(p.query, p.name, message=message, error=error, status=status)
        p.query.drop()  # type: ignore[no-untyped-call]  # zenoh leaves Query.drop unannotated
        p.query = None

    def _execute(self, p: Pending) -> None:
        if p.name not in (*URGENT, "status") and p.arrival < self._last_stop:
            self._finish(p, error=f"{p.name} refused: a stop arrived after it")
            return
        if "error" in p.result:
            self._finish(p, error=p.result["error"])
            return
        try:
            message = APPLY[p.name](self, p)
        except RetryLaterError as exc:
            now = time.perf_counter()
            p.first_try = p.first_try or now
            if now - p.first_try < RETRY_FOR:
                self._retry.append(p)
            else:
                self._finish(p, error=f"{p.name}: {exc}")
            return
        except CommandError as exc:
            self._finish(p, error=f"{p.name}: {exc}")
            return
        except (ConfigError, RuntimeError, ValueError) as exc:
            self._finish(p, error=f"{p.name} failed: {exc}")
            return
        except Exception as exc:  # keep the node up whatever a command does
            log.exception("command %s failed", p.name)
            self._finish(p, error=f"{p.name} failed: {type(exc).__name__}: {exc}")
            return
        self._finish(p, message=message)

    def wait_closed(self, timeout: float | None = None) -> None:
        """Block until the loop thread ends (after close from another thread)."""
        if self._thread is not None:
            self._thread.join(timeout)
