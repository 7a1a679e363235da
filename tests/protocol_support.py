"""Shipped protocols placed on the project's Jaco-2, as the controller places them, and the state
frames of a short trial of the real loop on them."""

from __future__ import annotations

import time
from collections.abc import Sequence
from functools import cache

from controller.arms import load_robot
from controller.clik import KinematicModel
from controller.force import ForceSource
from controller.loop import ControlLoop
from controller.mujoco_plant import MujocoPlant
from controller.strategies import make_strategy
from data.config import ProtocolConfig, strategy_config
from data.wire.frames import StateFrame, frame_from_tick
from protocols.loader import load_protocol


@cache
def jaco2_protocol(name: str = "straight_line") -> ProtocolConfig:
    """Shipped protocol `name` in the Jaco-2's base frame (straight_line: 0.45, ±0.2, 0.25 m)."""
    return load_robot("jaco2").placement().place(load_protocol(name))


def fla_frames(
    kin: KinematicModel,
    protocol: ProtocolConfig,
    link_names: Sequence[str],
    n: int,
    seed: int,
    force_source: ForceSource | None = None,
) -> list[StateFrame]:
    """The state frames of the first `n` ticks of a FLA trial of the real loop on the Jaco-2's
    MuJoCo plant (noise seeded by `seed`), with the poses of `link_names`, stamped 10 ms
    apart from now."""
    plant = MujocoPlant(seed=seed)
    loop = ControlLoop(
        plant,
        kin,
        make_strategy(strategy_config("fla")),
        protocol,
        force_source=force_source,
        link_frames=link_names,
    )
    loop.reset()
    loop.start()
    t0 = time.time_ns()
    frames = []
    for i in range(n):
        record = loop.tick()
        plant.step(loop.dt)
        frames.append(frame_from_tick(record, t_ns=t0 + i * 10_000_000, seq=i))
    return frames
