"""Trial review and export on the dashboard.

Review: pick a recorded trial (the list follows the ledger), open it, scrub with the time
slider, play it at 0.25x, 1x or 4x, step by a frame or a second, jump between phase boundaries;
the 3D scene shows the arm at that time and every chart the whole trial with a cursor there. A
banner says whether the views show the live rig or a recorded trial. Export: download one
subject's BIDS-like archive, or the whole study's with its report; fit a digital twin of the
subject (its fit quality shown, the twin then offered as a force source). As elsewhere, the
panel only calls ``on_action(action, client)`` (ui/actions.py) and shows what it is given.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any, Literal

import viser

from .actions import (
    ExportStudy,
    ExportSubject,
    FitTwin,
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

    def opening(self, label: str, megabytes: float) -> None:
        """A trial's file is being read (a long trial's takes seconds)."""
        self.info.content = (
            f'<div data-testid="review-opening" style="font-size:0.85em"><b>Opening</b> '
            f"{html.escape(label)} ({megabytes:.1f} MB)...</div>"
        )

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
        self._messages = ProgressMessages(
            gui.add_progress_bar(0.0, visible=False), gui.add_html(""), "export-info"
        )
        self.download.on_click(lambda e: on_action(ExportSubject(self.picked()), e.client))
        self.study.on_click(lambda e: on_action(ExportStudy(), e.client))
        with gui.add_folder("Digital twin"):
            gui.add_markdown(
                "The virtual-subject hand model fitted to this subject's complete trials "
                "(`phri twin fit`): its fit quality here and in `twin_report.html`, the twin "
                "then a force source on the Study tab for simulated runs."
            )
            self.fit_twin = gui.add_button(
                "Fit a twin of this subject",
                icon=viser.Icon.USER_CHECK,
                hint="fit the hand model to the chosen subject's complete trials (a few "
                "seconds per trial); the subject's previous twin is replaced when it succeeds",
            )
            self.twin = ProgressMessages(
                gui.add_progress_bar(0.0, visible=False), gui.add_html(""), "twin-info"
            )
            self.twin_list = gui.add_html(twin_list_html((), ()))
        self.fit_twin.on_click(lambda e: on_action(FitTwin(self.picked()), e.client))

    def picked(self) -> str | None:
        """The subject picked under Export subject (None: none yet)."""
        return None if self.subject.value == "(none)" else self.subject.value

    def set_subjects(self, subjects: Sequence[str]) -> None:
        """The subjects one can export."""
        opts = tuple(subjects) or ("(none)",)
        if tuple(self.subject.options) != opts:
            self.subject.options = opts

    def say(self, text: str, error: bool = False, details: Sequence[str] = ()) -> None:
        """Show the outcome of an export (`details`: one line each, e.g. every trial left
        out with its reason); hides the progress bar."""
        self._messages.say(text, error, details)

    def twins(self, lines: Sequence[str], problems: Sequence[str] = ()) -> None:
        """The twins the console offers (one line each) and the twin files it cannot read."""
        self.twin_list.content = twin_list_html(lines, problems)

    def progress(self, fraction: float, text: str) -> None:
        """Show how far an export has come (0..1) and what it is doing."""
        self._messages.progress(fraction, text)


class ProgressMessages:
    """A long job's progress bar and outcome line (an export, a twin fit); `testid` marks the
    line for the page's tests."""

    def __init__(self, bar: Any, info: viser.GuiHtmlHandle, testid: str) -> None:
        self.bar, self.info, self.testid = bar, info, testid

    def say(self, text: str, error: bool = False, details: Sequence[str] = ()) -> None:
        """Show how the job ended (`details`: one line each); hides the progress bar."""
        self.bar.visible = False
        color = "#c92a2a" if error else "#2b8a3e"
        items = "".join(f"<li>{html.escape(d)}</li>" for d in details)
        listed = f'<ul style="margin:0.2em 0 0 1em;padding:0">{items}</ul>' if items else ""
        self.info.content = (
            f'<div data-testid="{self.testid}" style="color:{color};font-size:0.85em">'
            f"{html.escape(text)}{listed}</div>"
        )

    def progress(self, fraction: float, text: str) -> None:
        """Show how far the job has come (0..1) and what it is doing."""
        self.bar.value = round(100.0 * min(max(fraction, 0.0), 1.0), 1)
        self.bar.visible = True
        self.info.content = (
            f'<div data-testid="{self.testid}" style="font-size:0.85em">{html.escape(text)}</div>'
        )


def twin_list_html(lines: Sequence[str], problems: Sequence[str]) -> str:
    """The twins offered, one line each, and the twin files that could not be read."""
    items = "".join(f"<li>{html.escape(line)}</li>" for line in lines)
    items += "".join(f'<li style="color:#c92a2a">{html.escape(p)}</li>' for p in problems)
    if not items:
        return (
            '<div data-testid="twin-list" style="font-size:0.85em;color:#868e96">'
            "no twins in this data folder yet</div>"
        )
    return (
        '<div data-testid="twin-list" style="font-size:0.85em">Twins offered as force sources:'
        f'<ul style="margin:0.2em 0 0 1em;padding:0">{items}</ul></div>'
    )
