"""Trial review and export on the dashboard.

Review: pick a recorded trial, open it, scrub with the time slider (or play it); the 3D scene and
the charts follow the slider. Export: download one subject's BIDS-like archive. As elsewhere,
the panel only calls ``on_action(action, client)`` (ui/actions.py) and shows what it is given.
"""

from __future__ import annotations

import html
from collections.abc import Sequence

import viser

from .actions import (
    ExportStudy,
    ExportSubject,
    OnAction,
    ReviewClose,
    ReviewList,
    ReviewOpen,
    ReviewPlay,
    ReviewSeek,
)

NO_TRIAL = "(no recorded trial)"


class ReviewPanel:
    """Trial picker, time slider and play toggle, in the current GUI container."""

    def __init__(self, gui: viser.GuiApi, on_action: OnAction) -> None:
        self._act = on_action
        self.trial = gui.add_dropdown("Recorded trial", (NO_TRIAL,), initial_value=NO_TRIAL)
        self.refresh = gui.add_button("Refresh list", color="gray")
        self.open = gui.add_button("Open trial", icon=viser.Icon.FOLDER_OPEN)
        self.time = gui.add_slider(
            "Time [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True
        )
        self.play = gui.add_checkbox("Play", False, disabled=True)
        self.live = gui.add_button("Back to live view", color="blue", disabled=True)
        self.info = gui.add_html("")
        self.refresh.on_click(lambda e: self._act(ReviewList(), e.client))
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

    def _scrub(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            self._act(ReviewSeek(float(self.time.value)), event.client)

    def set_trials(self, labels: Sequence[str]) -> None:
        """The recorded trials one can open."""
        opts = tuple(labels) or (NO_TRIAL,)
        if tuple(self.trial.options) != opts:
            self.trial.options = opts

    def opened(self, label: str, duration: float, summary: str) -> None:
        """A trial is open: enable the slider over [0, duration]."""
        self.time.max = max(0.01, round(duration, 2))
        self.time.value = 0.0
        self.time.disabled = False
        self.play.disabled = False
        self.live.disabled = False
        self.info.content = (
            f'<div data-testid="review-info" style="font-size:0.85em"><b>Reviewing</b> '
            f"{html.escape(label)}<br>{html.escape(summary)}</div>"
        )

    def closed(self) -> None:
        """Back to live: disable the slider."""
        self.play.value = False
        self.time.disabled = True
        self.play.disabled = True
        self.live.disabled = True
        self.info.content = ""

    def error(self, message: str) -> None:
        """Show why a trial cannot be opened."""
        self.info.content = (
            f'<div data-testid="review-error" style="color:#c92a2a;font-size:0.85em">'
            f"{html.escape(message)}</div>"
        )

    def at(self, t: float) -> None:
        """Move the slider (while playing) without calling back."""
        self.time.value = round(t, 2)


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
