"""Statistics across subjects: every subject did every strategy (repeated measures).

For each measure (the paper's metrics per subject and strategy, and the NASA TLX scores) and
each strategy: mean, SD and n; then, on the subjects that have a value for every strategy
compared (complete cases), the Friedman test with Kendall's W when three or more strategies are
compared, the Wilcoxon signed-rank test with the rank-biserial correlation when two; and after a
Friedman test, pairwise Wilcoxon tests with the Holm correction. The tests and effect sizes are
pingouin's (which calls scipy.stats); nothing is computed by hand here.

Missing cells (a skipped TLX, a strategy whose trials were all aborted) are never dropped
silently: every subject left out of a measure's test is listed with the strategies it lacks.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import pandas as pd

#: The columns of a long table of values: one value per subject, strategy and measure.
LONG_COLUMNS = ["subject", "strategy", "measure", "value"]


@dataclass
class StudyStatistics:
    """Descriptives, tests, post-hoc comparisons and the missing cells of every measure."""

    #: per measure and strategy: mean, sd, n (subjects with a value)
    descriptives: pd.DataFrame
    #: per measure: the test, its statistic, p, the effect size, subjects tested and left out
    tests: pd.DataFrame
    #: per measure and pair of strategies (after Friedman): W, p, Holm-corrected p, r
    posthoc: pd.DataFrame
    #: one line per subject left out of a measure's test, and why
    missing: list[str] = field(default_factory=list)


def _descriptives(long: pd.DataFrame) -> pd.DataFrame:
    grouped = long.dropna(subset=["value"]).groupby(["measure", "strategy"], sort=False)["value"]
    return grouped.agg(["mean", "std", "count"]).rename(columns={"std": "sd", "count": "n"})


def _wilcoxon(a: pd.Series, b: pd.Series) -> tuple[float, float, float]:
    """W, p and the rank-biserial r of paired samples (pingouin.wilcoxon)."""
    import pingouin as pg

    if (a.to_numpy() == b.to_numpy()).all():
        return 0.0, 1.0, 0.0  # no difference at all: scipy refuses all-zero differences
    res = pg.wilcoxon(a.to_numpy(), b.to_numpy())
    return float(res["W_val"].iloc[0]), float(res["p_val"].iloc[0]), float(res["RBC"].iloc[0])


def _test_measure(
    wide: pd.DataFrame, measure: str
) -> tuple[dict[str, object], list[dict[str, object]]]:
    """The omnibus test (and post-hoc rows) of one measure; `wide` is subjects x strategies
    of complete cases."""
    import pingouin as pg

    strategies = list(wide.columns)
    row: dict[str, object] = {"measure": measure, "strategies": len(strategies)}
    posthoc: list[dict[str, object]] = []
    n = len(wide)
    row["n"] = n
    if len(strategies) < 2 or n < 2:
        row.update(test="none", statistic=None, p=None, effect="", effect_size=None)
        row["note"] = "fewer than two strategies or two complete subjects"
        return row, posthoc
    if len(strategies) == 2:
        w, p, r = _wilcoxon(wide[strategies[0]], wide[strategies[1]])
        row.update(test="Wilcoxon signed-rank", statistic=w, p=p, effect="rank-biserial r")
        row["effect_size"] = r
        return row, posthoc
    long = wide.reset_index().melt(id_vars="subject", var_name="strategy", value_name="value")
    res = pg.friedman(long, dv="value", within="strategy", subject="subject")
    row.update(
        test="Friedman",
        statistic=float(res["Q"].iloc[0]),
        p=float(res["p_unc"].iloc[0]),
        effect="Kendall's W",
        effect_size=float(res["W"].iloc[0]),
    )
    pairs = list(itertools.combinations(strategies, 2))
    raw = [_wilcoxon(wide[a], wide[b]) for a, b in pairs]
    _, corrected = pg.multicomp([p for _, p, _ in raw], method="holm")
    for (a, b), (w, p, r), pc in zip(pairs, raw, corrected, strict=True):
        posthoc.append(
            {
                "measure": measure,
                "a": a,
                "b": b,
                "W": w,
                "p": p,
                "p_holm": float(pc),
                "rank_biserial_r": r,
            }
        )
    return row, posthoc


def study_statistics(long: pd.DataFrame, strategies: list[str] | None = None) -> StudyStatistics:
    """The statistics of a long table (:data:`LONG_COLUMNS`; NaN for a missing cell) over
    `strategies` (default: every strategy in the table, in order of appearance)."""
    missing_cols = set(LONG_COLUMNS) - set(long.columns)
    if missing_cols:
        raise ValueError(f"statistics: the table lacks the columns {sorted(missing_cols)}")
    order = strategies or list(dict.fromkeys(long["strategy"]))
    long = long[long["strategy"].isin(order)]
    tests: list[dict[str, object]] = []
    posthoc: list[dict[str, object]] = []
    missing: list[str] = []
    for measure, part in long.groupby("measure", sort=False):
        wide = part.pivot_table(
            index="subject", columns="strategy", values="value", aggfunc="mean", dropna=False
        ).reindex(columns=order)
        gaps = wide[wide.isna().any(axis=1)]
        for subject, cells in gaps.iterrows():
            lacking = ", ".join(s.upper() for s in order if pd.isna(cells[s]))
            missing.append(f"{measure}: {subject} left out of the test (no value for {lacking})")
        complete = wide.dropna()
        row, pairs = _test_measure(complete, str(measure))
        row["left_out"] = len(gaps)
        tests.append(row)
        posthoc.extend(pairs)
    test_cols = ["measure", "strategies", "n", "left_out", "test", "statistic", "p", "effect"]
    tests_table = pd.DataFrame(tests)
    tests_table = tests_table[
        [*test_cols, "effect_size", *(["note"] if "note" in tests_table else [])]
    ]
    posthoc_cols = ["measure", "a", "b", "W", "p", "p_holm", "rank_biserial_r"]
    return StudyStatistics(
        descriptives=_descriptives(long),
        tests=tests_table,
        posthoc=pd.DataFrame(posthoc, columns=posthoc_cols),
        missing=missing,
    )
