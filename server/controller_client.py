"""The console's side of the controller's Zenoh interface (key layout v1, :mod:`data.wire.keys`).

- declares the console's liveliness token (``console/alive``): the controller's watchdog holds
  the arm when it disappears during a trial;
- watches the controller's token (``controller/alive``) for presence;
- subscribes to the state stream (100 Hz), the events and the status;
- sends commands as queries (:meth:`ControllerClient.call`) and the mouse spring target.

Zenoh's callbacks only put the raw payload on a bounded queue; one ingest thread decodes and
validates each payload (:func:`data.wire.records.decode`) and hands the records to the listener,
in arrival order. A full queue (the console falling behind) drops and counts; an invalid
payload is counted and its error kept, never raised into Zenoh.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh
from pydantic import BaseModel

from data.wire.commands import CommandReply, MouseTarget
from data.wire.events import PhaseEvent, SafetyEvent, Status, TrialEvent, decode_event
from data.wire.frames import StateFrame
from data.wire.keys import HEARTBEAT_PERIOD, Keys, ZenohSettings
from data.wire.records import MessageError, decode, now_ns

from .heartbeat import HEARTBEAT_PRIORITY, HeartbeatProcess, child_settings, realtime_thread

log = logging.getLogger("phri.console.controller")

Event = PhaseEvent | TrialEvent | SafetyEvent

DEFAULT_TIMEOUT = 5.0
#: Commands whose reply may take long (a strategy build can compile a solver).
SLOW_COMMANDS = {"configure": 60.0, "reset": 20.0}


class ControllerError(RuntimeError):
    """A command the controller refused or did not answer; the message says why."""


@dataclass
class ControllerListener:
    """What the client calls from its ingest thread (each may be None)."""

    on_frame: Callable[[StateFrame], None] | None = None
    on_event: Callable[[Event], None] | None = None
    on_status: Callable[[Status], None] | None = None
    on_presence: Callable[[bool], None] | None = None


@dataclass
class LinkStats:
    """Counters of the link: records received, dropped (ingest queue full), invalid."""

    frames: int = 0
    events: int = 0
    statuses: int = 0
    dropped: int = 0
    invalid: int = 0
    last_error: str = ""
    extra: dict[str, int] = field(default_factory=dict)


class ControllerClient:
    """Zenoh client of one rig's controller. Call :meth:`start`, then :meth:`close`."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        listener: ControllerListener | None = None,
        *,
        queue_size: int = 4000,
        heartbeat_settings: ZenohSettings | None = None,
    ) -> None:
        self.session = session
        self.keys = keys
        self.listener = listener or ControllerListener()
        self.stats = LinkStats()
        self._queue: queue.Queue[tuple[str, object]] = queue.Queue(maxsize=queue_size)
        self._entities: list[object] = []
        self._present = False
        self._presence_lock = threading.Lock()
        self._tokens = 0
        self._status: Status | None = None
        self._last_frame_at = 0.0
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._mouse_pub: zenoh.Publisher | None = None
        #: The console's Zenoh settings: the heartbeat then beats from its own process
        #: (server/heartbeat.py). None, or settings it cannot reuse: from a thread of this one.
        self.heartbeat_settings = heartbeat_settings
        self._heartbeat_process: HeartbeatProcess | None = None

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Declare the console token and the subscribers; start the ingest thread."""
        s, k = self.session, self.keys
        self._thread = threading.Thread(
            target=self._ingest, name="phri-console-ingest", daemon=True
        )
        self._thread.start()
        self._token = s.liveliness().declare_token(k.console_alive)
        child = child_settings(self.heartbeat_settings) if self.heartbeat_settings else None
        if child is not None:
            self._heartbeat_process = HeartbeatProcess(child, k.console_heartbeat)
            self._heartbeat_process.start()
        else:
            if self.heartbeat_settings is not None:
                log.warning(
                    "the console's Zenoh session only listens or comes from a config file: the "
                    "heartbeat beats from a thread of the console, which a loaded machine can "
                    "hold up past the controller's console_timeout"
                )
            threading.Thread(target=self._beat, name="phri-console-heartbeat", daemon=True).start()
        self._mouse_pub = s.declare_publisher(
            k.mouse, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._entities = [
            self._token,
            self._mouse_pub,
            s.declare_subscriber(k.state, lambda smp: self._enqueue("state", smp)),
            s.declare_subscriber(k.events, lambda smp: self._enqueue("event", smp)),
            s.declare_subscriber(k.status, lambda smp: self._enqueue("status", smp)),
            s.liveliness().declare_subscriber(k.controller_alive, self._on_alive, history=True),
        ]

    def _beat(self) -> None:
        """Tell the controller the console is here, every HEARTBEAT_PERIOD, from a thread of
        this process (when no heartbeat process can be used)."""
        pub = self.session.declare_publisher(
            self.keys.console_heartbeat,
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        realtime_thread(HEARTBEAT_PRIORITY)
        try:
            while not self._quit.wait(HEARTBEAT_PERIOD):
                pub.put(b"")
        except Exception:  # the session is closing
            return
        finally:
            try:
                pub.undeclare()
            except Exception:  # gone with the session
                pass

    def close(self) -> None:
        """Undeclare everything (the console token first goes away with it) and stop."""
        self._quit.set()
        if self._heartbeat_process is not None:
            self._heartbeat_process.close()
        for e in reversed(self._entities):
            try:
                e.undeclare()  # type: ignore[attr-defined]
            except Exception:  # already gone with the session
                pass
        self._entities = []
        self._quit.set()
        try:
            self._queue.put_nowait(("quit", None))
        except queue.Full:
            pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # ---------------------------------------------------------------- state

    @property
    def present(self) -> bool:
        """Whether the controller's liveliness token is seen."""
        return self._present

    @property
    def status(self) -> Status | None:
        """The latest status received (2 Hz), or None."""
        return self._status

    def frame_age(self) -> float:
        """Seconds since the last state frame arrived (inf if none yet)."""
        return time.monotonic() - self._last_frame_at if self._last_frame_at else float("inf")

    # ---------------------------------------------------------------- commands

    def call(
        self, name: str, request: BaseModel | None = None, timeout: float | None = None
    ) -> CommandReply:
        """Send command `name` with its request record; the reply, or ControllerError with the
        controller's message (or a timeout that says what to check)."""
        timeout = timeout if timeout is not None else SLOW_COMMANDS.get(name, DEFAULT_TIMEOUT)
        payload = request.model_dump_json().encode() if request is not None else b"{}"
        try:
            replies = self.session.get(self.keys.cmd(name), payload=payload, timeout=timeout)
            for reply in replies:
                if reply.ok is not None:
                    return self._reply(name, reply.ok.payload.to_bytes())
                err = reply.err
                raw = err.payload.to_bytes() if err is not None else b""
                rep = self._reply(name, raw, error=True)
                raise ControllerError(rep.error or f"{name} refused")
        except ControllerError:
            raise
        except Exception as exc:  # the session closed under us
            raise ControllerError(f"{name}: cannot reach the controller: {exc}") from None
        raise ControllerError(
            f"{name}: no reply from the controller within {timeout:g} s "
            f"(is `phri controller --rig {self.keys.rig}` running?)"
        )

    def _reply(self, name: str, raw: bytes, error: bool = False) -> CommandReply:
        try:
            rep = decode(CommandReply, raw, f"reply to {name}")
        except MessageError as exc:
            if error:
                text = raw.decode("utf-8", "replace").strip() or "refused"
                raise ControllerError(f"{name}: {text}") from None
            raise ControllerError(f"{name}: invalid reply: {exc}") from None
        if rep.status is not None:
            self._status = rep.status
        return rep

    def put_mouse(self, target: Sequence[float] | None) -> None:
        """Where the mouse holds the spring's end [m, base frame]; None lets go."""
        if self._mouse_pub is None:
            return
        msg = MouseTarget(t_ns=now_ns(), target=None if target is None else tuple(target))
        self._mouse_pub.put(msg.to_json())

    # ---------------------------------------------------------------- Zenoh side

    def _enqueue(self, kind: str, sample: zenoh.Sample) -> None:
        try:
            self._queue.put_nowait((kind, (str(sample.key_expr), sample.payload.to_bytes())))
        except queue.Full:
            self.stats.dropped += 1

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self._presence_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._tokens += 1
            else:
                self._tokens = max(0, self._tokens - 1)
            present = self._tokens > 0
        try:
            self._queue.put_nowait(("presence", present))
        except queue.Full:
            self.stats.dropped += 1

    # ---------------------------------------------------------------- ingest thread

    def _ingest(self) -> None:
        lst = self.listener
        while not self._quit.is_set():
            try:
                kind, item = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            try:
                if kind == "quit":
                    return
                if kind == "presence":
                    self._present = bool(item)
                    if lst.on_presence:
                        lst.on_presence(self._present)
                    continue
                key, payload = item  # type: ignore[misc]
                if kind == "state":
                    frame = decode(StateFrame, payload, key)
                    self.stats.frames += 1
                    self._last_frame_at = time.monotonic()
                    if lst.on_frame:
                        lst.on_frame(frame)
                elif kind == "event":
                    event = decode_event(payload, key)
                    self.stats.events += 1
                    if lst.on_event:
                        lst.on_event(event)
                elif kind == "status":
                    status = decode(Status, payload, key)
                    self.stats.statuses += 1
                    self._status = status
                    if lst.on_status:
                        lst.on_status(status)
            except MessageError as exc:
                self.stats.invalid += 1
                self.stats.last_error = str(exc)
                if self.stats.invalid in (1, 10, 100) or self.stats.invalid % 1000 == 0:
                    log.warning("invalid message (%d so far): %s", self.stats.invalid, exc)
            except Exception:  # a listener failed: keep ingesting
                log.exception("listener failed on %s", kind)
