"""Trial review and export on the dashboard.

Review: pick a recorded trial (the list follows the ledger), open it, scrub with the time
slider, play it at 0.25x, 1x or 4x, step by a frame or a second, jump between phase boundaries;
the 3D scene shows the arm at that time and every chart the whole trial with a cursor there. A
banner says whether the views show the live rig or a recorded trial. Export: download one
subject's BIDS-like archive. As elsewhere, the panel only calls ``on_action(action, client)``
(ui/actions.py) and shows what it is given.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Literal

import viser

from .actions import (
    ExportStudy,
    ExportSubject,
    OnAction,
    ReviewClose,
    ReviewJump,
    ReviewOpen,
    ReviewPlay,
    ReviewSeek,
    ReviewSpeed,
    ReviewStep,
)

NO_TRIAL = "(no recorded trial)"
SPEEDS: dict[str, float] = {"0.25x": 0.25, "1x": 1.0, "4x": 4.0}
STEPS: dict[str, tuple[int, float]] = {
    "-1 s": (0, -1.0),
    "-1 frame": (-1, 0.0),
    "+1 frame": (1, 0.0),
    "+1 s": (0, 1.0),
}
JUMPS: dict[str, Literal[-1, 1]] = {"previous phase": -1, "next phase": 1}
#: [s] one arrow-key step of the time slider (the frame buttons step by one frame).
SLIDER_STEP = 0.1


def showing_html(recorded: str | None, t: float | None = None, phase: str = "") -> str:
    """What the charts and the 3D view show: the live rig, or a recorded trial at time t."""
    if recorded is None:
        return (
            '<div data-testid="showing" style="background:#2b8a3e;color:white;border-radius:6px;'
            'padding:4px 8px;font-size:0.85em;font-family:sans-serif"><b>LIVE</b>: the charts '
            "and the 3D view show the controller now</div>"
        )
    at = "" if t is None else f" at t = {t:.2f} s"
    what = f" ({html.escape(phase)})" if phase else ""
    return (
        '<div data-testid="showing" style="background:#e67700;color:white;border-radius:6px;'
        'padding:4px 8px;font-size:0.85em;font-family:sans-serif"><b>RECORDED</b>: '
        f"{html.escape(recorded)}{at}{what}. Live data is not shown; "
        "Review: Back to live view.</div>"
    )


class ReviewPanel:
    """Trial picker, time slider, playback, steps and phase jumps, in the current GUI
    container."""

    def __init__(self, gui: viser.GuiApi, on_action: OnAction) -> None:
        self._act = on_action
        self.showing = gui.add_html(showing_html(None))
        self.trial = gui.add_dropdown("Recorded trial", (NO_TRIAL,), initial_value=NO_TRIAL)
        self.open = gui.add_button("Open trial", icon=viser.Icon.FOLDER_OPEN)
        self.time = gui.add_slider(
            "Time [s]", min=0.0, max=1.0, step=SLIDER_STEP, initial_value=0.0, disabled=True
        )
        self.play = gui.add_checkbox("Play", False, disabled=True)
        self.speed = gui.add_button_group("Speed", tuple(SPEEDS), visible=False)
        self.step = gui.add_button_group("Step", tuple(STEPS), visible=False)
        self.jump = gui.add_button_group("Jump to", tuple(JUMPS), visible=False)
        self.live = gui.add_button("Back to live view", color="blue", disabled=True)
        self.info = gui.add_html("")
        self.open.on_click(lambda e: self._act(ReviewOpen(self.trial.value), e.client))
        self.live.on_click(lambda e: self._act(ReviewClose(), e.client))
        self.time.on_update(self._scrub)
        self.play.on_update(
            lambda e: (
                self._act(ReviewPlay(bool(self.play.value)), e.client)
                if e.client is not None
                else None
            )
        )
        self.speed.on_click(lambda e: self._act(ReviewSpeed(SPEEDS[self.speed.value]), e.client))
        self.step.on_click(lambda e: self._act(ReviewStep(*STEPS[self.step.value]), e.client))
        self.jump.on_click(lambda e: self._act(ReviewJump(JUMPS[self.jump.value]), e.client))
        self._controls = (self.time, self.play, self.live)
        self._groups = (self.speed, self.step, self.jump)  # shown only with a trial open

    def _scrub(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            self._act(ReviewSeek(float(self.time.value)), event.client)

    def set_trials(self, labels: Sequence[str]) -> None:
        """The recorded trials one can open (sent only when the list changed)."""
        opts = tuple(labels) or (NO_TRIAL,)
        if tuple(self.trial.options) != opts:
            self.trial.options = opts

    def opened(self, label: str, start: float, end: float, summary: str) -> None:
        """A trial is open: the slider over its trial time [start, end] s."""
        low = math.floor(start / SLIDER_STEP) * SLIDER_STEP  # key steps land on 0.1 s marks
        self.time.min = round(low, 2)
        self.time.max = max(round(low, 2) + SLIDER_STEP, round(end, 2))
        self.time.value = round(low, 2)
        for c in self._controls:
            c.disabled = False
        for g in self._groups:
            g.visible = True
        self.info.content = (
            f'<div data-testid="review-info" style="font-size:0.85em"><b>Reviewing</b> '
            f"{html.escape(label)}<br>{html.escape(summary)}</div>"
        )

    def closed(self) -> None:
        """Back to live: disable the review controls."""
        self.play.value = False
        for c in self._controls:
            c.disabled = True
        for g in self._groups:
            g.visible = False
        self.info.content = ""
        self.showing.content = showing_html(None)

    def error(self, message: str) -> None:
        """Show why a trial cannot be opened."""
        self.info.content = (
            f'<div data-testid="review-error" style="color:#c92a2a;font-size:0.85em">'
            f"{html.escape(message)}</div>"
        )

    def at(self, t: float) -> None:
        """Move the slider (while playing, stepping, jumping) without calling back."""
        value = round(t, 2)
        if self.time.value != value:
            self.time.value = value

    def playing(self, on: bool) -> None:
        """Tick or untick Play (playback reached the end)."""
        if bool(self.play.value) != on:
            self.play.value = on


class ExportPanel:
    """The subject archive and the whole study's (with its report), in the current GUI
    container."""

    def __init__(self, gui: viser.GuiApi, on_action: OnAction) -> None:
        self.subject = gui.add_dropdown("Export subject", ("(none)",), initial_value="(none)")
        self.download = gui.add_button("Download export (zip)", icon=viser.Icon.DOWNLOAD)
        self.study = gui.add_button(
            "Download the whole study (zip + report)",
            icon=viser.Icon.REPORT_ANALYTICS,
            hint="every subject in one archive, and report.html: Tables I/II, Figs. 3-5, the "
            "statistics across subjects",
        )
        self.info = gui.add_html("")
        self.download.on_click(
            lambda e: on_action(
                ExportSubject(None if self.subject.value == "(none)" else self.subject.value),
                e.client,
            )
        )
        self.study.on_click(lambda e: on_action(ExportStudy(), e.client))

    def set_subjects(self, subjects: Sequence[str]) -> None:
        """The subjects one can export."""
        opts = tuple(subjects) or ("(none)",)
        if tuple(self.subject.options) != opts:
            self.subject.options = opts

    def say(self, text: str, error: bool = False) -> None:
        """Show the outcome of an export."""
        color = "#c92a2a" if error else "#2b8a3e"
        self.info.content = (
            f'<div data-testid="export-info" style="color:{color};font-size:0.85em">'
            f"{html.escape(text)}</div>"
        )
