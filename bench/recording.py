"""Recorder throughput and file size (data/trialfiles/writer.py), printed as figures.

    python bench/recording.py [--frames 20000] [--seconds 10]

1. Burst: `--frames` StateFrames handed to ``write_frame`` as fast as possible (queue large
   enough for all): the caller's cost per call, and the writer thread's sustained rate in
   frames/s and MCAP messages/s (a frame is split into 9 messages: /frame, 7 parts and /tf;
   10 when the controller adds its timing part).
2. Real time: frames at 100 Hz for `--seconds` (chunks flushed and fsynced every 0.5 s as in a
   trial): drops, CPU used by the process, and the file size per minute of trial.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data.synthetic import synthetic_frames  # noqa: E402
from data.trialfiles.reader import read_trial
from data.trialfiles.writer import TrialRecorder

T0 = 1_765_000_000_000_000_000


def burst(folder: Path, n: int) -> None:
    """Write n frames at once; time the calls and the writer until the file is closed."""
    frames = list(synthetic_frames(n, t0_ns=T0))
    rec = TrialRecorder(folder / "burst.mcap", {"subject": "sub-01"}, queue_size=n + 10)
    calls = []
    start = time.perf_counter()
    for f in frames:
        t = time.perf_counter()
        rec.write_frame(f)
        calls.append(time.perf_counter() - t)
    stats = rec.close()
    elapsed = time.perf_counter() - start
    calls.sort()
    print(
        f"burst: {n} frames -> {stats.written} messages in {elapsed:.2f} s, dropped {stats.dropped}"
    )
    print(f"  writer sustains {n / elapsed:,.0f} frames/s = {stats.written / elapsed:,.0f} msg/s")
    print(
        f"  write_frame call: median {statistics.median(calls) * 1e6:.1f} us, "
        f"p99 {calls[int(0.99 * len(calls))] * 1e6:.1f} us, max {calls[-1] * 1e6:.0f} us"
    )
    t = time.perf_counter()
    td = read_trial(folder / "burst.mcap")
    print(f"  read back {len(td.timeseries)} frames in {time.perf_counter() - t:.2f} s")


def realtime(folder: Path, seconds: float, rate: float = 100.0) -> None:
    """Frames at `rate` for `seconds`, as the console records a trial."""
    n = int(seconds * rate)
    frames = synthetic_frames(n, t0_ns=time.time_ns())
    path = folder / "realtime.mcap"
    rec = TrialRecorder(path, {"subject": "sub-01"})
    cpu0, wall0 = time.process_time(), time.monotonic()
    for i, f in enumerate(frames):
        delay = wall0 + i / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        rec.write_frame(f)
    stats = rec.close()
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0
    size = os.path.getsize(path)
    print(
        f"real time: {n} frames at {rate:.0f} Hz over {wall:.1f} s, dropped {stats.dropped}, "
        f"{stats.syncs} flush+fsync"
    )
    print(
        f"  CPU {100 * cpu / wall:.1f} % of one core (frame synthesis included); "
        f"file {size / 1e6:.2f} MB = {size / wall * 60 / 1e6:.1f} MB per minute of trial"
    )


def main() -> int:
    """Run both measurements in a temporary folder."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, default=20000, help="frames of the burst test")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the 100 Hz test [s]")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        burst(Path(tmp), args.frames)
        realtime(Path(tmp), args.seconds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
