"""The console's trial state machine against a real `phri controller` process on loopback:
plan, run, TLX, abort and rerun, resume after a restart, controller lost mid-trial."""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

import pytest

from data.analysis import load_trials
from data.config import SubjectSet, load_model
from data.keys import Keys, ZenohSettings
from data.ledger import Ledger
from data.recording import read_trial
from data.tlx import PAIRS, SUBSCALES, TlxResponse
from data.zenoh_session import open_session
from server.controller_client import ControllerClient, ControllerListener
from server.protocol_library import ProtocolLibrary
from server.trial_manager import ManagerError, TrialManager
from tests.console_support import (
    free_port,
    start_controller,
    stop_process,
    wait_until,
    write_short_protocol,
)

SUBJECTS = Path(__file__).resolve().parents[1] / "protocols" / "subjects" / "virtual_subjects.yaml"

pytestmark = pytest.mark.slow


class Console:
    """A manager wired to a real controller client, as server.app wires them."""

    def __init__(self, data_dir: Path, port: int, rig: str) -> None:
        self.ledger = Ledger(data_dir)
        self.session = open_session(ZenohSettings.for_role("console", port))
        self.client = ControllerClient(self.session, Keys(rig))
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
            m.do("start")
        with pytest.raises(ManagerError, match="not of the form"):
            m.do("create_subject", subject_id="John Smith")
        assert "created" in m.do("create_subject", subject_id="sub-01")
        m.do("create_subject", subject_id="sub-02")
        msg = m.do(
            "plan_session",
            subject_id="sub-02",
            session_id="ses-01",
            protocol="short_line",
            strategies=["fla", "fha", "fva"],
        )
        snap = m.snapshot()
        # sub-02 is subject index 1: row 1 of the odd-n balanced Latin square (n = 3).
        assert [t.strategy for t in snap.plan] == ["fha", "fva", "fla"], msg
        assert snap.state == "ready" and snap.current is not None

        # Trial 1 runs to its end; the block ends (next strategy differs): TLX pending.
        m.do("start")
        assert con.state() == "running"
        wait_until(lambda: m.snapshot().progress.t > 0.5, 20)
        wait_until(lambda: con.state() == "between", 30)
        snap = m.snapshot()
        assert snap.last is not None and snap.last.status == "complete", snap.message
        assert snap.questionnaire and snap.questionnaire_trial == snap.last.trial_id
        with pytest.raises(ManagerError, match="questionnaire is pending"):
            m.do("start")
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
        types = set(td.events["trial_type"])
        assert {"console_questionnaire", "console_command", "phase", "trial"} <= types, types

        # Trial 2: pause (the trial clock stops), resume, then abort mid-run; it is
        # re-planned with the next run number.
        m.do("start")
        wait_until(lambda: m.snapshot().progress.t > 0.3, 20)
        m.do("pause")
        assert con.state() == "paused"
        wait_until(lambda: m.snapshot().progress.phase == "paused", 5)
        t_paused = m.snapshot().progress.t
        time.sleep(0.5)
        assert m.snapshot().progress.t == pytest.approx(t_paused, abs=0.02)
        with pytest.raises(ManagerError, match="no running trial to pause"):
            m.do("pause")
        m.do("resume")
        wait_until(lambda: m.snapshot().progress.t > t_paused + 0.2, 10)
        m.do("abort")
        wait_until(lambda: con.state() == "between", 20)
        snap = m.snapshot()
        assert snap.last.status == "aborted" and snap.questionnaire is None
        m.do("next")
        snap = m.snapshot()
        assert snap.current.order_index == 1 and snap.current.status == "planned"
        assert snap.slots_done == 1

        # The files say how each trial ended, so `phri analyze` takes the complete one and
        # leaves the aborted one out unless asked for it.
        assert read_trial(con.ledger.mcap_file(first)).outcome == "complete"
        assert read_trial(con.ledger.mcap_file(snap.last)).outcome == "aborted"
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
        assert "resumed" in m.do("open_session", subject_id="sub-02", session_id="ses-01")
        snap = m.snapshot()
        assert snap.current.order_index == 1 and snap.current.strategy == "fva"
        m.do("start")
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
        with pytest.raises(ManagerError, match="controller is not connected"):
            m.do("start")
    finally:
        con.close()
