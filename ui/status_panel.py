"""The dashboard's status box: controller presence, loop rate and overruns, safety, force source.

The console fills a :class:`StatusInfo` about twice a second; the panel renders it as HTML and
offers the two controller-level buttons that are not part of a trial (release a safety hold,
tare the F/T sensor).
"""

from __future__ import annotations

import html
from collections.abc import Callable
from dataclasses import dataclass

import viser

Action = Callable[[str, dict, "viser.ClientHandle | None"], None]


@dataclass(frozen=True)
class StatusInfo:
    """What the status box shows."""

    connected: bool
    rate_hz: float | None = None
    overruns: int | None = None
    missed: int | None = None
    jitter_p99_ms: float | None = None
    duration_p99_ms: float | None = None
    trial_state: str = "-"
    holding: bool = False
    hold_reason: str = ""
    passive: bool = False
    force_source: str = "-"
    strategy: str = "-"
    protocol: str = "-"
    plant: str = "-"
    frames: int = 0
    dropped: int = 0
    invalid: int = 0
    recording: str = ""


def _badge(text: str, color: str) -> str:
    return (
        f'<span style="background:{color};color:white;border-radius:4px;padding:1px 6px;'
        f'font-weight:600">{html.escape(text)}</span>'
    )


def status_html(s: StatusInfo) -> str:
    """The status box as HTML."""
    if not s.connected:
        head = _badge("controller lost", "#c92a2a")
    else:
        head = _badge("controller connected", "#2b8a3e")
    if s.holding:
        safety = _badge("SAFETY HOLD", "#c92a2a") + " " + html.escape(s.hold_reason)
    elif s.passive:
        safety = _badge("passive gains forced", "#e67700")
    else:
        safety = _badge("ok", "#2b8a3e")

    def num(v: float | int | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    rows = [
        (
            "Loop",
            f"{num(s.rate_hz, '.1f')} Hz; overruns {num(s.overruns, 'd')}, "
            f"missed {num(s.missed, 'd')}",
        ),
        (
            "Timing p99",
            f"jitter {num(s.jitter_p99_ms, '.2f')} ms, tick {num(s.duration_p99_ms, '.2f')} ms",
        ),
        ("Safety", safety),
        ("Trial", html.escape(s.trial_state)),
        ("Force source", html.escape(s.force_source)),
        ("Strategy", html.escape(s.strategy.upper())),
        ("Protocol", html.escape(s.protocol or "-")),
        ("Plant", html.escape(s.plant)),
        ("Link", f"{s.frames} frames, {s.dropped} dropped, {s.invalid} invalid"),
    ]
    if s.recording:
        rows.append(("Recording", html.escape(s.recording)))
    body = "".join(
        f'<tr><td style="color:#868e96;padding-right:8px;white-space:nowrap">{k}</td>'
        f"<td>{v}</td></tr>"
        for k, v in rows
    )
    return (
        f'<div data-testid="status" style="font-size:0.85em;font-family:sans-serif">'
        f'<div style="margin-bottom:4px">{head}</div><table>{body}</table></div>'
    )


class StatusPanel:
    """Status box and the release/tare buttons, in the current GUI container."""

    def __init__(self, gui: viser.GuiApi, on_action: Action) -> None:
        self._html = gui.add_html(status_html(StatusInfo(connected=False)))
        self._last = ""
        with gui.add_folder(None):
            self.release = gui.add_button("Release safety hold", color="orange", disabled=True)
            self.tare = gui.add_button("Tare F/T sensor", color="gray")
        self.release.on_click(lambda e: on_action("release", {}, e.client))
        self.tare.on_click(lambda e: on_action("tare", {}, e.client))

    def show(self, info: StatusInfo) -> None:
        """Render `info` (no message when nothing changed)."""
        text = status_html(info)
        if text != self._last:
            self._last = text
            self._html.content = text
        disabled = not info.holding
        if self.release.disabled != disabled:
            self.release.disabled = disabled
