"""The console's Lab Streaming Layer side, printed as figures (server/lsl_out.py,
server/lsl_record.py). Runs itself in a network namespace whose only interface is loopback
(``unshare -n``, as root), so no LSL discovery packet leaves the machine.

    python bench/lsl.py [--seconds 20]

1. Outlet timestamps: StateFrames stamped with the time of their tick (``time.time_ns()``, as
   the controller does) pushed at 100 Hz through :class:`LslOutlets`, read by an inlet; each
   sample's LSL timestamp, put back on Unix time with the inlet's time correction, against its
   tick time: the error p50/p99/max, and when the samples arrived (tick to inlet, p50/p99).
2. Recorder load: one synthetic 8-channel EMG outlet at 2 kHz (its own process) recorded by
   :class:`LslRecorder` into a real trial file for `--seconds`: the CPU the recording takes
   (the whole process, liblsl's threads and the MCAP writer included), the samples written
   against those sent, the drops and the file's growth.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from data.synthetic import synthetic_frames  # noqa: E402
from data.trialfiles.lsl_channels import lsl_recordings  # noqa: E402
from data.trialfiles.reader import read_trial  # noqa: E402
from data.trialfiles.writer import TrialRecorder  # noqa: E402
from server.lsl_out import LslOutlets, load_pylsl  # noqa: E402
from server.lsl_record import LslRecorder  # noqa: E402
from tests.lsl_support import lsl_to_unix, start_outlet  # noqa: E402

ISOLATED = "PHRI_BENCH_LSL_ISOLATED"


def outlet_timestamps(seconds: float) -> None:
    """Part 1 (see the module's docstring)."""
    pylsl = load_pylsl()
    out = LslOutlets("bench")
    (info,) = pylsl.resolve_bypred("name='phri-state-bench'", timeout=10.0)
    inlet = pylsl.StreamInlet(info)
    inlet.open_stream(timeout=10.0)
    got: list[tuple[float, float]] = []  # (timestamp, Unix arrival)
    quit = threading.Event()

    def pull() -> None:
        while not quit.is_set():
            _, stamps = inlet.pull_chunk(timeout=0.05)
            now = time.time()
            got.extend((t, now) for t in stamps)

    reader = threading.Thread(target=pull)
    reader.start()
    ticks: list[int] = []
    n = int(seconds * 100)
    start = time.monotonic()
    for i, frame in enumerate(synthetic_frames(n)):
        delay = start + i * 0.01 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t_ns = time.time_ns()
        ticks.append(t_ns)
        out.push_frame(frame.model_copy(update={"t_ns": t_ns}))
    time.sleep(0.5)
    quit.set()
    reader.join()
    tc = inlet.time_correction(timeout=5.0)
    to_unix = lsl_to_unix(pylsl.local_clock)
    out.close()
    k = min(len(got), len(ticks))
    stamps = np.array([g[0] for g in got[:k]]) + tc + to_unix
    arrived = np.array([g[1] for g in got[:k]])
    tick = np.array(ticks[:k]) / 1e9
    err = np.abs(stamps - tick) * 1e6
    lat = (arrived - tick) * 1e3
    print(f"1. state outlet, {k} of {len(ticks)} samples at 100 Hz over {seconds:g} s")
    print(
        f"   timestamp error vs tick time: p50 {np.percentile(err, 50):.1f} us, "
        f"p99 {np.percentile(err, 99):.1f} us, max {err.max():.1f} us"
    )
    print(
        f"   tick to inlet (not in the timestamps): p50 {np.percentile(lat, 50):.2f} ms, "
        f"p99 {np.percentile(lat, 99):.2f} ms"
    )


def recorder_load(seconds: float, folder: Path) -> None:
    """Part 2 (see the module's docstring)."""
    proc, sent = start_outlet("EMG-bench", "EMG", 8, 2000.0, folder / "emg.json")
    try:
        rec_lsl = LslRecorder(["type='EMG'"])
        rec_lsl.start()
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            if any(s.state == "recording" for s in rec_lsl.streams()):
                break
            time.sleep(0.1)
        trial = TrialRecorder(folder / "trial.mcap", {"subject": "sub-01"})
        rec_lsl.attach(trial)
        cpu0, wall0 = time.process_time(), time.monotonic()
        t_open = time.time()
        time.sleep(seconds)
        t_close = time.time()
        cpu = time.process_time() - cpu0
        wall = time.monotonic() - wall0
        rec_lsl.detach(trial)
        status = rec_lsl.streams()[0]
        stats = trial.close()
        rec_lsl.close()
    finally:
        proc.kill()
        proc.wait()
    td = read_trial(folder / "trial.mcap")
    emg = lsl_recordings(td.channels, td.metadata)["EMG-bench"]
    inside = np.count_nonzero((emg.t_unix >= t_open) & (emg.t_unix <= t_close))
    expected = (t_close - t_open) * sent["rate"]
    size = (folder / "trial.mcap").stat().st_size
    print(f"2. recorder, one 8-channel stream at 2 kHz for {wall:.1f} s")
    print(
        f"   CPU {100 * cpu / wall:.1f} % of one core (the process: liblsl's threads, the "
        f"reader, the MCAP writer); {stats.per_topic.get('/lsl/EMG-bench', 0)} chunks"
    )
    print(
        f"   samples in the file while it was open: {inside} of {expected:.0f} sent "
        f"({100 * inside / expected:.2f} %); drops {status.drops}; "
        f"file {size / 1e6 * 60 / wall:.1f} MB per minute"
    )


def main() -> int:
    """Run both parts inside a loopback-only namespace (re-running itself there)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="length of each part [s]")
    args = p.parse_args()
    if os.environ.get(ISOLATED) != "1":
        if os.geteuid() != 0 or shutil.which("unshare") is None:
            print("bench/lsl.py needs root and unshare (a loopback-only network namespace)")
            return 2
        script = 'ip link set lo up && exec "$@"'
        cmd = ["unshare", "-n", "sh", "-c", script, "sh", sys.executable, *sys.argv]
        env = {**os.environ, ISOLATED: "1", "PYTHONPATH": str(ROOT)}
        return subprocess.run(cmd, env=env, cwd=str(ROOT)).returncode
    outlet_timestamps(args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        recorder_load(args.seconds, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
