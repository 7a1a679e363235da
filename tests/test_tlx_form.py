"""The NASA TLX form of the subject view, driven in headless Chromium."""

from __future__ import annotations

import random
import re
import threading
import time

import pytest
import viser

from data.study.tlx import PAIRS, SUBSCALES, TITLES, TlxResponse, score_tlx
from tests.console_support import (
    browser,
    button,
    free_port,
    need_browser,
    nudge_slider,
    open_page,
    screenshot,
    slider_thumb,
    wait_for_text,
    wait_until,
)
from ui.subject_view import SubjectPrompt, SubjectView
from ui.tlx_form import shuffled_pairs

pytestmark = pytest.mark.browser


def test_shuffled_pairs_cover_every_pair_once() -> None:
    rng = random.Random(3)
    orders = [shuffled_pairs(rng) for _ in range(20)]
    for order in orders:
        assert sorted(i for i, _ in order) == list(range(len(PAIRS)))
    assert len({tuple(o) for o in orders}) == len(orders)  # random order and sides
    assert any(s for o in orders for _, s in o) and not all(s for o in orders for _, s in o)


@pytest.fixture
def subject_page():
    need_browser()
    port = free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    received: list[TlxResponse] = []
    lock = threading.Lock()
    reject = {"next": "the ledger is not writable"}

    def on_submit(response: TlxResponse) -> str | None:
        with lock:
            if reject["next"]:
                msg, reject["next"] = reject["next"], ""
                return msg
            received.append(response)
        return None

    view = SubjectView(server, on_submit, rng=random.Random(11))
    view.show(SubjectPrompt(phase="questionnaire"))
    try:
        with browser(900, 1400) as ctx:
            page = open_page(ctx, f"http://127.0.0.1:{port}", "A few questions")
            yield view, page, received
    finally:
        server.stop()


def test_tlx_refuses_untouched_scales_then_stores_answers(subject_page) -> None:
    view, page, received = subject_page
    view.open_questionnaire("Block 1 of 4 finished")
    wait_for_text(page, "Part 1 of 4 done: how was it?")
    screenshot(page, "tlx_scales")

    # Nothing touched: the form refuses and names every scale.
    button(page, "Continue to the comparisons").click()
    wait_for_text(page, "Please rate every scale first")
    assert page.get_by_text("Mental Demand, Physical Demand").count() >= 1
    # The message shows where the subject looks: just below the button just pressed.
    said = page.get_by_text("Please rate every scale first").first.bounding_box()
    pressed = button(page, "Continue to the comparisons").bounding_box()
    assert said is not None and pressed is not None
    assert 0 < said["y"] - (pressed["y"] + pressed["height"]) < 120, (said, pressed)

    # Touch five of six: still refused, naming the one left.
    targets = {"mental": 4, "physical": 6, "temporal": -2, "performance": -6, "effort": 3}
    for key, steps in targets.items():
        nudge_slider(page, TITLES[key], steps)
    wait_until(lambda: view.tlx.untouched == ["frustration"])
    button(page, "Continue to the comparisons").click()
    wait_for_text(page, "Frustration not rated yet")

    # Frustration left at 50 on purpose (a slider moved away and back between two of the
    # page's updates never reaches the server): the subject says so with its own button.
    assert slider_thumb(page, TITLES["performance"]).get_attribute("aria-valuenow") == "20"
    button(page, "Keep Frustration at 50").click()  # rated, and on to the comparisons
    wait_until(lambda: view.tlx.untouched == [])

    # 15 comparisons; always pick the left button and remember what it said.
    picked: list[str] = []
    titles = re.compile("^(" + "|".join(re.escape(TITLES[k]) for k in SUBSCALES) + ")$")
    for k in range(len(PAIRS)):
        wait_for_text(page, f"Comparison {k + 1} of {len(PAIRS)}")
        if k == 0:
            screenshot(page, "tlx_pair")
        left = page.get_by_role("button", name=titles)
        assert left.count() == 2
        first = left.first
        picked.append(first.inner_text().strip())
        first.click()
    wait_for_text(page, "Ready to submit")

    # The first submission fails in storage: the error shows, nothing is lost, retry works.
    button(page, "Submit questionnaire").click()
    wait_for_text(page, "the ledger is not writable")
    assert received == []
    button(page, "Submit questionnaire").click()
    wait_for_text(page, "Your answers are saved.")
    screenshot(page, "tlx_done")

    wait_until(lambda: len(received) == 1)
    resp = received[0]
    expected = {
        "mental": 70,
        "physical": 80,
        "temporal": 40,
        "performance": 20,
        "effort": 65,
        "frustration": 50,
    }
    assert resp.ratings == expected
    assert set(resp.touched) == set(SUBSCALES)
    assert resp.pair_order is not None and sorted(resp.pair_order) == list(range(15))
    # Each choice is the title shown on the left for that pair, in presentation order.
    by_title = {TITLES[k]: k for k in SUBSCALES}
    for shown_pos, pair_index in enumerate(resp.pair_order):
        assert resp.choices[pair_index] == by_title[picked[shown_pos]]
    scores = score_tlx(resp)
    assert sum(scores.weights.values()) == 15
    assert scores.raw_tlx == pytest.approx(sum(expected.values()) / 6)


def _notes(raw) -> str:
    """The text of every markdown element the raw client sees (the form's messages)."""
    return "\n".join(
        str(e["props"].get("_markdown", "")) for e in raw.elements("GuiMarkdownMessage").values()
    )


def test_tampered_or_untouched_submissions_are_refused() -> None:
    """A client that ignores the page (presses hidden buttons, sends slider values off the
    0-100 / step-5 grid) gets refusals in the page, and nothing reaches the ledger callback."""
    from tests.console_support import RawViserClient

    port = free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    received: list[TlxResponse] = []
    view = SubjectView(server, lambda r: received.append(r), rng=random.Random(5))
    view.open_questionnaire("Block 1 of 4 finished")
    raw = RawViserClient(f"ws://127.0.0.1:{port}")
    try:
        submit = raw.find("Submit questionnaire")
        raw.click(raw.find("Keep at 50"))  # hidden: no scale was named yet
        raw.click(submit)  # hidden and nothing rated
        wait_until(lambda: "Not submitted" in _notes(raw) and "not rated yet" in _notes(raw))
        raw.click(raw.find("Continue to the comparisons"))
        wait_until(lambda: "Please rate every scale first" in _notes(raw))
        assert view.tlx.untouched == list(SUBSCALES)

        sliders = {key: raw.find(TITLES[key]) for key in SUBSCALES}
        for uuid in sliders.values():
            raw.set(uuid, 40)
        wait_until(lambda: view.tlx.untouched == [])
        raw.click(raw.find("Continue to the comparisons"))
        wait_until(lambda: "Comparison 1 of 15" in _notes(raw))
        titles = set(TITLES.values())
        left = next(
            u for u, e in raw.elements("GuiButtonMessage").items() if e["props"]["label"] in titles
        )
        for _ in range(len(PAIRS)):
            pos = view.tlx._pos
            raw.click(left)
            wait_until(lambda p=pos: view.tlx._pos == p + 1)
        wait_until(lambda: "Ready to submit" in _notes(raw))

        for bad in (37, 500, -5):
            why = f"Mental Demand is {bad}, but ratings go from 0 to 100 in steps of 5"
            raw.set(sliders["mental"], bad)
            wait_until(lambda b=bad: view.tlx._sliders["mental"].value == b)
            raw.click(submit)
            wait_until(lambda w=why: w in _notes(raw))
            raw.click(raw.find("Continue to the comparisons"))  # back to the review
            wait_until(lambda: "Ready to submit" in _notes(raw) or view.tlx._pos == 15)
            assert received == [] and not view.tlx.submitted
        raw.set(sliders["mental"], 45)
        wait_until(lambda: view.tlx._sliders["mental"].value == 45)
        raw.click(submit)
        wait_until(lambda: len(received) == 1)
        assert received[0].ratings == {**dict.fromkeys(SUBSCALES, 40), "mental": 45}
        raw.click(submit)  # a second press stores nothing more
        time.sleep(0.3)
        assert len(received) == 1
    finally:
        raw.close()
        server.stop()
