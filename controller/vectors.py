"""numpy's clip, norm and finiteness test for the loop's small arrays, without their overhead.

On 3- to 7-element arrays, a call of np.clip, np.linalg.norm or np.all(np.isfinite(...)) costs
microseconds of Python argument handling, several times the arithmetic, and the 100 Hz tick
(and a simulated trial's 3400 ticks) makes dozens of them. These helpers compute the same
numbers through the ufuncs those functions call in the end.
"""

from __future__ import annotations

import math

import numpy as np


def clip(x: np.ndarray, low: np.ndarray | float, high: np.ndarray | float) -> np.ndarray:
    """np.clip(x, low, high): the same minimum(maximum(x, low), high), NaN kept."""
    clipped: np.ndarray = np.minimum(np.maximum(x, low), high)
    return clipped


def norm(v: np.ndarray) -> float:
    """np.linalg.norm of a 1-D float vector, by its own formula: sqrt(v · v)."""
    return math.sqrt(v.dot(v))


def all_finite(*arrays: np.ndarray) -> bool:
    """Whether every element of the arrays is finite. A sum is finite when every term is: one
    reduction per array nearly always; the element-wise test only when the sum is not (a NaN,
    an infinity, or finite terms whose sum overflows)."""
    if math.isfinite(sum(float(np.add.reduce(a, axis=None)) for a in arrays)):
        return True
    return all(bool(np.isfinite(a).all()) for a in arrays)
