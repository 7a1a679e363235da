"""Helpers for tests with real Zenoh sessions: processes on loopback, clients, collectors.

Run as a script it is a stand-in console: ``python tests/helpers_zenoh.py console --port P
--rig R`` declares the console's liveliness token, prints ``ready`` and waits to be killed.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from data.wire.commands import CommandReply  # noqa: E402
from data.wire.events import SafetyEvent, decode_event  # noqa: E402
from data.wire.frames import StateFrame  # noqa: E402
from data.wire.keys import HEARTBEAT_PERIOD, Keys, ZenohSettings  # noqa: E402
from data.wire.records import MessageError, decode  # noqa: E402

STARTUP_TIMEOUT = 90.0  # s for a process to come up (imports of pinocchio/mujoco on a busy box)


def free_ports(n: int) -> list[int]:
    """n distinct TCP ports free on 127.0.0.1 right now."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def unique_rig(tag: str) -> str:
    """A rig name no other test uses."""
    return f"{tag}{os.getpid() % 10000}{int(time.monotonic() * 1000) % 100000}"


def open_client(port: int) -> zenoh.Session:
    """A session that connects to the controller's loopback port (the console's role)."""
    return zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))


def call(
    session: zenoh.Session,
    keys: Keys,
    name: str,
    payload: str | bytes | None = None,
    timeout: float = 15.0,
) -> CommandReply:
    """Send one command and return its validated reply (AssertionError when none comes)."""
    kwargs: dict[str, Any] = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = payload
    for reply in session.get(keys.cmd(name), **kwargs):
        if reply.ok is not None:
            return decode(CommandReply, reply.ok.payload.to_bytes(), name)
        return decode(CommandReply, reply.err.payload.to_bytes(), name)
    raise AssertionError(f"no reply to command {name!r} within {timeout} s")


class Collector:
    """Subscribes to a rig's state and events and keeps everything, validated."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.frames: list[StateFrame] = []
        self.events: list[Any] = []
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(keys.state, self._on_state),
            session.declare_subscriber(keys.events, self._on_event),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            frame = decode(StateFrame, sample.payload.to_bytes(), str(sample.key_expr))
        except MessageError as exc:
            self.errors.append(str(exc))
            return
        with self._lock:
            self.frames.append(frame)

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            ev = decode_event(sample.payload.to_bytes(), str(sample.key_expr))
        except MessageError as exc:
            self.errors.append(str(exc))
            return
        with self._lock:
            self.events.append(ev)

    def snapshot(self) -> tuple[list[StateFrame], list[Any]]:
        """Copies of the frames and events so far."""
        with self._lock:
            return list(self.frames), list(self.events)

    def safety(self, kind: str | None = None) -> list[SafetyEvent]:
        """Safety events so far (of one kind)."""
        _, events = self.snapshot()
        return [
            e for e in events if isinstance(e, SafetyEvent) and (kind is None or e.kind == kind)
        ]

    def wait_for(self, predicate: Any, timeout: float, what: str) -> None:
        """Poll predicate() until true; AssertionError naming `what` after timeout [s]."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def close(self) -> None:
        """Undeclare the subscribers."""
        for s in self._subs:
            s.undeclare()


def stream_rate(frames: list[StateFrame]) -> float:
    """Ticks per second the controller published, on its own clock (t_ns stamps and sequence
    numbers, so frames lost in transport do not count against the loop) [Hz]."""
    span = (frames[-1].t_ns - frames[0].t_ns) * 1e-9
    return (frames[-1].seq - frames[0].seq) / span if span > 0 else 0.0


def assert_full_rate(frames: list[StateFrame], rate: float = 99.0) -> None:
    """The controller published at `rate` Hz or more; a miss names the loop's own overrun
    count (a machine too loaded to run the loop on time: the suite reruns it once)."""
    last = frames[-1].timing
    overruns = last.overruns if last is not None else None
    measured = stream_rate(frames)
    assert measured >= rate, f"{measured:.2f} Hz, overruns={overruns}"


def seq_gaps(frames: list[StateFrame]) -> int:
    """Frames missing from a run of consecutive sequence numbers."""
    return sum(b.seq - a.seq - 1 for a, b in zip(frames, frames[1:], strict=False))


class Proc:
    """A child process with its output in a log file."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str] | None = None) -> None:
        self.log = log
        self._fh = open(log, "wb")  # noqa: SIM115 - closed in stop()
        self.popen = subprocess.Popen(
            args,
            cwd=ROOT,
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
        )

    def output(self) -> str:
        """What the process printed so far."""
        if not self._fh.closed:
            self._fh.flush()
        return self.log.read_text(errors="replace")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send a signal and reap the process."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)

    def stop(self) -> None:
        """SIGTERM (clean shutdown), SIGKILL if it hangs; close the log."""
        self.kill(signal.SIGTERM)
        self._fh.close()


def wait_alive(
    session: zenoh.Session, key: str, proc: Proc, timeout: float = STARTUP_TIMEOUT
) -> None:
    """Wait until a liveliness token on `key` exists; fail early if the process died."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.popen.poll() is not None:
            raise AssertionError(f"process exited ({proc.popen.returncode}):\n{proc.output()}")
        for reply in session.liveliness().get(key, timeout=1.0):
            if reply.ok is not None:
                return
        time.sleep(0.1)
    raise AssertionError(f"no liveliness token on {key} within {timeout} s:\n{proc.output()}")


def phri_args(command: str, rig: str, port: int, *extra: str) -> list[str]:
    """Command line of `phri <command>` on a rig and loopback Zenoh port."""
    return [sys.executable, "-m", "phri", command, "--rig", rig, "--zenoh-port", str(port), *extra]


def controller_args(rig: str, port: int, *extra: str) -> list[str]:
    """Command line of `phri controller` on a rig and loopback port."""
    return phri_args("controller", rig, port, *extra)


def sim_robot_args(rig: str, port: int, *extra: str) -> list[str]:
    """Command line of `phri sim-robot` connecting to the controller's port."""
    return phri_args("sim-robot", rig, port, *extra)


def console_args(rig: str, port: int) -> list[str]:
    """Command line of the stand-in console of this module."""
    return [
        sys.executable,
        str(Path(__file__).resolve()),
        "console",
        "--rig",
        rig,
        "--port",
        str(port),
    ]


@contextlib.contextmanager
def running(args: list[str], log: Path) -> Iterator[Proc]:
    """A process for the duration of a with-block (terminated at the end)."""
    proc = Proc(args, log)
    try:
        yield proc
    finally:
        proc.stop()


@dataclass
class ControllerRig:
    """A `phri controller` process and the test's own client session and collector on its rig."""

    keys: Keys
    port: int
    session: zenoh.Session
    collector: Collector
    controller: Proc
    tmp: Path


@contextlib.contextmanager
def controller_rig(tag: str, tmp: Path, *extra: str) -> Iterator[ControllerRig]:
    """A controller (options `extra`) on a fresh rig named after `tag` and a free loopback port,
    up once its liveliness token is seen; its log is tmp/controller.log. The collector, the
    controller (SIGTERM) and the session are closed at the end."""
    (port,) = free_ports(1)
    keys = Keys(unique_rig(tag))
    proc = Proc(controller_args(keys.rig, port, *extra), tmp / "controller.log")
    session = open_client(port)
    collector = Collector(session, keys)
    try:
        wait_alive(session, keys.controller_alive, proc)
        yield ControllerRig(keys, port, session, collector, proc, tmp)
    finally:
        collector.close()
        proc.stop()
        session.close()


# --------------------------------------------------------------------------------------------
# The stand-in console
# --------------------------------------------------------------------------------------------


def _console_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=("console",))
    p.add_argument("--rig", required=True)
    p.add_argument("--port", type=int, required=True)
    args = p.parse_args(argv)
    keys = Keys(args.rig)
    session = open_client(args.port)
    token = session.liveliness().declare_token(keys.console_alive)
    beat = session.declare_publisher(keys.console_heartbeat)
    print("ready", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    while not done.wait(HEARTBEAT_PERIOD):
        beat.put(b"")
    beat.undeclare()
    token.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(_console_main(sys.argv[1:]))
