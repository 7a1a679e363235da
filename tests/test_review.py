"""The review's pure parts: phase boundaries of a recorded table, the charts' cursor, and the
subject screen's words and path display."""

from __future__ import annotations

import numpy as np
import pandas as pd

from server.review import phase_boundaries
from ui.plots import CHARTS, with_cursor, y_range
from ui.subject_view import FeedbackPicture, feedback_svg, subject_title


def test_phase_boundaries_mark_settle_cycles_pauses_and_holds() -> None:
    phases = ["settle"] * 3 + ["assist"] * 3 + ["assist"] * 2 + ["resist"] * 2 + ["hold"]
    cycles = [-1] * 3 + [0] * 3 + [0] * 2 + [1] * 2 + [1]
    states = ["running"] * 6 + ["paused"] * 2 + ["running"] * 2 + ["holding"]
    ts = pd.DataFrame(
        {"t": np.arange(11) * 0.01, "phase": phases, "cycle": cycles, "trial_state": states}
    )
    got = phase_boundaries(ts)
    assert [label for _, label in got] == [
        "settle",
        "assist, cycle 1",
        "paused",
        "resist, cycle 2",
        "holding",
    ]
    assert [round(t, 2) for t, _ in got] == [0.0, 0.03, 0.06, 0.08, 0.1]


def test_the_cursor_is_a_vertical_line_at_its_time_and_the_curves_pass_through_it() -> None:
    t = np.linspace(0.0, 4.0, 9)
    y = t**2
    tt, (yy,), line = with_cursor(t, [y], 1.25, (-1.0, 17.0))
    assert np.all(np.diff(tt) >= 0)  # still sorted: two rows at the cursor's time
    (rows,) = np.nonzero(np.isfinite(line))
    assert list(tt[rows]) == [1.25, 1.25] and list(line[rows]) == [-1.0, 17.0]
    assert yy[rows[0]] == np.interp(1.25, t, y)
    assert len(tt) == len(yy) == len(line) == len(t) + 2


def test_a_recorded_chart_gets_a_fixed_range_holding_every_series() -> None:
    error = next(c for c in CHARTS if c.key == "error")
    data = {"error": np.array([0.0, 0.02, 0.05]), "dev": np.array([0.01, 0.03, 0.04])}
    lo, hi = y_range(error, data)
    assert lo == 0.0 and 0.05 < hi < 0.06  # a distance stays >= 0


def test_the_subject_reads_parts_not_strategy_blocks() -> None:
    assert subject_title("Block 2 of 4 finished") == "Part 2 of 4 done: how was it?"
    assert (
        subject_title("Block 1 of 4 finished (asked again)")
        == "Part 1 of 4 done: how was it? (asked again)"
    )
    assert "FLA" not in subject_title("After FLA: how was it?")


def test_the_path_display_puts_the_handle_where_it_is_on_the_path() -> None:
    pic = FeedbackPicture(
        path=((0.45, -0.2, 0.25), (0.45, 0.2, 0.25)),
        reference=(0.45, 0.2, 0.25),
        handle=(0.45, -0.2, 0.25),
    )
    svg = feedback_svg(pic, width=800, height=400)
    # The subject faces the robot: its +y (the reference here) on the right, the handle left.
    assert 'cx="560.0"' in svg and 'cx="240.0"' in svg  # centred, 0.4 m at 800 px/m
    assert feedback_svg(FeedbackPicture(path=((0.4, 0.0, 0.3),))) == ""
