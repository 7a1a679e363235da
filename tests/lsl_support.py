"""Lab Streaming Layer helpers of the tests and benches: a synthetic outlet process and a way
to run a script in a network namespace of its own (loopback only), so that no LSL discovery
packet leaves the machine and the processes' liblsl threads are all born inside it.

``python -m tests.lsl_support NAME TYPE CHANNELS RATE INFO_JSON [GO_FILE]`` streams float32
samples whose channel 0 is the sample's index (exact in float32 up to 2**24) and the others a
ramp per channel; sample i has the LSL timestamp ``t0 + i / RATE``. With GO_FILE it opens its
outlet only once that file exists (so a stream can come back at a chosen moment without the
interpreter's start-up). It writes INFO_JSON once the outlet is open: ``t0``, the rate and
``lsl_to_unix`` (Unix time minus LSL time, measured here), then streams until SIGTERM/SIGKILL.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def need_namespace() -> None:
    """Skip unless this process may make network namespaces (root, iproute2, unshare)."""
    import pytest

    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs this as root)")
    for tool in ("ip", "unshare"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (scripts/setup.sh --test installs iproute2)")


def run_isolated(args: list[str], timeout: float, log: Path) -> subprocess.CompletedProcess:
    """Run ``python ARGS`` in a new network namespace whose only interface is its loopback
    (set up); its output in `log`."""
    script = 'ip link set lo up && [ "$(ip -o link show | wc -l)" = 1 ] && exec "$@"'
    with open(log, "wb") as out:
        return subprocess.run(
            ["unshare", "-n", "sh", "-c", script, "sh", sys.executable, *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=str(ROOT),
            env={**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"},
            timeout=timeout,
        )


def spawn_outlet(
    name: str, kind: str, channels: int, rate: float, info: Path, go: Path | None = None
) -> subprocess.Popen:
    """Start a synthetic outlet process (streaming once `go` exists, when given)."""
    info.unlink(missing_ok=True)
    args = [name, kind, str(channels), str(rate), str(info), *([str(go)] if go else [])]
    return subprocess.Popen(
        [sys.executable, "-m", "tests.lsl_support", *args], cwd=str(ROOT), start_new_session=True
    )


def wait_outlet(proc: subprocess.Popen, info: Path, timeout: float = 60.0) -> dict:
    """The INFO_JSON of an outlet process once it streams."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if info.exists():
            return json.loads(info.read_text())
        if proc.poll() is not None:
            raise AssertionError(f"outlet {info.stem} exited with {proc.returncode}")
        time.sleep(0.02)
    proc.kill()
    raise AssertionError(f"outlet {info.stem} not streaming within {timeout} s")


def start_outlet(
    name: str, kind: str, channels: int, rate: float, info: Path, timeout: float = 60.0
) -> tuple[subprocess.Popen, dict]:
    """Start a synthetic outlet process; (the process, its INFO_JSON) once it streams."""
    proc = spawn_outlet(name, kind, channels, rate, info)
    return proc, wait_outlet(proc, info, timeout)


def lsl_to_unix(local_clock: object) -> float:
    """[s] Unix time minus LSL time on this machine (one bracketed reading)."""
    best = None
    for _ in range(7):
        a = time.time_ns()
        lsl = local_clock()  # type: ignore[operator]
        b = time.time_ns()
        if best is None or b - a < best[0]:
            best = (b - a, (a + b) / 2e9 - lsl)
    assert best is not None
    return best[1]


def _outlet(
    name: str, kind: str, channels: int, rate: float, info_path: Path, go: Path | None
) -> None:
    os.environ.setdefault("LSLAPICFG", str(ROOT / "server" / "lsl_api.cfg"))
    import pylsl

    while go is not None and not go.exists():
        time.sleep(0.01)

    info = pylsl.StreamInfo(name, kind, channels, rate, pylsl.cf_float32, f"synthetic-{name}")
    chans = info.desc().append_child("channels")
    for c in range(channels):
        ch = chans.append_child("channel")
        ch.append_child_value("label", "index" if c == 0 else f"ch{c}")
        ch.append_child_value("unit", "" if c == 0 else "microvolts")
        ch.append_child_value("type", kind)
    outlet = pylsl.StreamOutlet(info)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    t0 = pylsl.local_clock()
    tmp = info_path.with_suffix(".tmp")
    tmp.write_text(
        json.dumps({"t0": t0, "rate": rate, "lsl_to_unix": lsl_to_unix(pylsl.local_clock)})
    )
    tmp.replace(info_path)
    sent = 0
    while not stop:
        due = int((pylsl.local_clock() - t0) * rate)
        if due > sent:
            rows = [
                [float(i)] + [float((i * c) % 1000) for c in range(1, channels)]
                for i in range(sent, due)
            ]
            outlet.push_chunk(rows, [t0 + i / rate for i in range(sent, due)])
            sent = due
        time.sleep(0.01)


if __name__ == "__main__":
    n, k, c, r, p = sys.argv[1:6]
    _outlet(n, k, int(c), float(r), Path(p), Path(sys.argv[6]) if len(sys.argv) > 6 else None)
