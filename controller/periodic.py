"""A periodic thread at absolute deadlines, its timing statistics and real-time scheduling.

Deadline accounting (:class:`Ticker`): each tick's start lateness (jitter) against its absolute
deadline, its work time, overruns (work ending after the next deadline) and missed ticks (when
more than two periods behind, the schedule skips ahead instead of bursting).
:class:`PeriodicService` is the frame the controller node and the simulated robot driver share:
one thread ticking at a Ticker's deadlines plus the Zenoh entities it serves. :class:`Sender`
puts what such a thread publishes from a thread of its own, between the ticks.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from data.wire.events import LoopStats
from data.wire.keys import Keys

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


class _Window:
    """The last `size` values of a per-tick quantity, in a preallocated array: appending costs
    no allocation, and the statistics read the array as it is (order does not matter to them)."""

    def __init__(self, size: int) -> None:
        self._buf = np.zeros(size)
        self._n = 0

    def append(self, x: float) -> None:
        self._buf[self._n % self._buf.size] = x
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, self._buf.size)

    def unordered(self) -> np.ndarray:
        """The values held, in no particular order (a view)."""
        return self._buf[: len(self)]

    def ordered(self) -> np.ndarray:
        """The values held, oldest first (a copy)."""
        if self._n <= self._buf.size:
            return self._buf[: self._n].copy()
        i = self._n % self._buf.size
        return np.concatenate((self._buf[i:], self._buf[:i]))


def _percentiles(x: np.ndarray, qs: tuple[float, ...]) -> tuple[list[float], float]:
    """np.percentile(x, q) for each q (linear interpolation, numpy's default), and max(x), from
    one sort: np.percentile's own overhead is tens of µs a call, in the loop thread."""
    s = np.sort(x)
    n = s.size
    out = []
    for q in qs:
        pos = q / 100.0 * (n - 1)
        lo = int(pos)
        a, b = float(s[lo]), float(s[min(lo + 1, n - 1)])
        out.append(a + (b - a) * (pos - lo))
    return out, float(s[-1])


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
        self._jitters = _Window(window)
        self._durations = _Window(window)
        self.starts: deque[float] = deque(maxlen=int(round(1.0 / dt)) + 1)

    @property
    def jitters(self) -> np.ndarray:
        """Start jitters of the last `window` ticks [s], oldest first."""
        return self._jitters.ordered()

    @property
    def durations(self) -> np.ndarray:
        """Work times of the last `window` ticks [s], oldest first."""
        return self._durations.ordered()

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
        self._jitters.append(self.jitter)
        self.starts.append(start)
        return start

    def done(self, start: float) -> float:
        """Account the tick that started at `start`; schedule the next. Returns its duration."""
        end = time.perf_counter()
        duration = end - start
        self._durations.append(duration)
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
        return self.snapshot()()

    def snapshot(self) -> Callable[[], LoopStats]:
        """The statistics of now, to be computed later (e.g. on another thread): the counters
        and the windows are copied now, the percentiles computed by the call."""
        j = self._jitters.unordered().copy() if len(self._jitters) else np.zeros(1)
        d = self._durations.unordered().copy() if len(self._durations) else np.zeros(1)
        counts = {
            "rate_hz": self.rate(),
            "ticks": self.ticks,
            "overruns": self.overruns,
            "missed": self.missed,
            "window": len(self._durations),
        }

        def compute() -> LoopStats:
            (j50, j99), j_max = _percentiles(j, (50, 99))
            (d50, d99), _ = _percentiles(d, (50, 99))
            return LoopStats(
                jitter_p50=j50,
                jitter_p99=j99,
                jitter_max=j_max,
                duration_p50=d50,
                duration_p99=d99,
                **counts,
            )

        return compute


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


#: What a Sender puts: the bytes, or a function that makes them.
Payload = bytes | Callable[[], bytes]


class Sender:
    """Puts payloads on Zenoh publishers from a thread of its own, in the order handed over,
    half a period after each of a Ticker's deadlines: when the periodic thread is done with
    its tick and asleep.

    A put costs its caller 0.05-0.09 ms a tick, and so would waking a thread to put for it
    (waking a real-time thread on another core costs ~0.04 ms here): handing a payload over
    is a deque append, and the sender wakes on its own schedule, at the same period. A payload
    waits half a period at most before its put. The thread that hands over never waits: beyond
    `limit` payloads waiting, new ones are dropped and counted, as a publisher dropping on
    congestion would. A put that raised is raised again by the next `put`, in the caller's
    thread. Started before PeriodicService.start raises the process's threads, it runs at
    their priority.
    """

    def __init__(self, name: str, limit: int = 100) -> None:
        self.name = name
        self.ticker: Ticker | None = None
        self.limit = limit
        self.dropped = 0
        self._waiting: deque[tuple[Any, Payload]] = deque()
        #: Held while payloads are put: a flush from the caller's thread and the sender's own
        #: round never interleave, so the puts keep the order of the hand-overs.
        self._putting = threading.Lock()
        self._error: Exception | None = None
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, ticker: Ticker) -> None:
        """Start the thread, waking half a period after each of `ticker`'s deadlines."""
        self.ticker = ticker
        self._quit.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def put(self, publisher: Any, payload: Payload) -> bool:
        """Hand `payload` over for `publisher`; False when dropped (too many waiting). A
        callable is called on the sender's thread for the payload: work the caller need not
        wait for."""
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        if len(self._waiting) >= self.limit:
            self.dropped += 1
            return False
        self._waiting.append((publisher, payload))  # deque appends are atomic
        return True

    def flush(self) -> None:
        """Put what waits now, from the caller's thread, before the caller puts something that
        must not overtake it (an event after the frames it follows). Waits for a put the
        sender's thread has under way (one Zenoh put, tens of microseconds)."""
        self._send()

    def close(self, timeout: float = 1.0) -> None:
        """Put what waits, then end the thread (before its publishers are undeclared)."""
        if self._thread is not None:
            self._quit.set()
            self._thread.join(timeout)
            self._thread = None

    def _next_wake(self, now: float) -> float:
        """The first time from `now` half a period after one of the ticker's deadlines (they
        all lie a whole number of periods from its next one, even while it is behind)."""
        assert self.ticker is not None
        dt = self.ticker.dt
        phase = self.ticker.next + dt / 2
        return phase + dt * math.ceil((now - phase) / dt)

    def _run(self) -> None:
        while True:
            now = time.perf_counter()
            if self._quit.wait(max(0.0, self._next_wake(now) - now)):
                break
            self._send()
        self._send()

    def _send(self) -> None:
        waiting = self._waiting
        with self._putting:
            while waiting:
                publisher, payload = waiting.popleft()
                try:
                    publisher.put(payload() if callable(payload) else payload)
                except Exception as exc:
                    self._error = exc


def normal_priority() -> None:
    """Put the calling thread at ordinary scheduling (threads inherit their creator's real-time
    priority; building a solver must not compete with the loop and Zenoh's I/O)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux, or not permitted: nothing to undo then
        pass
