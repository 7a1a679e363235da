"""Safe pseudonyms: what passes, what is refused, and the file names built from them."""

import pytest

from data.study.ids import (
    UnsafeIdError,
    entity_label,
    run_entity,
    trial_stem,
    validate_run,
    validate_session_id,
    validate_subject_id,
)


@pytest.mark.parametrize("sid", ["sub-01", "sub-A7", "sub-P003", "sub-ctl12", "sub-9", "sub-99999"])
def test_pseudonyms_pass(sid):
    assert validate_subject_id(sid) == sid


@pytest.mark.parametrize(
    "sid",
    [
        "sub-../etc",  # path traversal
        "sub-01/../02",
        "sub-01\\x",
        "../sub-01",
        "sub-a b1",  # space
        "sub-01 ",
        "sub-john",  # letters only: a name
        "sub-Anna1",  # a name with a number
        "sub-19850312",  # date of birth
        "sub-120385",
        "sub-j.doe@example.org",  # e-mail
        "sub-",  # empty label
        "SUB-01",  # prefix is lower case
        "01",  # no prefix
        "sub-01\n",
        "sub-0\x001",
        "sub-é1",  # non-ASCII
        "sub-0123456789ABC",  # too long
    ],
)
def test_unsafe_subject_ids_refused(sid):
    with pytest.raises(UnsafeIdError):
        validate_subject_id(sid)


def test_refusal_names_the_rule():
    with pytest.raises(UnsafeIdError, match="digit"):
        validate_subject_id("sub-john")
    with pytest.raises(UnsafeIdError, match="date of birth"):
        validate_subject_id("sub-19850312")
    with pytest.raises(UnsafeIdError, match="path separators"):
        validate_subject_id("sub-../x")
    with pytest.raises(UnsafeIdError, match="string"):
        validate_subject_id(1)  # type: ignore[arg-type]


@pytest.mark.parametrize("ses", ["ses-01", "ses-pre", "ses-baseline", "ses-2"])
def test_sessions_pass(ses):
    assert validate_session_id(ses) == ses


@pytest.mark.parametrize("ses", ["ses-../1", "ses-a b", "ses-20240101", "session-01", "ses-"])
def test_unsafe_sessions_refused(ses):
    with pytest.raises(UnsafeIdError):
        validate_session_id(ses)


def test_runs_and_labels():
    assert run_entity(3) == "run-03"
    assert run_entity(120) == "run-120"
    for bad in (0, -1, 1000, 1.0, True, "3"):
        with pytest.raises(UnsafeIdError):
            validate_run(bad)  # type: ignore[arg-type]
    assert entity_label("line_y") == "liney"
    with pytest.raises(UnsafeIdError):
        entity_label("../..")


def test_trial_stem_is_bids_like_and_checked():
    assert (
        trial_stem("sub-01", "ses-01", "straight_line", "mpva", 3)
        == "sub-01_ses-01_task-straightline_acq-mpva_run-03"
    )
    with pytest.raises(UnsafeIdError):
        trial_stem("sub-../../x", "ses-01", "line", "mpva", 1)
    with pytest.raises(UnsafeIdError):
        trial_stem("sub-01", "ses-01", "line", "mpva", 0)
