"""The STOP control: a red "hold now" button, and on the dashboard a keyboard shortcut too.

The button sits above every tab of the page it is on (the dashboard's right panel, the subject
screen's top), so it is in reach whatever tab is open; a press calls ``on_stop(client)``. The
console sends the controller's hold command (server/app.py); nothing here decides anything.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

#: The dashboard's STOP shortcut: the S key (ignored while typing in a text field).
STOP_KEY = "S"
STOP_LABEL = "STOP (hold the arm now)"

OnStop = Callable[["viser.ClientHandle | None"], None]


class StopControl:
    """A STOP button in the current GUI container, and optionally its keyboard shortcut."""

    def __init__(
        self,
        gui: viser.GuiApi,
        on_stop: OnStop,
        *,
        label: str = STOP_LABEL,
        hotkey: bool = True,
        order: float | None = None,
        visible: bool = True,
    ) -> None:
        self.button = gui.add_button(
            label,
            color="red",
            icon=viser.Icon.HAND_STOP,
            hint=f"Hold the arm at once, in or out of a trial (key {STOP_KEY})" if hotkey else None,
            order=order,
            visible=visible,
        )
        self.button.on_click(lambda e: on_stop(e.client))
        self.command: viser.CommandHandle | None = None
        if hotkey:
            self.command = gui.add_command(
                STOP_LABEL,
                description="Hold the arm at once; release it from the Live panel",
                hotkey=STOP_KEY,
                icon=viser.Icon.HAND_STOP,
            )
            self.command.on_trigger(lambda e: on_stop(e.client))

    @property
    def visible(self) -> bool:
        """Whether the button is shown."""
        return bool(self.button.visible)

    @visible.setter
    def visible(self, on: bool) -> None:
        if bool(self.button.visible) != on:
            self.button.visible = on
