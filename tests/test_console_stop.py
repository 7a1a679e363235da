"""A stop always in reach and a subject screen made for a tablet, in headless Chromium against
real processes: the dashboard's STOP is pinned to the top of the window, in view and on top at
1280x720, 1366x768 and 1920x1080 with the Study tab scrolled to its bottom and over both of the
dashboard's dialogs, and on every tab; it holds the arm out of a trial (button and key S) at once
(about 0.1 s from the click), measured on the controller's own state frames; the subject screen
fills a tablet at 1024x768 and 768x1024 (no canvas, no viser controls), draws the path when the
protocol asks, and its STOP holds a running trial at once; a STOP during the TLX shows the hold
over it and the TLX comes back after the release; both stops are recorded as safety events (the
trial's file, the console's log); only the dashboard releases the hold."""

from __future__ import annotations

import json
import re
import threading
import time

import pytest
import zenoh

from data.study.ledger import Ledger
from data.wire.keys import Keys, ZenohSettings
from tests.console_support import (
    START,
    Stack,
    browser,
    button,
    create_subject_and_plan,
    fill_text,
    need_browser,
    open_page,
    read_closed_trial,
    row_of,
    screenshot,
    select_option,
    wait_for_text,
    wait_until,
)
from ui.stop_control import STOP_LABEL

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TABLET_PROTOCOL = """\
name: tablet_line
description: short line with the subject's STOP and path display
path:
  kind: line
  start: [0.45, -0.10, 0.25]
  end: [0.45, 0.10, 0.25]
period: 8.0
cycles: [assist]
settle: 0.5
reference_mode: timed
subject_feedback: path
subject_stop: true
"""
#: [s] from the click to the first held state frame: a STOP that waited behind other work (the
#: trial manager's queue, a command being prepared) would take seconds. The figure itself, about
#: 0.1 s on an idle machine, is printed and reported, not asserted: a loaded shared machine
#: adds a scheduling delay that says nothing about the console.
LIMIT = 0.6


class HoldWatch:
    """The controller's state frames, as the test sees them: when the first frame that says
    'holding' came after a moment (Unix ns, the frame's own stamp)."""

    def __init__(self, zenoh_port: int, rig: str) -> None:
        conf = ZenohSettings.for_role("client", zenoh_port).apply(zenoh.Config())
        self.session = zenoh.open(conf)
        self._lock = threading.Lock()
        self._held: list[int] = []
        self._sub = self.session.declare_subscriber(Keys(rig).state, self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        if b'"holding"' not in raw:
            return
        frame = json.loads(raw)
        if frame.get("trial_state") == "holding":
            with self._lock:
                self._held.append(int(frame["t_ns"]))

    def held_after(self, t_ns: int, timeout: float = 5.0) -> float:
        """Seconds from t_ns to the first held frame stamped after it (AssertionError if none)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                later = [t for t in self._held if t >= t_ns]
            if later:
                return (min(later) - t_ns) / 1e9
            time.sleep(0.01)
        raise AssertionError(f"no held state frame within {timeout} s of the click")

    def close(self) -> None:
        """Undeclare and close."""
        self._sub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    need_browser()
    root = tmp_path_factory.mktemp("stop")
    (root / "data" / "protocols").mkdir(parents=True)
    (root / "data" / "protocols" / "tablet_line.yaml").write_text(TABLET_PROTOCOL, "utf-8")
    # A sensor with noise, as a real one: the rig check's filter plot has something to show.
    s = Stack(root, period=2.0, settle=0.5, controller_args=("--ft-noise", "0.05"))
    yield s
    rc = s.close()
    assert rc[0] == 0, (s.root / "console.log").read_text()[-3000:]


@pytest.fixture(scope="module")
def watch(stack):
    w = HoldWatch(stack.zenoh_port, stack.rig)
    yield w
    w.close()


def stop_on_screen(page) -> bool:
    """Whether the dashboard's STOP button lies wholly inside the window."""
    box = button(page, STOP_LABEL).bounding_box()
    view = page.viewport_size
    return (
        box is not None
        and box["y"] >= 0
        and box["x"] >= 0
        and box["y"] + box["height"] <= view["height"]
        and box["x"] + box["width"] <= view["width"]
    )


def release(page, stack) -> None:
    """Release the hold from the dashboard's Live panel; the controller idles again."""
    rel = button(page, "Release safety hold")
    wait_until(lambda: rel.is_enabled(), 10)
    rel.click()
    wait_until(lambda: stack.status().trial_state == "idle", 10)


def test_dashboard_stop_on_every_tab_holds_out_of_a_trial(stack, watch) -> None:
    latencies: list[float] = []
    with browser(1280, 720) as ctx:
        page = open_page(ctx, stack.dashboard_url, "controller connected")
        other = open_page(ctx, stack.subject_url, "Please wait")  # another tab open
        page.bring_to_front()
        for tab in ("PNF path", "Review", "Export", "Study"):
            page.get_by_role("tab", name=tab).last.click()
            wait_until(lambda: stop_on_screen(page), 10)
        screenshot(page, "stop_dashboard_1280x720")
        assert stack.status().trial_state == "idle"

        clicked = time.time_ns()
        button(page, STOP_LABEL).click()
        latencies.append(watch.held_after(clicked))
        status = stack.status()
        assert status.holding and "STOP pressed on the dashboard" in status.hold_reason
        release(page, stack)

        # The key S does the same (the page focused, not a text field).
        page.get_by_role("tab", name="Export").last.click()
        page.locator("body").click(position={"x": 700, "y": 400})  # the 3D view
        pressed = time.time_ns()
        page.keyboard.press("s")
        latencies.append(watch.held_after(pressed))
        wait_until(lambda: stack.status().holding, 10)
        # Typing an "s" into a text field is typing, not a STOP.
        release(page, stack)
        page.get_by_role("tab", name="Study").last.click()
        fill_text(page, "New subject ID", "sub-ss")
        time.sleep(0.5)
        assert stack.status().trial_state == "idle"
        other.close()
    log = stack.console_log.read_text()
    assert log.count("STOP pressed on the dashboard page") == 2, log[-2000:]
    print(f"dashboard STOP latencies [s]: {latencies}")
    assert all(0 <= x < LIMIT for x in latencies), latencies


def test_subject_screen_on_a_tablet_stop_during_a_trial_and_the_tlx(stack, watch) -> None:
    with browser(1280, 800) as ctx:
        page = open_page(ctx, stack.dashboard_url, "controller connected")
        fill_text(page, "New subject ID", "sub-01")
        button(page, "Create subject").click()
        wait_for_text(page, "subject sub-01 created")
        for name in ("FHA", "FVA", "MPVA"):  # one strategy: one trial, then the TLX
            row_of(page, name).locator("input").first.click()
        select_option(page, "Subject", "sub-01")
        select_option(page, "Protocol", "tablet_line")
        button(page, "Plan session").click()
        wait_for_text(page, "sub-01 ses-01 planned on tablet_line")

        wide = open_page(ctx, stack.subject_url, "Get ready")
        wide.set_viewport_size({"width": 1024, "height": 768})
        tall = open_page(ctx, stack.subject_url, "Get ready")
        tall.set_viewport_size({"width": 768, "height": 1024})
        for tablet in (wide, tall):
            # No 3D canvas, no viser controls; the prompt fills the width.
            assert tablet.locator("canvas").first.is_hidden()
            assert tablet.get_by_label(re.compile("Collapse panel")).count() == 0 or (
                tablet.get_by_label(re.compile("Collapse panel")).first.is_hidden()
            )
            assert tablet.get_by_test_id("floating-panel-handle").first.is_hidden()
            prompt = tablet.get_by_test_id("subject-prompt").bounding_box()
            width = tablet.viewport_size["width"]
            assert prompt is not None and prompt["width"] > 0.8 * width
            # In the middle of the screen: no blank strip at the right (viser's dock keeps one
            # for its canvas).
            right = width - prompt["x"] - prompt["width"]
            assert abs(prompt["x"] - right) <= 8, (prompt, width)
            stop = button(tablet, "STOP the robot")
            stop.wait_for(timeout=15000)  # the protocol offers the subject a STOP

        button(page, START).click()
        wait_for_text(page, "state: running", 60)
        for tablet, name in ((wide, "subject_tablet_1024x768"), (tall, "subject_tablet_768x1024")):
            wait_for_text(tablet, re.compile("Move with the robot|Hold the handle"), 20)
            tablet.get_by_test_id("subject-feedback").wait_for(timeout=10000)
            screenshot(tablet, name)
        head = tall.get_by_text(re.compile("Move with the robot|Hold the handle")).first
        # The prompt is redrawn as the phase goes by: a detached element has no computed size
        # (NaN), so the size is read again until an attached one answers.
        size = "e => e.isConnected ? parseFloat(getComputedStyle(e).fontSize) : -1"
        sizes: list[float] = []
        wait_until(lambda: sizes.append(float(head.evaluate(size))) or sizes[-1] >= 0, 10)
        assert sizes[-1] >= 40, sizes  # the attached element's size, read once

        wide.bring_to_front()  # the tablet in the subject's hands shows this page
        stop = button(wide, "STOP the robot")
        stop.hover()
        clicked = time.time_ns()
        stop.click()
        latency = watch.held_after(clicked)

        def aborted() -> list:
            with Ledger(stack.data) as led:
                return [t for t in led.trials("sub-01") if t.status == "aborted"]

        wait_until(lambda: len(aborted()) == 1, 20)
        assert "safety hold: operator_stop" in (aborted()[0].note or "")
        wait_for_text(wide, "Robot stopped", 15)
        screenshot(wide, "subject_tablet_stopped")
        # The subject cannot release it; the dashboard does.
        assert button(wide, "Release safety hold").count() == 0
        release(page, stack)

        with Ledger(stack.data) as led:
            (aborted,) = [t for t in led.trials("sub-01") if t.status == "aborted"]
            path = led.mcap_file(aborted)
        td = read_closed_trial(path)
        assert td.trial["subject_screen"] == {"feedback": "path", "stop": True}
        ev = td.events
        stops = ev[ev["value"] == "operator_stop"]
        # The controller's safety event and the console's note, both in the trial's file.
        assert {"safety", "console_note"} <= set(stops["trial_type"]), ev.to_string()
        assert "STOP pressed on the subject page" in stack.console_log.read_text()

        # The trial again, to its end: the TLX fills the tablet.
        button(page, START).click()
        wait_for_text(page, "waiting for the subject's questionnaire", 60)
        for tablet, name in ((wide, "subject_tlx_1024x768"), (tall, "subject_tlx_768x1024")):
            wait_for_text(tablet, "Part 1 of 1 done", 20)
            thumb = tablet.get_by_role("slider").first
            box = thumb.bounding_box()
            assert box is not None and box["width"] >= 30 and box["height"] >= 30  # a finger's
            screenshot(tablet, name)
        # A STOP during the TLX: the hold shows over it; after the release the TLX is back.
        page.locator("#phri-stop").click()
        wait_until(lambda: stack.status().holding, 10)
        wait_for_text(wide, "Robot stopped", 15)
        wait_until(lambda: wide.get_by_role("slider").first.is_hidden(), 10)
        screenshot(wide, "subject_tablet_stopped_over_tlx")
        release(page, stack)
        wide.get_by_role("slider").first.wait_for(state="visible", timeout=15000)
        wait_for_text(wide, "Part 1 of 1 done", 15)
    print(f"subject STOP latency [s]: {latency}")
    assert 0 <= latency < LIMIT, latency


def open_rig_check(ctx, stack):
    """The dashboard on its Rig check tab, with no hold left by a test before it on this
    module's stack."""
    page = open_page(ctx, stack.dashboard_url, "controller connected")
    if stack.status().holding:
        release(page, stack)
    page.get_by_role("tab", name="Rig check").last.click()
    return page


def cancel_then_confirm(page, stack, buttons, progress) -> None:
    """A rig motion's open dialog (`buttons`: the one that opens it, its confirmation): Cancel
    moves nothing; opened again, the confirmation starts it: the status field `progress[0]`
    then starts with `progress[1]`."""
    opener, confirm = buttons
    field, running = progress
    button(page, "Cancel").click()
    time.sleep(1.0)
    status = stack.status()
    assert getattr(status, field) == "" and status.trial_state == "idle", status
    button(page, opener).click()
    button(page, confirm).click()
    wait_until(lambda: getattr(stack.status(), field).startswith(running), 10)


def test_the_payload_moves_the_wrist_only_when_confirmed_and_stop_ends_it(stack, watch) -> None:
    """The Rig check tab's payload identification: the dialog says what the arm will do, a
    cancel starts nothing, a confirmation starts the motion and the tab follows it, STOP ends
    it at once (the previous fit kept), and the tab says so."""
    with browser(1280, 720) as ctx:
        page = open_rig_check(ctx, stack)
        button(page, "Identify the handle's payload...").click()
        wait_for_text(page, "the wrist's last 3 joints move through")
        screenshot(page, "rig_check_payload_confirm")
        cancel_then_confirm(
            page,
            stack,
            ("Identify the handle's payload...", "Move the wrist (hands off)"),
            ("payload_message", "identifying"),
        )
        wait_for_text(page, "identifying the payload")
        time.sleep(1.0)
        clicked = time.time_ns()
        page.locator("#phri-stop").click()
        watch.held_after(clicked)
        wait_for_text(page, "payload identification stopped (holding)")
        assert stack.status().payload is None  # a motion cut short fits nothing
        release(page, stack)


def test_the_filter_and_the_dry_run_from_the_rig_check_tab(stack, watch) -> None:
    """The Rig check tab sets the controller's F/T filter and redraws its before/after plot
    from the live force; its dry run says what the arm will do, moves only once confirmed,
    is followed to its end, and the next rig check holds it (and the filter) to their limits."""
    with browser(1280, 900) as ctx:
        page = open_rig_check(ctx, stack)
        fill_text(page, "Cut-off [Hz] (0: off)", "60")  # refused: above half the loop rate
        button(page, "Apply cut-off").click()
        wait_for_text(page, re.compile("Not set: .*half the loop rate"))
        assert stack.status().ft_cutoff_hz is None
        fill_text(page, "Cut-off [Hz] (0: off)", "10")
        button(page, "Apply cut-off").click()
        wait_until(lambda: stack.status().ft_cutoff_hz == 10.0, 10)
        wait_for_text(page, "The controller filters now: 10 Hz Butterworth (order 2), 22 ms delay")
        wait_for_text(page, re.compile(r"F/T force [xyz] about its mean \[N\]"))  # redrawn
        time.sleep(2.5)  # the plot's whole window filtered
        screenshot(page, "rig_check_filter")

        protocol = stack.status().protocol
        button(page, "Dry run of the path...").click()
        wait_for_text(page, f"the arm travels to the start of {protocol}'s path")
        screenshot(page, "rig_check_dry_run_confirm")
        cancel_then_confirm(
            page,
            stack,
            ("Dry run of the path...", "Travel the path (hands off)"),
            ("dry_run_message", "dry run: "),
        )
        wait_until(lambda: stack.status().dry_run is not None, 150)
        dry = stack.status().dry_run
        assert dry.completed and dry.protocol == protocol, dry
        wait_for_text(page, "dry run done: ")
        button(page, "Run rig check (hands off the handle)").click()
        wait_for_text(page, re.compile(r"mm from the path, joint \d 0\.\d+ rad from its limit"))
        wait_for_text(page, re.compile(r"10 Hz Butterworth .* -> .* N std"))
        ledger_check = stack.status()  # the check's own record is the ledger's (test_ledger)
        assert ledger_check.trial_state == "idle"
        fill_text(page, "Cut-off [Hz] (0: off)", "0")  # off again for the tests after
        button(page, "Apply cut-off").click()
        wait_until(lambda: stack.status().ft_cutoff_hz is None, 10)


#: Whether the pinned STOP lies wholly in the window and is the topmost element at its centre
#: (no panel, overlay or dialog over it).
STOP_ON_TOP = """() => {
  const b = document.getElementById('phri-stop');
  if (!b) return false;
  const r = b.getBoundingClientRect();
  const top = document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2);
  return r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight && r.right <= innerWidth
    && (top === b || b.contains(top));
}"""
#: Scroll every scrolled panel of the page to its bottom.
SCROLL_DOWN = """() => {
  for (const el of document.querySelectorAll('*')) {
    const s = getComputedStyle(el).overflowY;
    if ((s === 'auto' || s === 'scroll') && el.scrollHeight > el.clientHeight + 4)
      el.scrollTop = el.scrollHeight;
  }
}"""


def stop_pinned_and_clickable(page, stack, watch, name: str) -> None:
    """STOP is in view and on top, a click on it holds the arm; then a screenshot `name` (after
    the click: a screenshot of software WebGL can take seconds, which a trial may not have)."""
    wait_until(lambda: page.evaluate(STOP_ON_TOP), 10)
    clicked = time.time_ns()
    page.locator("#phri-stop").click()
    watch.held_after(clicked)
    wait_until(lambda: stack.status().holding, 10)
    screenshot(page, name)


@pytest.fixture
def own_stack(tmp_path):
    """A controller and console of this test's own (the module's may owe a TLX)."""
    need_browser()
    (tmp_path / "data" / "protocols").mkdir(parents=True)
    # A 12 s line: the abort's dialog is opened and STOP pressed while the trial still runs,
    # on a machine where each click takes seconds.
    protocol = TABLET_PROTOCOL.replace("period: 8.0", "period: 12.0")
    (tmp_path / "data" / "protocols" / "tablet_line.yaml").write_text(protocol, "utf-8")
    s = Stack(tmp_path, period=2.0, settle=0.5)
    w = HoldWatch(s.zenoh_port, s.rig)
    yield s, w
    w.close()
    s.close()


def test_stop_is_pinned_above_every_panel_and_dialog_at_every_size(own_stack) -> None:
    stack, watch = own_stack
    with browser(1280, 720) as ctx:
        page = open_page(ctx, stack.dashboard_url, "controller connected")
        for width, height in ((1280, 720), (1366, 768), (1920, 1080)):
            page.set_viewport_size({"width": width, "height": height})
            page.get_by_role("tab", name="Study").last.click()
            page.evaluate(SCROLL_DOWN)
            stop_pinned_and_clickable(page, stack, watch, f"stop_pinned_{width}x{height}")
            release(page, stack)
        page.set_viewport_size({"width": 1280, "height": 720})
        # A first subject with a session open, then a second: creating it picks it, so the
        # plan is the new subject's (not "sub-07 already has a plan").
        create_subject_and_plan(page, "sub-07", "tablet_line")
        fill_text(page, "New subject ID", "sub-08")
        button(page, "Create subject").click()
        wait_for_text(page, "subject sub-08 created")
        wait_for_text(page, "sub-08 chosen")
        for name in ("FHA", "FVA", "MPVA"):  # one strategy: one trial, then the TLX
            row_of(page, name).locator("input").first.click()
        select_option(page, "Protocol", "tablet_line")
        button(page, "Plan session").click()
        wait_for_text(page, "sub-08 ses-01 planned on tablet_line")

        # The abort's confirmation open over a running trial: STOP is above it and holds.
        button(page, START).click()
        wait_for_text(page, "state: running", 60)
        button(page, "Abort trial...").click()
        page.get_by_text("Abort this trial?").first.wait_for(timeout=10000)
        stop_pinned_and_clickable(page, stack, watch, "stop_over_abort_dialog")
        page.get_by_role("button", name="Keep the trial running").click()
        page.get_by_text("Abort this trial?").first.wait_for(state="hidden", timeout=15000)
        release(page, stack)

        # The TLX skip's confirmation: after a complete trial, the TLX owed.
        button(page, re.compile(r"^Repeat trial 1")).click()
        wait_for_text(page, "state: running", 60)
        wait_for_text(page, "waiting for the subject's questionnaire", 60)
        fill_text(page, "Skip reason", "subject had to leave")
        button(page, "Skip questionnaire...").click()
        page.get_by_text("Skip the NASA TLX?").first.wait_for(timeout=10000)
        stop_pinned_and_clickable(page, stack, watch, "stop_over_skip_dialog")
        page.get_by_role("button", name="Keep waiting for the subject").click()
        page.get_by_text("Skip the NASA TLX?").first.wait_for(state="hidden", timeout=15000)
        release(page, stack)
