"""The study ledger: run numbering, resume, status, questionnaires, threads, Latin squares."""

import itertools
import threading
from collections import Counter

import pytest

from data.ledger import Ledger, LedgerError, latin_square_order
from data.tlx import PAIRS, SUBSCALES, TlxResponse

STRATS = ["fla", "fha", "fva", "mpva"]


@pytest.fixture
def ledger(tmp_path):
    with Ledger(tmp_path / "phri-data") as led:
        yield led


def test_runs_are_numbered_and_never_reused(ledger):
    planned = ledger.plan_session("sub-01", "ses-01", "line", STRATS)
    assert [t.order_index for t in planned] == [0, 1, 2, 3]
    assert all(t.status == "planned" and t.run is None for t in planned)

    t1 = ledger.start_trial(ledger.next_pending_trial("sub-01", "ses-01").trial_id)
    assert t1.run == 1 and t1.status == "running"
    assert t1.mcap_path == f"sub-01/ses-01/sub-01_ses-01_task-line_acq-{t1.strategy}_run-01.mcap"
    assert ledger.mcap_file(t1).parent.is_dir()
    ledger.finish_trial(t1.trial_id, "complete", message_count=10)

    t2 = ledger.start_trial(ledger.next_pending_trial("sub-01", "ses-01").trial_id)
    assert t2.run == 2 and t2.order_index == 1
    ledger.finish_trial(t2.trial_id, "aborted", note="subject let go")

    # The aborted slot is planned again and its rerun gets the next run number.
    rerun = ledger.next_pending_trial("sub-01", "ses-01")
    assert rerun.order_index == 1 and rerun.trial_id != t2.trial_id
    assert rerun.strategy == t2.strategy and "rerun of run 2" in rerun.note
    assert ledger.next_pending_trial("sub-01", "ses-01").trial_id == rerun.trial_id  # idempotent
    t3 = ledger.start_trial(rerun.trial_id)
    assert t3.run == 3 and t3.mcap_path != t2.mcap_path
    assert ledger.trial(t2.trial_id).status == "aborted"  # the old attempt stays as it was


def test_run_number_skips_files_already_on_disk(ledger):
    t = ledger.add_trial("sub-02", "ses-01", "line", "fla")
    stray = ledger.data_dir / "sub-02/ses-01/sub-02_ses-01_task-line_acq-fla_run-01.mcap"
    stray.parent.mkdir(parents=True)
    stray.write_bytes(b"someone else's file")
    started = ledger.start_trial(t.trial_id)
    assert started.run == 2
    assert stray.read_bytes() == b"someone else's file"


def test_status_transitions_are_checked(ledger):
    t = ledger.add_trial("sub-01", "ses-01", "line", "mpva")
    with pytest.raises(LedgerError, match="not running"):
        ledger.finish_trial(t.trial_id, "complete")
    with pytest.raises(LedgerError, match="only a running trial"):
        ledger.mark_interrupted(t.trial_id, 0, 0.0)
    ledger.start_trial(t.trial_id)
    with pytest.raises(LedgerError, match="not planned"):
        ledger.start_trial(t.trial_id)
    with pytest.raises(LedgerError, match="complete or aborted"):
        ledger.finish_trial(t.trial_id, "interrupted")  # type: ignore[arg-type]
    done = ledger.mark_interrupted(t.trial_id, 1234, 12.5, note="recovered")
    assert (done.status, done.message_count, done.kept_seconds) == ("interrupted", 1234, 12.5)
    with pytest.raises(LedgerError, match="unknown trial"):
        ledger.trial(999)


def test_resume_after_restart(tmp_path):
    data = tmp_path / "d"
    with Ledger(data) as led:
        led.plan_session("sub-03", "ses-01", "line", STRATS)
        for _ in range(2):
            t = led.start_trial(led.next_pending_trial("sub-03", "ses-01").trial_id)
            led.finish_trial(t.trial_id, "complete")
        crashed = led.start_trial(led.next_pending_trial("sub-03", "ses-01").trial_id)
    # The console crashed during the third trial; a new process opens the same folder.
    with Ledger(data) as led:
        assert led.next_pending_trial("sub-03", "ses-01").trial_id == crashed.trial_id
        led.mark_interrupted(crashed.trial_id, 500, 5.0)
        nxt = led.next_pending_trial("sub-03", "ses-01")
        assert nxt.order_index == 2 and nxt.status == "planned"
        assert led.start_trial(nxt.trial_id).run == 4
        led.finish_trial(nxt.trial_id, "complete")
        last = led.start_trial(led.next_pending_trial("sub-03", "ses-01").trial_id)
        led.finish_trial(last.trial_id, "complete")
        assert led.next_pending_trial("sub-03", "ses-01") is None
        statuses = Counter(t.status for t in led.trials(subject_id="sub-03"))
        assert statuses == {"complete": 4, "interrupted": 1}


def test_plan_uses_the_subjects_latin_square_row(ledger):
    for i in range(4):
        plan = ledger.plan_session(f"sub-{i + 1:02d}", "ses-01", "line", STRATS)
        assert [t.strategy for t in plan] == latin_square_order(STRATS, i)
    with pytest.raises(LedgerError, match="already has a plan"):
        ledger.plan_session("sub-01", "ses-01", "line", STRATS)
    assert ledger.subjects() == ["sub-01", "sub-02", "sub-03", "sub-04"]


def test_unsafe_ids_are_refused(ledger):
    for bad in ("sub-../x", "john", "sub-john", "sub-19850312"):
        with pytest.raises(LedgerError):
            ledger.add_subject(bad)
    with pytest.raises(LedgerError):
        ledger.add_session("sub-01", "ses-../../etc")
    assert ledger.subjects() == []


def test_questionnaires_store_raw_answers_and_scores(ledger):
    t = ledger.add_trial("sub-01", "ses-01", "line", "fva")
    resp = TlxResponse(
        ratings=dict.fromkeys(SUBSCALES, 50),
        choices=tuple(p[0] for p in PAIRS),
        touched=SUBSCALES,
    )
    scores = ledger.record_tlx("sub-01", "ses-01", resp, trial_id=t.trial_id)
    assert scores.weighted_tlx == pytest.approx(50)
    (q,) = ledger.questionnaires("sub-01", "nasa-tlx")
    assert q["trial_id"] == t.trial_id
    assert TlxResponse.model_validate(q["answers"]) == resp
    assert q["scores"]["weights"]["mental"] == 5


def test_concurrent_starts_get_distinct_runs(ledger):
    trials = [ledger.add_trial("sub-05", "ses-01", "line", "fla") for _ in range(16)]
    runs, errors = [], []

    def start(tid):
        try:
            runs.append(ledger.start_trial(tid).run)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=start, args=(t.trial_id,)) for t in trials]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert sorted(runs) == list(range(1, 17))


def _carryover(rows):
    return Counter((a, b) for row in rows for a, b in itertools.pairwise(row))


@pytest.mark.parametrize("n", [2, 4, 6])
def test_williams_square_even_is_balanced(n):
    items = [f"s{i}" for i in range(n)]
    rows = [latin_square_order(items, i) for i in range(n)]
    for pos in range(n):
        assert sorted(r[pos] for r in rows) == sorted(items)  # each once per position
    co = _carryover(rows)
    assert len(co) == n * (n - 1) and set(co.values()) == {1}  # each ordered pair once
    assert latin_square_order(items, n) == rows[0]  # subjects cycle through the rows


@pytest.mark.parametrize("n", [3, 5])
def test_williams_square_odd_uses_mirrored_rows(n):
    items = [f"s{i}" for i in range(n)]
    rows = [latin_square_order(items, i) for i in range(2 * n)]
    co = _carryover(rows)
    assert len(co) == n * (n - 1) and set(co.values()) == {2}
    for pos in range(n):
        assert Counter(r[pos] for r in rows) == dict.fromkeys(items, 2)


def test_latin_square_refuses_bad_input():
    with pytest.raises(ValueError):
        latin_square_order([], 0)
    with pytest.raises(ValueError):
        latin_square_order(["a", "a"], 0)
    with pytest.raises(ValueError):
        latin_square_order(["a", "b"], -1)


def test_not_a_database_is_a_clear_error(tmp_path):
    (tmp_path / "ledger.sqlite3").write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(LedgerError, match="not a usable ledger"):
        Ledger(tmp_path)


def test_runs_continue_across_sessions(ledger):
    a = ledger.start_trial(ledger.add_trial("sub-01", "ses-01", "line", "fla").trial_id)
    b = ledger.start_trial(ledger.add_trial("sub-01", "ses-02", "line", "fla").trial_id)
    c = ledger.start_trial(ledger.add_trial("sub-02", "ses-01", "line", "fla").trial_id)
    assert (a.run, b.run, c.run) == (1, 2, 1)
    assert ledger.sessions("sub-01") == ["ses-01", "ses-02"]


def test_trial_by_path_accepts_every_spelling(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Ledger("phri-data") as led:
        t = led.start_trial(led.add_trial("sub-01", "ses-01", "line", "fla").trial_id)
        f = led.mcap_file(t)  # relative to the working directory: phri-data/sub-01/...
        assert not f.is_absolute()
        for spelling in (f, f.resolve(), t.mcap_path, str(f)):
            assert led.trial_by_path(spelling).trial_id == t.trial_id
        assert led.trial_by_path(tmp_path / "elsewhere.mcap") is None
