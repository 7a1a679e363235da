"""The dashboard's Rig check tab: one button runs the check (nobody touching the handle), a table
shows each item passed or failed with the measured value and the limit it is held to. Two more
move the arm, each after the experimenter confirmed what it will do: the payload
identification (the wrist) and the dry run of the protocol's path. A folder sets the F/T
filter's cut-off and plots the force before and after it, live.

The console fills the rows (server/rig_check.py); nothing here measures or decides anything.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser


@dataclass(frozen=True)
class CheckItem:
    """One line of the rig check."""

    name: str
    passed: bool
    value: str
    limit: str


def rig_check_table(items: list[CheckItem] | None, when: str = "") -> str:
    """The table's HTML (None: never run)."""
    if items is None:
        return "<p><em>Not run yet. Keep hands off the handle, then run it.</em></p>"
    verdict = all(i.passed for i in items)
    color = "#2e7d32" if verdict else "#c62828"
    head = "".join(
        f"<th style='text-align:left;padding:0 6px'>{h}</th>"
        for h in ("item", "", "measured", "limit")
    )
    rows = []
    for i in items:
        mark = (
            "<span style='color:#2e7d32'>pass</span>"
            if i.passed
            else "<span style='color:#c62828'>FAIL</span>"
        )
        cells = (html.escape(i.name), mark, html.escape(i.value), html.escape(i.limit))
        rows.append(
            "<tr>" + "".join(f"<td style='padding:0 6px'>{c}</td>" for c in cells) + "</tr>"
        )
    title = f"<p style='color:{color}'><b>Rig check {'passed' if verdict else 'FAILED'}</b>"
    title += f" ({html.escape(when)})</p>" if when else "</p>"
    return f"{title}<table><tr>{head}</tr>{''.join(rows)}</table>"


#: A rig motion the tab offers: what the arm will do (ValueError: why it cannot start), and
#: the start once the experimenter confirmed (called with the client).
MotionControls = tuple[Callable[[], str], Callable[[Any], None]]

FILTER_COLORS = ("#adb5bd", "#1971c2")  # before, after


class RigCheckPanel:
    """The tab's controls. `on_run(client)` is called by the check's button. `payload` and
    `dry_run` (optional) are the two rig motions, each started only after a dialog showed
    what the arm will do and the experimenter confirmed; `on_filter(cutoff_hz)` (optional)
    sets the F/T filter (0: off), whose before/after plot :meth:`plot_filter` redraws."""

    def __init__(
        self,
        gui: viser.GuiApi,
        on_run: Callable[[Any], object],
        payload: MotionControls | None = None,
        dry_run: MotionControls | None = None,
        on_filter: Callable[[float], None] | None = None,
    ) -> None:
        gui.add_markdown(
            "Run before a session, with nobody touching the handle: the F/T stream, its noise "
            "floor and filter, the tare and the payload fit, the protocol's placement on the "
            "arm and a dry run of its path."
        )
        self.run = gui.add_button("Run rig check (hands off the handle)", color="blue")
        self.run.on_click(lambda e: on_run(e.client))
        self._table = gui.add_html(rig_check_table(None))
        self._session = gui.add_html("")
        self._payload = gui.add_html("")
        self.identify = self._motion_button(
            gui,
            payload,
            "Identify the handle's payload...",
            ("Move the wrist to identify the payload?", "Move the wrist (hands off)"),
            "the wrist is back",
            self.say_payload,
        )
        self._dry_run = gui.add_html("")
        self.dry_run = self._motion_button(
            gui,
            dry_run,
            "Dry run of the path...",
            (
                "Travel the protocol's path with nobody holding the handle?",
                "Travel the path (hands off)",
            ),
            "the arm rests at the path's start",
            self.say_dry_run,
        )
        self.cutoff: viser.GuiInputHandle[float] | None = None
        self._filter_line: viser.GuiHtmlHandle | None = None
        self._filter_now = ""
        self._filter_plot: viser.GuiUplotHandle | None = None
        if on_filter is not None:
            with gui.add_folder("F/T filter"):
                self.cutoff = gui.add_number(
                    "Cut-off [Hz] (0: off)", initial_value=0.0, min=0.0, step=0.5
                )
                apply = gui.add_button("Apply cut-off")
                cutoff = self.cutoff
                apply.on_click(lambda _: on_filter(float(cutoff.value)))
                self._filter_line = gui.add_html("")
                self._filter_state = gui.add_html("")
                empty = np.zeros(0)
                self._filter_plot = gui.add_uplot(
                    data=(empty, empty, empty),
                    series=(
                        {"label": "t [s]"},
                        {"label": "before", "stroke": FILTER_COLORS[0], "width": 1.5},
                        {"label": "after", "stroke": FILTER_COLORS[1], "width": 1.5},
                    ),
                    title="F/T force about its mean [N]",
                    # A fixed x range (see ui/plots.py: live charts on relative time).
                    scales={
                        "x": {"time": False, "auto": False, "range": (-2.0, 0.0)},
                        "y": {
                            "auto": True,
                            "range": {
                                "min": {"pad": 0.1, "soft": -0.1, "mode": 2},
                                "max": {"pad": 0.1, "soft": 0.1, "mode": 2},
                            },
                        },
                    },
                    axes=({"label": "time before now [s]", "labelSize": 14, "size": 34}, {}),
                    legend={"show": True, "live": False},
                    cursor={"show": False},
                    height=160,
                    aspect=2.0,
                )

    def show(self, items: list[CheckItem], when: str, note: str = "") -> None:
        """Show a result (`note`: where it was recorded)."""
        self._table.content = rig_check_table(items, when)
        if note:
            self.say_session(note)

    def say_session(self, text: str, warn: bool = False) -> None:
        """A line on the open session's rig check (`warn`: none run for it yet)."""
        color = "#e67700" if warn else "#495057"
        self._session.content = (
            f'<p data-testid="rig-check-session" style="color:{color};font-size:0.85em">'
            f"{html.escape(text)}</p>"
        )

    def say_payload(self, text: str, error: bool = False) -> None:
        """The payload identification's line: its progress, its fit or why it did not run."""
        self._payload.content = _line("rig-check-payload", text, error)

    def say_dry_run(self, text: str, error: bool = False) -> None:
        """The dry run's line: its progress, what it measured or why it stopped."""
        self._dry_run.content = _line("rig-check-dry-run", text, error)

    def say_filter(self, text: str, error: bool = False) -> None:
        """Why setting the filter failed ("": clear it; the setting itself shows below)."""
        if self._filter_line is not None:
            self._filter_line.content = _line("rig-check-filter", text, error)

    def show_filter_setting(self, described: str) -> None:
        """The controller's filter as its status says (shown when it changes)."""
        text = f"The controller filters now: {described}"
        if text != self._filter_now and self._filter_plot is not None:
            self._filter_now = text
            self._filter_state.content = _line("rig-check-filter-now", text, False)

    def plot_filter(self, t: np.ndarray, before: np.ndarray, after: np.ndarray, axis: str) -> None:
        """Redraw the before/after plot: times [s, to now] and the force on `axis` [N]."""
        if self._filter_plot is None:
            return
        self._filter_plot.data = (t, before, after)
        title = f"F/T force {axis} about its mean [N]"
        if self._filter_plot.title != title:
            self._filter_plot.title = title

    def _motion_button(
        self,
        gui: viser.GuiApi,
        controls: MotionControls | None,
        label: str,
        dialog: tuple[str, str],
        until: str,
        say: Callable[..., None],
    ) -> viser.GuiButtonHandle | None:
        """The button of a rig motion (None without `controls`): it opens the confirmation
        `dialog` (its title, its confirm button); `say` is the motion's line."""
        if controls is None:
            return None
        button = gui.add_button(label, color="orange")
        title, confirm = dialog
        button.on_click(lambda e: self._confirm(e.client, title, confirm, until, controls, say))
        return button

    def _confirm(
        self,
        client: Any,
        title: str,
        confirm_label: str,
        until: str,
        controls: MotionControls,
        say: Callable[..., None],
    ) -> None:
        """Say what the arm will do and start only on the experimenter's confirmation."""
        if client is None:
            return
        plan_of, start = controls
        try:
            plan = plan_of()
        except ValueError as exc:
            say(f"Not started: {exc}", error=True)
            return
        with client.gui.add_modal(title) as modal:
            client.gui.add_markdown(
                f"{html.escape(plan[:1].upper() + plan[1:])}.\n\n"
                f"Keep your hands off until {until}. **STOP** (or the S key) ends "
                "the motion at once."
            )
            confirm = client.gui.add_button(confirm_label, color="orange")
            cancel = client.gui.add_button("Cancel", color="gray")

            def go(_: viser.GuiEvent) -> None:
                modal.close()
                start(client)

            confirm.on_click(go)
            cancel.on_click(lambda _: modal.close())


def _line(testid: str, text: str, error: bool) -> str:
    color = "#c62828" if error else "#495057"
    return (
        f'<p data-testid="{testid}" style="color:{color}">{html.escape(text)}</p>' if text else ""
    )
