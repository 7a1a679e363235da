"""Simulated trials give the numbers they gave when the golden series were made.

A guard for refactorings: the science must not change by accident. Regenerate the series with
``python -m tests.golden.make_golden`` only for an intended change, and say so in the commit.
"""

import pandas as pd
import pytest

from tests.golden.make_golden import STRATEGIES, golden_series, path_of


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_series_equal_the_golden_ones(strategy):
    golden = pd.read_parquet(path_of(strategy))
    now = golden_series(strategy)
    assert list(now.columns) == list(golden.columns)
    assert len(now) == len(golden)
    pd.testing.assert_series_equal(now["phase"], golden["phase"])
    numeric = golden.select_dtypes("number").columns
    # Equal to the last bit on the machine they were made on; 1e-9 leaves room for another
    # CPU's floating-point paths in MuJoCo and BLAS, far below any effect of a changed formula.
    pd.testing.assert_frame_equal(now[numeric], golden[numeric], check_exact=False, rtol=0,
                                  atol=1e-9)  # fmt: skip
