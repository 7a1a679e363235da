""" "Be the subject": pick the mouse as the force source, drag the handle in the 3D scene with
the mouse (headless Chromium), and the simulated arm is pulled after it by the virtual spring."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from tests.console_support import (
    Stack,
    browser,
    need_browser,
    open_page,
    screenshot,
    select_option,
    wait_until,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# The dashboard's initial camera (ui/dashboard.py) and viser's default vertical field of view.
CAMERA = np.array([1.25, -1.05, 0.85])
LOOK_AT = np.array([0.3, 0.0, 0.3])
FOV = math.radians(75.0)
HANDLE_SCALE = 0.18  # ui/scene.py: arrow length of the handle [m]


class EePosition:
    """The end-effector position from the controller's state stream (a Zenoh subscriber)."""

    def __init__(self, stack: Stack) -> None:
        import zenoh

        from data.wire.frames import StateFrame
        from data.wire.keys import Keys, ZenohSettings
        from data.wire.records import decode

        self.p: np.ndarray | None = None
        self._lock = threading.Lock()
        conf = ZenohSettings.for_role("client", stack.zenoh_port).apply(zenoh.Config())
        self._session = zenoh.open(conf)

        def on_sample(sample: zenoh.Sample) -> None:
            frame = decode(StateFrame, sample.payload.to_bytes())
            with self._lock:
                self.p = np.array(frame.ee.p)

        self._sub = self._session.declare_subscriber(Keys(stack.rig).state, on_sample)

    def get(self) -> np.ndarray:
        wait_until(lambda: self.p is not None, 10)
        with self._lock:
            return self.p.copy()  # type: ignore[union-attr]

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()


def project(p: np.ndarray, box: dict) -> tuple[float, float]:
    """Pixel of world point p in the 3D canvas (pinhole camera, z up)."""
    f = LOOK_AT - CAMERA
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = p - CAMERA
    x, y, z = d @ r, d @ u, d @ f
    t = math.tan(FOV / 2)
    aspect = box["width"] / box["height"]
    nx, ny = x / (z * t * aspect), y / (z * t)
    return box["x"] + (nx + 1) / 2 * box["width"], box["y"] + (1 - ny) / 2 * box["height"]


def test_drag_the_handle_pulls_the_arm(tmp_path) -> None:
    need_browser()
    stack = Stack(tmp_path)
    ee = EePosition(stack)
    try:
        with browser() as ctx:
            page = open_page(ctx, stack.dashboard_url, "controller connected")
            select_option(page, "Force source", "mouse (be the subject)")
            wait_until(lambda: stack.status().force_source == "mouse", 15)
            time.sleep(1.5)  # the handle appears on the end effector
            start = ee.get()
            canvases = page.locator("canvas")
            box = max(
                (canvases.nth(i).bounding_box() for i in range(canvases.count())),
                key=lambda b: (
                    (b or {"width": 0, "height": 0})["width"] * (b or {"height": 0})["height"]
                ),
            )
            assert box is not None
            # Grab the handle's y arrow near its tip and pull it 12 cm further along +y.
            grab = start + np.array([0.0, 0.8 * HANDLE_SCALE, 0.0])
            drop = grab + np.array([0.0, 0.12, 0.0])
            (gx, gy), (dx, dy) = project(grab, box), project(drop, box)
            screenshot(page, "mouse_handle_before")
            page.mouse.move(gx, gy)
            page.mouse.down()
            for k in range(1, 21):
                page.mouse.move(gx + (dx - gx) * k / 20, gy + (dy - gy) * k / 20)
                time.sleep(0.03)
            time.sleep(1.0)
            page.mouse.up()
            wait_until(lambda: ee.get()[1] - start[1] > 0.02, 10)
            screenshot(page, "mouse_handle_after")
            moved = ee.get() - start
            assert moved[1] > 0.02, moved  # pulled along +y, after the handle
            assert abs(moved[0]) < moved[1] and abs(moved[2]) < moved[1], moved
    finally:
        ee.close()
        stack.close()
