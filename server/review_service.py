"""The Review tab's service: which recorded trials can be opened, the one open, its time cursor
and playback, and what the dashboard's charts and 3D scene show of it.

The console's app routes the tab's actions here and asks, on each chart refresh, whether a
review is open (then the live views stay still) and to advance a playing review.
"""

from __future__ import annotations

from typing import Any

from data.study.ledger import Ledger
from data.trialfiles.layout import TrialFileError

from .review import TrialReview

#: Scene-path name the review's path is drawn under (the live path uses the protocol's name).
REVIEW_PATH_PREFIX = "review:"


class ReviewService:
    """Opens recorded trials from the ledger and shows them on the dashboard `dashboard`
    (its review panel, charts and scene); `show_path(name, points, closed)` draws a path in
    the scene under a name (the app's, so that it knows which path is drawn)."""

    def __init__(self, ledger: Ledger, dashboard: Any, show_path: Any) -> None:
        self.ledger = ledger
        self.dashboard = dashboard
        self._show_path = show_path
        self.review: TrialReview | None = None
        self.t = 0.0
        self.playing = False
        self._labels: dict[str, int] = {}

    @property
    def active(self) -> bool:
        """Whether a recorded trial is open (the live charts and scene then stay still)."""
        return self.review is not None

    def refresh_list(self) -> None:
        """List every recorded trial (newest first) in the review panel."""
        labels: dict[str, int] = {}
        for t in self.ledger.trials():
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
            self.dashboard.review.error("pick a recorded trial (Refresh list) first")
            return
        rec = self.ledger.trial(tid)
        try:
            review = TrialReview.open(self.ledger.mcap_file(rec), label)
        except (TrialFileError, OSError, KeyError) as exc:
            self.dashboard.review.error(str(exc))
            return
        self.review = review
        self.t = 0.0
        self.playing = False
        self.dashboard.review.opened(label, review.duration, review.summary())
        self.show()

    def seek(self, t: float) -> None:
        """Move the cursor to trial time t [s]."""
        self.t = float(t)
        self.show()

    def play(self, on: bool) -> None:
        """Start or stop playback (only with a trial open)."""
        self.playing = bool(on) and self.review is not None

    def close(self) -> None:
        """Back to the live views."""
        self.review = None
        self.playing = False
        self.dashboard.review.closed()

    def advance(self, dt: float) -> None:
        """Playback: move the cursor by dt [s], stopping at the end."""
        review = self.review
        if review is None or not self.playing:
            return
        self.t = min(review.duration, self.t + dt)
        if self.t >= review.duration:
            self.playing = False
        self.dashboard.review.at(self.t)
        self.show()

    def show(self) -> None:
        """Draw the open trial at the cursor: pose, path, charts."""
        r = self.review
        if r is None:
            return
        d = self.dashboard
        d.scene.show_pose(r.pose(self.t))
        if r.path is not None:
            self._show_path(REVIEW_PATH_PREFIX + r.label, r.path, len(r.path) > 2)
        d.plots.update(r.window(self.t))
