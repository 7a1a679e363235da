""" "Be the subject", in headless Chromium against real processes: with the mouse as the force
source, dragging where the handle would be moves nothing outside a trial (idle, after a trial
ends, after an abort, after a hold and its release) and leaves no force applied; changing the
source while idle moves nothing; inside a mouse trial the drag pulls the arm after the handle."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from tests.console_support import (
    Stack,
    browser,
    button,
    create_subject_and_plan,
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
HOME_EE = np.array([0.45, 0.0, 0.25])  # the end effector at the Jaco-2's home pose [m]


class EePosition:
    """The end-effector position from the controller's state stream (a Zenoh subscriber)."""

    def __init__(self, stack: Stack) -> None:
        import zenoh

        from data.wire.frames import StateFrame
        from data.wire.keys import Keys, ZenohSettings
        from data.wire.records import decode

        self.p: np.ndarray | None = None
        self.f = np.zeros(3)
        self.dev = np.zeros(3)  # desired minus reference: the admittance's give
        self.peak_dev_z = 0.0  # the largest give upwards since the last reset_peak()
        self._lock = threading.Lock()
        conf = ZenohSettings.for_role("client", stack.zenoh_port).apply(zenoh.Config())
        self._session = zenoh.open(conf)

        def on_sample(sample: zenoh.Sample) -> None:
            frame = decode(StateFrame, sample.payload.to_bytes())
            with self._lock:
                self.p = np.array(frame.ee.p)
                self.f = np.array(frame.wrench.f)
                self.dev = np.subtract(frame.poses.p_d, frame.poses.p_r)
                self.peak_dev_z = max(self.peak_dev_z, float(self.dev[2]))

        self._sub = self._session.declare_subscriber(Keys(stack.rig).state, on_sample)

    def get(self) -> np.ndarray:
        wait_until(lambda: self.p is not None, 10)
        with self._lock:
            return self.p.copy()  # type: ignore[union-attr]

    def reset_peak(self) -> None:
        """Start watching for the largest upward give afresh."""
        with self._lock:
            self.peak_dev_z = 0.0

    def force(self) -> np.ndarray:
        """The human force on the handle in the latest frame [N]."""
        with self._lock:
            return self.f.copy()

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


def canvas_box(page) -> dict:
    """The 3D canvas's box on the page (the largest canvas)."""
    canvases = page.locator("canvas")
    box = max(
        (canvases.nth(i).bounding_box() for i in range(canvases.count())),
        key=lambda b: (b or {"width": 0, "height": 0})["width"] * (b or {"height": 0})["height"],
    )
    assert box is not None
    return box


def z_arrow_column(page, at: np.ndarray) -> tuple[float, float] | None:
    """Where the handle's z arrow is drawn, found on the page's image: the pinhole model above
    lands some 30 px from where the page draws the end effector, more than the arrow's grip
    (about 11 px wide: drei's PivotControls gives it a radius of 0.07 x the handle's size). In
    a window around the model's guess, the column with the most saturated blue pixels above
    the handle's origin is the arrow (the handle's blue plane square lies at the origin's
    height, the path line crosses the columns); the point halfway up its blue pixels is
    returned, or None when no column holds a run of them (no handle drawn)."""
    from io import BytesIO

    from PIL import Image

    box = canvas_box(page)
    ox, oy = project(at, box)
    x0, y0 = ox - 60.0, oy - 110.0
    clip = {"x": x0, "y": y0, "width": 120.0, "height": 90.0}  # rows above the origin
    img = np.asarray(Image.open(BytesIO(page.screenshot(clip=clip))).convert("RGB"), dtype=int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > 170) & (b - r > 100) & (b - g > 40)
    counts = blue.sum(axis=0)
    col = int(np.argmax(counts))
    if counts[col] < 15:
        return None
    rows = np.nonzero(blue[:, col])[0]
    return x0 + col, y0 + float(np.median(rows))


def drag_up(page, at: np.ndarray, name: str, along: float = 0.6) -> bool:
    """Grab the handle's z arrow (found on the page's image; where the pinhole model puts
    `along` of its length when not found) on the end effector at `at`, pull it 80 px up the
    screen, slowly, and let go. Whether the arrow was found."""
    found = z_arrow_column(page, at)
    gx, gy = found or project(at + np.array([0.0, 0.0, along * HANDLE_SCALE]), canvas_box(page))
    page.mouse.move(gx, gy)
    page.mouse.down()
    for k in range(1, 9):  # each move is slow while software WebGL redraws the handle
        page.mouse.move(gx, gy - 80.0 * k / 8)
        time.sleep(0.03)
    time.sleep(1.0)
    screenshot(page, name)
    page.mouse.up()
    return found is not None


def moves_nothing(page, ee: EePosition, name: str) -> None:
    """A drag outside a trial: the end effector stays within 1 mm, no force is left on it."""
    start = ee.get()
    drag_up(page, start, name)
    time.sleep(1.5)
    assert np.linalg.norm(ee.get() - start) < 1e-3, (name, ee.get() - start)
    assert np.linalg.norm(ee.force()) < 0.5, (name, ee.force())


def fresh_view(page) -> None:
    """Reload the dashboard: its camera back at the initial view, where `project` holds."""
    page.reload()
    page.get_by_text("controller connected").first.wait_for(timeout=60000)
    time.sleep(1.0)


def start_practice(page, stack: Stack) -> None:
    button(page, "Run practice trial").click()
    wait_until(lambda: stack.status().trial_state == "running", 60)


def test_the_mouse_moves_the_arm_only_in_a_mouse_trial(tmp_path) -> None:
    need_browser()
    # The line starts where the arm rests at home and is 2 cm long (the shortest a line may
    # be), so the end effector (and the handle on it) stays within 2 cm of it: a drag in a
    # trial lands on the handle's grip (a few pixels wide) however late it comes (a drag with
    # its screenshot took 20 s on a loaded machine; on a 15 cm line the arm had moved off from
    # under it). 10 s of settling, then three slow cycles: time enough to abort one where a
    # click takes seconds.
    stack = Stack(
        tmp_path,
        period=12.0,
        cycles="assist, assist, assist",
        settle=10.0,
        line=(HOME_EE, HOME_EE + np.array([0.0, 0.02, 0.0])),
    )
    ee = EePosition(stack)
    try:
        with browser() as ctx:
            page = open_page(ctx, stack.dashboard_url, "controller connected")
            create_subject_and_plan(page)
            select_option(page, "Force source", "mouse (be the subject)")
            wait_until(lambda: stack.status().force_source == "mouse", 15)
            time.sleep(1.0)
            moves_nothing(page, ee, "mouse_idle")
            fresh_view(page)  # the drag with no handle to grab turned the camera

            # Inside a mouse trial the drag pulls the arm up after the handle.
            start_practice(page, stack)
            time.sleep(3.0)  # settling, the arm at the line's start
            ee.reset_peak()
            # Should a press miss the arrow on a loaded machine (the drag then turns the
            # camera, which a reload resets), it is tried again further along it.
            for along in (0.6, 0.45, 0.75, 0.35):
                drag_up(page, ee.get(), "mouse_in_trial", along)
                if ee.peak_dev_z > 0.01 or stack.status().trial_state != "running":
                    break
                fresh_view(page)
            # The pull showed as the admittance's give upwards, off the reference (its peak:
            # on a loaded machine the drag may outlast the settling).
            assert ee.peak_dev_z > 0.01, ee.peak_dev_z
            # The trial ends: the pull goes with it; a drag after it moves nothing.
            wait_until(lambda: stack.status().trial_state == "done", 60)
            time.sleep(1.5)
            assert np.linalg.norm(ee.force()) < 0.5, ee.force()
            moves_nothing(page, ee, "mouse_done")
            fresh_view(page)

            # After an abort (at once: a drag with its screenshots can take half a minute on a
            # loaded machine, and the trial must still be running when the abort comes).
            start_practice(page, stack)
            button(page, "Abort trial...").click()
            button(page, "Abort the trial").click()
            wait_until(lambda: stack.status().trial_state != "running", 30)
            time.sleep(1.5)
            moves_nothing(page, ee, "mouse_after_abort")

            # After a hold and its release.
            page.locator("#phri-stop").click()
            wait_until(lambda: stack.status().holding, 10)
            rel = button(page, "Release safety hold")
            wait_until(lambda: rel.is_enabled(), 10)
            rel.click()
            wait_until(lambda: stack.status().trial_state == "idle", 10)
            moves_nothing(page, ee, "mouse_after_release")

            # A change of source while idle moves nothing.
            start = ee.get()
            select_option(page, "Force source", "virtual subject V01")
            time.sleep(3.0)
            assert np.linalg.norm(ee.get() - start) < 1e-3, ee.get() - start
            assert np.linalg.norm(ee.force()) < 0.5, ee.force()
    finally:
        ee.close()
        stack.close()
