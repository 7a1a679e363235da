"""Simulation speed: simulated seconds per wall second for a full 3-cycle straight-line trial,
and MuJoCo's own stepping for the same trial (the limit the loop's Python work adds to). The
"per CPU s" column divides by the process's CPU time instead: on a machine shared with other
work it moves less than the wall clock.

python bench/sim_speed.py [--strategies fla,fha,fva,mpva] [--subject V01] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
import pandas as pd

from controller.mujoco_plant import MujocoPlant
from controller.simulation import IDLE_TICKS, run_trial
from controller.subject import load_subjects
from data.config import LoopConfig, strategy_config
from data.timeseries import joints
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol


def mujoco_alone(frame: pd.DataFrame, dt: float) -> float:
    """Wall time [s] of the physics calls the plant makes for this trial, nothing else: per loop
    period mj_step2 + mj_step of the remaining physics steps + mj_forward, with the trial's
    joint velocity commands on both servo actuators (the idle ticks before the start included,
    at rest)."""
    plant = MujocoPlant()
    model, data = plant.model, plant.data
    n = round(dt / plant.physics_dt)
    commands = frame[joints("dq_cmd")].to_numpy()
    commands = np.vstack([np.zeros((IDLE_TICKS, commands.shape[1])), commands])
    controls = np.hstack([commands, commands])  # servo_pos_<i> then servo_vel_<i>
    t0 = time.perf_counter()
    for u in controls:
        data.ctrl[:] = u
        mujoco.mj_step2(model, data)
        mujoco.mj_step(model, data, nstep=n - 1)
        mujoco.mj_forward(model, data)
    return time.perf_counter() - t0


def main() -> None:
    """Print, per strategy, the median and best of --repeat runs, and MuJoCo alone."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--strategies", default="fla,fha,fva,mpva")
    ap.add_argument("--subject", default="V01")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    protocol = load_protocol("straight_line")
    subject = load_subjects(SUBJECTS_FILE).get(args.subject)
    dt = LoopConfig().dt
    print(f"protocol {protocol.name}: {len(protocol.cycles)} cycles of {protocol.period} s")
    print(
        f"{'':>8} {'sim s':>7} {'wall s':>7} {'sim s / wall s':>15} {'best':>6} "
        f"{'per CPU s':>10} {'/ MuJoCo':>9}"
    )
    frame = None
    physics: list[float] = []
    for name in args.strategies.split(","):
        walls, cpus = [], []
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            result = run_trial(protocol, strategy_config(name), subject)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            frame = result.frame
            physics.append(mujoco_alone(frame, dt))
        simulated = float(result.frame["t"].iloc[-1])
        wall = statistics.median(walls)
        ratio = wall / statistics.median(physics)
        print(
            f"{name:>8} {simulated:7.1f} {wall:7.2f} {simulated / wall:15.1f} "
            f"{simulated / min(walls):6.1f} {simulated / statistics.median(cpus):10.1f} "
            f"{ratio:8.1f}x"
        )
    if frame is not None:
        simulated = float(frame["t"].iloc[-1])
        wall = statistics.median(physics)
        print(
            f"{'MuJoCo':>8} {simulated:7.1f} {wall:7.2f} {simulated / wall:15.1f} "
            f"{simulated / min(physics):6.1f} {'':>10}     (stepping alone, {len(physics)} runs)"
        )


if __name__ == "__main__":
    main()
