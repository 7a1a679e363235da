"""Live uPlot charts of a trial: tracking error, force, stiffness, damping, input/output power.

The charts are pushed whole (a window of samples) by :meth:`TrialPlots.update`, which the
console calls from a timer at 10-15 Hz, never per message: uPlot redraws cheaply, and a fixed
update rate keeps the page smooth whatever the controller's rate. The same charts show a
recorded trial in review mode.
"""

from __future__ import annotations

from dataclasses import dataclass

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


class TrialPlots:
    """The five charts in the current GUI container."""

    def __init__(self, gui: viser.GuiApi, *, height: int = 150) -> None:
        self._gui = gui
        self._handles: dict[str, viser.GuiUplotHandle] = {}
        data = empty_data()
        for chart in CHARTS:
            series: tuple[uplot.Series, ...] = (
                {"label": "t [s]"},
                *(
                    {"label": label, "stroke": color, "width": 1.5}
                    for _, label, color in chart.series
                ),
            )
            self._handles[chart.key] = gui.add_uplot(
                data=(data["t"], *(data[k] for k, _, _ in chart.series)),
                series=series,
                title=chart.title,
                scales={
                    "x": {"time": False, "auto": True},
                    "y": {"auto": True}
                    if chart.y_floor is None
                    else {"auto": True, "range": (chart.y_floor, None)},
                },
                axes=({"label": "time [s]", "labelSize": 14, "size": 34}, {}),
                legend={"show": True, "live": False},
                cursor={"show": False},
                height=height,
                aspect=2.0,
            )
        self.updates = 0

    def update(self, data: dict[str, np.ndarray]) -> None:
        """Replace every chart's samples; `data` has "t" and every key of SERIES_KEYS."""
        t = np.asarray(data["t"], dtype=np.float64)
        if t.size < 2:
            return
        for chart in CHARTS:
            arrays = [
                np.nan_to_num(np.asarray(data[k], dtype=np.float64)) for k, _, _ in chart.series
            ]
            self._handles[chart.key].data = (t, *arrays)
        self.updates += 1
