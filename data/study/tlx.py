"""NASA Task Load Index (Hart & Staveland 1988): the stored answers and their scores.

Six subscales, each rated 0-100 in steps of 5 (21 marks). Performance runs from "Perfect" (0) to
"Failure" (100), so on every subscale a higher rating means a higher load. The weights come from
the 15 pairwise comparisons of the subscales: each subscale's weight is how often it was chosen
as the greater contributor to workload (0-5); the weights sum to 15.

Scores: Raw TLX (RTLX) is the plain mean of the six ratings; the weighted TLX is
``sum(rating * weight) / 15``. Both are 0-100.

What is stored is the raw material, not only the scores: the six ratings, which subscales the
subject actually touched (a slider has no "unanswered" state), the 15 choices (one per pair, in
the canonical order of :data:`PAIRS`), the order in which the pairs were shown, and the
instrument version.
"""

from __future__ import annotations

import itertools
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

#: A subscale key.
Subscale = Literal["mental", "physical", "temporal", "performance", "effort", "frustration"]

#: Subscale keys, in the order of the original instrument.
SUBSCALES: tuple[Subscale, ...] = (
    "mental",
    "physical",
    "temporal",
    "performance",
    "effort",
    "frustration",
)

#: Display titles and the anchors of each rating scale (low end, high end).
TITLES: dict[str, str] = {
    "mental": "Mental Demand",
    "physical": "Physical Demand",
    "temporal": "Temporal Demand",
    "performance": "Performance",
    "effort": "Effort",
    "frustration": "Frustration",
}
ANCHORS: dict[str, tuple[str, str]] = {
    "mental": ("Very Low", "Very High"),
    "physical": ("Very Low", "Very High"),
    "temporal": ("Very Low", "Very High"),
    "performance": ("Perfect", "Failure"),
    "effort": ("Very Low", "Very High"),
    "frustration": ("Very Low", "Very High"),
}

#: The 15 pairs, in canonical order; ``choices[i]`` answers ``PAIRS[i]``.
PAIRS: tuple[tuple[str, str], ...] = tuple(itertools.combinations(SUBSCALES, 2))

#: Version tag stored with every answer: the instrument and this scoring's revision.
INSTRUMENT_VERSION = "nasa-tlx/hart-staveland-1988/weighted/v1"

RATING_STEP = 5


def pair_column(pair: tuple[str, str]) -> str:
    """Column name of one pairwise choice, e.g. ``pair_mental_physical``."""
    return f"pair_{pair[0]}_{pair[1]}"


class TlxResponse(BaseModel):
    """One subject's NASA TLX answers after one trial (ratings 0-100 step 5, 15 choices)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ratings: dict[Subscale, int] = Field(description="subscale -> rating 0-100, step 5")
    choices: tuple[Subscale, ...] = Field(
        description="for each pair of PAIRS (canonical order), the subscale chosen as the greater "
        "source of workload"
    )
    touched: tuple[Subscale, ...] = Field(
        (), description="subscales whose slider the subject moved or confirmed"
    )
    pair_order: tuple[int, ...] | None = Field(
        None, description="indices into PAIRS in the order they were shown"
    )
    instrument_version: str = INSTRUMENT_VERSION

    @field_validator("ratings")
    @classmethod
    def _ratings(cls, v: dict[str, int]) -> dict[str, int]:
        missing = [s for s in SUBSCALES if s not in v]
        if missing:
            raise ValueError(f"missing ratings for {', '.join(missing)}")
        for s, r in v.items():
            if isinstance(r, bool) or not 0 <= r <= 100 or r % RATING_STEP:
                raise ValueError(f"rating of {s} must be 0-100 in steps of {RATING_STEP}, got {r}")
        return {s: v[s] for s in SUBSCALES}

    @model_validator(mode="after")
    def _choices(self) -> TlxResponse:
        if len(self.choices) != len(PAIRS):
            raise ValueError(
                f"choices: need {len(PAIRS)} pairwise choices, got {len(self.choices)}"
            )
        for i, (pair, choice) in enumerate(zip(PAIRS, self.choices, strict=True)):
            if choice not in pair:
                raise ValueError(f"choices[{i}]: {choice!r} is not one of the pair {pair}")
        if self.pair_order is not None and sorted(self.pair_order) != list(range(len(PAIRS))):
            raise ValueError("pair_order must be a permutation of 0..14")
        return self

    @property
    def untouched(self) -> list[str]:
        """Subscales the subject never moved: a form should refuse to submit while any remain."""
        return [s for s in SUBSCALES if s not in self.touched]


class TlxScores(BaseModel):
    """Scores of one response: weights (tallies 0-5, sum 15), raw and weighted TLX (0-100)."""

    model_config = ConfigDict(frozen=True)

    weights: dict[str, int]
    raw_tlx: float
    weighted_tlx: float
    weighted_subscales: dict[str, float] = Field(
        description="rating * weight / 15 per subscale (their sum is the weighted TLX)"
    )
    instrument_version: str = INSTRUMENT_VERSION


def tlx_weights(choices: tuple[str, ...] | list[str]) -> dict[str, int]:
    """Tally of each subscale over the 15 choices (0-5 each, summing to 15)."""
    weights: dict[str, int] = dict.fromkeys(SUBSCALES, 0)
    for c in choices:
        weights[c] += 1
    return weights


def score_tlx(response: TlxResponse) -> TlxScores:
    """Raw TLX (mean rating) and weighted TLX (sum rating * weight / 15) of a response."""
    w = tlx_weights(response.choices)
    contrib: dict[str, float] = {s: response.ratings[s] * w[s] / len(PAIRS) for s in SUBSCALES}
    return TlxScores(
        weights=w,
        raw_tlx=sum(response.ratings.values()) / len(SUBSCALES),
        weighted_tlx=sum(contrib.values()),
        weighted_subscales=contrib,
        instrument_version=response.instrument_version,
    )


#: Column order of ``phenotype/nasatlx.tsv`` after the identifying columns.
TSV_COLUMNS: list[str] = (
    [f"{s}_rating" for s in SUBSCALES]
    + [pair_column(p) for p in PAIRS]
    + [f"{s}_weight" for s in SUBSCALES]
    + ["raw_tlx", "weighted_tlx", "instrument_version"]
)

#: Description of every column of ``phenotype/nasatlx.tsv`` (its JSON sidecar).
TSV_DESCRIPTIONS: dict[str, str] = {
    **{
        f"{s}_rating": f"{TITLES[s]} rating, 0 ({ANCHORS[s][0]}) to 100 ({ANCHORS[s][1]}), step 5"
        for s in SUBSCALES
    },
    **{
        pair_column(p): f"subscale chosen as the greater source of workload between "
        f"{TITLES[p[0]]} and {TITLES[p[1]]}"
        for p in PAIRS
    },
    **{f"{s}_weight": f"{TITLES[s]} weight: times chosen in the 15 pairs (0-5)" for s in SUBSCALES},
    "raw_tlx": "Raw TLX: mean of the six ratings (0-100)",
    "weighted_tlx": "weighted TLX: sum(rating * weight) / 15 (0-100)",
    "instrument_version": "instrument and scoring version",
}


def tsv_row(response: TlxResponse) -> dict[str, object]:
    """The ratings, choices, weights and scores of a response as one flat row (TSV_COLUMNS)."""
    scores = score_tlx(response)
    row: dict[str, object] = {f"{s}_rating": response.ratings[s] for s in SUBSCALES}
    row.update({pair_column(p): c for p, c in zip(PAIRS, response.choices, strict=True)})
    row.update({f"{s}_weight": scores.weights[s] for s in SUBSCALES})
    row.update(
        raw_tlx=scores.raw_tlx,
        weighted_tlx=scores.weighted_tlx,
        instrument_version=response.instrument_version,
    )
    return row
