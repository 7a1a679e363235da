"""Simulated trials give the numbers they gave when the golden series were made.

A guard for refactorings: the science must not change by accident. Regenerate the series with
``python -m tests.golden.make_golden`` only for an intended change, and say so in the commit.
"""

import pandas as pd
import pytest

from tests.golden.make_golden import CASES, golden_series, path_of

#: A column may differ from its golden series by ABS_TOL plus PEAK_TOL times its largest value.
ABS_TOL = 1e-9
PEAK_TOL = 1e-7


@pytest.mark.parametrize(("protocol", "strategy"), CASES, ids=[f"{p.name}-{s}" for p, s in CASES])
def test_series_equal_the_golden_ones(protocol, strategy):
    golden = pd.read_parquet(path_of(protocol, strategy))
    now = golden_series(protocol, strategy)
    assert list(now.columns) == list(golden.columns)
    assert len(now) == len(golden)
    pd.testing.assert_series_equal(now["phase"], golden["phase"])
    numeric = golden.select_dtypes("number").columns
    assert now[numeric].isna().equals(golden[numeric].isna())
    # A difference in the last bit of one operation (Pinocchio's SO(3) log in the CLIK where the
    # golden series had scipy's quaternion route, a Cholesky solve of the damped pseudo-inverse's
    # action on one vector where they had numpy's inverse, another CPU's paths in MuJoCo and
    # BLAS) is carried along by the closed loop: it stays near 1e-11 of each column's peak for
    # FLA, FHA and FVA, and MPVA's interior-point solve (Clarabel stops at 1e-6 on order-one
    # variables) carries it to about 1e-8 of the peak. 1e-7 of the peak is ten times that, and
    # ten thousand times below the 0.1 % a changed formula or weight moves a column by.
    peak = golden[numeric].abs().max()
    off = (now[numeric] - golden[numeric]).abs().max()
    allowed = ABS_TOL + PEAK_TOL * peak
    worse = off[off > allowed]
    assert worse.empty, "off the golden series: " + ", ".join(
        f"{c} by {off[c]:.3g} (allowed {allowed[c]:.3g})" for c in worse.index
    )
