"""The per-tick time series of a trial: column names, units and descriptions.

One row per loop tick. The simulation writes it, the controller publishes it (as messages),
the recorder stores it (MCAP), the exporter writes it (TSV + JSON sidecar) and the metrics read it.
Vectors are split into `_x/_y/_z` columns; all frames are the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

AXES = ("x", "y", "z")
N_JOINTS = 7


def _vec(prefix: str, unit: str, what: str) -> list[tuple[str, str, str]]:
    return [(f"{prefix}_{a}", unit, f"{what}, {a}") for a in AXES]


def _joints(prefix: str, unit: str, what: str) -> list[tuple[str, str, str]]:
    return [(f"{prefix}{j + 1}", unit, f"{what}, joint {j + 1}") for j in range(N_JOINTS)]


#: (name, unit, description) of every numeric column, in order.
NUMERIC_COLUMNS: list[tuple[str, str, str]] = [
    ("t", "s", "time since trial start"),
    ("cycle", "1", "cycle index (-1 while settling)"),
    *_joints("q", "rad", "measured joint position"),
    *_joints("dq", "rad/s", "measured joint velocity"),
    *_joints("dq_cmd", "rad/s", "commanded joint velocity"),
    *_vec("p", "m", "end-effector position"),
    *_vec("p_r", "m", "reference position"),
    *_vec("v_r", "m/s", "reference velocity"),
    *_vec("p_d", "m", "desired position (admittance output)"),
    *_vec("v_d", "m/s", "desired velocity"),
    *_vec("f", "N", "human force on the handle, tared, base frame"),
    *_vec("f_raw", "N", "raw F/T force reading, sensor frame"),
    *_vec("K", "N/m", "admittance stiffness"),
    *_vec("D", "N s/m", "admittance damping"),
    *_vec("Kdot", "N/(m s)", "stiffness rate dK/dt"),
    *_vec("K_t", "N/m", "target stiffness, eq. 11"),
    *_vec("f_n", "1", "normalized force magnitude"),
    ("cos_theta", "1", "force direction relative to the reference velocity, eq. 4"),
    ("assist", "1", "1 when interpreted as assistive, 0 resistive"),
    ("error", "m", "tracking error |p_r - p|"),
    ("p_in", "W", "input power (v_d - v_r) . f"),
    ("p_store", "W", "storage power 1/2 x~' dK/dt x~"),
    ("p_diss", "W", "dissipated power v~' K_d v~"),
    ("p_out", "W", "output power p_store - p_diss"),
    ("storage", "J", "storage function V, eq. 12"),
    ("t_comp", "s", "time spent in the gain update"),
    ("safety", "1", "1 while a safety hold is active"),
]

#: (name, description) of every text column.
TEXT_COLUMNS: list[tuple[str, str]] = [
    ("phase", "protocol phase asked of the subject: settle, assist, resist, hold"),
]

COLUMN_NAMES: list[str] = [c[0] for c in NUMERIC_COLUMNS] + [c[0] for c in TEXT_COLUMNS]
UNITS: dict[str, str] = {c[0]: c[1] for c in NUMERIC_COLUMNS}


def vector(prefix: str) -> list[str]:
    """Column names of a 3-vector, e.g. vector('p_r') -> ['p_r_x', 'p_r_y', 'p_r_z']."""
    return [f"{prefix}_{a}" for a in AXES]


def joints(prefix: str) -> list[str]:
    """Column names of a joint vector, e.g. joints('q') -> ['q1', ..., 'q7']."""
    return [f"{prefix}{j + 1}" for j in range(N_JOINTS)]


@dataclass(frozen=True)
class TickRecord:
    """The state of one loop tick: what the loop returns, and the one source from which the
    wire frame (data/wire/frames.py), the MCAP parts and the time-series row are derived.

    Vectors are numpy arrays in the base frame, SI units (the columns above say which). Beyond
    the columns: the orientations of the end effector, the reference and the desired pose as
    quaternions (w, x, y, z), the raw F/T torque, and the arm's joint positions in space
    (``links``, for drawing it; None when the kinematic model has no chain) and the poses of the
    links the console draws (``link_poses``, (n, 7): position [m], quaternion (w, x, y, z), in
    the order of the robot geometry's links; None when none are asked for).
    """

    t: float
    cycle: int
    phase: str
    holding: bool
    q: np.ndarray
    dq: np.ndarray
    dq_cmd: np.ndarray
    p: np.ndarray
    quat: tuple[float, float, float, float]
    p_r: np.ndarray
    v_r: np.ndarray
    quat_r: tuple[float, float, float, float]
    p_d: np.ndarray
    v_d: np.ndarray
    quat_d: tuple[float, float, float, float]
    f: np.ndarray
    f_raw: np.ndarray
    tau_raw: np.ndarray
    K: np.ndarray
    D: np.ndarray
    Kdot: np.ndarray
    K_t: np.ndarray
    f_n: np.ndarray
    cos_theta: float
    assist: bool
    error: float
    p_in: float
    p_store: float
    p_diss: float
    p_out: float
    storage: float
    t_comp: float
    links: np.ndarray | None = None
    link_poses: np.ndarray | None = None

    def row(self) -> dict[str, float | str]:
        """The time-series row: every column of COLUMN_NAMES, in order."""
        row: dict[str, float | str] = {"t": float(self.t), "cycle": float(self.cycle)}
        for prefix in ("q", "dq", "dq_cmd"):
            row.update(zip(joints(prefix), map(float, getattr(self, prefix)), strict=True))
        for prefix in ("p", "p_r", "v_r", "p_d", "v_d", "f", "f_raw", "K", "D", "Kdot", "K_t"):
            row.update(zip(vector(prefix), map(float, getattr(self, prefix)), strict=True))
        row.update(zip(vector("f_n"), map(float, self.f_n), strict=True))
        row.update(
            cos_theta=float(self.cos_theta),
            assist=1.0 if self.assist else 0.0,
            error=float(self.error),
            p_in=float(self.p_in),
            p_store=float(self.p_store),
            p_diss=float(self.p_diss),
            p_out=float(self.p_out),
            storage=float(self.storage),
            t_comp=float(self.t_comp),
            safety=1.0 if self.holding else 0.0,
            phase=self.phase,
        )
        return row


#: TickRecord fields of the numeric columns, in column order: vectors (with their lengths), then
#: scalars (as 0/1 for the flags).
_VECTOR_FIELDS = [(name, N_JOINTS) for name in ("q", "dq", "dq_cmd")] + [
    (name, len(AXES))
    for name in ("p", "p_r", "v_r", "p_d", "v_d", "f", "f_raw", "K", "D", "Kdot", "K_t", "f_n")
]
_SCALAR_FIELDS = ("cos_theta", "assist", "error", "p_in", "p_store", "p_diss", "p_out", "storage",
                  "t_comp", "holding")  # fmt: skip


def records_to_frame(records: list[TickRecord]) -> pd.DataFrame:
    """The time-series table (COLUMN_NAMES) of a list of tick records: the same numbers as
    their rows (:meth:`TickRecord.row`), gathered field by field into one float array."""
    n = len(records)

    def scalars(name: str) -> np.ndarray:
        return np.fromiter((getattr(r, name) for r in records), dtype=float, count=n)

    parts = [scalars("t")[:, None], scalars("cycle")[:, None]]
    for name, width in _VECTOR_FIELDS:
        parts.append(np.array([getattr(r, name) for r in records], dtype=float).reshape(n, width))
    parts += [scalars(name)[:, None] for name in _SCALAR_FIELDS]
    numeric = [c[0] for c in NUMERIC_COLUMNS]
    frame = pd.DataFrame(np.hstack(parts), columns=numeric)
    frame["phase"] = [r.phase for r in records]
    return frame


def write_csv(frame: pd.DataFrame, path: str | Path) -> None:
    """Write a time-series table as CSV: the same text as ``frame.to_csv(path, index=False)``
    with ~30 % less CPU time."""
    # pandas formats a float64 column with numpy's float-to-string conversion, but Python
    # floats (an object column) with the csv module's str(): the same shortest round-trip
    # digits, about twice as fast.
    frame.astype(object).to_csv(path, index=False)
