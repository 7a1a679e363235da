"""Controller -> subscriber latency of the 100 Hz state stream, and command round trips.

Starts `phri controller` (MuJoCo arm, a running trial) as a separate process on a loopback port,
subscribes to its state in this process and prints, over the measured window: the latency from
the frame's stamp (t_ns, taken just before the put) to its arrival in the subscriber's callback
(p50, p99, max; both processes read the same clock), the received rate, frames lost (sequence
gaps), the frame size, and the round trip of the `status` command (p50, p99).

    python bench/zenoh_latency.py                  # FLA, 15 s
    python bench/zenoh_latency.py --strategy mpva --seconds 30
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data.wire.frames import StateFrame  # noqa: E402
from data.wire.keys import Keys, ZenohSettings  # noqa: E402
from data.wire.records import decode  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--strategy", default="fla")
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--queries", type=int, default=200, help="status round trips to time")
    args = ap.parse_args()

    port = free_port()
    keys = Keys("latency")
    cmd = [
        sys.executable, "-m", "phri", "controller", "--rig", keys.rig, "--zenoh-port", str(port),
        "--strategy", args.strategy, "--subject", "V01", "--no-console-watchdog",
        "--log-level", "WARNING",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT)
    session = zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))
    arrivals: list[tuple[int, bytes]] = []

    def on_state(sample: zenoh.Sample) -> None:
        arrivals.append((time.time_ns(), sample.payload.to_bytes()))  # stamp first, decode later

    sub = session.declare_subscriber(keys.state, on_state)
    try:
        deadline = time.monotonic() + 90
        while not any(r.ok for r in session.liveliness().get(keys.controller_alive, timeout=1)):
            if proc.poll() is not None or time.monotonic() > deadline:
                print("controller did not come up", file=sys.stderr)
                return 1
            time.sleep(0.2)
        time.sleep(1.0)
        for r in session.get(keys.cmd("start"), timeout=10):
            if r.ok is None:
                print(f"start refused: {r.err.payload.to_string()}", file=sys.stderr)
                return 1
        time.sleep(1.0)
        i0 = len(arrivals)
        time.sleep(args.seconds)
        window = arrivals[i0:]
        rtts = []
        rng = np.random.default_rng(0)
        for _ in range(args.queries):
            t0 = time.perf_counter()
            list(session.get(keys.cmd("status"), timeout=5))
            rtts.append(time.perf_counter() - t0)
            time.sleep(rng.uniform(0.002, 0.012))  # unlocked from the loop's phase
    finally:
        sub.undeclare()
        session.close()
        proc.terminate()
        proc.wait(timeout=20)

    frames = [(t, decode(StateFrame, b)) for t, b in window]
    lat = np.array([t - f.t_ns for t, f in frames]) * 1e-9
    seqs = np.array([f.seq for _, f in frames])
    lost = int(np.sum(np.diff(seqs) - 1))
    span = (frames[-1][1].t_ns - frames[0][1].t_ns) * 1e-9
    size = np.mean([len(b) for _, b in window])
    rtt = np.array(rtts)
    ms = 1e3
    print(f"zenoh latency, controller -> subscriber, {len(frames)} frames over {span:.1f} s")
    print(f"  machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    print(f"  rate received   {(len(frames) - 1) / span:8.2f} Hz, frames lost {lost}")
    print(f"  frame size      {size:8.0f} bytes (JSON)")
    print(
        f"  latency         p50 {np.percentile(lat, 50) * ms:6.3f} ms   "
        f"p99 {np.percentile(lat, 99) * ms:6.3f} ms   max {lat.max() * ms:6.2f} ms"
    )
    print(
        f"  status RTT      p50 {np.percentile(rtt, 50) * ms:6.3f} ms   "
        f"p99 {np.percentile(rtt, 99) * ms:6.3f} ms   (queued to the loop thread, answered "
        "between ticks)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
