"""Live uPlot charts of a trial: tracking error, force, stiffness, damping, input/output power.

The charts are pushed whole (a window of samples) by :meth:`TrialPlots.update`, which the
console calls from a timer at 10-15 Hz, never per message: uPlot redraws cheaply, and a fixed
update rate keeps the page smooth whatever the controller's rate. Live, the x axis is time
relative to now on a fixed range (the last LIVE_WINDOW_S seconds): viser's page keeps a live
chart's x window relative to where the data was when it last moved (to keep a user's zoom), a
state that can be left pointing beside the data (the charts then show axes and no curve until
rebuilt); a fixed range skips that logic, so the curves are in view whenever samples arrive, and
a stream that stops slides out to the left while a "no data for N s" mark shows. The same charts
show a recorded trial in review mode (:meth:`TrialPlots.show_recorded`): the whole trial on fixed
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
    #: The least y span the axis shows while the data lie within it (uPlot's soft limits; the
    #: axis grows past them with the data): without it, a nearly constant small value gets an
    #: axis whose ticks are all labelled alike ("0.001, 0.001", "-0, -0, -0").
    y_soft: tuple[float, float] = (0.0, 1.0)


CHARTS: tuple[ChartSpec, ...] = (
    ChartSpec(
        "error",
        "Tracking error [m]",
        (("error", "|p_r - p|", "#1971c2"), ("dev", "|p_r - p_d|", "#f08c00")),
        "m",
        y_soft=(0.0, 0.01),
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
        y_soft=(-2.0, 2.0),
    ),
    ChartSpec(
        "stiffness",
        "Stiffness K [N/m]",
        tuple((f"K_{a}", f"K_{a}", c) for a, c in zip("xyz", AXIS_COLORS, strict=True)),
        "N/m",
        y_soft=(0.0, 50.0),
    ),
    ChartSpec(
        "damping",
        "Damping D [N s/m]",
        tuple((f"D_{a}", f"D_{a}", c) for a, c in zip("xyz", AXIS_COLORS, strict=True)),
        "N s/m",
        y_soft=(0.0, 50.0),
    ),
    ChartSpec(
        "power",
        "Power [W]",
        (("p_in", "P_in", "#2f9e44"), ("p_out", "P_out", "#e03131")),
        "W",
        y_soft=(-0.1, 0.1),
    ),
)

#: Every data key the charts read (besides "t").
SERIES_KEYS: tuple[str, ...] = tuple(k for c in CHARTS for k, _, _ in c.series)


def empty_data(n: int = 2) -> dict[str, np.ndarray]:
    """Data with n zero samples (uPlot needs at least one point per series)."""
    return {"t": np.linspace(0.0, 1.0, n), **{k: np.zeros(n) for k in SERIES_KEYS}}


CURSOR_COLOR = "#ae3ec9"

#: The live charts' x range: the last LIVE_WINDOW_S seconds, 0 being now [s].
LIVE_WINDOW_S = 10.0
#: A live stream silent this long while a trial runs gets the "no data" mark [s].
SILENT_AFTER_S = 1.0


PAUSE_COLOR = "rgba(134, 142, 150, 0.6)"


def _series(chart: ChartSpec, cursor: bool, paused: bool = False) -> tuple[uplot.Series, ...]:
    out: tuple[uplot.Series, ...] = (
        {"label": "t [s]"},
        *({"label": label, "stroke": color, "width": 1.5} for _, label, color in chart.series),
    )
    if paused:  # a thick grey band along the top of the chart over each pause
        out = (*out, {"label": "paused", "stroke": PAUSE_COLOR, "width": 10})
    if cursor:
        out = (*out, {"label": "review time", "stroke": CURSOR_COLOR, "width": 2.5})
    return out


def _soft_range(soft: tuple[float, float]) -> Any:
    """uPlot's range config with soft limits: the axis spans at least `soft` while the data
    lie within it (mode 2), with a 10 % pad."""
    lo, hi = soft
    return {
        "min": {"pad": 0.1, "soft": lo, "mode": 2},
        "max": {"pad": 0.1, "soft": hi, "mode": 2},
    }


def y_range(chart: ChartSpec, data: dict[str, np.ndarray]) -> tuple[float, float]:
    """A fixed y range holding every series of `chart` in `data`, with a 5 % margin."""
    vals = np.concatenate([np.asarray(data[k], dtype=float) for k, _, _ in chart.series])
    vals = vals[np.isfinite(vals)]
    lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
    pad = 0.05 * (hi - lo) if hi > lo else max(1e-3, 0.05 * abs(hi))
    low = lo - pad
    if lo >= chart.y_soft[0]:
        low = max(low, chart.y_soft[0])
    return (min(low, chart.y_soft[0]), max(hi + pad, chart.y_soft[1]))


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
        self._paused_series = False  # whether the recorded charts carry the "paused" band
        self._lock = threading.Lock()
        #: The "no data for N s" mark, above the charts (hidden while samples arrive).
        self.silence = gui.add_html("")
        self._silence_text = ""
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
                        "x": {"time": False, "auto": False, "range": (-LIVE_WINDOW_S, 0.0)},
                        "y": {"auto": True, "range": _soft_range(chart.y_soft)},
                    }
                else:
                    x_range, y_ranges = recorded
                    scales = {
                        "x": {"time": False, "auto": False, "range": x_range},
                        "y": {"auto": False, "range": y_ranges[chart.key]},
                    }
                    if "paused" in data:
                        arrays = (*arrays, np.full(len(data["t"]), np.nan))
                    arrays = (*arrays, np.full(len(data["t"]), np.nan))
                x_label = "time [s]" if recorded is not None else "time before now [s]"
                paused = recorded is not None and "paused" in data
                self._handles[chart.key] = self._gui.add_uplot(
                    data=arrays,
                    series=_series(chart, cursor=recorded is not None, paused=paused),
                    title=chart.title,
                    scales=scales,
                    axes=({"label": x_label, "labelSize": 14, "size": 34}, {}),
                    legend={"show": True, "live": False},
                    cursor={"show": False},
                    height=self._height,
                    aspect=2.0,
                    order=orders.get(chart.key),
                )
        self._recorded = recorded
        self._paused_series = recorded is not None and "paused" in data

    @property
    def recorded(self) -> bool:
        """Whether the charts show a recorded trial."""
        return self._recorded is not None

    def update(
        self, data: dict[str, np.ndarray], now: float, silent_for: float | None = None
    ) -> None:
        """Replace every chart's samples; `data` has "t" and every key of SERIES_KEYS (the
        live window: a recorded trial shown before gives way to it), drawn at t - `now` [s].
        `silent_for`: seconds since the latest sample (None: none yet), marked on the charts
        from SILENT_AFTER_S on."""
        self.mark_silence(silent_for)
        t = np.asarray(data["t"], dtype=np.float64) - now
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

    def mark_silence(self, silent_for: float | None) -> None:
        """Show "no data for N s" above the charts from SILENT_AFTER_S of silence on."""
        text = ""
        if silent_for is not None and silent_for >= SILENT_AFTER_S:
            text = (
                '<div data-testid="charts-silent" style="color:#fff;background:#c92a2a;'
                'padding:2px 8px;border-radius:4px;font-weight:600">'
                + f"no data for {silent_for:.0f} s: the charts below are not live</div>"
            )
        if text != self._silence_text:
            self._silence_text = text
            self.silence.content = text

    def show_recorded(
        self, data: dict[str, np.ndarray], cursor: float, x_range: tuple[float, float]
    ) -> None:
        """A recorded trial: all of `data` (the whole trial) on the x range `x_range` [s],
        with a cursor at trial time `cursor` [s]; `data["paused"]` (optional, bools): the rows
        in a pause, drawn as a grey band along the top of every chart."""
        t = np.asarray(data["t"], dtype=np.float64)
        if t.size < 2:
            return
        paused = data.get("paused")
        if (
            self._recorded is None
            or self._recorded[0] != x_range
            or self._paused_series != (paused is not None)
        ):
            self._build(data, (x_range, {c.key: y_range(c, data) for c in CHARTS}))
        assert self._recorded is not None
        y_ranges = self._recorded[1]
        for chart in CHARTS:
            ys = [np.nan_to_num(np.asarray(data[k], dtype=np.float64)) for k, _, _ in chart.series]
            if paused is not None:
                lo, hi = y_ranges[chart.key]
                ys.append(np.where(paused, hi - 0.03 * (hi - lo), np.nan))
            tt, ys, line = with_cursor(t, ys, float(cursor), y_ranges[chart.key])
            self._handles[chart.key].data = (tt, *ys, line)
        self.updates += 1
