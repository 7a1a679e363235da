"""NASA TLX scoring against a hand-computed example, and validation of the answers."""

import pytest
from pydantic import ValidationError

from data.study.tlx import (
    INSTRUMENT_VERSION,
    PAIRS,
    SUBSCALES,
    TSV_COLUMNS,
    TlxResponse,
    score_tlx,
    tlx_weights,
    tsv_row,
)

RATINGS = {
    "mental": 70,
    "physical": 50,
    "temporal": 30,
    "performance": 25,
    "effort": 60,
    "frustration": 10,
}
# A strict preference order: physical > mental > effort > performance > temporal > frustration,
# so the tallies are physical 5, mental 4, effort 3, performance 2, temporal 1, frustration 0.
RANK = ["physical", "mental", "effort", "performance", "temporal", "frustration"]


def choices_from_rank(rank):
    return tuple(min(pair, key=rank.index) for pair in PAIRS)


def response(**kw):
    base = dict(ratings=RATINGS, choices=choices_from_rank(RANK), touched=SUBSCALES)
    base.update(kw)
    return TlxResponse(**base)


def test_fifteen_pairs_of_six_subscales():
    assert len(SUBSCALES) == 6 and len(PAIRS) == 15 and len(set(PAIRS)) == 15
    assert all(a != b for a, b in PAIRS)


def test_hand_computed_scores():
    s = score_tlx(response())
    assert s.weights == {
        "mental": 4,
        "physical": 5,
        "temporal": 1,
        "performance": 2,
        "effort": 3,
        "frustration": 0,
    }
    assert sum(s.weights.values()) == 15
    # weighted: (70*4 + 50*5 + 30*1 + 25*2 + 60*3 + 10*0) / 15 = 790 / 15
    assert s.weighted_tlx == pytest.approx(790 / 15)
    # raw: (70 + 50 + 30 + 25 + 60 + 10) / 6 = 245 / 6
    assert s.raw_tlx == pytest.approx(245 / 6)
    assert s.weighted_subscales["physical"] == pytest.approx(250 / 15)
    assert sum(s.weighted_subscales.values()) == pytest.approx(s.weighted_tlx)
    assert s.instrument_version == INSTRUMENT_VERSION


def test_equal_weights_give_raw_mean_when_ratings_equal():
    r = response(ratings=dict.fromkeys(SUBSCALES, 40))
    s = score_tlx(r)
    assert s.raw_tlx == 40 and s.weighted_tlx == pytest.approx(40)


@pytest.mark.parametrize("bad", [-5, 101, 33, 105])
def test_ratings_are_0_to_100_in_steps_of_5(bad):
    with pytest.raises(ValidationError, match="steps of 5|0-100"):
        response(ratings={**RATINGS, "effort": bad})


def test_missing_rating_and_wrong_choices_refused():
    with pytest.raises(ValidationError, match="missing ratings for frustration"):
        response(ratings={k: v for k, v in RATINGS.items() if k != "frustration"})
    with pytest.raises(ValidationError, match="15 pairwise"):
        response(choices=choices_from_rank(RANK)[:14])
    wrong = list(choices_from_rank(RANK))
    wrong[0] = "effort"  # pair 0 is (mental, physical)
    with pytest.raises(ValidationError, match=r"choices\[0\]"):
        response(choices=tuple(wrong))
    with pytest.raises(ValidationError, match="permutation"):
        response(pair_order=(0,) * 15)


def test_untouched_subscales_are_reported():
    r = response(touched=("mental", "effort"))
    assert r.untouched == ["physical", "temporal", "performance", "frustration"]
    assert response().untouched == []


def test_weights_tally():
    assert tlx_weights(choices_from_rank(list(reversed(RANK))))["frustration"] == 5


def test_tsv_row_has_every_column():
    row = tsv_row(response())
    assert list(row) == TSV_COLUMNS
    assert row["pair_mental_physical"] == "physical"
    assert row["physical_weight"] == 5
    assert row["weighted_tlx"] == pytest.approx(790 / 15)


def test_round_trips_through_json():
    r = response(pair_order=tuple(reversed(range(15))))
    again = TlxResponse.model_validate_json(r.model_dump_json())
    assert again == r
