"""The console's heartbeat process (server/heartbeat.py) on a real Zenoh session on loopback:
it beats while the console feeds it, stops when the console stalls past the stall limit, and
ends when the console closes it or dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from data.wire.keys import Keys, ZenohSettings
from server.heartbeat import HeartbeatProcess, child_settings
from tests.helpers_zenoh import free_ports, unique_rig

ROOT = Path(__file__).resolve().parents[1]


class Beats:
    """Arrival times of the heartbeat puts, seen by a listening session (the controller's role)."""

    def __init__(self, port: int, key: str) -> None:
        conf = ZenohSettings.for_role("controller", port).apply(zenoh.Config())
        self.session = zenoh.open(conf)
        self.times: list[float] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(key, self._on)

    def _on(self, _sample: zenoh.Sample) -> None:
        with self._lock:
            self.times.append(time.monotonic())

    def since(self, t: float) -> list[float]:
        with self._lock:
            return [x for x in self.times if x >= t]

    def wait_for_beats(self, n: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.since(0.0)) < n:
            assert time.monotonic() < deadline, f"fewer than {n} beats within {timeout} s"
            time.sleep(0.02)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def test_beats_while_fed_stop_on_a_stall_and_end_when_closed() -> None:
    (port,) = free_ports(1)
    key = Keys(unique_rig("hb")).console_heartbeat
    beats = Beats(port, key)
    hb = HeartbeatProcess(ZenohSettings.for_role("console", port), key, stall_limit=0.3)
    try:
        hb.start()
        beats.wait_for_beats(10)
        t0 = time.monotonic()
        time.sleep(1.0)
        fed = beats.since(t0)
        assert len(fed) >= 10, fed  # 20 per second when fed
        # The console stalls (its feeding thread stops; the pipe stays open): beats stop.
        hb._quit.set()
        time.sleep(0.6)  # past the stall limit
        t1 = time.monotonic()
        time.sleep(0.5)
        assert beats.since(t1) == []
        assert hb.alive  # waiting, not gone
    finally:
        hb.close()
        beats.close()
    assert not hb.alive


def test_the_heartbeat_ends_with_a_killed_console(tmp_path: Path) -> None:
    """A stand-in console process starts the heartbeat and is SIGKILLed: the beats stop at
    once and the child is gone."""
    (port,) = free_ports(1)
    key = Keys(unique_rig("hbk")).console_heartbeat
    beats = Beats(port, key)
    script = tmp_path / "console.py"
    script.write_text(
        "import sys, time\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from data.wire.keys import ZenohSettings\n"
        "from server.heartbeat import HeartbeatProcess\n"
        f"hb = HeartbeatProcess(ZenohSettings.for_role('console', {port}), {key!r})\n"
        "hb.start()\n"
        "print(hb._proc.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    console = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        child = int(console.stdout.readline())
        beats.wait_for_beats(5)
        console.send_signal(signal.SIGKILL)
        console.wait(10)
        t_kill = time.monotonic()
        deadline = t_kill + 10
        while _running(child):
            assert time.monotonic() < deadline, "the heartbeat process outlived its console"
            time.sleep(0.01)
        time.sleep(0.3)
        late = [t for t in beats.since(t_kill) if t > t_kill + 0.2]
        assert late == [], late
    finally:
        if console.poll() is None:
            console.kill()
        beats.close()


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (its parent, the killed console, not reaped yet by init) counts as gone
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def test_child_settings_connect_only() -> None:
    console = ZenohSettings(listen=["tcp/0.0.0.0:7448"], connect=["tcp/10.0.0.2:7447"])
    assert child_settings(console) == ZenohSettings(connect=["tcp/10.0.0.2:7447"])
    assert child_settings(ZenohSettings(listen=["tcp/0.0.0.0:7448"])) is None
    assert child_settings(ZenohSettings(connect=["tcp/a:1"], config_file="z.json5")) is None
