"""The time-series CSV writer writes what pandas' own to_csv writes."""

from __future__ import annotations

import numpy as np
import pandas as pd
from hypothesis import given, settings
from hypothesis import strategies as st

from data.timeseries import write_csv

EDGES = [0.0, -0.0, 1.0, -1.0, 1e-4, 9.999e-5, 1e-5, 1e15, 1e16, 123456789012345680.0, 0.1,
         1 / 3, 5e-324, 1.7976931348623157e308, np.nan, np.inf, -np.inf]  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=40))
def test_the_text_is_the_text_of_to_csv(tmp_path_factory, values):
    column = np.array(values + EDGES, dtype=float)
    frame = pd.DataFrame({"t": column, "x": column[::-1] / 3.7, "phase": "assist"})
    path = tmp_path_factory.mktemp("csv") / "series.csv"
    write_csv(frame, path)
    assert path.read_text() == frame.to_csv(index=False)
