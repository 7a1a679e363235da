"""Network faults between machines: the controller and a console in two network namespaces.

Two namespaces made for the test are joined by a veth pair with a private /30 inside them (no
other address, no host interface is touched). The controller runs in one ("the robot PC") and
listens on its veth address and on the namespace's own loopback; a console stand-in runs in the
other ("the console PC") and connects through the veth address, declares the console's
liveliness token, subscribes to the state and sends the commands. An observer on the robot PC's
loopback sees what the controller does while the link is down.

The link is cut mid-trial (netem loss 100 % where the kernel has netem, else the console side's
veth is set down). Whole chain measured and checked: cut -> the console's heartbeat falls silent
at the controller -> safety hold within 200 ms of the cut -> stand-still; the stand-in sees the
frames stop; the console's liveliness token goes only when the link lease expires (default 2 s).
The link is restored: both sides reconnect on their own (same processes), and a new trial runs.
Namespaces are removed even when the test fails.

Run as a script, this file is the stand-in (``console``) or the observer (``observer``); both
print one line per event (``<what> <unix ns> ...``) and the stand-in takes commands on stdin
(``call <name> [json]``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import pytest  # noqa: E402
import zenoh  # noqa: E402

from data.wire.commands import CommandReply  # noqa: E402
from data.wire.events import SafetyEvent, TrialEvent, decode_event  # noqa: E402
from data.wire.frames import StateFrame  # noqa: E402
from data.wire.keys import HEARTBEAT_PERIOD, Keys, ZenohSettings  # noqa: E402
from data.wire.records import MessageError, decode  # noqa: E402

PORT = 7447
STALL = 0.2  # s without frames after which the stand-in says the frames stopped
HOLD_DEADLINE = 0.2  # s from the cut to the hold (the watchdog requirement)


def _kind(sample: zenoh.Sample) -> str:
    return "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"


_SAY_LOCK = threading.Lock()


def _say(*parts: object) -> None:
    """One whole line per event: threads must not interleave their output."""
    line = " ".join(str(p) for p in parts) + "\n"
    with _SAY_LOCK:
        sys.stdout.write(line)
        sys.stdout.flush()


# --------------------------------------------------------------------------------------------
# The stand-in console and the observer (run inside the namespaces)
# --------------------------------------------------------------------------------------------


def _console(keys: Keys, endpoint: str) -> int:
    session = zenoh.open(ZenohSettings(connect=[endpoint]).apply(zenoh.Config()))
    last = {"rx": 0, "seq": -1, "state": "", "stopped": False}
    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        try:
            f = decode(StateFrame, sample.payload.to_bytes())
        except MessageError:
            return
        now = time.time_ns()
        with lock:
            if last["stopped"]:
                last["stopped"] = False
                _say("resumed", now, f.seq, f.trial_state)
            if f.trial_state != last["state"]:
                _say("state", now, f.seq, f.trial_state)
            last.update(rx=now, seq=f.seq, state=f.trial_state)

    def on_alive(sample: zenoh.Sample) -> None:
        _say("controller", time.time_ns(), _kind(sample))

    token = session.liveliness().declare_token(keys.console_alive)
    beat = session.declare_publisher(keys.console_heartbeat)
    subs = [
        session.declare_subscriber(keys.state, on_state),
        session.liveliness().declare_subscriber(keys.controller_alive, on_alive, history=True),
    ]
    quit_ = threading.Event()

    def heartbeat() -> None:
        while not quit_.wait(HEARTBEAT_PERIOD):
            beat.put(b"")

    threading.Thread(target=heartbeat, daemon=True).start()

    def watchdog() -> None:
        while not quit_.wait(0.02):
            with lock:
                if last["rx"] and not last["stopped"] and time.time_ns() - last["rx"] > STALL * 1e9:
                    last["stopped"] = True
                    _say("stopped", time.time_ns(), last["rx"], last["seq"])

    threading.Thread(target=watchdog, daemon=True).start()
    signal.signal(signal.SIGTERM, lambda *_: quit_.set())
    _say("ready", time.time_ns())
    for line in sys.stdin:
        parts = line.split(maxsplit=2)
        if not parts or parts[0] != "call":
            continue
        name, payload = parts[1], (parts[2].strip() if len(parts) > 2 else None)
        kwargs = {"timeout": 5.0} | ({"payload": payload} if payload else {})
        got = None
        try:
            for reply in session.get(keys.cmd(name), **kwargs):
                sample = reply.ok if reply.ok is not None else reply.err
                got = decode(CommandReply, sample.payload.to_bytes())
                break
        except Exception as exc:  # noqa: BLE001 - reported to the test
            _say("reply", time.time_ns(), name, "exception", repr(exc))
            continue
        if got is None:
            _say("reply", time.time_ns(), name, "none")
        else:
            detail = json.dumps(
                {"message": got.message, "error": got.error, "status": got.status and {
                    "trial_state": got.status.trial_state,
                    "console_present": got.status.console_present,
                    "holding": got.status.holding,
                }}
            )  # fmt: skip
            _say("reply", time.time_ns(), name, "ok" if got.ok else "err", detail)
        if quit_.is_set():
            break
    quit_.set()
    for s in subs:
        s.undeclare()
    beat.undeclare()
    token.undeclare()
    session.close()
    return 0


def _observer(keys: Keys, endpoint: str) -> int:
    # A client of the controller (a peer routes for its clients): it sees the console's token
    # as the controller does, which a second peer would not.
    session = zenoh.open(ZenohSettings(mode="client", connect=[endpoint]).apply(zenoh.Config()))
    last = {"holding": None, "still": False}

    def on_state(sample: zenoh.Sample) -> None:
        try:
            f = decode(StateFrame, sample.payload.to_bytes())
        except MessageError:
            return
        if f.holding != last["holding"]:
            last["holding"] = f.holding
            last["still"] = False
            _say("holding" if f.holding else "moving", f.t_ns, f.seq, f.trial_state)
        if f.holding and not last["still"] and max(map(abs, f.robot.dq_cmd)) < 0.01:
            last["still"] = True
            _say("still", f.t_ns, f.seq)

    def on_event(sample: zenoh.Sample) -> None:
        try:
            ev = decode_event(sample.payload.to_bytes())
        except MessageError:
            return
        if isinstance(ev, SafetyEvent):
            _say("safety", ev.t_ns, ev.kind)
        elif isinstance(ev, TrialEvent):
            _say("trial", ev.t_ns, ev.state)

    def on_console(sample: zenoh.Sample) -> None:
        _say("console", time.time_ns(), _kind(sample))

    subs = [
        session.declare_subscriber(keys.state, on_state),
        session.declare_subscriber(keys.events, on_event),
        session.liveliness().declare_subscriber(keys.console_alive, on_console, history=True),
    ]
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    _say("ready", time.time_ns())
    done.wait()
    for s in subs:
        s.undeclare()
    session.close()
    return 0


def _main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=("console", "observer"))
    p.add_argument("--rig", required=True)
    p.add_argument("--connect", required=True)
    args = p.parse_args(argv)
    keys = Keys(args.rig)
    return _console(keys, args.connect) if args.role == "console" else _observer(keys, args.connect)


# --------------------------------------------------------------------------------------------
# Namespaces and processes
# --------------------------------------------------------------------------------------------


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@dataclass
class Net:
    robot: str  # namespace of the controller
    console: str  # namespace of the console
    robot_if: str
    console_if: str
    robot_addr: str
    console_addr: str
    netem: bool

    def cut(self) -> str:
        """Break the link; returns how."""
        if self.netem:
            for ns, dev in ((self.console, self.console_if), (self.robot, self.robot_if)):
                _ip("netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem",
                    "loss", "100%")  # fmt: skip
            return "netem loss 100% both ways"
        _ip("-n", self.console, "link", "set", self.console_if, "down")
        return f"{self.console_if} (console side) set down"

    def restore(self) -> None:
        """Mend the link."""
        if self.netem:
            for ns, dev in ((self.console, self.console_if), (self.robot, self.robot_if)):
                _ip("netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root")
        else:
            _ip("-n", self.console, "link", "set", self.console_if, "up")


def _netem_available(ns: str, dev: str) -> bool:
    if shutil.which("tc") is None:
        return False
    res = subprocess.run(
        [
            "ip",
            "netns",
            "exec",
            ns,
            "tc",
            "qdisc",
            "add",
            "dev",
            dev,
            "root",
            "netem",
            "loss",
            "0%",
        ],
        capture_output=True,
    )
    if res.returncode != 0:
        return False
    subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root"])
    return True


@pytest.fixture
def net() -> Iterator[Net]:
    """Two fresh namespaces joined by a veth pair with a private /30 inside them."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs this as root)")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 is not installed (scripts/setup.sh --test installs it)")
    tag = f"{os.getpid() % 100000}"
    robot, console = f"phri-robot-{tag}", f"phri-console-{tag}"
    probe = _ip("netns", "add", robot, check=False)
    if probe.returncode != 0:
        pytest.skip(f"ip netns is not available here: {probe.stderr.strip()}")
    octet = 4 * (os.getpid() % 60)  # a /30 of 10.254.7.0/24 (inside the test's namespaces only)
    robot_addr, console_addr = f"10.254.7.{octet + 1}", f"10.254.7.{octet + 2}"
    try:
        _ip("netns", "add", console)
        _ip("-n", robot, "link", "add", "veth-robot", "type", "veth", "peer", "name",
            "veth-console", "netns", console)  # fmt: skip
        _ip("-n", robot, "addr", "add", f"{robot_addr}/30", "dev", "veth-robot")
        _ip("-n", console, "addr", "add", f"{console_addr}/30", "dev", "veth-console")
        for ns, dev in ((robot, "veth-robot"), (console, "veth-console")):
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        yield Net(
            robot,
            console,
            "veth-robot",
            "veth-console",
            robot_addr,
            console_addr,
            _netem_available(console, "veth-console"),
        )
    finally:
        for ns in (console, robot):
            _ip("netns", "del", ns, check=False)  # also removes the veth pair


class Agent:
    """A process in a namespace; its output lines in a log file, commands on stdin."""

    def __init__(self, ns: str, args: list[str], log: Path) -> None:
        self.log = log
        self._fh = open(log, "wb")  # noqa: SIM115 - closed in stop()
        self.popen = subprocess.Popen(
            ["ip", "netns", "exec", ns, *args],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def lines(self) -> list[list[str]]:
        self._fh.flush()
        return [ln.split() for ln in self.log.read_text(errors="replace").splitlines() if ln]

    def wait(self, what: str, after_ns: int = 0, timeout: float = 60.0, **match: str) -> list[str]:
        """The first line `what <ns> ...` with ns >= after_ns (and fields matching)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for parts in self.lines():
                if len(parts) >= 2 and parts[0] == what and parts[1].isdigit():
                    if int(parts[1]) >= after_ns and all(v in parts for v in match.values()):
                        return parts
            if self.popen.poll() is not None:
                raise AssertionError(f"{self.log.name} exited:\n{self.log.read_text()}")
            time.sleep(0.02)
        raise AssertionError(f"no {what!r} {match} after {after_ns} in {self.log.name}:\n"
                             f"{self.log.read_text()[-3000:]}")  # fmt: skip

    def call(self, name: str, payload: str = "", timeout: float = 20.0) -> tuple[bool, dict]:
        """Send a command through the stand-in console; (ok, detail)."""
        t = time.time_ns()
        assert self.popen.stdin is not None
        self.popen.stdin.write(f"call {name} {payload}\n".encode())
        self.popen.stdin.flush()
        parts = self.wait("reply", t, timeout)
        while parts[2] != name:  # an older reply to another command
            t = int(parts[1]) + 1
            parts = self.wait("reply", t, timeout)
        detail = json.loads(" ".join(parts[4:])) if parts[3] in ("ok", "err") else {}
        return parts[3] == "ok", detail

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                if self.popen.stdin:
                    self.popen.stdin.close()
                self.popen.wait(10)
            except (subprocess.TimeoutExpired, BrokenPipeError):
                self.popen.kill()
                self.popen.wait(5)
        self._fh.close()


def _py(*args: str) -> list[str]:
    return [sys.executable, *args]


# --------------------------------------------------------------------------------------------
# The test
# --------------------------------------------------------------------------------------------


def test_link_cut_mid_trial_holds_then_both_reconnect(net: Net, tmp_path: Path) -> None:
    rig = f"netns{os.getpid() % 10000}"
    veth_ep = f"tcp/{net.robot_addr}:{PORT}"
    local_ep = f"tcp/127.0.0.1:{PORT}"
    ctl_cmd = _py("-m", "phri", "controller", "--rig", rig, "--strategy", "fla",
                  "--listen", veth_ep, "--listen", local_ep)  # fmt: skip
    controller = Agent(net.robot, ctl_cmd, tmp_path / "controller.log")
    observer = console = None
    try:
        console = Agent(
            net.console,
            _py(__file__, "console", "--rig", rig, "--connect", veth_ep),
            tmp_path / "console.log",
        )
        console.wait("controller", timeout=120, kind="PUT")  # the controller is up and seen
        observer = Agent(  # a client: it needs the controller listening
            net.robot,
            _py(__file__, "observer", "--rig", rig, "--connect", local_ep),
            tmp_path / "observer.log",
        )
        observer.wait("console", kind="PUT")
        pids = (controller.popen.pid, console.popen.pid)

        ok, rep = console.call("force_source", json.dumps({"kind": "subject", "subject": "V01"}))
        assert ok, rep
        ok, rep = console.call("start")
        assert ok, rep
        console.wait("state", kind="running")
        time.sleep(2.5)  # into the first assist cycle: the arm moves

        t_cut = time.time_ns()
        how = net.cut()
        safety = observer.wait("safety", t_cut, 5, kind="console_lost")
        hold = observer.wait("holding", t_cut, 5)
        still = observer.wait("still", t_cut, 5)
        stopped = console.wait("stopped", t_cut, 10)
        lost = int(observer.wait("console", t_cut, 30, kind="DELETE")[1])
        t_safety, t_hold, t_still = int(safety[1]), int(hold[1]), int(still[1])
        chain = {
            "cut": how,
            "cut->safety event (heartbeat silent) [ms]": (t_safety - t_cut) / 1e6,
            "cut->hold frame [ms]": (t_hold - t_cut) / 1e6,
            "cut->token lost (link lease) [s]": (lost - t_cut) / 1e9,
            "hold->stand-still [ms]": (t_still - t_hold) / 1e6,
            "cut->stand-in saw frames stop [ms]": (int(stopped[1]) - t_cut) / 1e6,
            "last frame at the stand-in before the cut [ms]": (t_cut - int(stopped[2])) / 1e6,
        }
        assert hold[3] == "holding"
        assert t_hold - t_cut <= HOLD_DEADLINE * 1e9, chain
        assert t_still - t_hold <= 0.5e9, chain
        assert int(stopped[2]) <= t_cut + 0.1e9, chain  # frames stopped with the cut

        time.sleep(1.0)
        t_restore = time.time_ns()
        net.restore()
        console.wait("controller", t_restore, 60, kind="PUT")  # the stand-in is back ...
        observer.wait("console", t_restore, 60, kind="PUT")  # ... and the controller sees it
        resumed = console.wait("resumed", t_restore, 30)
        chain["restore->reconnected [s]"] = (int(resumed[1]) - t_restore) / 1e9
        assert (controller.popen.pid, console.popen.pid) == pids
        assert controller.popen.poll() is None and console.popen.poll() is None

        ok, rep = console.call("status")
        assert ok and rep["status"]["console_present"] and rep["status"]["trial_state"] == "holding"
        ok, rep = console.call("release")
        assert ok, rep
        t_new = time.time_ns()
        ok, rep = console.call("start")
        assert ok, rep
        console.wait("state", t_new, 10, kind="running")
        time.sleep(1.0)
        ok, rep = console.call("stop")
        assert ok and rep["status"]["trial_state"] == "done", rep
        print("network cut chain:", json.dumps(chain, indent=1))
    finally:
        for agent in (console, observer, controller):
            if agent is not None:
                agent.stop()


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
