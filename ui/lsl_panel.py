"""The dashboard's LSL tab: the Lab Streaming Layer streams found, live, each with a "record
with trials" switch.

The console fills a list of :class:`StreamStatus` once a second (server/lsl_record.py); the
table shows each stream's type, channels and nominal rate, its state (found, recording, lost,
refused, gone), the measured rate, the samples received and the samples missing, and why a
stream was refused. A switch appears for each stream the first time it is found.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

#: on_switch(stream name, record it, the client that switched).
OnSwitch = Callable[[str, bool, Any], None]

_COLORS = {"recording": "#2e7d32", "lost": "#c62828", "refused": "#c62828", "gone": "#757575"}


@dataclass(frozen=True)
class StreamStatus:
    """One LSL stream as the tab shows it."""

    name: str
    type: str
    channels: int
    nominal_rate: float
    channel_format: str
    host: str
    #: found (not recorded), recording, lost, refused, gone (no longer found, not recorded)
    state: str
    record: bool
    rate: float = 0.0  #: [samples/s] measured from the samples' timestamps over ~1 s
    samples: int = 0
    drops: int = 0  #: samples missing (timestamp gaps of a regular stream, chunks not queued)
    decimation: int = 1
    message: str = ""


def streams_table(rows: list[StreamStatus]) -> str:
    """The table's HTML (the streams in the order given)."""
    if not rows:
        return "<p><em>No LSL stream found on this machine yet.</em></p>"
    head = "".join(
        f"<th style='text-align:left;padding:0 6px'>{h}</th>"
        for h in ("stream", "type", "channels", "state", "rate", "samples", "drops")
    )
    body = []
    for r in rows:
        color = _COLORS.get(r.state, "#1565c0")
        state = f"<span style='color:{color}'>{html.escape(r.state)}</span>"
        if r.decimation > 1:
            state += f" (1 in {r.decimation})"
        nominal = f"{r.nominal_rate:g} Hz" if r.nominal_rate > 0 else "irregular"
        cells = (
            html.escape(r.name),
            html.escape(r.type),
            f"{r.channels} {html.escape(r.channel_format)} @ {nominal}",
            state,
            f"{r.rate:.0f}/s",
            str(r.samples),
            str(r.drops),
        )
        body.append("<tr>" + "".join(f"<td style='padding:0 6px'>{c}</td>" for c in cells))
        if r.message:
            body.append(
                f"<tr><td colspan=7 style='padding:0 6px;color:#c62828'>"
                f"{html.escape(r.message)}</td></tr>"
            )
    return f"<table style='font-size:0.85em'><tr>{head}</tr>{''.join(body)}</table>"


class LslPanel:
    """The streams table and one switch per stream (build inside the tab's context)."""

    def __init__(self, gui: viser.GuiApi, on_switch: OnSwitch) -> None:
        self.gui = gui
        self.on_switch = on_switch
        gui.add_markdown(
            "Streams of the Lab Streaming Layer found on this machine (see README, "
            "*Lab Streaming Layer*). A switched-on stream is recorded into every trial's file "
            "on `/lsl/<name>` and exported as BIDS `*_physio.tsv.gz`."
        )
        self.table = gui.add_html(streams_table([]))
        self.folder = gui.add_folder("Record with trials")
        self.switches: dict[str, Any] = {}
        self._shown = ""

    def update(self, rows: list[StreamStatus]) -> None:
        """Show the streams; add a switch for each new one; follow the recorder's choice."""
        text = streams_table(rows)
        if text != self._shown:
            self._shown = text
            self.table.content = text
        for r in rows:
            box = self.switches.get(r.name)
            if box is None:
                with self.folder:
                    box = self.gui.add_checkbox(r.name, initial_value=r.record)
                box.on_update(self._handler(r.name))
                self.switches[r.name] = box
            elif box.value != r.record:
                box.value = r.record

    def _handler(self, name: str) -> Callable[[Any], None]:
        def changed(event: Any) -> None:
            self.on_switch(name, bool(event.target.value), event.client)

        return changed
