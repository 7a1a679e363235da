"""The subject's page (a tablet beside the robot): what to do now, progress, the NASA TLX.

It shows large prompts ("Move with the robot", "Now resist"), the cycle and a countdown, and
after each strategy block the TLX form. It has no experimenter control: the only inputs on the
page are the questionnaire's. What the page shows is pushed by the console through
:meth:`SubjectView.show`; the view itself holds no trial logic.
"""

from __future__ import annotations

import html
import math
import random
import threading
from dataclasses import dataclass

import viser

from .tlx_form import SubmitCallback, TlxForm

#: phase -> (headline, detail, colour) shown to the subject.
PROMPTS: dict[str, tuple[str, str, str]] = {
    "idle": ("Please wait", "The experimenter is preparing the next trial.", "#495057"),
    "ready": ("Get ready", "Hold the handle lightly. The trial starts soon.", "#1864ab"),
    "settle": ("Hold the handle", "Keep still: the robot is about to move.", "#1864ab"),
    "assist": ("Move with the robot", "Help the robot along its path.", "#2b8a3e"),
    "resist": ("Now resist", "Hold the robot back against its motion.", "#c92a2a"),
    "hold": ("Hold still", "The robot holds its position.", "#e67700"),
    "paused": ("Paused", "Relax your grip. The trial continues shortly.", "#e67700"),
    "done": ("Trial finished", "Thank you. You can let go of the handle.", "#495057"),
    "stopped": ("Trial stopped", "You can let go of the handle.", "#e67700"),
    "questionnaire": ("A few questions", "Please answer the questionnaire below.", "#1864ab"),
    "complete": ("Session complete", "Thank you for taking part.", "#2b8a3e"),
}


@dataclass(frozen=True)
class SubjectPrompt:
    """What the subject page shows: a phase of PROMPTS and the progress through the cycles."""

    phase: str = "idle"
    cycle: int = -1  #: 0-based cycle index, -1 outside the cycles
    n_cycles: int = 0
    cycle_left: float | None = None  #: seconds left in this cycle
    progress: float = 0.0  #: 0..1 of the trial
    block: str = ""  #: e.g. "Block 2 of 4"


def prompt_html(prompt: SubjectPrompt) -> str:
    """The big prompt box of a prompt (HTML)."""
    headline, detail, color = PROMPTS.get(prompt.phase, PROMPTS["idle"])
    extra = ""
    if prompt.n_cycles and prompt.cycle >= 0:
        left = (
            ""
            if prompt.cycle_left is None
            else f" &middot; {math.ceil(max(0.0, prompt.cycle_left))} s left"
        )
        extra = (
            f'<div style="font-size:1.6em;margin-top:0.4em">Cycle {prompt.cycle + 1} of '
            f"{prompt.n_cycles}{left}</div>"
        )
    block = (
        '<div style="font-size:1.1em;opacity:0.85;margin-top:0.3em">'
        f"{html.escape(prompt.block)}</div>"
        if prompt.block
        else ""
    )
    return (
        f'<div data-testid="subject-prompt" style="background:{color};color:white;'
        'border-radius:12px;padding:1.2em 1em;text-align:center;font-family:sans-serif">'
        '<div style="font-size:3.2em;font-weight:700;line-height:1.1">'
        f"{html.escape(headline)}</div>"
        f'<div style="font-size:1.4em;margin-top:0.4em">{html.escape(detail)}</div>'
        f"{extra}{block}</div>"
    )


class SubjectView:
    """Builds the subject page on its own viser server (a separate port from the dashboard)."""

    def __init__(
        self,
        server: viser.ViserServer,
        on_tlx_submit: SubmitCallback,
        *,
        rng: random.Random | None = None,
    ) -> None:
        self.server = server
        gui = server.gui
        gui.configure_theme(
            show_share_button=False, show_logo=False, control_width="large", dark_mode=False
        )
        gui.set_panel_label("Participant")
        gui.main_panel.dock_left()
        gui.main_panel.set_width(760)
        self._lock = threading.Lock()
        self._last: SubjectPrompt | None = None
        self._prompt = gui.add_html(prompt_html(SubjectPrompt()), order=0)
        self._progress = gui.add_progress_bar(0.0, order=1, color="blue")
        self.tlx = TlxForm(gui, on_tlx_submit, rng=rng, order=2)

    def show(self, prompt: SubjectPrompt) -> None:
        """Show a prompt (cheap when nothing changed)."""
        with self._lock:
            if prompt == self._last:
                return
            shown = self._last
            self._last = prompt
            text = prompt_html(prompt)
            if shown is None or prompt_html(shown) != text:
                self._prompt.content = text
            value = round(100.0 * min(1.0, max(0.0, prompt.progress)), 1)
            if self._progress.value != value:
                self._progress.value = value

    def open_questionnaire(self, title: str) -> None:
        """Show the TLX form (the prompt says so)."""
        self.tlx.open(title)

    def close_questionnaire(self) -> None:
        """Hide the TLX form."""
        self.tlx.close()
