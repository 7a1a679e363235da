"""The controller's Zenoh node: the loop in its own thread at 100 Hz, state out, commands in.

Threads. The loop thread owns the ControlLoop and the plant: it waits for each absolute deadline
(``time.perf_counter``: sleep, then a short spin that releases the GIL), drains the command queue,
polls the latest-value keys (RingChannel(1)), runs the safety watchdogs, ticks the loop, steps the
plant, checks the tick against the limits and publishes the StateFrame. Zenoh's threads only
validate requests and hand them on (queryables), or set a flag (liveliness). Commands other than
stop and status pass, in order, through one preparation thread that builds what they need (a
strategy and its solver, a path table, a virtual subject), so they reach the loop thread as
prepared objects it only swaps in. Nothing in the loop thread waits on the network except a
plant reset (an explicit command outside trials).

Deadline accounting (:class:`Ticker`): each tick's start lateness (jitter) against its absolute
deadline, its work time, overruns (work ending after the next deadline) and missed ticks (when
more than two periods behind, the schedule skips ahead instead of bursting). All of it goes
into each frame (TickTiming) and into the 2 Hz Status.

A stop always wins: a stop request sets a flag read first in every tick, any other command
queued in the same tick is refused, and so is every command that arrived before the stop and
was still being prepared (commands are numbered as they arrive).
"""

from __future__ import annotations

import gc
import itertools
import logging
import os
import queue
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from data.config import ConfigError, ProtocolConfig, SubjectParams, SubjectSet, strategy_config
from data.timeseries import TickRecord
from data.wire.keys import Keys, command_name
from data.wire.messages import (
    CommandReply,
    ConfigureRequest,
    ForceSourceRequest,
    LoadProtocolRequest,
    LoopStats,
    MessageError,
    MouseTarget,
    PhaseEvent,
    Request,
    SafetyEvent,
    StateFrame,
    Status,
    TickTiming,
    TrialEvent,
    decode,
    decode_request,
    frame_from_tick,
    now_ns,
)

from .force import ForceSource, NoForce, SpringForce
from .reference import ReferenceGenerator
from .safety import SafetyMonitor, SafetyTrip
from .strategies import Strategy, make_strategy

log = logging.getLogger("phri.controller")

SPIN = 0.0005  # s before a deadline at which sleeping gives way to spinning
STATS_WINDOW = 1000  # ticks in the jitter / duration statistics


# --------------------------------------------------------------------------------------------
# Deadline timing
# --------------------------------------------------------------------------------------------

REALTIME_PRIORITY = 10  # SCHED_FIFO priority of the loop thread (1-99; low: above normal only)


def make_realtime(priority: int = REALTIME_PRIORITY) -> bool:
    """Give the calling thread SCHED_FIFO `priority` (Linux; needs root or CAP_SYS_NICE).

    The loop sleeps most of each period, so a real-time class costs other processes little but
    keeps its wake-ups on time on a busy machine. Returns False (and logs why) where refused.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: this thread
    except (AttributeError, OSError) as exc:
        log.warning("real-time scheduling not available (%s); running at normal priority", exc)
        return False
    return True


IO_PRIORITY = 5  # SCHED_RR priority of the process's other threads (Zenoh's I/O among them)


def make_threads_realtime(priority: int = IO_PRIORITY) -> int:
    """Give every thread of this process SCHED_RR `priority` (below the loop's); threads made
    later by these inherit it. Returns how many threads were raised (0 where refused).

    With only the loop thread real-time, other processes on a busy machine (the console,
    browsers) preempt Zenoh's own threads for tens of milliseconds, and the state frames the
    loop publishes on time are dropped at the controller's side (bench/load.py: 40 of 6000
    with the console and four browser tabs on two cores; none with the whole process real-time,
    as `phri demo` runs it).
    """
    if priority <= 0:
        return 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return 0
    raised = 0
    for tid in tids:
        try:
            if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
                continue  # already real-time (e.g. started so by phri demo): leave it
            os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
            raised += 1
        except (AttributeError, OSError):
            continue
    return raised


class Ticker:
    """Absolute-deadline scheduler with accounting, for a periodic loop of period dt [s]."""

    def __init__(self, dt: float, window: int = STATS_WINDOW) -> None:
        self.dt = dt
        self.next = time.perf_counter()
        self.ticks = 0
        self.overruns = 0
        self.missed = 0
        self.last_start: float | None = None
        self.period = 0.0
        self.jitter = 0.0
        self.jitters: deque[float] = deque(maxlen=window)
        self.durations: deque[float] = deque(maxlen=window)
        self.starts: deque[float] = deque(maxlen=int(round(1.0 / dt)) + 1)

    def wait(self) -> float:
        """Sleep, then spin, until the next deadline; returns the tick's start time [s]."""
        target = self.next
        remaining = target - time.perf_counter()
        if remaining > SPIN:
            time.sleep(remaining - SPIN)
        while time.perf_counter() < target:
            time.sleep(0)  # releases the GIL so Zenoh's callbacks are not starved
        start = time.perf_counter()
        self.jitter = start - target
        self.period = 0.0 if self.last_start is None else start - self.last_start
        self.last_start = start
        self.jitters.append(self.jitter)
        self.starts.append(start)
        return start

    def done(self, start: float) -> float:
        """Account the tick that started at `start`; schedule the next. Returns its duration."""
        end = time.perf_counter()
        duration = end - start
        self.durations.append(duration)
        self.ticks += 1
        deadline = self.next + self.dt
        if end > deadline:
            self.overruns += 1
        self.next = deadline
        behind = end - self.next
        if behind > 2 * self.dt:
            skip = int(behind // self.dt)
            self.missed += skip
            self.next += skip * self.dt
        return duration

    def rate(self) -> float:
        """Measured tick rate over the last second [Hz]."""
        if len(self.starts) < 2:
            return 0.0
        span = self.starts[-1] - self.starts[0]
        return (len(self.starts) - 1) / span if span > 0 else 0.0

    def stats(self) -> LoopStats:
        """Statistics over the recent window."""
        j = np.asarray(self.jitters) if self.jitters else np.zeros(1)
        d = np.asarray(self.durations) if self.durations else np.zeros(1)
        return LoopStats(
            rate_hz=self.rate(),
            ticks=self.ticks,
            overruns=self.overruns,
            missed=self.missed,
            jitter_p50=float(np.percentile(j, 50)),
            jitter_p99=float(np.percentile(j, 99)),
            jitter_max=float(np.max(j)),
            duration_p50=float(np.percentile(d, 50)),
            duration_p99=float(np.percentile(d, 99)),
            window=len(self.durations),
        )


# --------------------------------------------------------------------------------------------
# The periodic thread and its keys (the node's and the simulated robot driver's)
# --------------------------------------------------------------------------------------------


class PeriodicService(ABC):
    """One thread that ticks at a Ticker's absolute deadlines, and the Zenoh entities it serves.

    The frame ControllerNode and controller.sim_robot.SimRobotServer share. `start` declares the
    entities (`_declare`), raises the process's other threads (Zenoh's among them) to SCHED_RR
    when `realtime_priority` > 0 and starts the thread. The thread takes SCHED_FIFO
    `realtime_priority`, runs `_thread_started`, then calls `_tick(start)` once per period dt [s]
    until `close`; a tick that raises goes to `_tick_failed` and the schedule goes on. `close`
    joins the thread, runs `_stopped` and undeclares the entities, the last declared first.
    """

    thread_name = "phri-periodic"

    def __init__(
        self, session: zenoh.Session, keys: Keys, dt: float, realtime_priority: int = 0
    ) -> None:
        self.session = session
        self.keys = keys
        self.realtime_priority = realtime_priority
        self.realtime = False  # whether the thread got its real-time priority
        self.ticker = Ticker(dt)
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._entities: list[Any] = []

    def start(self) -> None:
        """Declare the keys and start the thread."""
        self._entities = self._declare()
        if self.realtime_priority > 0:  # Zenoh's threads exist now: keep them from starving
            make_threads_realtime(min(IO_PRIORITY, self.realtime_priority))
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread, then undeclare the keys."""
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._stopped()
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:
                pass
        self._entities = []

    @property
    def alive(self) -> bool:
        """Whether the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    @abstractmethod
    def _declare(self) -> list[Any]:
        """Declare the publishers, subscribers, queryables and tokens; return them all."""

    @abstractmethod
    def _tick(self, start: float) -> None:
        """One period's work; `start` is the tick's start on time.perf_counter [s]."""

    def _tick_failed(self, exc: Exception) -> None:
        """A tick raised `exc` (called inside the except clause)."""
        log.exception("tick failed")

    def _thread_started(self) -> None:
        """In the thread, once before the first tick (a hook: nothing here)."""
        return None

    def _stopped(self) -> None:
        """In close, after the thread has ended, before the keys are undeclared (a hook)."""
        return None

    def _run(self) -> None:
        self.realtime = make_realtime(self.realtime_priority)
        self._thread_started()
        ticker = self.ticker
        ticker.next = time.perf_counter()
        while not self._quit.is_set():
            start = ticker.wait()
            try:
                self._tick(start)
            except Exception as exc:
                self._tick_failed(exc)
            ticker.done(start)


# --------------------------------------------------------------------------------------------
# The node
# --------------------------------------------------------------------------------------------


def _normal_priority() -> None:
    """Put the calling thread at ordinary scheduling (threads inherit their creator's real-time
    priority; building a solver must not compete with the loop and Zenoh's I/O)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or not permitted: nothing to undo then
        pass


class CommandError(Exception):
    """A command that cannot be carried out now; the message says why."""


class _RetryLaterError(Exception):
    """A command that can be carried out in a few ticks (e.g. once a tare has finished)."""


GIL_SWITCH_INTERVAL = 0.0005  # s; see ControllerNode.start
RETRY_FOR = 1.0  # s a deferred command waits before it is refused


@dataclass
class _Pending:
    name: str
    request: Request | None
    query: zenoh.Query | None
    prepared: Any = None
    arrival: int = 0  #: order of arrival among all commands (0: made by the node itself)
    result: dict[str, Any] = field(default_factory=dict)
    first_try: float | None = None


@dataclass
class _PreparedProtocol:
    """What load_protocol builds off the loop: the path table, and the virtual subject (built
    for `subject_params`, the subject active then) on the new protocol."""

    reference: ReferenceGenerator
    subject_params: SubjectParams | None
    subject: ForceSource | None


@dataclass
class _PreparedSubject:
    """What force_source builds off the loop: the virtual subject on `protocol`."""

    params: SubjectParams
    protocol: ProtocolConfig
    subject: ForceSource


class ControllerNode(PeriodicService):
    """Runs a ControlLoop at its rate and serves it over Zenoh for one rig.

    loop: a ControlLoop (already built around its plant); plant_kind: 'mujoco' or 'zenoh'
    (reported in the status); safety: the monitor; subjects: the named virtual subjects the
    'force_source' command can pick; subject_factory(params, protocol): builds a virtual subject
    (controller.subject.VirtualSubject); strategy_name: the loop's strategy at start.
    realtime_priority: SCHED_FIFO priority of the loop thread (0: normal scheduling).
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
    ) -> None:
        super().__init__(session, keys, loop.dt, realtime_priority)
        self.robot_model = robot_model  # MJCF text of the arm, served by robot_model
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
        self._queue: queue.SimpleQueue[_Pending] = queue.SimpleQueue()
        self._retry: list[_Pending] = []
        self._stop_requested = threading.Event()
        self._worker = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="phri-prepare", initializer=_normal_priority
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
        self._last_state = loop.trial_state
        self._last_reason = ""
        self._cause = ""
        self._last_status_at = 0.0
        self._status: Status | None = None
        self.frames_published = 0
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
        self._status = self._make_status()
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
        if name == "robot_model":  # read-only: answered here, off the loop thread
            if self.robot_model:
                self._reply(query, name, message=self.robot_model)
            else:
                self._reply(query, name, error="robot_model: this controller has no model text")
            query.drop()  # type: ignore[no-untyped-call]  # zenoh leaves Query.drop unannotated
            return
        pending = _Pending(name, request, query)
        with self._arrival_lock:
            pending.arrival = next(self._arrivals)
            if name == "stop":
                self._last_stop = pending.arrival
        if name in ("stop", "status"):  # a stop overtakes whatever is being prepared
            if name == "stop":
                self._stop_requested.set()
            self._queue.put(pending)
            return
        # Everything else goes through the one preparation thread, in the order it came: what a
        # command builds (a strategy and its solver, a path table, a virtual subject) is built
        # there, so the loop thread only swaps prepared objects in.
        self._worker.submit(self._prepare, pending)

    def _prepare(self, pending: _Pending) -> None:
        preparer = getattr(self, f"_prepare_{pending.name}", None)
        try:
            if preparer is not None:
                preparer(pending)
        except (CommandError, ConfigError, ValueError, TypeError) as exc:
            pending.result["error"] = f"{pending.name}: {exc}"
        except Exception as exc:  # e.g. a solver that fails to build
            log.exception("preparing %s failed", pending.name)
            pending.result["error"] = f"{pending.name} failed: {type(exc).__name__}: {exc}"
        self._queue.put(pending)

    def _prepare_configure(self, pending: _Pending) -> None:
        req = pending.request
        assert isinstance(req, ConfigureRequest)
        try:
            config = strategy_config(req.strategy, **req.params)
        except (ConfigError, ValueError, TypeError) as exc:
            raise CommandError(str(exc)) from exc
        pending.prepared = (config.name, make_strategy(config))

    def _prepare_load_protocol(self, pending: _Pending) -> None:
        req = pending.request
        assert isinstance(req, LoadProtocolRequest)
        params = self._planned_subject  # the virtual subject follows the new protocol too
        subject = None
        if params is not None and self.subject_factory is not None:
            subject = self.subject_factory(params, req.protocol)
        pending.prepared = _PreparedProtocol(ReferenceGenerator(req.protocol), params, subject)
        self._planned_protocol = req.protocol

    def _prepare_force_source(self, pending: _Pending) -> None:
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
        pending.prepared = _PreparedSubject(params, protocol, subject)
        self._planned_subject = params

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
            for trip in self.safety.check_tick(record, loop.trial_state):
                self._act(trip)
            work = time.perf_counter() - start
            self._publish(record, work)
        self._events()
        if start - self._last_status_at >= self.status_period:
            self._last_status_at = start
            self._status = self._make_status()
            self._status_pub.put(self._status.to_json())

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
        self._safety_pub.put(ev.to_json())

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
            src.set_target(None if msg.target is None else np.array(msg.target))

    # ------------------------------------------------------------------ publishing
    def _publish(self, record: TickRecord, work: float) -> None:
        t = self.ticker
        self._seq["state"] += 1
        seq = self._seq["state"]
        stamp = now_ns()
        timing = TickTiming(
            t_ns=stamp,
            seq=seq,
            period=t.period,
            jitter=t.jitter,
            duration=work,
            overruns=t.overruns,
            missed=t.missed,
        )
        try:
            frame = frame_from_tick(
                record, t_ns=stamp, seq=seq, trial_state=self.loop.trial_state, timing=timing
            )
        except MessageError as exc:
            if "invalid_state" not in self._last_reason:
                self._last_reason = "invalid_state"
                self._act(SafetyTrip("invalid_state", f"state frame invalid: {exc}"))
            return
        self.last_frame: StateFrame = frame
        self._state_pub.put(frame.to_json())
        self.frames_published += 1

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
            self._trial_pub.put(ev.to_json())
            self._last_state = state
            self._cause = ""
            self._status = self._make_status()
            self._status_pub.put(self._status.to_json())

    def _phase_event(self) -> None:
        """Publish a PhaseEvent if the last frame's phase or cycle changed."""
        loop = self.loop
        frame = getattr(self, "last_frame", None)
        if frame is None:
            return
        key = (frame.phase, frame.cycle)
        if key != self._last_phase:
            self._last_phase = key
            self._seq["phase"] += 1
            mode = frame.phase if frame.phase in ("assist", "resist") else None
            ev2 = PhaseEvent(
                t_ns=now_ns(),
                seq=self._seq["phase"],
                t=loop.t,
                phase=frame.phase,
                cycle=frame.cycle,
                mode=mode,
                time_left=max(0.0, loop.protocol.duration - loop.t),
            )
            self._phase_pub.put(ev2.to_json())

    def _make_status(self) -> Status:
        loop = self.loop
        age = self.plant.age()
        plant_ok = True if age is None else age <= self.safety.limits.plant_timeout
        self._seq["status"] += 1
        return Status(
            t_ns=now_ns(),
            seq=self._seq["status"],
            rig=self.keys.rig,
            trial_state=loop.trial_state,
            t=loop.t,
            holding=loop.trial_state == "holding",
            hold_reason=loop.hold_reason,
            passive=loop.passive_only,
            strategy=self.strategy_name,
            protocol=loop.protocol.name,
            force_source=self.force_source_name,
            plant=self.plant_kind,
            plant_ok=plant_ok,
            console_present=self._console_alive(time.perf_counter()),
            console_watchdog=self.safety.limits.console_watchdog,
            realtime=self.realtime,
            loop=self.ticker.stats(),
        )

    # ------------------------------------------------------------------ commands
    def _drain_commands(self) -> None:
        batch: list[_Pending] = []
        while True:
            try:
                batch.append(self._queue.get_nowait())
            except queue.Empty:
                break
        stop = self._stop_requested.is_set()
        if stop:
            self._stop_requested.clear()
            # A stop wins: carry it out first, refuse what arrived with it.
            stops = [p for p in batch if p.name == "stop"]
            others = [p for p in batch if p.name != "stop"]
            others = self._retry + others
            self._retry = []
            for p in stops or [_Pending("stop", None, None)]:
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

    def _finish(self, p: _Pending, message: str = "", error: str = "") -> None:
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
        self._status = status
        self._reply(p.query, p.name, message=message, error=error, status=status)
        p.query.drop()  # type: ignore[no-untyped-call]  # zenoh leaves Query.drop unannotated
        p.query = None

    def _execute(self, p: _Pending) -> None:
        if p.name not in ("stop", "status") and p.arrival < self._last_stop:
            self._finish(p, error=f"{p.name} refused: a stop arrived after it")
            return
        if "error" in p.result:
            self._finish(p, error=p.result["error"])
            return
        handler = getattr(self, f"_cmd_{p.name}")
        try:
            message = handler(p)
        except _RetryLaterError as exc:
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

    def _not_in_trial(self, what: str) -> None:
        state = self.loop.trial_state
        if state in ("running", "paused"):
            raise CommandError(f"cannot {what} while a trial is {state}; stop it first")

    def _cmd_status(self, p: _Pending) -> str:
        return "status"

    def _cmd_configure(self, p: _Pending) -> str:
        self._not_in_trial("change the strategy")
        name, strategy = p.prepared
        assert isinstance(strategy, Strategy)
        self.loop.set_strategy(strategy)
        self.strategy_name = name
        return f"strategy {name} set"

    def _cmd_load_protocol(self, p: _Pending) -> str:
        req = p.request
        assert isinstance(req, LoadProtocolRequest)
        prepared = p.prepared
        assert isinstance(prepared, _PreparedProtocol)
        self._not_in_trial("load a protocol")
        protocol = req.protocol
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

    def _cmd_force_source(self, p: _Pending) -> str:
        req = p.request
        assert isinstance(req, ForceSourceRequest)
        self._not_in_trial("change the force source")
        if req.kind == "subject":
            prepared = p.prepared
            assert isinstance(prepared, _PreparedSubject) and self.subject_factory is not None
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

    def _cmd_start(self, p: _Pending) -> str:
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
            raise _RetryLaterError("a tare is still collecting samples (keep hands off the handle)")
        loop.start()
        self.safety.reset()
        loop.force_passive(False)
        return f"trial started: {loop.protocol.name} with {self.strategy_name}"

    def _cmd_pause(self, p: _Pending) -> str:
        if self.loop.trial_state != "running":
            raise CommandError(f"no running trial to pause (trial is {self.loop.trial_state})")
        self.loop.pause()
        return "trial paused"

    def _cmd_resume(self, p: _Pending) -> str:
        if self.loop.trial_state != "paused":
            raise CommandError(f"no paused trial to resume (trial is {self.loop.trial_state})")
        self.loop.resume()
        return "trial resumed"

    def _cmd_stop(self, p: _Pending) -> str:
        loop = self.loop
        state = loop.trial_state
        loop.stop()
        if state in ("running", "paused"):
            return f"trial stopped at t={loop.t:.2f} s"
        if state == "holding":
            return "stopped; the safety hold stays until release"
        return f"nothing to stop (trial is {state})"

    def _cmd_tare(self, p: _Pending) -> str:
        self._not_in_trial("tare the F/T sensor")
        self.loop.tare()
        return "tare: averaging the next F/T samples (keep hands off the handle)"

    def _cmd_reset(self, p: _Pending) -> str:
        self._not_in_trial("reset")
        self.loop.reset()
        self.loop.force_passive(False)
        self.safety.reset()
        self._last_reason = ""
        return "plant at home, tare pending, idle"

    def _cmd_release(self, p: _Pending) -> str:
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
        self._safety_pub.put(ev.to_json())
        return "hold released; the arm idles"

    def wait_closed(self, timeout: float | None = None) -> None:
        """Block until the loop thread ends (after close from another thread)."""
        if self._thread is not None:
            self._thread.join(timeout)
