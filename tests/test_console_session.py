"""The console as a new user meets it, in headless Chromium, against real processes:
create a subject, plan a session, run a straight-line trial with the virtual subject to its
end while the charts move, answer the TLX on the subject page, review the trial, export it,
fit a twin of the subject and run a practice trial with it, load the sample PNF recording and
run a PNF trial; bad PNF files get in-page errors."""

from __future__ import annotations

import io
import re
import time
import zipfile
from pathlib import Path

import pytest

from data.config import SubjectSet, load_model
from data.study.ledger import Ledger
from data.study.tlx import PAIRS, SUBSCALES, TITLES
from tests.console_support import (
    BANNER_RECORDED,
    START,
    Stack,
    button,
    create_subject_and_plan,
    fill_text,
    need_browser,
    nudge_slider,
    open_page,
    read_closed_trial,
    screenshot,
    select_option,
    wait_for_text,
    wait_until,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SAMPLE_CSV = Path(__file__).resolve().parents[1] / "protocols" / "paths" / "pnf_d2_wrist.csv"
SAMPLE_PRESET = "sample D2 camera (protocols/paths)"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    need_browser()
    # 5.5 s trials: the first is seen running (three waits after a slow click).
    s = Stack(tmp_path_factory.mktemp("console"), period=5.0, settle=0.5)
    yield s
    rc = s.close()
    assert rc[0] == 0, (s.root / "console.log").read_text()[-3000:]


@pytest.fixture(scope="module")
def dash(stack, ctx):
    return open_page(ctx, stack.dashboard_url, "Create subject")


def chart_png(page, title: str) -> bytes:
    """Pixels of the uPlot chart titled `title`."""
    chart = page.locator(".uplot", has=page.get_by_text(title, exact=True)).first
    return chart.screenshot()


def answer_tlx(page) -> None:
    """Rate every scale and answer the 15 comparisons on the subject page, then submit."""
    wait_for_text(page, "Continue to the comparisons", 30)
    for i, key in enumerate(SUBSCALES):
        nudge_slider(page, TITLES[key], (i % 3) + 1)
    button(page, "Continue to the comparisons").click()
    titles = re.compile("^(" + "|".join(re.escape(TITLES[k]) for k in SUBSCALES) + ")$")
    for k in range(len(PAIRS)):
        wait_for_text(page, f"Comparison {k + 1} of {len(PAIRS)}")
        page.get_by_role("button", name=titles).nth(k % 2).click()
    button(page, "Submit questionnaire").click()
    wait_for_text(page, "Your answers are saved.")


@pytest.fixture(scope="module")
def first_trial(stack, ctx, dash) -> None:
    """The session's first trial run as a new user runs it, to its TLX (what the review,
    export and twin tests read, so each of them also runs alone)."""
    page = dash
    button(page, "Plan or open a session first").wait_for(timeout=15000)
    assert button(page, "Plan or open a session first").is_disabled()
    screenshot(page, "dashboard_start")
    # A name is refused in the page; a pseudonym is created.
    fill_text(page, "New subject ID", "Anna Smith")
    button(page, "Create subject").click()
    wait_for_text(page, "is not of the form sub-<label>")
    fill_text(page, "New subject ID", "sub-01")
    button(page, "Create subject").click()
    wait_for_text(page, "subject sub-01 created")

    select_option(page, "Protocol", "short_line")
    button(page, "Plan session").click()
    wait_for_text(page, "sub-01 ses-01 planned on short_line")
    # Subject #1 gets row 1 of the balanced Latin square of 4: FLA, FHA, MPVA, FVA.
    wait_for_text(page, "FLA -> FHA -> MPVA -> FVA")

    subject = open_page(ctx, stack.subject_url, "Get ready")
    before = chart_png(page, "Tracking error [m]")
    button(page, START).click()
    wait_for_text(page, "state: running", 60)
    wait_for_text(page, re.compile(r"settling - t|cycle 1 of 1: assist"), 10)
    wait_for_text(subject, re.compile("Move with the robot|Hold the handle"), 20)
    screenshot(page, "dashboard_running")
    screenshot(subject, "subject_running")
    time.sleep(0.5)
    during = chart_png(page, "Tracking error [m]")
    time.sleep(0.5)
    later = chart_png(page, "Tracking error [m]")
    assert before != during != later  # the charts move while the trial runs

    # The trial ends; the strategy block ends: the subject page asks the TLX.
    wait_for_text(page, "waiting for the subject's questionnaire", 40)
    wait_for_text(subject, "Part 1 of 4 done")
    screenshot(subject, "subject_tlx")
    assert button(page, "Next: TLX on the tablet").is_disabled()
    answer_tlx(subject)
    wait_for_text(page, "TLX stored", 20)
    screenshot(subject, "subject_tlx_done")

    with Ledger(stack.data) as ledger:
        trials = ledger.trials("sub-01", "ses-01")
        done = [t for t in trials if t.status == "complete"]
        assert len(done) == 1 and done[0].strategy == "fla"
        q = ledger.questionnaires("sub-01")
        assert len(q) == 1 and q[0]["trial_id"] == done[0].trial_id
        assert set(q[0]["answers"]["touched"]) == set(SUBSCALES)
        path = ledger.mcap_file(done[0])
    td = read_closed_trial(path)
    assert len(td.timeseries) >= 300  # 3.5 s at 100 Hz
    assert "console_questionnaire" in set(td.events["trial_type"])
    assert "console_prompt" in set(td.events["trial_type"])


def test_full_session_with_tlx(first_trial, dash) -> None:
    page = dash
    # The next trial is offered: FHA, on the primary button and in the trial line.
    button(page, "Start trial 2 of 4: FHA").wait_for(timeout=15000)
    wait_for_text(page, re.compile(r"next: trial 2 of 4, FHA on short_line, run 02"))


def test_review_and_export(stack, dash, first_trial) -> None:
    page = dash
    page.get_by_role("tab", name="Review").click()
    select_option(page, "Recorded trial", re.compile(r"sub-01 ses-01 run-01 FLA short_line"))
    button(page, "Open trial").click()
    wait_for_text(page, "Reviewing")
    wait_for_text(page, BANNER_RECORDED)  # the charts rebuilt for the whole trial
    time.sleep(1.0)
    first = chart_png(page, "Interaction force [N]")
    from tests.console_support import slider_thumb

    thumb = slider_thumb(page, "Time [s]")
    start = float(thumb.get_attribute("aria-valuenow"))
    thumb.focus()
    for _ in range(20):  # 0.1 s a step
        thumb.press("ArrowRight")
    time.sleep(1.0)
    assert float(thumb.get_attribute("aria-valuenow")) == pytest.approx(start + 2.0, abs=0.05)
    second = chart_png(page, "Interaction force [N]")
    assert first != second  # the charts follow the slider
    screenshot(page, "dashboard_review")
    button(page, "Back to live view").click()

    page.get_by_role("tab", name="Export").click()
    select_option(page, "Export subject", "sub-01")
    with page.expect_download(timeout=60000) as dl:
        button(page, "Download export (zip)").click()
    data = Path(dl.value.path()).read_bytes()
    names = zipfile.ZipFile(io.BytesIO(data)).namelist()
    assert any(n.startswith("sourcedata/") and n.endswith(".mcap") for n in names), names
    assert any(n.endswith("phenotype/nasatlx.tsv") for n in names), names
    # The whole study: one archive and its report, analysed as `phri analyze` would.
    downloads: list = []
    page.on("download", downloads.append)
    button(page, "Download the whole study (zip + report)").click()
    wait_for_text(page, "report.html sent", 120)
    wait_until(lambda: len(downloads) == 2, 30)
    assert sorted(d.suggested_filename for d in downloads) == ["report.html", "study.zip"]
    report = next(d for d in downloads if d.suggested_filename == "report.html")
    text = Path(report.path()).read_text()
    assert "Fig. 5: NASA TLX" in text and "data:image/png;base64," in text
    assert "sub-01" in text
    page.get_by_role("tab", name="Study").click()


def test_a_twin_of_the_recorded_subject_drives_a_practice_trial(stack, dash, first_trial) -> None:
    """Export tab: fit a twin of sub-01 on its recorded trial; its fit quality shows, its
    report comes down, and the twin is a force source a practice trial runs with."""
    page = dash
    page.get_by_role("tab", name="Export").click()
    select_option(page, "Export subject", "sub-01")
    with page.expect_download(timeout=240000) as dl:
        button(page, "Fit a twin of this subject").click()
    assert dl.value.suggested_filename == "twin_report_sub-01.html"
    assert "Twins of recorded subjects" in Path(dl.value.path()).read_text()
    wait_for_text(page, re.compile(r"twin-sub-01 fitted on 1 trial \(assist: force R² -?\d"), 30)
    # One 3 s cycle tells the hand's stiffness and damping poorly: the panel says so.
    wait_for_text(page, re.compile(r"not identified: hand_stiffness|a poor fit"), 10)
    wait_for_text(page, "Twins offered as force sources")
    screenshot(page, "export_twin")
    twin = load_model(SubjectSet, stack.data / "twins" / "twin-sub-01.yaml").subjects[0]
    assert twin.name == "twin-sub-01" and twin.provenance is not None
    assert twin.provenance.subject == "sub-01" and twin.provenance.trials == ["fla run 1"]

    page.get_by_role("tab", name="Study").click()
    select_option(page, "Force source", "virtual subject twin-sub-01")
    button(page, "Run practice trial").click()
    wait_until(lambda: stack.status().force_source == "subject:twin-sub-01", 60)
    wait_until(lambda: stack.status().trial_state == "done", 60)

    def practice_file() -> Path | None:
        with Ledger(stack.data) as ledger:
            done = [t for t in ledger.trials("sub-01", "ses-01") if t.practice]
            done = [t for t in done if t.status == "complete"]
            return ledger.mcap_file(done[-1]) if done else None

    wait_until(lambda: practice_file() is not None, 30)  # the file closed, then the ledger
    recorded = read_closed_trial(practice_file()).trial["virtual_subject"]
    assert recorded["name"] == "twin-sub-01", recorded
    assert recorded["hand_stiffness"] == pytest.approx(twin.hand_stiffness)
    select_option(page, "Force source", "virtual subject V01")  # as the next tests expect


BAD_CSVS = {
    "text.csv": (
        "t,x,y,z\n" + "".join(f"{i},0.1,0.2,1.8\n" for i in range(30)) + "31,abc,0.2,1.8\n",
        "line 32",
    ),
    "nan.csv": ("x,y,z\n" + "".join("0.1,0.2,1.8\n" for _ in range(25)) + "nan,0.2,1.8\n", "NaN"),
    "few.csv": ("x,y,z\n" + "".join(f"0.1,0.2,{1.8 + i * 0.01}\n" for i in range(5)), "5"),
    "cols.csv": ("a,b\n" + "".join("1,2\n" for _ in range(30)), "column"),
}


def _mm_text() -> str:
    out = []
    for line in SAMPLE_CSV.read_text().splitlines():
        if line.startswith("#") or line.startswith("t,"):
            out.append(line)
            continue
        t, *xyz = line.split(",")
        out.append(",".join([t, *(f"{float(v) * 1000:.2f}" for v in xyz)]))
    return "\n".join(out) + "\n"


def upload(page, tmp: Path, name: str, text: str | bytes) -> None:
    f = tmp / name
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    page.locator('input[type="file"]').first.set_input_files(str(f))
    wait_for_text(page, f"File: {name}")


def test_pnf_bad_files_then_sample_trial(stack, dash, tmp_path) -> None:
    page = dash
    page.get_by_role("tab", name="PNF path").click()
    wait_for_text(page, "Upload wrist CSV")
    protocols_before = sorted(p.name for p in (stack.data / "protocols").glob("*.yaml"))
    status_before = stack.status()

    cases = [
        ("text.csv", BAD_CSVS["text.csv"][0], re.compile(r"text.csv: line 32.*abc", re.S)),
        ("nan.csv", BAD_CSVS["nan.csv"][0], re.compile("NaN|not finite", re.I)),
        ("few.csv", BAD_CSVS["few.csv"][0], re.compile(r"only 5|at least 20|fewer", re.I)),
        ("cols.csv", BAD_CSVS["cols.csv"][0], re.compile("column", re.I)),
        ("millimetres.csv", _mm_text(), re.compile("mm|millimet", re.I)),
        ("empty.csv", "", re.compile("empty.csv: the file is empty")),
        ("photo.csv", b"\x89PNG\r\n\x1a\n\x00\xff\xfe" * 40, re.compile("photo.csv: not a UTF-8")),
        # The sample in the camera frame without its transform lies far outside the workspace.
        ("outside.csv", SAMPLE_CSV.read_text(), re.compile("workspace", re.I)),
    ]
    for i, (name, text, expected) in enumerate(cases):
        upload(page, tmp_path, name, text)
        err = page.get_by_test_id("pnf-error")
        err.wait_for(timeout=30000 if i == 0 else 15000)  # the first build imports the pipeline
        assert expected.search(err.inner_text()), (name, err.inner_text())
        assert button(page, "Validate and send to controller").is_disabled()
        if name == "millimetres.csv":
            screenshot(page, "pnf_error_units")
    # Nothing was saved or sent.
    assert sorted(p.name for p in (stack.data / "protocols").glob("*.yaml")) == protocols_before
    assert stack.status().protocol == status_before.protocol

    # The sample with its camera transform: valid; tune the smoothing; send it.
    upload(page, tmp_path, "pnf_d2_wrist.csv", SAMPLE_CSV.read_text())
    select_option(page, "Transform", SAMPLE_PRESET)
    page.get_by_test_id("pnf-result").wait_for(timeout=15000)
    from tests.console_support import nudge_slider as nudge

    nudge(page, "Smoothing window", 5)  # 31 -> 41
    wait_for_text(page, "savgol window 41 order 3")
    select_option(page, "Timing from", "short_pnf")
    screenshot(page, "pnf_preview")
    button(page, "Validate and send to controller").click()
    wait_for_text(page, "Sent to the controller.", 30)
    wait_until(lambda: stack.status().protocol == "pnf_d2_wrist", 10)

    # A PNF practice trial on that path runs to its end (for sub-01, created here when this
    # test runs alone).
    page.get_by_role("tab", name="Study").click()
    with Ledger(stack.data) as ledger:
        known = ledger.subjects()
    if "sub-01" not in known:
        create_subject_and_plan(page)
    select_option(page, "Protocol", "pnf_d2_wrist")
    button(page, "Run practice trial").click()
    wait_for_text(page, "state: running", 60)
    screenshot(page, "dashboard_pnf_running")
    wait_for_text(page, re.compile("trial complete: FLA"), 40)
    with Ledger(stack.data) as ledger:
        pnf = [t for t in ledger.trials("sub-01") if t.protocol == "pnf_d2_wrist"]
        assert len(pnf) == 1 and pnf[0].status == "complete" and pnf[0].order_index is None
        td = read_closed_trial(ledger.mcap_file(pnf[0]))
    assert any(name.startswith("path/") for name in td.attachments)
    assert len(td.timeseries) >= 600  # 6.5 s at 100 Hz
