"""Live uPlot charts of a trial: tracking error, force, stiffness, damping, input/output power.

The charts are pushed whole (a window of samples) by :meth:`TrialPlots.update`, which the
console calls from a timer at 10-15 Hz, never per message: uPlot redraws cheaply, and a fixed
update rate keeps the page smooth whatever the controller's rate. The same charts show a
recorded trial in review mode (:meth:`TrialPlots.show_recorded`): the whole trial on fixed
axes, with a vertical cursor at the review's time (one more series: two points at that time,
NaN elsewhere, which uPlot leaves undrawn; NaN would spoil an automatic y range, hence the
fixed one). Entering or leaving review rebuilds the charts in place, so a chart never gets
series and data of different lengths.
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

AXIS_COLORS = ("#e03131", "#2f9e44", "#1971c2")  # x, y, z


@dataclass(frozen=True)
class ChartSpec:
    """One chart: its title, its series (key into the data, legend label, colour), y label."""

    key: str
    title: str
    series: tuple[tuple[str, str, str], ...]
    unit: str
    #: A floor the y axis always shows (a distance is >= 0): without it, a nearly constant
    #: small value gets an axis of three ticks all labelled 0.002.
    y_floor: float | None = None


CHARTS: tuple[ChartSpec, ...] = (
    ChartSpec(
        "error",
        "Tracking error [m]",
        (("error", "|p_r - p|", "#1971c2"), ("dev", "|p_r - p_d|", "#f08c00")),
        "m",
        y_floor=0.0,
    ),
    ChartSpec(
        "force",
        "Interaction force [N]",
        (
            ("f_norm", "|f|", "#212529"),
            ("f_x", "f_x", AXIS_COLORS[0]),
            ("f_y", "f_y", AXIS_COLORS[1]),
            ("f_z", "f_z", AXIS_COLORS[2]),
        ),
        "N",
    ),
    ChartSpec(
        "stiffness",
        "Stiffness K [N/m]",
        tuple((f"K_{a}", f"K_{a}", c) for a, c in zip("xyz", AXIS_COLORS, strict=True)),
        "N/m",
    ),
    ChartSpec(
        "damping",
        "Damping D [N s/m]",
        tuple((f"D_{a}", f"D_{a}", c) for a, c in zip("xyz", AXIS_COLORS, strict=True)),
        "N s/m",
    ),
    ChartSpec(
        "power",
        "Power [W]",
        (("p_in", "P_in", "#2f9e44"), ("p_out", "P_out", "#e03131")),
        "W",
    ),
)

#: Every data key the charts read (besides "t").
SERIES_KEYS: tuple[str, ...] = tuple(k for c in CHARTS for k, _, _ in c.series)


def empty_data(n: int = 2) -> dict[str, np.ndarray]:
    """Data with n zero samples (uPlot needs at least one point per series)."""
    return {"t": np.linspace(0.0, 1.0, n), **{k: np.zeros(n) for k in SERIES_KEYS}}


CURSOR_COLOR = "#ae3ec9"


def _series(chart: ChartSpec, cursor: bool) -> tuple[uplot.Series, ...]:
    out: tuple[uplot.Series, ...] = (
        {"label": "t [s]"},
        *({"label": label, "stroke": color, "width": 1.5} for _, label, color in chart.series),
    )
    if cursor:
        out = (*out, {"label": "review time", "stroke": CURSOR_COLOR, "width": 2.5})
    return out


def y_range(chart: ChartSpec, data: dict[str, np.ndarray]) -> tuple[float, float]:
    """A fixed y range holding every series of `chart` in `data`, with a 5 % margin."""
    vals = np.concatenate([np.asarray(data[k], dtype=float) for k, _, _ in chart.series])
    vals = vals[np.isfinite(vals)]
    lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
    pad = 0.05 * (hi - lo) if hi > lo else max(1e-3, 0.05 * abs(hi))
    low = lo - pad
    if chart.y_floor is not None and lo >= chart.y_floor:
        low = max(low, chart.y_floor)
    return (low, hi + pad)


def with_cursor(
    t: np.ndarray, ys: list[np.ndarray], cursor: float, y_span: tuple[float, float]
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Samples with two more rows at time `cursor` (the curves interpolated there) and the
    cursor series: NaN but at those two rows, which span `y_span`."""
    i = int(np.searchsorted(t, cursor))
    tt = np.insert(t, i, (cursor, cursor))
    out = [np.insert(y, i, np.repeat(np.interp(cursor, t, y), 2)) for y in ys]
    line = np.full(tt.shape, np.nan)
    line[i], line[i + 1] = y_span
    return tt, out, line


class TrialPlots:
    """The five charts in `container` (a tab or folder of `gui`)."""

    def __init__(self, gui: viser.GuiApi, container: Any, *, height: int = 150) -> None:
        self._gui = gui
        self._container = container
        self._height = height
        self._handles: dict[str, viser.GuiUplotHandle] = {}
        #: (x range, y range per chart) of the recorded trial shown, None: live
        self._recorded: tuple[tuple[float, float], dict[str, tuple[float, float]]] | None = None
        self._lock = threading.Lock()
        self._build(empty_data(), None, enter=False)  # built inside `container` already
        self.updates = 0

    def _build(
        self,
        data: dict[str, np.ndarray],
        recorded: tuple[tuple[float, float], dict[str, tuple[float, float]]] | None,
        *,
        enter: bool = True,
    ) -> None:
        """(Re)create the charts in place: live (automatic axes) or recorded (fixed axes and
        the cursor series)."""
        orders = {k: h.order for k, h in self._handles.items()}
        for h in self._handles.values():
            h.remove()
        self._handles = {}
        with self._container if enter else contextlib.nullcontext():
            for chart in CHARTS:
                arrays: tuple[np.ndarray, ...] = (data["t"], *(data[k] for k, _, _ in chart.series))
                if recorded is None:
                    scales: dict[str, uplot.Scale] = {
                        "x": {"time": False, "auto": True},
                        "y": {"auto": True}
                        if chart.y_floor is None
                        else {"auto": True, "range": (chart.y_floor, None)},
                    }
                else:
                    x_range, y_ranges = recorded
                    scales = {
                        "x": {"time": False, "auto": False, "range": x_range},
                        "y": {"auto": False, "range": y_ranges[chart.key]},
                    }
                    arrays = (*arrays, np.full(len(data["t"]), np.nan))
                self._handles[chart.key] = self._gui.add_uplot(
                    data=arrays,
                    series=_series(chart, cursor=recorded is not None),
                    title=chart.title,
                    scales=scales,
                    axes=({"label": "time [s]", "labelSize": 14, "size": 34}, {}),
                    legend={"show": True, "live": False},
                    cursor={"show": False},
                    height=self._height,
                    aspect=2.0,
                    order=orders.get(chart.key),
                )
        self._recorded = recorded

    @property
    def recorded(self) -> bool:
        """Whether the charts show a recorded trial."""
        return self._recorded is not None

    def update(self, data: dict[str, np.ndarray]) -> None:
        """Replace every chart's samples; `data` has "t" and every key of SERIES_KEYS (the
        live window: a recorded trial shown before gives way to it)."""
        t = np.asarray(data["t"], dtype=np.float64)
        if t.size < 2:
            return
        with self._lock:
            if self._recorded is not None:
                self._build(empty_data(), None)
            for chart in CHARTS:
                arrays = [
                    np.nan_to_num(np.asarray(data[k], dtype=np.float64)) for k, _, _ in chart.series
                ]
                self._handles[chart.key].data = (t, *arrays)
            self.updates += 1

    def show_recorded(
        self, data: dict[str, np.ndarray], cursor: float, x_range: tuple[float, float]
    ) -> None:
        """A recorded trial: all of `data` (the whole trial) on the x range `x_range` [s],
        with a cursor at trial time `cursor` [s]."""
        t = np.asarray(data["t"], dtype=np.float64)
        if t.size < 2:
            return
        if self._recorded is None or self._recorded[0] != x_range:
            self._build(data, (x_range, {c.key: y_range(c, data) for c in CHARTS}))
        assert self._recorded is not None
        y_ranges = self._recorded[1]
        for chart in CHARTS:
            ys = [np.nan_to_num(np.asarray(data[k], dtype=np.float64)) for k, _, _ in chart.series]
            tt, ys, line = with_cursor(t, ys, float(cursor), y_ranges[chart.key])
            self._handles[chart.key].data = (tt, *ys, line)
        self.updates += 1
