"""`phri demo` (the README's main command): the controller child and the console come up, the
dashboard shows the simulated arm, and SIGTERM or SIGINT stops both cleanly; bad flags and a
busy port are refused with a message."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.console_support import (
    browser,
    free_ports,
    need_browser,
    open_page,
    screenshot,
    start_process,
    wait_until,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _command(pid: int) -> str:
    """'controller' for `python -m phri.cli controller ...`, 'server.heartbeat' for the
    heartbeat process."""
    args = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    return "controller" if "controller" in args else args[args.index("-m") + 1]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_demo_starts_both_and_stops_cleanly(tmp_path, sig) -> None:
    need_browser()
    zport, port, sport = free_ports(3)
    rig = f"demo{os.getpid()}x{zport}"
    log = tmp_path / "demo.log"
    proc = start_process(
        [
            "demo",
            "--data",
            str(tmp_path / "data"),
            "--port",
            str(port),
            "--subject-port",
            str(sport),
            "--zenoh-port",
            str(zport),
            "--rig",
            rig,
        ],
        log,
        "phri console: dashboard",
    )
    try:
        wait_until(lambda: len(_children(proc.pid)) == 2, 30)
        kids = {_command(pid): pid for pid in _children(proc.pid)}
        # the controller and the console's heartbeat process (server/heartbeat.py)
        assert sorted(kids) == ["controller", "server.heartbeat"], kids
        controller = kids["controller"]
        with browser() as ctx:
            page = open_page(ctx, f"http://127.0.0.1:{port}", "controller connected")
            page.get_by_text("100.0 Hz").or_(page.get_by_text("99.9 Hz")).first.wait_for(
                timeout=20000
            )
            if sig == signal.SIGTERM:
                screenshot(page, "demo_dashboard")
        proc.send_signal(sig)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        proc._phri_log.close()  # type: ignore[attr-defined]
    text = log.read_text()
    assert proc.returncode == 0, text[-3000:]
    assert "phri console: stopped" in text
    assert "controller down" in text and "phri demo: controller exited (0)" in text, text[-2000:]
    wait_until(lambda: not _alive(controller) and not _alive(kids["server.heartbeat"]), 5)


def test_demo_refuses_bad_input(tmp_path) -> None:
    def demo(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "phri.cli", "demo", "--data", str(tmp_path / "d"), *args],
            capture_output=True,
            text=True,
            cwd=str(ROOT),
            timeout=120,
        )

    r = demo("--port", "8090", "--subject-port", "8090")
    assert r.returncode == 2 and "must differ" in r.stderr
    r = demo("--zenoh-port", "70000")
    assert r.returncode == 2 and "--zenoh-port 70000" in r.stderr
    # A busy dashboard port: refused before the controller child is started.
    import socket

    zport, port, sport = free_ports(3)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", port))
        busy.listen()
        t0 = time.monotonic()
        r = demo(
            "--port",
            str(port),
            "--subject-port",
            str(sport),
            "--zenoh-port",
            str(zport),
            "--rig",
            f"busy{zport}",
        )
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"dashboard port 127.0.0.1:{port} is not free" in r.stderr
    assert "controller pid" not in r.stdout
    assert time.monotonic() - t0 < 120
