"""The rig check run before a session: from the last two seconds of the controller's state and
its status, with nobody touching the handle, each item passes or fails with its measured value
and the limit it is held to. The result is shown in the dashboard's Rig check tab
(ui/rig_check_panel.py), stored for the open session in the ledger (a session whose check
failed or was never run says so in its export) and written into the metadata of every trial
of the session (`rig_check`).
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
from scipy.spatial.transform import Rotation

from data.study.ledger import Ledger
from data.wire.commands import DryRunRequest, FtFilterRequest, IdentifyPayloadRequest
from data.wire.events import Status
from data.wire.frames import StateFrame
from ui.rig_check_panel import CheckItem, RigCheckPanel

from .trial_state import ManagerSnapshot

log = logging.getLogger("phri.console.rig_check")

WINDOW = 2.0  # s of state the check looks at
MIN_RATE = 95.0  # Hz of state frames
MAX_NOISE = 0.3  # N: largest std of a raw force axis with nobody touching
MAX_FROZEN = 0.1  # share of ticks whose raw force repeats the previous one exactly
MAX_TARED = 0.5  # N: mean |f| after the tare (and the payload compensation)
MAX_PAYLOAD_RESIDUAL = 0.3  # N left by the payload fit over its orientations
MAX_FILTER_DELAY = 0.05  # s: the F/T filter's delay (below it, a 4.5 Hz 2nd-order cut-off)
#: What a dry run is held to: the reach check's own criteria (controller/reach.py), here met in
#: motion: within 1 cm of the path, and every joint 0.02 rad (twice the distance at which the
#: safety monitor holds the arm) inside its limits.
MAX_DRY_RUN_ERROR = 0.01  # m
MIN_DRY_RUN_MARGIN = 0.02  # rad
MOTION_WATCH = 180.0  # s: the longest the tab follows a rig motion's progress
FILTER_PLOT_PERIOD = 0.5  # s between redraws of the filter's before/after plot


@dataclass(frozen=True)
class RigMotion:
    """A motion the tab starts on a confirmed request: the controller's command and its
    request, the status field that tells its progress, and how that field's messages start
    while it runs and once it succeeded."""

    command: str
    request: type[IdentifyPayloadRequest] | type[DryRunRequest]
    progress: str
    running: str
    success: str


PAYLOAD_MOTION = RigMotion(
    "identify_payload", IdentifyPayloadRequest, "payload_message", "identifying", "payload:"
)
DRY_RUN_MOTION = RigMotion("dry_run", DryRunRequest, "dry_run_message", "dry run: ", "dry run done")


def filter_traces(frames: list[StateFrame]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The force before and after the controller's F/T filter, in the base frame, about their
    means, on the axis where the raw force is noisiest: times [s, to the last frame], before,
    after [N], and that axis (0-2). "Before" is the raw reading turned into the base frame
    (with nobody touching and the arm at rest, the payload and the tare only shift it)."""
    if len(frames) < 2:
        empty = np.zeros(0)
        return empty, empty, empty, 2
    t = np.array([f.t_ns for f in frames], dtype=np.float64)
    t = (t - t[-1]) * 1e-9
    raw = np.array([f.wrench.f_raw for f in frames])
    quats = [f.ee.quat or (1.0, 0.0, 0.0, 0.0) for f in frames]
    rot = Rotation.from_quat([(x, y, z, w) for w, x, y, z in quats])
    before = rot.apply(raw)
    after = np.array([f.wrench.f for f in frames])
    before -= before.mean(axis=0)
    after -= after.mean(axis=0)
    axis = int(before.std(axis=0).argmax())
    return t, before[:, axis], after[:, axis], axis


def check_rig(frames: list[StateFrame], status: Status | None) -> list[CheckItem]:
    """The items of a rig check on `frames` (oldest first) and the controller's `status`."""
    items: list[CheckItem] = []
    if len(frames) >= 2:
        span = (frames[-1].t_ns - frames[0].t_ns) * 1e-9
        rate = (len(frames) - 1) / span if span > 0 else 0.0  # as received here
    else:
        rate = 0.0
    items.append(
        CheckItem("state stream", rate >= MIN_RATE, f"{rate:.1f} Hz", f">= {MIN_RATE:g} Hz")
    )
    plant_ok = status is not None and status.plant_ok
    items.append(
        CheckItem(
            "F/T and joint states arriving",
            plant_ok,
            "yes" if plant_ok else ("no status" if status is None else "no"),
            "arriving (plant watchdog 150 ms)",
        )
    )
    if len(frames) >= 10:
        f_raw = np.array([f.wrench.f_raw for f in frames])
        noise = float(f_raw.std(axis=0).max())
        frozen = float(np.mean(np.all(np.diff(f_raw, axis=0) == 0.0, axis=1)))
        tared = float(np.linalg.norm(np.array([f.wrench.f for f in frames]), axis=1).mean())
        items += [
            CheckItem(
                "F/T noise floor", noise <= MAX_NOISE, f"{noise:.3f} N std", f"<= {MAX_NOISE:g} N"
            ),
            CheckItem(
                "F/T samples repeated",
                frozen <= MAX_FROZEN,
                f"{frozen * 100:.1f} % of ticks"
                + (
                    " (constant: no sensor noise at all, a stuck sensor or a simulator "
                    "without --ft-noise)"
                    if float(np.ptp(f_raw, axis=0).max()) == 0.0
                    else ""
                ),
                f"<= {MAX_FROZEN * 100:g} %",
            ),
            CheckItem("tare", tared <= MAX_TARED, f"{tared:.3f} N mean |f|", f"<= {MAX_TARED:g} N"),
        ]
        _, before, after, _ = filter_traces(frames)
        delay = status.ft_filter_delay if status is not None else 0.0
        items.append(
            CheckItem(
                "F/T filter",
                status is not None and delay <= MAX_FILTER_DELAY,
                f"{status.ft_filter if status is not None else 'unknown'}: "
                f"{before.std():.3f} -> {after.std():.3f} N std",
                f"delay <= {MAX_FILTER_DELAY * 1e3:g} ms",
            )
        )
    else:
        items.append(CheckItem("F/T readings", False, f"{len(frames)} ticks", ">= 10 ticks"))
    payload = status.payload if status is not None else None
    items.append(
        CheckItem(
            "payload identified",
            payload is not None and payload.residual_force <= MAX_PAYLOAD_RESIDUAL,
            "not identified (identify_payload)"
            if payload is None
            else f"{payload.mass:.3f} kg, {payload.residual_force:.2f} N left",
            f"fitted, <= {MAX_PAYLOAD_RESIDUAL:g} N left",
        )
    )
    protocol = status.protocol if status is not None else ""
    items.append(
        CheckItem(
            "protocol placed and reachable",
            bool(protocol),
            protocol or "none loaded",
            "loaded (the controller checks reach, workspace, joint margins)",
        )
    )
    items.append(dry_run_item(status))
    holding = status is None or status.holding
    items.append(
        CheckItem(
            "no safety hold",
            not holding,
            (status.hold_reason or "holding") if status is not None and holding else "none",
            "none",
        )
    )
    return items


def dry_run_item(status: Status | None) -> CheckItem:
    """The dry run of the loaded protocol's path, as the controller's status last reported it."""
    limit = (
        f"run, completed, <= {MAX_DRY_RUN_ERROR * 1e3:g} mm from the path, "
        f">= {MIN_DRY_RUN_MARGIN:g} rad from joint limits"
    )
    protocol = status.protocol if status is not None else ""
    dry = status.dry_run if status is not None else None
    if dry is None or dry.protocol != protocol:
        return CheckItem(
            "dry run of the path", False, f"not run for {protocol or 'no protocol'}", limit
        )
    if not dry.completed:
        return CheckItem("dry run of the path", False, f"stopped: {dry.reason}", limit)
    passed = dry.max_error <= MAX_DRY_RUN_ERROR and dry.min_joint_margin >= MIN_DRY_RUN_MARGIN
    value = (
        f"{dry.max_error * 1e3:.1f} mm from the path, joint {dry.closest_joint} "
        f"{dry.min_joint_margin:.3f} rad from its limit, {dry.max_force:.2f} N on the handle"
    )
    return CheckItem("dry run of the path", passed, value, limit)


class RigCheckSessions:
    """Where rig checks are kept: the `ledger`'s session open now (`snapshot()` says which),
    or, with none open, the next session opened; `tell(title, text)` reaches every dashboard."""

    def __init__(
        self,
        ledger: Ledger,
        snapshot: Callable[[], ManagerSnapshot],
        tell: Callable[[str, str], None],
    ) -> None:
        self.ledger = ledger
        self.snapshot = snapshot
        self.tell = tell
        self.pending: dict[str, Any] | None = None
        self.session: tuple[str | None, str | None] = (None, None)

    def record(self, result: dict[str, Any]) -> str:
        """Store a check for the open session (or keep it for the next one); where it went."""
        snap = self.snapshot()
        if snap.subject and snap.session:
            self.ledger.record_rig_check(snap.subject, snap.session, result)
            self.pending = None
            return f"recorded for {snap.subject} {snap.session}"
        self.pending = result
        return "no session open: it is recorded for the next session opened"


class RigCheckService:
    """Keeps the last WINDOW s of frames (`append`, from the ingest thread) and runs the check
    from the dashboard's tab. The result goes into `metadata` (the trial manager's extra
    metadata: every trial recorded after it) and to `sessions`, which keeps it with the open
    session. :meth:`on_snapshot` (a trial manager listener) offers the check for a session that
    has none and keeps the trials' metadata to the session's own check. With `command` (the
    controller client's `call`), the tab also sets the F/T filter (its before/after plot
    redrawn every FILTER_PLOT_PERIOD), and identifies the handle's payload and dry-runs the
    protocol's path on confirmed requests, following their progress."""

    def __init__(
        self,
        gui: viser.GuiApi,
        tabs: viser.GuiTabGroupHandle,
        status: Callable[[], Status | None],
        metadata: dict[str, Any],
        sessions: RigCheckSessions | None = None,
        command: Callable[[str, Any], Any] | None = None,
    ) -> None:
        self._frames: deque[StateFrame] = deque(maxlen=int(WINDOW * 100) + 1)
        self._lock = threading.Lock()
        self._status = status
        self._metadata = metadata
        self._sessions = sessions
        self._command = command
        self._closed = threading.Event()
        with tabs.add_tab("Rig check", viser.Icon.CHECKLIST):
            if command is None:
                self.panel = RigCheckPanel(gui, self.run)
            else:
                self.panel = RigCheckPanel(
                    gui,
                    self.run,
                    payload=(
                        lambda: self.motion_plan(PAYLOAD_MOTION),
                        lambda client: self.start_motion(PAYLOAD_MOTION),
                    ),
                    dry_run=(
                        lambda: self.motion_plan(DRY_RUN_MOTION),
                        lambda client: self.start_motion(DRY_RUN_MOTION),
                    ),
                    on_filter=self.set_filter,
                )
                threading.Thread(
                    target=self._plot_filter, name="phri-console-ft-filter", daemon=True
                ).start()

    def close(self) -> None:
        """Stop redrawing the filter's plot."""
        self._closed.set()

    def motion_plan(self, motion: RigMotion) -> str:
        """What a rig motion will do, as the controller says it; ValueError with the
        controller's reason when it cannot start (a trial, a hold, another motion)."""
        assert self._command is not None
        name = motion.command
        try:
            rep = self._command(name, motion.request(confirm=False))
        except Exception as exc:  # ControllerError: refused, or no controller
            said = str(exc)
            plan = re.search(rf"not started: (.*); send {name}", said)
            if plan is None:
                raise ValueError(said) from None
            return plan.group(1)
        raise ValueError(f"already running ({rep.message})")

    def start_motion(self, motion: RigMotion) -> None:
        """Start a confirmed rig motion and follow it on the tab until it ends."""
        assert self._command is not None
        name = motion.command
        say = self.panel.say_payload if motion is PAYLOAD_MOTION else self.panel.say_dry_run
        try:
            rep = self._command(name, motion.request(confirm=True))
        except Exception as exc:
            say(f"Not started: {exc}", error=True)
            return
        log.info("%s started from the dashboard: %s", name, rep.message)
        say(rep.message)
        threading.Thread(
            target=self._follow, args=(motion, say), name=f"phri-console-{name}", daemon=True
        ).start()

    def _follow(self, motion: RigMotion, say: Callable[..., None]) -> None:
        field, running, success = motion.progress, motion.running, motion.success
        end = time.monotonic() + MOTION_WATCH
        said = ""
        while time.monotonic() < end:
            time.sleep(0.5)
            status = self._status()
            text = str(getattr(status, field)) if status is not None else ""
            if text and text != said:
                said = text
                ended = not text.startswith(running)
                say(text, error=ended and not text.startswith(success))
            if said and not said.startswith(running):
                return
        say(f"no end seen within {MOTION_WATCH:g} s: {said}", error=True)

    def set_filter(self, cutoff_hz: float) -> None:
        """Set the controller's F/T filter (0: off) and say what it answered."""
        assert self._command is not None
        request = FtFilterRequest(cutoff_hz=cutoff_hz if cutoff_hz > 0 else None)
        try:
            rep = self._command("ft_filter", request)
        except Exception as exc:
            self.panel.say_filter(f"Not set: {exc}", error=True)
            return
        log.info("%s", rep.message)
        self.panel.say_filter("")  # the new setting shows from the next status on

    def _plot_filter(self) -> None:
        failed = ""
        while not self._closed.wait(FILTER_PLOT_PERIOD):
            with self._lock:
                frames = list(self._frames)
            try:
                t, before, after, axis = filter_traces(frames)
                if t.size >= 2:
                    self.panel.plot_filter(t, before, after, "xyz"[axis])
                status = self._status()
                if status is not None:
                    self.panel.show_filter_setting(status.ft_filter)
            except Exception as exc:  # a redraw must not end the thread (said once a cause)
                if repr(exc) != failed:
                    failed = repr(exc)
                    log.warning("the F/T filter plot was not redrawn: %s", exc)

    def append(self, frame: StateFrame) -> None:
        """One state frame (any thread; cheap)."""
        with self._lock:
            self._frames.append(frame)

    def run(self, client: Any = None) -> list[CheckItem]:
        """Check the rig now, show the result and record it for the trials to come."""
        with self._lock:
            frames = list(self._frames)
        items = check_rig(frames, self._status())
        when = time.strftime("%Y-%m-%d %H:%M:%S")
        result = {
            "passed": all(i.passed for i in items),
            "at": when,
            "items": [
                {"name": i.name, "passed": i.passed, "value": i.value, "limit": i.limit}
                for i in items
            ],
        }
        self._metadata["rig_check"] = result
        note = self._sessions.record(result) if self._sessions is not None else ""
        self.panel.show(items, when, note)
        return items

    def on_snapshot(self, snap: ManagerSnapshot) -> None:
        """The trial manager changed: when another session opened, store a check run before
        it, then carry its last check or offer one."""
        kept = self._sessions
        if kept is None or (snap.subject, snap.session) == kept.session:
            return
        kept.session = (snap.subject, snap.session)
        if not (snap.subject and snap.session):
            return
        pending, kept.pending = kept.pending, None
        if pending is not None:
            kept.ledger.record_rig_check(snap.subject, snap.session, pending)
        checks = kept.ledger.rig_checks(snap.subject, snap.session)
        label = f"{snap.subject} {snap.session}"
        offer = self.session_opened(label, checks[-1].result if checks else None)
        if offer:
            log.info("%s", offer)
            kept.tell("Rig check", offer)

    def session_opened(self, label: str, last: dict[str, Any] | None) -> str:
        """A session (`label`, e.g. "sub-01 ses-01") opened whose last rig check is `last`
        (None: none run for it): the trials get that check in their metadata, and a session
        without one is offered the check. The offer's text ("" when there is a check)."""
        if last is not None:
            self._metadata["rig_check"] = last
            self.panel.say_session(f"{label}: rig check {'passed' if last['passed'] else 'FAILED'}")
            return ""
        self._metadata.pop("rig_check", None)
        offer = (
            f"{label} has no rig check yet: run it on the Rig check tab (hands off the handle) "
            "before the first trial; a session without one says so in its export."
        )
        self.panel.say_session(offer, warn=True)
        return offer
