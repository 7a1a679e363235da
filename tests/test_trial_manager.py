"""The console's trial state machine against a real `phri controller` process on loopback:
plan, run, TLX, abort and rerun, resume after a restart, controller lost mid-trial, the
console killed (or shut down) while the subject answers the TLX, and skipped TLXs (recorded in
the ledger, never asked again after restarts)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
import uuid
import zipfile
from pathlib import Path

import pytest

from data.analysis.recorded import load_trials
from data.config import SubjectSet, load_model
from data.study.export import export_subject
from data.study.ledger import Ledger
from data.study.questionnaires import TLX_INSTRUMENT
from data.study.tlx import PAIRS, SUBSCALES, TlxResponse
from data.study.tlx_table import read_tsv
from data.trialfiles.file_state import check_file
from data.trialfiles.reader import read_trial
from data.trialfiles.recovery import recover_data_dir
from data.wire.keys import Keys, ZenohSettings
from data.wire.session import open_session
from server.controller_client import ControllerClient, ControllerListener
from server.protocol_library import ProtocolLibrary
from server.trial_manager import TrialManager
from server.trial_state import LATE_SKIP_NOTE, ManagerError
from tests.console_support import (
    free_port,
    start_controller,
    stop_process,
    wait_until,
    write_short_protocol,
)
from ui.actions import (
    AbortTrial,
    AskQuestionnaireAgain,
    CreateSubject,
    OpenSession,
    PauseTrial,
    PlanSession,
    ResumeTrial,
    SelectSubject,
    SkipQuestionnaire,
    StartTrial,
)

ROOT = Path(__file__).resolve().parents[1]
SUBJECTS = ROOT / "protocols" / "subjects" / "virtual_subjects.yaml"

pytestmark = pytest.mark.slow


class Console:
    """A manager wired to a real controller client, as server.app wires them."""

    def __init__(self, data_dir: Path, port: int, rig: str) -> None:
        self.ledger = Ledger(data_dir)
        self.session = open_session(ZenohSettings.for_role("console", port))
        self.client = ControllerClient(
            self.session, Keys(rig), heartbeat_settings=ZenohSettings.for_role("console", port)
        )
        self.manager = TrialManager(
            self.ledger,
            self.client,
            ProtocolLibrary(data_dir),
            load_model(SubjectSet, SUBJECTS),
            rig=rig,
        )
        self.client.listener = ControllerListener(
            on_frame=self.manager.on_frame,
            on_event=self.manager.on_event,
            on_presence=self.manager.on_presence,
        )
        self.manager.start()
        self.client.start()
        wait_until(lambda: self.client.present, 20)

    def state(self) -> str:
        return self.manager.snapshot().state

    def close(self) -> None:
        self.manager.close()
        self.client.close()
        self.session.close()
        self.ledger.close()


def tlx() -> TlxResponse:
    return TlxResponse(
        ratings=dict.fromkeys(SUBSCALES, 35),
        choices=tuple(p[0] for p in PAIRS),
        touched=SUBSCALES,
        pair_order=tuple(range(15)),
    )


@pytest.fixture
def rig(tmp_path):
    port = free_port()
    name = f"tm{uuid.uuid4().hex[:8]}"
    proc = start_controller(port, name, tmp_path / "controller.log")
    write_short_protocol(tmp_path / "data", period=2.0, settle=0.5)
    yield tmp_path / "data", port, name, proc
    stop_process(proc)


def test_session_trials_tlx_abort_resume(rig) -> None:
    data_dir, port, name, proc = rig
    con = Console(data_dir, port, name)
    m = con.manager
    try:
        with pytest.raises(ManagerError, match="open or plan a session"):
            m.do(StartTrial())
        with pytest.raises(ManagerError, match="not of the form"):
            m.do(CreateSubject("John Smith"))
        assert "created" in m.do(CreateSubject("sub-01"))
        m.do(CreateSubject("sub-02"))
        msg = m.do(PlanSession("sub-02", "ses-01", "short_line", ("fla", "fha", "fva"), 1))
        snap = m.snapshot()
        # sub-02 is subject index 1: row 1 of the odd-n balanced Latin square (n = 3).
        assert [t.strategy for t in snap.plan] == ["fha", "fva", "fla"], msg
        assert snap.state == "ready" and snap.current is not None

        # Trial 1 runs to its end; the block ends (next strategy differs): TLX pending.
        m.do(StartTrial())
        assert con.state() == "running"
        wait_until(lambda: m.snapshot().progress.t > 0.5, 20)
        wait_until(lambda: con.state() == "between", 30)
        snap = m.snapshot()
        assert snap.last is not None and snap.last.status == "complete", snap.message
        assert snap.questionnaire and snap.questionnaire_trial == snap.last.trial_id
        with pytest.raises(ManagerError, match="questionnaire is pending"):
            m.do(StartTrial())
        assert m.submit_tlx(tlx()) is None
        first = con.ledger.trial(snap.last.trial_id)
        stored = con.ledger.questionnaires("sub-02")
        assert len(stored) == 1 and stored[0]["trial_id"] == first.trial_id
        assert stored[0]["scores"]["raw_tlx"] == pytest.approx(35.0)

        td = read_trial(con.ledger.mcap_file(first))
        assert td.trial["strategy"] == "fha" and td.trial["run"] == 1
        assert len(td.timeseries) > 150  # 2.5 s at 100 Hz
        assert set(td.timeseries["trial_state"]) <= {"running", "paused", "holding"}
        assert td.attachments["robot/model.mjcf.xml"][1].lstrip().startswith(b"<mujoco")
        # The arm the trial ran on: its name, where protocols were placed, its description.
        assert td.trial["robot"] == "jaco2" and td.trial["home_point"] == [0.45, 0.0, 0.25]
        description = json.loads(td.attachments["robot/description.json"][1])
        assert description["name"] == "jaco2" and description["model"]["source"] == "project"
        types = set(td.events["trial_type"])
        assert {"console_questionnaire", "console_command", "phase", "trial"} <= types, types

        # Trial 2: pause (the trial clock stops), resume, then abort mid-run; it is
        # re-planned with the next run number.
        m.do(StartTrial())
        wait_until(lambda: m.snapshot().progress.t > 0.3, 20)
        m.do(PauseTrial())
        assert con.state() == "paused"
        wait_until(lambda: m.snapshot().progress.phase == "paused", 5)
        t_paused = m.snapshot().progress.t
        time.sleep(0.5)
        assert m.snapshot().progress.t == pytest.approx(t_paused, abs=0.02)
        with pytest.raises(ManagerError, match="no running trial to pause"):
            m.do(PauseTrial())
        m.do(ResumeTrial())
        wait_until(lambda: m.snapshot().progress.t > t_paused + 0.2, 10)
        m.do(AbortTrial())
        wait_until(lambda: con.state() == "between", 20)
        snap = m.snapshot()
        assert snap.last.status == "aborted" and snap.questionnaire is None
        aborted = snap.last
        assert snap.next_slot.order_index == 1  # the aborted slot comes again, as a new run
        assert snap.slots_done == 1
        # Choosing another subject closes this one's session: no trial can then be recorded
        # under a subject the dashboard does not show.
        msg = m.do(SelectSubject("sub-01"))
        assert msg.startswith("session sub-02 ses-01 closed"), msg
        snap = m.snapshot()
        assert (snap.state, snap.subject, snap.session, snap.plan) == ("no_session", None, None, ())

        # The files say how each trial ended, so `phri analyze` takes the complete one and
        # leaves the aborted one out unless asked for it.
        assert read_trial(con.ledger.mcap_file(first)).outcome == "complete"
        assert read_trial(con.ledger.mcap_file(aborted)).outcome == "aborted"
        loaded = load_trials(data_dir)
        assert [(t.subject, t.strategy, t.run, t.outcome) for t in loaded.sources] == [
            ("sub-02", "fha", 1, "complete")
        ], loaded.skipped
        assert any("trial aborted" in s for s in loaded.skipped), loaded.skipped
        both = load_trials(data_dir, include=("complete", "aborted"))
        assert sorted(t.outcome for t in both.sources) == ["aborted", "complete"]
    finally:
        con.close()

    # A restarted console resumes the session at the slot that is not done.
    con = Console(data_dir, port, name)
    m = con.manager
    try:
        assert "resumed" in m.do(OpenSession("sub-02", "ses-01"))
        snap = m.snapshot()
        assert snap.current.order_index == 1 and snap.current.strategy == "fva"
        m.do(StartTrial())
        rec = m.snapshot().current
        assert rec.run == 3  # runs 1 (complete) and 2 (aborted) exist
        # The controller dies mid-trial: the trial is interrupted, its data kept.
        wait_until(lambda: m.snapshot().progress.t > 0.5, 20)
        os.killpg(proc.pid, signal.SIGKILL)
        wait_until(lambda: con.state() == "between", 15)
        snap = m.snapshot()
        assert snap.last.status == "interrupted", snap.message
        td = read_trial(con.ledger.mcap_file(snap.last))
        assert len(td.timeseries) > 30
        # The file says so (no recovery involved): `phri analyze` leaves it out by default.
        assert td.outcome == "interrupted" and "phri.recovery" not in td.metadata
        assert "controller was lost" in td.metadata["phri.outcome"]["note"]
        assert [s.run for s in load_trials(data_dir, include=("interrupted",)).sources] == [3]
        with pytest.raises(ManagerError, match="controller is not connected"):
            m.do(StartTrial())
    finally:
        con.close()


def plan_two_blocks(m: TrialManager, subject: str) -> None:
    """Create `subject` and plan ses-01 on short_line with an FLA and an FHA block."""
    m.do(CreateSubject(subject))
    m.do(PlanSession(subject, "ses-01", "short_line", ("fla", "fha"), 1))


def console_until_tlx(data_dir: str, port: str, rig: str) -> None:
    """Child process of the crash test: run one block-ending trial, then, while the TLX is
    pending and everything recorded is on disk, print what was recorded and wait (for SIGKILL)."""
    con = Console(Path(data_dir), int(port), rig)
    m = con.manager
    plan_two_blocks(m, "sub-01")
    m.do(StartTrial())
    wait_until(lambda: m.snapshot().questionnaire is not None, 60)
    rec = m._active.recorder  # the trial's recorder, kept open for the TLX
    syncs = rec.stats().syncs
    wait_until(lambda: rec.stats().syncs >= syncs + 2 and not rec.stats().queued, 30)
    snap = m.snapshot()
    frames = rec.stats().per_topic["/frame"]
    print(json.dumps({"trial_id": snap.questionnaire_trial, "frames": frames}), flush=True)
    time.sleep(600)


def test_console_killed_during_the_tlx_keeps_the_trial_and_asks_again(rig) -> None:
    data_dir, port, name, _proc = rig
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from tests.test_trial_manager import console_until_tlx as run; "
            "run(*sys.argv[1:])",
            str(data_dir),
            str(port),
            name,
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        ready, _, _ = select.select([child.stdout], [], [], 120)
        assert ready, "the console never reached the TLX"
        line = child.stdout.readline()
        assert line, f"the console exited with {child.poll()}"
        recorded = json.loads(line)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        child.kill()
        child.wait(10)
    assert child.returncode == -signal.SIGKILL

    # Start-up recovery (as `phri server` runs it): the trial stays complete, in the file too,
    # with every frame that was recorded.
    with Ledger(data_dir) as led:
        trial = led.trial(recorded["trial_id"])
        assert trial.status == "complete" and trial.run == 1 and trial.strategy == "fla"
        path = led.mcap_file(trial)
        assert check_file(path) == "unfinished"
        (outcome,) = recover_data_dir(data_dir, led)
        assert (outcome.trial_id, outcome.status, outcome.error) == (
            trial.trial_id,
            "complete",
            None,
        )
        after = led.trial(trial.trial_id)
        assert (after.status, after.message_count) == ("complete", trial.message_count)
    td = read_trial(path, validate=True)
    assert td.outcome == "complete" and "phri.recovery" in td.metadata
    assert len(td.timeseries) == outcome.report.frames == recorded["frames"] > 150
    assert outcome.report.messages >= trial.message_count
    phases = list(td.events.query("trial_type == 'console_phase'")["value"])
    assert phases[-1] == "trial_complete"
    assert "console_questionnaire" not in set(td.events["trial_type"])  # never answered

    con = Console(data_dir, port, name)
    m = con.manager
    try:
        # Reopening the session asks for the TLX that was never submitted, before trial 2.
        msg = m.do(OpenSession("sub-01", "ses-01"))
        assert "TLX after run 1 (FLA) was never submitted" in msg, msg
        snap = m.snapshot()
        assert snap.questionnaire == "Block 1 of 2 finished"
        assert snap.questionnaire_trial == trial.trial_id
        assert snap.state == "ready" and snap.current.strategy == "fha"
        with pytest.raises(ManagerError, match="questionnaire is pending"):
            m.do(StartTrial())
        with pytest.raises(ManagerError, match="questionnaire is pending"):
            m.do(OpenSession("sub-01", "ses-01"))
        assert m.submit_tlx(tlx()) is None
        (stored,) = con.ledger.questionnaires("sub-01", "nasa-tlx")
        assert stored["trial_id"] == trial.trial_id
        assert m.snapshot().questionnaire is None
        assert "never submitted" not in m.do(OpenSession("sub-01", "ses-01"))
        assert m.snapshot().questionnaire is None

        # Trial 2 ends the plan; the console is shut down while its TLX is pending.
        m.do(StartTrial())
        wait_until(lambda: m.snapshot().questionnaire is not None, 60)
        second = m.snapshot().questionnaire_trial
    finally:
        con.close()
    with Ledger(data_dir) as led:
        assert read_trial(led.mcap_file(led.trial(second))).outcome == "complete"

    con = Console(data_dir, port, name)
    m = con.manager
    try:
        msg = m.do(OpenSession("sub-01", "ses-01"))
        assert "every planned trial is complete" in msg and "run 2 (FHA)" in msg, msg
        assert m.snapshot().questionnaire_trial == second
        with pytest.raises(ManagerError, match="write why the TLX is skipped"):
            m.do(SkipQuestionnaire("  "))
        assert m.snapshot().questionnaire_trial == second  # still owed
        assert m.do(SkipQuestionnaire("subject left early")).startswith("questionnaire skipped")
        assert m.snapshot().questionnaire is None
        # The late skip is in the ledger (the trial's file is closed: it cannot go there).
        (skip,) = con.ledger.questionnaire_skips("sub-01")
        assert (skip.trial_id, skip.instrument, skip.reason) == (
            second,
            TLX_INSTRUMENT,
            "subject left early" + LATE_SKIP_NOTE,
        )
        m.do(OpenSession("sub-01", "ses-01"))
        assert m.snapshot().questionnaire is None and m.snapshot().state == "complete"
    finally:
        con.close()
    with Ledger(data_dir) as led:  # the skip left the file as it was
        events = read_trial(led.mcap_file(led.trial(second))).events
    assert "console_questionnaire" not in set(events["trial_type"])

    # After more restarts the skipped TLX is still not asked for.
    for _ in range(2):
        con = Console(data_dir, port, name)
        m = con.manager
        try:
            msg = m.do(OpenSession("sub-01", "ses-01"))
            assert "never submitted" not in msg, msg
            snap = m.snapshot()
            assert snap.questionnaire is None and snap.questionnaire_trial is None
            assert snap.state == "complete"
            with pytest.raises(ManagerError, match="no questionnaire is pending"):
                m.do(SkipQuestionnaire(None))
        finally:
            con.close()

    # The export has the late TLX with its trial and the skipped one; analysis takes both
    # complete trials.
    result = export_subject(data_dir, "sub-01", progress=None)
    with zipfile.ZipFile(result.path) as zf:
        tlx_rows = read_tsv(zf.read("phenotype/nasatlx.tsv"))
    assert list(zip(tlx_rows["run"], tlx_rows["acq"], tlx_rows["response"], strict=True)) == [
        (1, "fla", "answered"),
        (2, "fha", "skipped"),
    ]
    assert list(tlx_rows["submitted_at"]) == [stored["submitted_at"], skip.skipped_at]
    assert list(tlx_rows["skip_reason"].fillna("")) == ["", "subject left early" + LATE_SKIP_NOTE]
    assert (tlx_rows["time_after_trial"] > 0).all()
    loaded = load_trials(data_dir)
    assert sorted((s.strategy, s.run) for s in loaded.sources) == [("fha", 2), ("fla", 1)]


def test_a_skipped_tlx_is_in_the_ledger_and_the_file_and_never_asked_again(rig) -> None:
    data_dir, port, name, _proc = rig
    con = Console(data_dir, port, name)
    m = con.manager
    try:
        plan_two_blocks(m, "sub-03")
        first = m.snapshot().current.strategy
        m.do(StartTrial())
        wait_until(lambda: m.snapshot().questionnaire is not None, 60)
        trial = m.snapshot().questionnaire_trial
        msg = m.do(SkipQuestionnaire("subject felt unwell"))
        assert msg == "questionnaire skipped: subject felt unwell"
        snap = m.snapshot()
        assert snap.questionnaire is None and snap.state == "between"
        assert [(k.trial_id, k.reason) for k in con.ledger.questionnaire_skips("sub-03")] == [
            (trial, "subject felt unwell")
        ]
        assert con.ledger.questionnaires("sub-03") == []
        assert m.submit_tlx(tlx()) == "no questionnaire is expected now"
        with pytest.raises(ManagerError, match="no questionnaire is pending"):
            m.do(SkipQuestionnaire("again"))
    finally:
        con.close()
    with Ledger(data_dir) as led:
        td = read_trial(led.mcap_file(led.trial(trial)))
    assert td.outcome == "complete"
    skipped = td.events.query("trial_type == 'console_questionnaire'")
    assert len(skipped) == 1 and "subject felt unwell" in skipped.iloc[0].to_json()

    con = Console(data_dir, port, name)
    m = con.manager
    try:
        msg = m.do(OpenSession("sub-03", "ses-01"))
        assert "never submitted" not in msg and m.snapshot().questionnaire is None, msg
        snap = m.snapshot()
        assert snap.state == "ready" and snap.current.strategy != first
        assert len(con.ledger.questionnaire_skips("sub-03")) == 1
        # The experimenter asks the skipped TLX again later in the session: both the skip
        # and the answers are kept, with their times.
        (listed,) = snap.skipped_tlx
        assert listed[0] == trial and first.upper() in listed[1]
        with pytest.raises(ManagerError, match="pick a skipped TLX"):
            m.do(AskQuestionnaireAgain(None))
        m.do(AskQuestionnaireAgain(trial))
        snap = m.snapshot()
        assert snap.questionnaire.endswith("(asked again)") and snap.questionnaire_trial == trial
    finally:
        con.close()
    # The console stops while the subject is asked again: the reopened session owes that TLX.
    con = Console(data_dir, port, name)
    m = con.manager
    try:
        msg = m.do(OpenSession("sub-03", "ses-01"))
        assert "asked again before the console stopped" in msg, msg
        snap = m.snapshot()
        assert snap.questionnaire.endswith("(asked again)") and snap.questionnaire_trial == trial
        assert m.submit_tlx(tlx()) is None
        (answer,) = con.ledger.questionnaires("sub-03")
        assert answer["trial_id"] == trial
        (reask,) = con.ledger.questionnaire_reasks("sub-03")
        assert (reask.trial_id, reask.skip_reason) == (trial, "subject felt unwell")
        assert reask.skipped_at < reask.asked_at <= answer["submitted_at"]
        assert con.ledger.questionnaire_skips("sub-03") == []
        assert m.snapshot().skipped_tlx == ()
    finally:
        con.close()
