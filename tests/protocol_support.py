"""Shipped protocols placed on the project's Jaco-2, as the controller places them."""

from __future__ import annotations

from functools import cache

from controller.arms import load_robot
from data.config import ProtocolConfig
from protocols.loader import load_protocol


@cache
def jaco2_protocol(name: str = "straight_line") -> ProtocolConfig:
    """Shipped protocol `name` in the Jaco-2's base frame (straight_line: 0.45, ±0.2, 0.25 m)."""
    return load_robot("jaco2").placement().place(load_protocol(name))
