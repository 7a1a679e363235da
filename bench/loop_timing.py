"""Timing of the controller's 100 Hz loop thread with MPVA: tick duration and jitter.

Runs the real ControllerNode in this process (MuJoCo arm, virtual subject, MPVA, state published
on a loopback Zenoh session every tick) through a trial and prints, over every tick of the
trial: the tick's work time (p50, p99, max), the start jitter against the absolute deadline
(p50, p99, max), overruns (work ending after the next deadline), missed ticks, the achieved rate,
and MPVA's gain-update time t_comp from the published frames. The machine's load is printed too:
other processes on a shared machine inflate the tails.

    python bench/loop_timing.py                     # MPVA, 20 s of trial
    python bench/loop_timing.py --strategy fla --seconds 10
    python bench/loop_timing.py --command-rounds 20  # also the ticks that carry commands out

With --command-rounds N, N rounds of the commands that set a trial up (load_protocol, alternating
the straight line and the PNF path; force_source with a virtual subject; start; stop) run first,
and the longest tick of each round and the overruns they cost are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.arms import load_robot  # noqa: E402
from controller.loop import ControlLoop  # noqa: E402
from controller.node import ControllerNode  # noqa: E402
from controller.periodic import REALTIME_PRIORITY, Ticker  # noqa: E402
from controller.safety import SafetyLimits, SafetyMonitor  # noqa: E402
from controller.strategies import make_strategy  # noqa: E402
from controller.subject import VirtualSubject, load_subjects  # noqa: E402
from data.config import LoopConfig, strategy_config  # noqa: E402
from data.wire.frames import StateFrame
from data.wire.keys import Keys, ZenohSettings  # noqa: E402
from data.wire.records import decode
from protocols.loader import load_protocol  # noqa: E402

SUBJECTS = Path(__file__).resolve().parents[1] / "protocols" / "subjects" / "virtual_subjects.yaml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def command(client: zenoh.Session, keys: Keys, name: str, request: dict | None = None) -> None:
    """Send one command and wait for its reply; a refusal stops the benchmark."""
    payload = json.dumps(request or {})
    for r in client.get(keys.cmd(name), payload=payload, timeout=30):
        if r.ok is None:
            raise SystemExit(f"{name} refused: {r.err.payload.to_string()}")


def command_rounds(
    node: ControllerNode, client: zenoh.Session, keys: Keys, rounds: int, subject: str
) -> None:
    """Time the ticks that carry out trial set-up commands and print them."""
    protocols = [load_protocol(name) for name in ("straight_line", "pnf_d2")]
    longest, overruns = [], 0
    for i in range(rounds):
        n0, o0 = node.ticker.ticks, node.ticker.overruns
        protocol = protocols[i % 2]
        command(client, keys, "load_protocol", {"protocol": protocol.model_dump(mode="json")})
        command(client, keys, "force_source", {"kind": "subject", "subject": subject})
        command(client, keys, "start")
        time.sleep(0.2)
        command(client, keys, "stop")
        n1 = node.ticker.ticks
        longest.append(max(list(node.ticker.durations)[-(n1 - n0) :]))
        overruns += node.ticker.overruns - o0
    ms = 1e3 * np.asarray(longest)
    print(
        f"command rounds: {rounds}; longest tick per round p50 {np.median(ms):.2f} ms, "
        f"max {ms.max():.2f} ms; overruns in the rounds {overruns}"
    )
    command(client, keys, "load_protocol", {"protocol": protocols[0].model_dump(mode="json")})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--strategy", default="mpva")
    ap.add_argument("--subject", default="V01")
    ap.add_argument("--seconds", type=float, default=20.0, help="trial time to measure [s]")
    ap.add_argument("--no-realtime", action="store_true", help="normal scheduling priority")
    ap.add_argument(
        "--command-rounds", type=int, default=0, help="rounds of set-up commands to time first"
    )
    args = ap.parse_args()

    arm = load_robot("jaco2")
    protocol = arm.placement().place(load_protocol("straight_line"))
    subjects = load_subjects(SUBJECTS)
    subject = subjects.get(args.subject)
    kin = arm.kinematics()
    plant = arm.plant(ft_noise_std=0.2)
    config = LoopConfig()
    strategy = make_strategy(strategy_config(args.strategy))
    loop = ControlLoop(
        plant,
        kin,
        strategy,
        protocol,
        config,
        force_source=VirtualSubject(subject, protocol),
        link_frames=arm.geometry(kin).link_names,  # the link poses `phri controller` publishes
    )
    loop.reset()
    limits = SafetyLimits(console_watchdog=False)
    safety = SafetyMonitor(limits, kin.q_lower, kin.q_upper, protocol.workspace, config.dt)
    port = free_port()
    keys = Keys("bench")
    session = zenoh.open(ZenohSettings.for_role("controller", port).apply(zenoh.Config()))
    client = zenoh.open(ZenohSettings.for_role("console", port).apply(zenoh.Config()))
    frames: list[bytes] = []
    sub = client.declare_subscriber(keys.state, lambda s: frames.append(s.payload.to_bytes()))
    node = ControllerNode(
        session,
        keys,
        loop,
        plant_kind="mujoco",
        safety=safety,
        strategy_name=args.strategy,
        subject_params=subject,
        subjects=subjects,
        subject_factory=VirtualSubject,
        realtime_priority=0 if args.no_realtime else REALTIME_PRIORITY,
        placement=arm.placement(),
    )
    n_ticks = int(args.seconds * config.rate_hz) + 200
    node.ticker = Ticker(config.dt, window=n_ticks)  # keep every tick of the run
    try:
        node.start()
        time.sleep(0.5)  # tare
        if args.command_rounds:
            command_rounds(node, client, keys, args.command_rounds, args.subject)
        for r in client.get(keys.cmd("start"), timeout=10):
            assert r.ok is not None, r.err.payload.to_string()
        t_start = time.perf_counter()
        n0 = node.ticker.ticks
        time.sleep(args.seconds)
        n1 = node.ticker.ticks
        elapsed = time.perf_counter() - t_start
        list(client.get(keys.cmd("stop"), timeout=10))
        ticker = node.ticker
        k = n1 - n0
        dur = np.asarray(ticker.durations)[-(ticker.ticks - n0) :][:k]
        jit = np.asarray(ticker.jitters)[-(ticker.ticks - n0) :][:k]
        overruns, missed = ticker.overruns, ticker.missed
    finally:
        sub.undeclare()
        node.close()
        client.close()
        session.close()

    decoded = [decode(StateFrame, b) for b in frames]
    running = [f for f in decoded if f.trial_state == "running"]
    t_comp = np.array([f.gains.t_comp for f in running])
    ms = 1e3

    def line(name: str, x: np.ndarray, digits: int = 2) -> str:
        return (
            f"  {name:<16}p50 {pct(x, 50) * ms:7.{digits}f} ms   "
            f"p99 {pct(x, 99) * ms:7.{digits}f} ms   max {x.max() * ms:7.2f} ms"
        )

    load = os.getloadavg()[0]
    print(
        f"loop timing: {args.strategy.upper()}, subject {args.subject}, {k} ticks, {elapsed:.1f} s"
    )
    print(f"  machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {load:.2f}")
    print(f"  loop thread     {'SCHED_FIFO' if node.realtime else 'normal priority'}")
    print(f"  rate            {k / elapsed:8.2f} Hz")
    print(line("tick duration", dur))
    print(line("start jitter", jit, 3))
    print(line(f"t_comp {args.strategy}", t_comp))
    print(f"  overruns        {overruns} (whole run)   missed ticks {missed}")
    stats = strategy.stats
    print(
        f"  frames received {len(decoded)}; strategy failures {stats.failures}, late {stats.late}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
