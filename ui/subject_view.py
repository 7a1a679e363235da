"""The subject's page (a tablet beside the robot): what to do now, progress, the NASA TLX.

The page fills the tablet's screen: no 3D canvas and none of viser's own controls (the panel's
collapse arrow, its title bar with the settings gear, the notifications), only large prompts
("Move with the robot", "Now resist"), the round and a countdown, a thick progress bar and,
after each part of the session, the TLX form with sliders sized for a finger. A protocol may
add a STOP button (``subject_stop``) that holds the arm, and a simple drawing of the path, the
point the robot follows and the handle (``subject_feedback: path``). The page has no
experimenter control: its only inputs are STOP and the questionnaire's. What the page shows is
pushed by the console through :meth:`SubjectView.show`; the view itself holds no trial logic.
"""

from __future__ import annotations

import html
import math
import random
import re
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import viser

from .page_script import RECONNECT_ALWAYS, script_html
from .stop_control import OnStop, StopControl
from .tlx_form import SubmitCallback, TlxForm

#: phase -> (headline, detail, colour) shown to the subject. Red is the robot stopped alone:
#: no task the subject is asked to do shares its colour.
PROMPTS: dict[str, tuple[str, str, str]] = {
    "idle": ("Please wait", "The experimenter is preparing the next trial.", "#495057"),
    "ready": ("Get ready", "Hold the handle lightly. The trial starts soon.", "#1864ab"),
    "settle": ("Hold the handle", "Keep still: the robot is about to move.", "#1864ab"),
    "assist": ("Move with the robot", "Help the robot along its path.", "#2b8a3e"),
    "resist": ("Now resist", "Hold the robot back against its motion.", "#5f3dc4"),
    "hold": ("Hold still", "The robot holds its position.", "#e67700"),
    "paused": ("Paused", "Relax your grip. The trial continues shortly.", "#e67700"),
    "done": ("Trial finished", "Thank you. You can let go of the handle.", "#495057"),
    "stopped": ("Trial stopped", "You can let go of the handle.", "#e67700"),
    "holding": ("Robot stopped", "The robot holds still. The experimenter helps you.", "#c92a2a"),
    "questionnaire": ("A few questions", "Please answer the questions below.", "#1864ab"),
    "complete": ("Session complete", "Thank you for taking part.", "#2b8a3e"),
}

#: The page's own style: viser's canvas, panel controls and notifications are hidden; text,
#: buttons and sliders are sized for a tablet at arm's length. (Forcing the panel's own size
#: with CSS fights viser's dock layout and kept the browser busy: the panel's width is set
#: through viser instead, see PANEL_WIDTH.) Viser's dock always leaves CANVAS_STRIP px of
#: canvas beside the widest panel (its MIN_CANVAS_PX guard, client/src/dock/types.ts); with the
#: canvas hidden that is a blank strip at the right, so the panel's dock region is moved by half
#: of it to the middle of the screen: a transform moves it without a new layout, which the dock
#: would answer.
CANVAS_STRIP = 120
PAGE_CSS = f"""
<style>
canvas, [data-testid="floating-panel-handle"], [aria-label^="Collapse panel"],
[aria-label^="Expand panel"], .mantine-Notifications-root {{ display: none !important; }}
[data-dock-region] {{ transform: translateX({CANVAS_STRIP // 2}px); }}
[data-testid="floating-panel"] {{ font-size: 1.3rem; box-shadow: none !important;
  border: none !important; }}
[data-testid="floating-panel"] * {{ max-width: none; }}
[data-testid="floating-panel"] .mantine-Button-root {{ min-height: 3.6rem; }}
[data-testid="floating-panel"] .mantine-Button-label {{ font-size: 1.35rem !important; }}
[data-testid="floating-panel"] .mantine-Slider-root {{
  --slider-size: 0.9rem !important; padding: 1.2rem 0.8rem 3rem !important; }}
[data-testid="floating-panel"] .mantine-Slider-mark {{ display: none !important; }}
[data-testid="floating-panel"] .mantine-Slider-thumb {{
  width: 2.4rem !important; height: 2.4rem !important; border-radius: 50% !important;
  border: 4px solid white !important; box-shadow: 0 1px 4px rgba(0,0,0,0.4); }}
[data-testid="floating-panel"] .mantine-Slider-markLabel {{
  font-size: 1rem !important; margin-top: 0.9rem; }}
[data-testid="floating-panel"] input {{ font-size: 1.2rem !important; min-height: 2.4rem; }}
[data-testid="floating-panel"] label {{ font-size: 1.1rem !important; }}
[data-testid="floating-panel"] p, [data-testid="floating-panel"] td {{ font-size: 1.25rem; }}
</style>
"""

#: [px] the panel's width: wider than any tablet, so the dock gives it the screen.
PANEL_WIDTH = 4000

#: What the subject reads for the console's TLX titles ("Block 1 of 4 finished").
_BLOCK_TITLE = re.compile(r"^Block (\d+) of (\d+) finished")


def subject_title(title: str) -> str:
    """A TLX title in the subject's words: parts of the session, not strategy blocks."""
    m = _BLOCK_TITLE.match(title)
    if m:
        return f"Part {m.group(1)} of {m.group(2)} done: how was it?" + title[m.end() :]
    if title.startswith("After ") and ":" in title:  # "After FLA: how was it?" names a controller
        return "That part is done:" + title.split(":", 1)[1]
    return title


@dataclass(frozen=True)
class SubjectPrompt:
    """What the subject page shows: a phase of PROMPTS and the progress through the rounds."""

    phase: str = "idle"
    cycle: int = -1  #: 0-based cycle index, -1 outside the cycles
    n_cycles: int = 0
    cycle_left: float | None = None  #: seconds left in this cycle
    progress: float = 0.0  #: 0..1 of the trial
    block: str = ""  #: e.g. "Part 2 of 4" (the subject's words)


def prompt_html(prompt: SubjectPrompt) -> str:
    """The big prompt box of a prompt, with the round, the countdown and the progress (HTML)."""
    headline, detail, color = PROMPTS.get(prompt.phase, PROMPTS["idle"])
    compact = prompt.phase == "questionnaire"  # the form needs the screen
    extra = ""
    if prompt.n_cycles and prompt.cycle >= 0:
        left = (
            ""
            if prompt.cycle_left is None
            else (
                '<span data-testid="subject-countdown" style="font-weight:700">'
                f" &middot; {math.ceil(max(0.0, prompt.cycle_left))} s left</span>"
            )
        )
        extra = (
            '<div style="font-size:clamp(1.6rem,4.5vw,3rem);margin-top:0.4em">'
            f"Round {prompt.cycle + 1} of {prompt.n_cycles}{left}</div>"
        )
    block = (
        '<div style="font-size:clamp(1.1rem,2.6vw,1.6rem);opacity:0.9;margin-top:0.3em">'
        f"{html.escape(prompt.block)}</div>"
        if prompt.block
        else ""
    )
    pct = round(100.0 * min(1.0, max(0.0, prompt.progress)))
    bar = (
        ""
        if compact
        else (
            '<div data-testid="subject-progress" aria-label="progress" '
            'style="margin-top:0.8em;height:1.4rem;border-radius:0.7rem;'
            'background:rgba(255,255,255,0.3);overflow:hidden">'
            f'<div style="width:{pct}%;height:100%;background:white"></div></div>'
        )
    )
    size = "clamp(1.8rem,5vw,2.6rem)" if compact else "clamp(2.6rem,8vw,5.5rem)"
    pad = "0.5em 0.8em" if compact else "1.2em 1em"
    return (
        f'<div data-testid="subject-prompt" style="background:{color};color:white;'
        f'border-radius:16px;padding:{pad};text-align:center;font-family:sans-serif">'
        f'<div style="font-size:{size};font-weight:700;line-height:1.1">'
        f"{html.escape(headline)}</div>"
        f'<div style="font-size:clamp(1.2rem,3vw,2rem);margin-top:0.4em">'
        f"{html.escape(detail)}</div>"
        f"{extra}{block}{bar}</div>"
    )


@dataclass(frozen=True)
class FeedbackPicture:
    """The simple display of ``subject_feedback: path``: the path, the point the robot
    follows and the handle, seen from the subject's side (robot's y to the right, z up) [m]."""

    path: tuple[tuple[float, float, float], ...]
    reference: tuple[float, float, float] | None = None
    handle: tuple[float, float, float] | None = None


def feedback_svg(pic: FeedbackPicture, width: int = 800, height: int = 420) -> str:
    """The feedback picture as an SVG (HTML); the scale fits the path with a margin."""
    pts = np.asarray(pic.path, dtype=float).reshape(-1, 3)
    if len(pts) < 2:
        return ""
    uv = pts[:, [1, 2]]
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 0.1))
    center = (lo + hi) / 2.0
    scale = 0.8 * min(width, height) / span if span else 1.0
    scale = min(scale, 0.85 * width / max(float(hi[0] - lo[0]), 1e-6))

    def xy(p: Sequence[float]) -> tuple[float, float]:
        x = width / 2 + (float(p[1]) - center[0]) * scale
        y = height / 2 - (float(p[2]) - center[1]) * scale
        return round(x, 1), round(y, 1)

    line = " ".join(f"{x},{y}" for x, y in (xy(p) for p in pts))
    parts = [
        f'<polyline points="{line}" fill="none" stroke="#1971c2" stroke-width="10" '
        'stroke-linecap="round" stroke-linejoin="round" opacity="0.55"/>'
    ]
    if pic.reference is not None:
        x, y = xy(pic.reference)
        parts.append(f'<circle cx="{x}" cy="{y}" r="20" fill="#1971c2"/>')
    if pic.handle is not None:
        x, y = xy(pic.handle)
        parts.append(
            f'<circle cx="{x}" cy="{y}" r="16" fill="#fab005" stroke="#212529" stroke-width="4"/>'
        )
    legend = (
        '<div style="font-size:1.1rem;margin-top:0.2em;text-align:center">'
        '<span style="color:#1971c2">&#9679;</span> where the robot is going &nbsp; '
        '<span style="color:#fab005">&#9679;</span> your handle</div>'
    )
    return (
        '<div data-testid="subject-feedback" style="text-align:center">'
        f'<svg viewBox="0 0 {width} {height}" style="width:100%;max-height:42vh;'
        'background:#f1f3f5;border-radius:16px">' + "".join(parts) + "</svg>" + legend + "</div>"
    )


class SubjectView:
    """Builds the subject page on its own viser server (a separate port from the dashboard).

    on_stop: called when the subject presses STOP (shown only while :meth:`set_options` allows
    it)."""

    def __init__(
        self,
        server: viser.ViserServer,
        on_tlx_submit: SubmitCallback,
        *,
        on_stop: OnStop | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.server = server
        gui = server.gui
        gui.configure_theme(
            show_share_button=False, show_logo=False, control_width="large", dark_mode=False
        )
        gui.set_panel_label(None)
        gui.main_panel.dock_left()
        gui.main_panel.set_width(PANEL_WIDTH)
        self._lock = threading.Lock()
        self._last: SubjectPrompt | None = None
        self._shown_html = ""
        self._feedback_on = False
        self._feedback_html = ""
        gui.add_html(PAGE_CSS + script_html(RECONNECT_ALWAYS), order=-1)
        self.stop: StopControl | None = None
        if on_stop is not None:
            self.stop = StopControl(
                gui, on_stop, label="STOP the robot", hotkey=False, order=0, visible=False
            )
        self._prompt = gui.add_html(prompt_html(SubjectPrompt()), order=1)
        self._feedback = gui.add_html("", order=2, visible=False)
        self.tlx = TlxForm(gui, on_tlx_submit, rng=rng, order=3)

    def set_options(self, *, stop: bool, feedback: bool) -> None:
        """Show the STOP button and the path display or not (the trial's protocol decides)."""
        with self._lock:
            if self.stop is not None:
                self.stop.visible = stop
            if feedback != self._feedback_on:
                self._feedback_on = feedback
                self._feedback.visible = feedback

    def show(self, prompt: SubjectPrompt) -> None:
        """Show a prompt (cheap when nothing changed)."""
        with self._lock:
            if prompt == self._last:
                return
            self._last = prompt
            text = prompt_html(prompt)
            if text != self._shown_html:
                self._shown_html = text
                self._prompt.content = text

    def show_feedback(self, pic: FeedbackPicture | None) -> None:
        """Redraw the path display (only when it changed; hidden while a TLX is open)."""
        with self._lock:
            text = "" if pic is None else feedback_svg(pic)
            if text != self._feedback_html:
                self._feedback_html = text
                self._feedback.content = text
            visible = self._feedback_on and bool(text) and not self.tlx.is_open
            if bool(self._feedback.visible) != visible:
                self._feedback.visible = visible

    def open_questionnaire(self, title: str) -> None:
        """Show the TLX form (the prompt says so), titled in the subject's words."""
        self.tlx.open(subject_title(title))
        with self._lock:
            if self._feedback.visible:
                self._feedback.visible = False

    def close_questionnaire(self) -> None:
        """Hide the TLX form."""
        self.tlx.close()
