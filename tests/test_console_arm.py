"""The dashboard's arm as it is, in headless Chromium against real processes: the console draws
the controller's robot geometry (dark links, the orange F/T sensor at the flange, the light grip)
where the arm stands, with the scene's legend beside it."""

from __future__ import annotations

import time

import numpy as np
import pytest
from PIL import Image

from controller.kinematics import Kinematics
from tests.console_support import (
    Stack,
    browser,
    need_browser,
    open_page,
    screenshot,
    wait_for_text,
    wait_until,
)
from tests.test_console_mouse import project

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _canvas_box(page) -> dict:
    canvases = page.locator("canvas")
    boxes = [canvases.nth(i).bounding_box() for i in range(canvases.count())]
    return max((b for b in boxes if b), key=lambda b: b["width"] * b["height"])


def _near(img: Image.Image, xy: tuple[float, float], test, radius: int = 5) -> bool:
    """Whether any pixel within `radius` of xy passes test((r, g, b))."""
    x0, y0 = int(round(xy[0])), int(round(xy[1]))
    for dx in range(-radius, radius + 1):
        for dy in range(-radius, radius + 1):
            if test(img.getpixel((x0 + dx, y0 + dy))[:3]):
                return True
    return False


def test_the_dashboard_draws_the_arm_from_its_geometry(tmp_path) -> None:
    need_browser()
    stack = Stack(tmp_path)
    try:
        kin = Kinematics.jaco2()
        with browser() as ctx:
            page = open_page(ctx, stack.dashboard_url, "controller connected")
            wait_until(lambda: "robot geometry:" in stack.console_log.read_text(), 30)
            wait_for_text(page, "3D scene legend")
            wait_for_text(page, "force: resisting")
            time.sleep(2.0)  # the link poses of a few frames have arrived and are drawn
            shot = screenshot(page, "dashboard_arm")
            box = _canvas_box(page)
            img = Image.open(shot).convert("RGB")
            q = kin.q_home
            flange, R = kin.frame_pose(q, "handle")
            sensor = flange + R @ np.array([0.0, 0.0, 0.01])  # the F/T cylinder's middle
            assert _near(img, project(sensor, box), lambda c: c[0] > 120 and c[0] - c[2] > 60), (
                "no orange F/T sensor at the flange"
            )
            for a, b in (("link_2", "link_3"), ("link_3", "link_4"), ("link_4", "link_5")):
                mid = 0.5 * (kin.frame_pose(q, a)[0] + kin.frame_pose(q, b)[0])
                assert _near(img, project(mid, box), lambda c: max(c) < 90), f"{a}-{b} not drawn"
            # Beside the arm, the scene's light background.
            beside = kin.frame_pose(q, "link_4")[0] + np.array([0.0, 0.0, 0.35])
            assert not _near(img, project(beside, box), lambda c: max(c) < 90, radius=2)
    finally:
        stack.close()
