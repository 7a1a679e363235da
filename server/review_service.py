"""The Review tab's service: which recorded trials can be opened, the one open, its time cursor
and playback, and what the dashboard's charts and 3D scene show of it.

The console's app routes the tab's actions here, keeps the list of trials current (from the
ledger, whenever the study's state changed), and calls :meth:`ReviewService.tick` from its UI
timer: it moves a playing cursor by the wall time elapsed times the speed, and redraws what the
cursor's move changed: the 3D scene at most every SCENE_PERIOD, the charts (whole trial plus
cursor) at most every PLOT_PERIOD, never when the cursor stood still. While a review is open
the live views stay still.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from data.study.ledger import Ledger
from data.trialfiles.layout import TrialFileError
from ui.review_panel import showing_html

from .review import TrialReview

#: Scene-path name the review's path is drawn under (the live path uses the protocol's name).
REVIEW_PATH_PREFIX = "review:"
SCENE_PERIOD = 0.05  # s between redraws of the arm at the cursor
PLOT_PERIOD = 0.25  # s between redraws of the charts' cursor


class ReviewService:
    """Opens recorded trials from the ledger and shows them on the dashboard `dashboard`
    (its review panel, charts, banner and scene); `show_path(name, points, closed)` draws a
    path in the scene under a name (the app's, so that it knows which path is drawn);
    `recording()` names the trial whose file is still being written (not listed yet)."""

    def __init__(
        self,
        ledger: Ledger,
        dashboard: Any,
        show_path: Any,
        recording: Callable[[], int | None] = lambda: None,
    ) -> None:
        self.ledger = ledger
        self._recording = recording
        self.dashboard = dashboard
        self._show_path = show_path
        self.review: TrialReview | None = None
        self.t = 0.0  #: the cursor [s, trial time]
        self.playing = False
        self.speed = 1.0
        self._labels: dict[str, int] = {}
        self._clock: float | None = None  # monotonic time of the last playback step
        self._drawn_scene: float | None = None
        self._drawn_plot: float | None = None
        self._scene_at = 0.0
        self._plot_at = 0.0

    @property
    def active(self) -> bool:
        """Whether a recorded trial is open (the live charts and scene then stay still)."""
        return self.review is not None

    def refresh_list(self) -> None:
        """List every recorded trial whose file is finished (newest first) in the review panel
        (sent when the list changed)."""
        labels: dict[str, int] = {}
        writing = self._recording()
        for t in self.ledger.trials():
            if t.trial_id == writing:
                continue
            if t.mcap_path and t.status in ("complete", "aborted", "interrupted"):
                kind = "PRACTICE " if t.practice else ""
                label = (
                    f"{kind}{t.subject_id} {t.session_id} run-{t.run:02d} {t.strategy.upper()} "
                    f"{t.protocol} ({t.status})"
                )
                labels[label] = t.trial_id
        self._labels = labels
        self.dashboard.review.set_trials(list(labels)[::-1])

    def open(self, label: str) -> None:
        """Open the trial listed as `label` at its start (an error shown in the panel if not)."""
        tid = self._labels.get(label)
        if tid is None:
            self.refresh_list()
            tid = self._labels.get(label)
        if tid is None:
            self.dashboard.review.error("pick a recorded trial first")
            return
        rec = self.ledger.trial(tid)
        try:
            path = self.ledger.mcap_file(rec)
            # Said first: reading a few minutes of trial takes a while (3 min of trial, 34 MB:
            # 17 s alone, 42 s in the console, on a 2-core machine).
            self.dashboard.review.opening(label, path.stat().st_size / 1e6 if path.is_file() else 0)
            review = TrialReview.open(path, label)
        except (TrialFileError, OSError, KeyError) as exc:
            self.dashboard.review.error(str(exc))
            return
        self.review = review
        self.t = review.start
        self.playing = False
        self._clock = None
        self._drawn_scene = self._drawn_plot = None
        self.dashboard.review.opened(label, review.start, review.end, review.summary())
        if review.path is not None:
            self._show_path(REVIEW_PATH_PREFIX + review.label, review.path, len(review.path) > 2)
        # drawn by the UI timer's next tick (all chart rebuilds happen on that one thread)

    def seek(self, t: float) -> None:
        """Move the cursor to trial time t [s] (drawn at the next tick)."""
        if self.review is not None:
            self.t = self.review.clamp(t)

    def step(self, frames: int = 0, seconds: float = 0.0) -> None:
        """Move the cursor by recorded frames and seconds; the slider follows."""
        r = self.review
        if r is None:
            return
        t = r.step(self.t, frames) if frames else self.t
        self._move(t + seconds)

    def jump(self, direction: int) -> None:
        """Move the cursor to the next (+1) or previous (-1) phase boundary."""
        if self.review is not None:
            self._move(self.review.jump(self.t, direction))

    def set_speed(self, speed: float) -> None:
        """Playback speed (x real time, > 0)."""
        if not speed > 0:
            raise ValueError(f"playback speed must be > 0, not {speed}")
        self.speed = float(speed)

    def play(self, on: bool) -> None:
        """Start or stop playback (only with a trial open); from the end it starts over."""
        r = self.review
        self.playing = bool(on) and r is not None
        self._clock = None
        if self.playing and r is not None and self.t >= r.end:
            self.t = r.start

    def close(self) -> None:
        """Back to the live views."""
        self.review = None
        self.playing = False
        self.dashboard.review.closed()
        self.dashboard.showing.content = showing_html(None)

    def _move(self, t: float) -> None:
        r = self.review
        assert r is not None
        self.t = r.clamp(t)
        self.dashboard.review.at(self.t)

    def tick(self, now: float | None = None) -> None:
        """From the UI timer: advance a playing cursor, redraw what its move changed."""
        r = self.review
        if r is None:
            return
        now = time.monotonic() if now is None else now
        if self.playing:
            if self._clock is not None:
                self._move(self.t + (now - self._clock) * self.speed)
                if self.t >= r.end:
                    self.playing = False
                    self.dashboard.review.playing(False)
            self._clock = now
        self._redraw(now)

    def _redraw(self, now: float) -> None:
        """Draw the open trial at the cursor: the arm and poses, the charts' cursor, the
        banner; each only when the cursor moved and its period has passed."""
        r = self.review
        if r is None:
            return
        d = self.dashboard
        if self.t != self._drawn_scene and now >= self._scene_at:
            self._drawn_scene, self._scene_at = self.t, now + SCENE_PERIOD
            d.scene.show_pose(r.pose(self.t))
        if self.t != self._drawn_plot and now >= self._plot_at:
            self._drawn_plot, self._plot_at = self.t, now + PLOT_PERIOD
            d.plots.show_recorded(r.overview(), self.t, (r.start, r.end))
            text = showing_html(r.label, self.t, r.phase_at(self.t))
            d.showing.content = text
            d.review.showing.content = text
