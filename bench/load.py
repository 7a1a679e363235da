"""Load: the 100 Hz loop with MPVA, a recorder and N open "tabs", for minutes of trial.

Starts a real `phri controller` (MPVA, virtual subject V01, a trial long enough for the run) on
a loopback port, a recorder process (data.trialfiles.writer.TrialRecorder fed by a Zenoh
subscriber, as the console records) and N tabs:

- with a console (``--console URL`` of a running `phri server` whose controller is on
  ``--zenoh-port``, or ``--start-console`` to start one): N headless Chromium tabs on the
  dashboard through Playwright (``/usr/bin/chromium``), ``--subject-tabs`` more on the subject
  view, and one Zenoh subscriber as a reference (frames it has that the file lacks were lost on
  the recorder's side);
- without one: N Zenoh subscriber sessions (each its own connection) in a separate process,
  each validating every frame as the console's client does.

Prints, over the trial: the controller's tick overruns and missed ticks, its rate and jitter /
tick-duration p99 (from its own status), frames dropped (sequence gaps) at every tab and in the
recorded file, the recorder's queue drops, and the controller's resident memory (VmRSS) at start
and end with its growth rate (MB/min, a line fitted after a warm-up). Run it on a quiet machine.

    python bench/load.py                        # 60 s, 10 Zenoh tabs
    python bench/load.py --minutes 10           # the issue's ten minutes
    python bench/load.py --start-console --tabs 10 --subject-tabs 1
    python bench/load.py --console http://127.0.0.1:8080 --zenoh-port 7447 --attach
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from data.wire.commands import CommandReply  # noqa: E402
from data.wire.events import decode_event  # noqa: E402
from data.wire.frames import StateFrame  # noqa: E402
from data.wire.keys import Keys, ZenohSettings  # noqa: E402
from data.wire.records import MessageError, decode  # noqa: E402

WARMUP = 10.0  # s of the trial before memory growth is fitted
SAMPLE = 2.0  # s between samples of the controller's status and memory


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_mb(pid: int) -> float | None:
    """Resident memory of a process [MB] (psutil if installed, else /proc/<pid>/status)."""
    try:
        import psutil  # type: ignore[import-not-found]

        return psutil.Process(pid).memory_info().rss / 2**20
    except ImportError:
        pass
    except Exception:
        return None
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def gaps(seqs: list[int]) -> int:
    """Frames missing from the runs of consecutive sequence numbers."""
    return int(sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:], strict=False)))


def missing(seqs: list[int]) -> list[int]:
    """The sequence numbers missing between the first and the last."""
    out: list[int] = []
    for a, b in zip(seqs, seqs[1:], strict=False):
        out.extend(range(a + 1, b))
    return out


def _round_robin() -> None:  # runs in the child before exec
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(10))
    except (OSError, AttributeError):
        pass


def _wait_signal() -> None:
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    print("ready", flush=True)
    done.wait()


# --------------------------------------------------------------------------------------------
# Child processes: Zenoh tabs and the recorder
# --------------------------------------------------------------------------------------------


def run_tabs(keys: Keys, port: int, n: int) -> int:
    """N sessions, each subscribed to the state; prints {'tabs': [...]} on SIGTERM."""
    tabs: list[dict[str, Any]] = []
    sessions = []
    for i in range(n):
        s = zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))
        tab: dict[str, Any] = {"tab": i, "seqs": [], "invalid": 0}

        def on_state(sample: zenoh.Sample, tab: dict[str, Any] = tab) -> None:
            try:
                f = decode(StateFrame, sample.payload.to_bytes())
            except MessageError:
                tab["invalid"] += 1
                return
            if f.trial_state == "running":
                tab["seqs"].append(f.seq)

        sub = s.declare_subscriber(keys.state, on_state)
        sessions.append((s, sub))
        tabs.append(tab)
    _wait_signal()
    for s, sub in sessions:
        sub.undeclare()
        s.close()
    out = [
        {
            "tab": t["tab"],
            "frames": len(t["seqs"]),
            "gaps": gaps(t["seqs"]),
            "missing": missing(t["seqs"])[:1000],
            "invalid": t["invalid"],
            "first": t["seqs"][0] if t["seqs"] else None,
            "last": t["seqs"][-1] if t["seqs"] else None,
        }
        for t in tabs
    ]
    print(json.dumps({"tabs": out}), flush=True)
    return 0


def run_recorder(keys: Keys, port: int, path: Path) -> int:
    """Record the state and events to `path`; prints the recorder's stats on SIGTERM."""
    from data.trialfiles.layout import trial_metadata
    from data.trialfiles.writer import TrialRecorder

    session = zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))
    rec = TrialRecorder(path, trial_metadata("sub-01", "ses-01", 1, "mpva", "load"))
    phase = {"p": None}

    def on_state(sample: zenoh.Sample) -> None:
        try:
            f = decode(StateFrame, sample.payload.to_bytes())
        except MessageError:
            return
        if f.trial_state != "running":
            return
        if f.phase != phase["p"]:
            phase["p"] = f.phase
            rec.mark_phase(f.phase, t=f.t, log_time_ns=f.t_ns)
        rec.write_frame(f)

    def on_event(sample: zenoh.Sample) -> None:
        try:
            rec.write_event(decode_event(sample.payload.to_bytes()))
        except (MessageError, TypeError):
            pass

    subs = [
        session.declare_subscriber(keys.state, on_state),
        session.declare_subscriber(keys.events, on_event),
    ]
    _wait_signal()
    for s in subs:
        s.undeclare()
    stats = rec.close(outcome="complete")
    session.close()
    print(json.dumps({"recorder": stats.__dict__ | {"path": str(path)}}), flush=True)
    return 0


# --------------------------------------------------------------------------------------------
# The bench
# --------------------------------------------------------------------------------------------


def call(session: zenoh.Session, keys: Keys, name: str, payload: str | None = None) -> CommandReply:
    kwargs: dict[str, Any] = {"timeout": 30.0}
    if payload is not None:
        kwargs["payload"] = payload
    for reply in session.get(keys.cmd(name), **kwargs):
        sample = reply.ok if reply.ok is not None else reply.err
        return decode(CommandReply, sample.payload.to_bytes(), name)
    raise RuntimeError(f"no reply to {name}")


def child(role: str, keys: Keys, port: int, *extra: str, log: Path) -> subprocess.Popen:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--role", role, "--rig", keys.rig,
           "--zenoh-port", str(port), *extra]  # fmt: skip
    return subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=open(log, "wb"), text=True
    )  # noqa: SIM115


def wait_ready(proc: subprocess.Popen, what: str, timeout: float = 120.0) -> None:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.strip() == "ready":
            return
        if not line and proc.poll() is not None:
            raise RuntimeError(f"{what} exited ({proc.returncode})")
    raise RuntimeError(f"{what} not ready within {timeout} s")


def finish(proc: subprocess.Popen) -> dict[str, Any]:
    """SIGTERM a child and parse its last JSON line."""
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    for line in reversed(out.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    return {}


def long_protocol(seconds: float) -> dict[str, Any]:
    """straight_line with enough cycles (and a longer period if needed) to outlast the run."""
    proto = yaml.safe_load((ROOT / "protocols" / "straight_line.yaml").read_text())
    period = max(float(proto["period"]), math.ceil((seconds + 30) / 48))
    n = min(50, math.ceil((seconds + 30) / period))
    base = proto["cycles"]
    proto.update(name="load", period=period, cycles=[base[i % len(base)] for i in range(n)])
    proto.pop("description", None)
    return proto


def wait_http(url: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.5)
    raise RuntimeError(f"{url} did not answer within {timeout} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--minutes", type=float, default=1.0, help="trial duration (default 1)")
    ap.add_argument("--tabs", type=int, default=10, help="tabs (default 10)")
    ap.add_argument("--subject-tabs", type=int, default=0, help="extra subject-view tabs")
    ap.add_argument("--strategy", default="mpva")
    ap.add_argument("--console", default=None, metavar="URL", help="dashboard of a running console")
    ap.add_argument("--subject-url", default=None, help="subject view (default: port + 1)")
    ap.add_argument("--start-console", action="store_true", help="start `phri server` too")
    ap.add_argument("--attach", action="store_true", help="use a running controller")
    ap.add_argument("--controller-pid", type=int, default=None, help="its pid (for memory)")
    ap.add_argument(
        "--controller-rr",
        action="store_true",
        help="run the whole controller process at real-time round-robin priority 10, as "
        "`phri demo` does (default: as `phri controller` alone: only its loop thread)",
    )
    ap.add_argument("--zenoh-port", type=int, default=None)
    ap.add_argument(
        "--controller-zenoh-config",
        default=None,
        metavar="FILE",
        help="Zenoh config file for the controller (e.g. transport/link/tx queue sizes); "
        "it listens on the bench's loopback port whatever the file says",
    )
    ap.add_argument("--rig", default=None)
    ap.add_argument("--role", choices=("tabs", "recorder"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.role is not None:
        keys = Keys(args.rig)
        if args.role == "tabs":
            return run_tabs(keys, args.zenoh_port, args.tabs)
        return run_recorder(keys, args.zenoh_port, Path(args.out))

    seconds = args.minutes * 60
    port = args.zenoh_port or (7447 if args.attach else free_port())
    keys = Keys(args.rig or ("sim" if args.attach else f"load{os.getpid() % 100000}"))
    tmp = Path(tempfile.mkdtemp(prefix="phri-load-"))
    procs: list[subprocess.Popen] = []
    browser_ctx = None
    console_url = args.console
    token = None
    ctl_pid = args.controller_pid
    console_pid = None
    session: zenoh.Session | None = None
    try:
        if not args.attach:
            cmd = [sys.executable, "-m", "phri", "controller", "--rig", keys.rig, "--zenoh-port",
                   str(port), "--strategy", args.strategy, "--subject", "V01",
                   "--log-level", "WARNING"]  # fmt: skip
            if args.controller_zenoh_config:
                cmd += ["--zenoh-config", args.controller_zenoh_config,
                        "--listen", f"tcp/127.0.0.1:{port}"]  # fmt: skip
            ctl = subprocess.Popen(
                cmd,
                cwd=ROOT,
                stderr=open(tmp / "controller.log", "wb"),  # noqa: SIM115
                preexec_fn=_round_robin if args.controller_rr else None,  # noqa: PLW1509
            )
            procs.append(ctl)
            ctl_pid = ctl.pid
        session = zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))
        deadline = time.monotonic() + 120
        while not any(r.ok for r in session.liveliness().get(keys.controller_alive, timeout=1)):
            if time.monotonic() > deadline:
                raise RuntimeError(f"no controller on rig {keys.rig} port {port}")
            time.sleep(0.2)
        if args.start_console:
            web = free_port()
            cmd = [sys.executable, "-m", "phri", "server", "--rig", keys.rig, "--zenoh-port",
                   str(port), "--port", str(web), "--subject-port", str(free_port()),
                   "--data", str(tmp / "phri-data"), "--log-level", "WARNING"]  # fmt: skip
            log = open(tmp / "console.log", "wb")  # noqa: SIM115
            srv = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
            procs.append(srv)
            console_pid = srv.pid
            console_url = f"http://127.0.0.1:{web}"
            args.subject_url = (
                args.subject_url or f"http://127.0.0.1:{int(cmd[cmd.index('--subject-port') + 1])}"
            )
            wait_http(console_url)
        if console_url is None:
            token = session.liveliness().declare_token(
                keys.console_alive
            )  # the bench is the console

        rec = child("recorder", keys, port, "--out", str(tmp / "load.mcap"), log=tmp / "rec.log")
        procs.append(rec)
        wait_ready(rec, "recorder")
        pages = []
        # Zenoh tabs; with a console, one such subscriber as a reference for where frames go.
        n_zenoh = args.tabs if console_url is None else 1
        tabs_proc = child("tabs", keys, port, "--tabs", str(n_zenoh), log=tmp / "tabs.log")
        procs.append(tabs_proc)
        wait_ready(tabs_proc, "tabs")
        if console_url is not None:
            from playwright.sync_api import sync_playwright

            browser_ctx = sync_playwright().start()
            browser = browser_ctx.chromium.launch(
                executable_path="/usr/bin/chromium", args=["--no-sandbox"]
            )
            subject_url = args.subject_url or console_url.rsplit(":", 1)[0] + ":" + str(
                int(console_url.rsplit(":", 1)[1].rstrip("/")) + 1
            )
            for i in range(args.tabs + args.subject_tabs):
                page = browser.new_page()
                page.goto(console_url if i < args.tabs else subject_url)
                pages.append(page)
            time.sleep(5.0)  # let every client connect and build its scene

        deadline = time.monotonic() + 60
        while not call(session, keys, "status").status.console_present:  # type: ignore[union-attr]
            if time.monotonic() > deadline:
                raise RuntimeError("the controller does not see a console")
            time.sleep(0.2)
        status = call(session, keys, "status").status
        assert status is not None
        if status.trial_state in ("running", "paused"):
            call(session, keys, "stop")
        if status.holding:
            call(session, keys, "release")
        for name, payload in (
            ("configure", json.dumps({"strategy": args.strategy})),
            ("load_protocol", json.dumps({"protocol": long_protocol(seconds)})),
            ("force_source", json.dumps({"kind": "subject", "subject": "V01"})),
            ("start", None),
        ):
            rep = call(session, keys, name, payload)
            if not rep.ok:
                raise RuntimeError(f"{name}: {rep.error}")
        start = rep.status
        assert start is not None
        print(
            f"trial running: {args.strategy}, {seconds:.0f} s, "
            f"{args.tabs} {'browser' if console_url else 'Zenoh'} tabs"
            + (f" + {args.subject_tabs} subject tabs" if console_url and args.subject_tabs else ""),
            flush=True,
        )
        t0 = time.monotonic()
        samples: list[tuple[float, float | None, float | None, Any]] = []
        while (elapsed := time.monotonic() - t0) < seconds:
            time.sleep(min(SAMPLE, max(0.0, seconds - elapsed)))
            st = call(session, keys, "status").status
            mem = rss_mb(ctl_pid) if ctl_pid else None
            cmem = rss_mb(console_pid) if console_pid else None
            samples.append((time.monotonic() - t0, mem, cmem, st))
            for page in pages:
                page.wait_for_timeout(1)  # keep the pages' event loops serviced
        end = call(session, keys, "stop").status
        assert end is not None

        tabs_out = finish(tabs_proc)["tabs"]
        rec_out = finish(rec)["recorder"]
        from data.trialfiles.reader import read_trial

        td = read_trial(rec_out["path"])
        file_seqs = list(td.timeseries["seq"])
        published = (end.loop.ticks - start.loop.ticks) if end.loop and start.loop else None

        ticks = end.loop.ticks - start.loop.ticks
        overruns = end.loop.overruns - start.loop.overruns
        missed = end.loop.missed - start.loop.missed
        rates = [s[3].loop.rate_hz for s in samples if s[3] is not None]
        j99 = [s[3].loop.jitter_p99 for s in samples if s[3] is not None]
        d99 = [s[3].loop.duration_p99 for s in samples if s[3] is not None]
        print(f"\n=== load: {seconds:.0f} s of trial with {args.strategy.upper()} ===")
        share = 100 * overruns / max(ticks, 1)
        print(
            f"controller ticks {ticks}, overruns {overruns} ({share:.2f} %), missed ticks {missed}"
        )
        print(f"rate min {min(rates):.2f} Hz, median {np.median(rates):.2f} Hz; jitter p99 (worst "
              f"window) {max(j99) * 1e3:.2f} ms; tick duration p99 (worst window) "
              f"{max(d99) * 1e3:.2f} ms, median window {np.median(d99) * 1e3:.2f} ms")  # fmt: skip
        for t in tabs_out:
            print(f"tab {t['tab']}: {t['frames']} frames, {t['gaps']} missing (seq gaps), "
                  f"{t['invalid']} invalid")  # fmt: skip
        if tabs_out:
            sets = [set(t["missing"]) for t in tabs_out] + [set(missing(file_seqs))]
            common = set.intersection(*sets)
            anywhere = len(set.union(*sets))
            print(f"frames missing at every tab and in the file: {len(common)} (dropped at the "
                  f"controller's side); missing somewhere: {anywhere}")  # fmt: skip
        if pages:
            print(f"{len(pages)} browser tabs open to the end: "
                  f"{sum(not p.is_closed() for p in pages)}")  # fmt: skip
        mb = rec_out["bytes"] / 2**20
        print(f"recorder: {rec_out['written']} messages written, {rec_out['dropped']} dropped "
              f"(queue full), {rec_out['rejected']} rejected; file: {len(file_seqs)} frames, "
              f"{gaps(file_seqs)} missing (seq gaps), {mb:.1f} MB")  # fmt: skip
        if published is not None and file_seqs:
            print(
                f"controller ticks while running {published}; frames in the file {len(file_seqs)}"
            )
        for label, idx, pid in (("controller", 1, ctl_pid), ("console", 2, console_pid)):
            mem = [(s[0], s[idx]) for s in samples if s[idx] is not None]
            if not pid or len(mem) < 2:
                continue
            late = [(t, m) for t, m in mem if t >= WARMUP] or mem
            slope = (
                np.polyfit([t for t, _ in late], [m for _, m in late], 1)[0] * 60
                if len(late) > 1
                else 0.0
            )
            print(f"{label} RSS: {mem[0][1]:.1f} MB at start, {mem[-1][1]:.1f} MB at end, "
                  f"max {max(m for _, m in mem):.1f} MB; growth after {WARMUP:.0f} s "
                  f"{slope:+.2f} MB/min")  # fmt: skip
        print(f"(logs and the recorded file in {tmp})")
        return 0
    finally:
        if token is not None:
            token.undeclare()
        if browser_ctx is not None:
            try:
                browser_ctx.stop()
            except Exception:
                pass
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
        if session is not None:
            session.close()


if __name__ == "__main__":
    sys.exit(main())
