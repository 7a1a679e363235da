"""Helpers for the console's browser tests: headless Chromium through Playwright, viser widgets.

Debian's chromium (``/usr/bin/chromium``) is driven by Playwright for Python; Playwright's own
browser download is not used. Each browser gets a fresh profile folder.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from data.trialfiles.file_state import check_file
from data.trialfiles.reader import TrialData, read_trial
from tests.guide_screenshots import guide_copy
from tests.helpers_zenoh import free_ports  # n distinct free ports; also imported from here

CHROMIUM = os.environ.get("PHRI_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"


def need_browser() -> None:
    """Skip the test when Playwright or Chromium is missing."""
    pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no chromium at {CHROMIUM}")


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    return free_ports(1)[0]


@contextlib.contextmanager
def browser(width: int = 1500, height: int = 950, args: Sequence[str] = ()) -> Iterator[object]:
    """A headless Chromium BrowserContext with a fresh profile (`args`: more Chromium flags)."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="phri-chromium-")
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                profile,
                executable_path=CHROMIUM,
                args=[*CHROMIUM_ARGS, *args],
                headless=True,
                viewport={"width": width, "height": height},
                accept_downloads=True,
            )
            try:
                yield ctx
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def open_page(ctx: object, url: str, ready_text: str, timeout: float = 60.0) -> object:
    """A new tab at url, once `ready_text` is shown."""
    page = ctx.new_page()  # type: ignore[attr-defined]
    page.goto(url)
    page.get_by_text(ready_text).first.wait_for(timeout=timeout * 1000)
    return page


def _label_for(page: object, label: str) -> str:
    loc = page.locator("label", has_text=re.compile(rf"^{re.escape(label)}$")).first  # type: ignore[attr-defined]
    loc.wait_for(timeout=15000)
    target = loc.get_attribute("for")
    assert target, f"label {label!r} has no 'for'"
    return target


def slider_thumb(page: object, label: str) -> object:
    """The thumb (role=slider) of the viser slider labelled `label`."""
    return page.locator(f'[id="{_label_for(page, label)}"] [role="slider"]').first  # type: ignore[attr-defined]


def nudge_slider(page: object, label: str, steps: int, timeout: float = 20.0) -> None:
    """Move a slider by `steps` steps with the keyboard (negative: left), as a person watching
    it would: one key press at a time, each until the slider shows its next value, and again
    where a value came back late from the server and put it back a step. (Pressed in one burst
    on a loaded machine, the slider once ended a step short.) The first press gives the step."""
    thumb = slider_thumb(page, label)
    thumb.focus()  # type: ignore[attr-defined]

    def value() -> float:
        return float(thumb.get_attribute("aria-valuenow"))  # type: ignore[attr-defined]

    def press_and_wait(right: bool) -> None:
        before = value()
        thumb.press("ArrowRight" if right else "ArrowLeft")  # type: ignore[attr-defined]
        until = time.monotonic() + 2.0
        while value() == before and time.monotonic() < until:
            time.sleep(0.02)
        time.sleep(0.05)  # a late echo of the previous value shows by now

    if steps == 0:
        return
    start = value()
    press_and_wait(steps > 0)
    step = abs(value() - start)
    assert step > 0, f"slider {label!r} did not move from {start}"
    target = start + steps * step
    deadline = time.monotonic() + timeout
    while value() != target:
        assert time.monotonic() < deadline, f"slider {label!r} at {value()}, not {target}"
        press_and_wait(value() < target)


def row_of(page: object, label: str) -> object:
    """The row (label + control) of a viser input labelled `label`."""
    lab = page.locator("label", has_text=re.compile(rf"^{re.escape(label)}$")).first  # type: ignore[attr-defined]
    lab.wait_for(timeout=15000)
    return lab.locator("xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]")


def fill_text(page: object, label: str, value: str) -> None:
    """Type into the viser text/number input labelled `label` (then blur it)."""
    box = row_of(page, label).locator("input").first
    box.fill(value)
    box.press("Tab")


def select_option(page: object, label: str, option: str) -> None:
    """Pick an option of the viser dropdown labelled `label`."""
    box = row_of(page, label).locator("input").first
    box.click()
    page.get_by_role("option", name=option, exact=True).first.click()  # type: ignore[attr-defined]


#: The study panel's primary button while it starts a trial ("Start trial 2 of 4: MPVA",
#: "Repeat trial 2: MPVA (new run)").
START = re.compile(r"^(Start|Repeat) trial \d")


def button(page: object, name: str | re.Pattern) -> object:
    """A button by its exact visible name (or a pattern of it)."""
    return page.get_by_role("button", name=name, exact=True).first  # type: ignore[attr-defined]


#: The banners over the charts (review_panel.showing_html), in their own capitals: a string
#: given to wait_for_text matches in any case, and "Recorded trial" or "Live" would pass.
BANNER_RECORDED = re.compile(r"RECORDED: ")
BANNER_LIVE = re.compile(r"LIVE: ")


def wait_for_text(page: object, text: str | re.Pattern, timeout: float = 30.0) -> None:
    """Wait until `text` is visible on the page. Hidden matches are passed over: a tab that is
    not shown can hold the same words (get_by_text matches substrings, in any case)."""
    page.get_by_text(text).filter(visible=True).first.wait_for(timeout=timeout * 1000)  # type: ignore[attr-defined]


def screenshot(page: object, name: str) -> Path:
    """Save a screenshot under test-artifacts/ and return its path; one the user guide shows
    (tests/guide_screenshots.py) is also saved as the guide's picture."""
    ARTIFACTS.mkdir(exist_ok=True)
    out = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(out))  # type: ignore[attr-defined]
    guide = guide_copy(name)
    if guide is not None:
        guide.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out, guide)
    return out


def create_subject_and_plan(page: object, subject: str = "sub-01", protocol: str = "short_line"):
    """On the Study tab: create `subject` and plan its ses-01 on `protocol`."""
    fill_text(page, "New subject ID", subject)
    button(page, "Create subject").click()
    wait_for_text(page, f"subject {subject} created")
    select_option(page, "Protocol", protocol)
    button(page, "Plan session").click()
    wait_for_text(page, f"{subject} ses-01 planned on {protocol}")


def wait_until(predicate: object, timeout: float = 30.0, interval: float = 0.1) -> None:
    """Poll predicate() until true; AssertionError on timeout."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(interval)
    raise AssertionError(f"condition not met within {timeout} s: {predicate}")


def read_closed_trial(path: Path, timeout: float = 30.0, validate: bool = False) -> TrialData:
    """Read a trial file once the console has finished it. The ledger marks a trial ended
    before the console closes its file (a file stays open while its TLX is owed), so a test
    that saw the ledger's status waits here for the footer."""
    wait_until(lambda: check_file(path) == "finished", timeout)
    return read_trial(path, validate=validate)


# --------------------------------------------------------------------------------------------
# Real processes
# --------------------------------------------------------------------------------------------

SHORT_PROTOCOL = """\
name: {name}
description: short test protocol (straight line, {period} s cycles)
path:
  kind: line
  start: {start}
  end: {end}
period: {period}
cycles: [{cycles}]
settle: {settle}
reference_mode: timed
"""


def write_short_protocol(
    data_dir: Path,
    name: str = "short_line",
    period: float = 2.0,
    cycles: str = "assist",
    settle: float = 0.5,
    line: tuple[Sequence[float], Sequence[float]] = ((0.45, -0.10, 0.25), (0.45, 0.10, 0.25)),
) -> Path:
    """A quick straight-line protocol file in the data folder's protocols/ (test speed), the
    line from line[0] to line[1] [m]."""
    folder = Path(data_dir) / "protocols"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.yaml"
    path.write_text(
        SHORT_PROTOCOL.format(
            name=name,
            period=period,
            cycles=cycles,
            settle=settle,
            start=list(map(float, line[0])),
            end=list(map(float, line[1])),
        ),
        encoding="utf-8",
    )
    return path


def _raise_priority(nice: int, realtime: bool) -> None:  # runs in the child before exec
    try:
        if realtime:  # as phri demo does (phri/commands/demo.py: RT_PRIORITY)
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(10))
        elif nice:
            os.nice(nice)
    except (OSError, AttributeError):
        pass


def start_process(
    args: list[str],
    log_path: Path,
    ready: str,
    timeout: float = 90.0,
    nice: int = 0,
    realtime: bool = False,
):
    """Start `python -m phri.cli ARGS`, wait for `ready` in its log; the Popen. `nice` < 0 or
    `realtime` raise the child's scheduling priority when permitted (as a lab runs a
    controller), silently keeping the default otherwise."""
    import subprocess
    import sys

    log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "wb")  # noqa: SIM115 - closed by stop_process
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "phri.cli", *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=str(Path(__file__).resolve().parents[1]),
        start_new_session=True,
        preexec_fn=(lambda: _raise_priority(nice, realtime)) if (nice or realtime) else None,
    )
    proc._phri_log = log  # type: ignore[attr-defined]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        text = log_path.read_text(errors="replace")
        if ready in text:
            return proc
        if proc.poll() is not None:
            raise AssertionError(f"{args[0]} exited with {proc.returncode}:\n{text[-3000:]}")
        time.sleep(0.2)
    stop_process(proc)
    raise AssertionError(f"{args[0]} not ready within {timeout} s:\n{log_path.read_text()[-3000:]}")


def stop_process(proc, timeout: float = 20.0) -> int | None:
    """SIGTERM the process (then SIGKILL if it hangs); its exit code."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    log = getattr(proc, "_phri_log", None)
    if log is not None:
        log.close()
    return proc.returncode


def start_controller(
    port: int, rig: str, log_path: Path, *extra: str, nice: int = 0, realtime: bool = False
):
    """`phri controller` with the simulated arm on loopback port `port`, rig `rig`."""
    return start_process(
        ["controller", "--zenoh-port", str(port), "--rig", rig, *extra],
        log_path,
        "controller up",
        nice=nice,
        realtime=realtime,
    )


class Stack:
    """A real controller and a real console, each in its own process, on unique ports."""

    def __init__(
        self,
        root: Path,
        *,
        period: float = 3.0,
        cycles: str = "assist",
        settle: float = 0.5,
        nice: int = 0,
        realtime: bool = True,
        console_args: tuple[str, ...] = (),
        host: str = "127.0.0.1",
        scheme: str = "http",
        line: tuple[Sequence[float], Sequence[float]] | None = None,
        controller_args: tuple[str, ...] = (),
    ) -> None:
        """`period`, `cycles`, `settle` and `line` (start, end [m]) shape the short_line
        protocol the console offers; the rest, the processes (`controller_args`: more options
        of `phri controller`)."""
        self.root = Path(root)
        self.console_args = tuple(console_args)
        self.host, self.scheme = host, scheme  # where the pages are opened
        self.data = self.root / "data"
        shape = {} if line is None else {"line": line}
        write_short_protocol(self.data, period=period, cycles=cycles, settle=settle, **shape)
        # Timing for PNF trials: one slow lap (a ~1 m loop at < 0.5 m/s, the speed limit).
        write_short_protocol(self.data, name="short_pnf", period=6.0, settle=settle)
        self.zenoh_port, self.port, self.subject_port = free_ports(3)
        self.rig = f"t{os.getpid()}x{self.zenoh_port}"
        self.controller = start_controller(
            self.zenoh_port,
            self.rig,
            self.root / "controller.log",
            *controller_args,
            nice=nice,
            realtime=realtime,
        )
        try:
            self.console = self.start_console()
        except BaseException:
            stop_process(self.controller)
            raise

    def start_console(self, log_name: str = "console.log"):
        """Start `phri server` for this stack (again, after a crash: same ports, same data)."""
        self.console_log = self.root / log_name
        self.console = start_process(
            [
                "server",
                "--port",
                str(self.port),
                "--subject-port",
                str(self.subject_port),
                "--data",
                str(self.data),
                "--rig",
                self.rig,
                "--zenoh-port",
                str(self.zenoh_port),
                *self.console_args,
            ],
            self.console_log,
            "phri console: dashboard",
        )
        return self.console

    @property
    def token(self) -> str:
        """The dashboard's access token from the console's start banner."""
        m = re.search(r"dashboard access token (\S+)", self.console_log.read_text())
        assert m is not None, "the console printed no access token"
        return m.group(1)

    @property
    def dashboard_url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"

    @property
    def subject_url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.subject_port}"

    def ws_url(self, port: int) -> str:
        """The WebSocket URL of the page on `port` (ws:// or wss://)."""
        return f"{'wss' if self.scheme == 'https' else 'ws'}://{self.host}:{port}"

    def status(self):
        """The controller's Status, asked over Zenoh from this (test) process."""
        import zenoh

        from data.wire.commands import CommandReply
        from data.wire.keys import Keys, ZenohSettings
        from data.wire.records import decode

        conf = ZenohSettings.for_role("client", self.zenoh_port).apply(zenoh.Config())
        with zenoh.open(conf) as s:
            for reply in s.get(Keys(self.rig).cmd("status"), payload=b"{}", timeout=5.0):
                if reply.ok is not None:
                    return decode(CommandReply, reply.ok.payload.to_bytes()).status
        raise AssertionError("no status reply from the controller")

    @property
    def controller_realtime(self) -> bool:
        """Whether the controller got real-time priority (as `phri demo` gives it)."""
        try:
            return os.sched_getscheduler(self.controller.pid) == os.SCHED_RR
        except OSError:
            return False

    def close(self) -> tuple[int | None, int | None]:
        """Stop the console, then the controller; their exit codes."""
        rc_console = stop_process(self.console)
        rc_controller = stop_process(self.controller)
        return rc_console, rc_controller


# --------------------------------------------------------------------------------------------
# A raw viser client (no browser): what a modified or hostile page could send
# --------------------------------------------------------------------------------------------


class RawViserClient:
    """Speaks viser's WebSocket protocol directly: keeps every GUI element the server sends
    (shared and per-client, with their latest props) and sends any message, as a page that
    ignores the UI (disabled buttons, modals, value ranges) could. `record`: also keep every
    message received (:attr:`messages`) and every frame, decompressed (:attr:`frames`). `ssl`:
    the client SSL context for a ``wss://`` URL."""

    def __init__(
        self, url: str, timeout: float = 20.0, *, record: bool = False, ssl: object = None
    ) -> None:
        import threading

        import msgspec
        import viser
        import zstandard
        from websockets.sync.client import connect

        self._msgpack = msgspec.msgpack
        self._zstd = zstandard.ZstdDecompressor()
        self.ws = connect(
            url,
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            max_size=None,
            open_timeout=timeout,
            **({"ssl": ssl} if ssl is not None else {}),  # type: ignore[arg-type]
        )
        self.record = record
        self.messages: list[dict] = []  #: every message received (with record)
        self.frames: list[bytes] = []  #: every frame, its msgpack part decompressed (with record)
        self.gui: dict[str, dict] = {}  #: uuid -> {"type", "props", "value", "container"}
        self.modals: dict[str, str] = {}  #: uuid -> title
        self.types: set[str] = set()  #: every message type received
        self._lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        # viser registers a client (and runs its connect callbacks) at its first camera report.
        self.send(
            "ViewerCameraMessage",
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(1.0, 1.0, 1.0),
            fov=1.3,
            near=0.01,
            far=100.0,
            image_height=800,
            image_width=1200,
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        )

    def _read(self) -> None:
        while not self._closed:
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return
            if not isinstance(raw, bytes | bytearray):
                continue
            n = int.from_bytes(raw[8:16], "little")
            inner = self._zstd.decompress(bytes(raw[16 : 16 + n]))
            batch = self._msgpack.decode(inner)
            with self._lock:
                if self.record:
                    self.frames.append(bytes(raw[:16]) + inner + bytes(raw[16 + n :]))
                for msg in batch.get("messages", ()):
                    if self.record:
                        self.messages.append(msg)
                    self._note(msg)

    def _note(self, msg: dict) -> None:
        kind = msg.get("type", "")
        self.types.add(kind)
        if kind == "GuiModalMessage":
            self.modals[msg["uuid"]] = msg.get("title", "")
        elif kind == "GuiCloseModalMessage":
            self.modals.pop(msg.get("uuid", ""), None)
        elif kind == "GuiRemoveMessage":
            self.gui.pop(msg.get("uuid", ""), None)
        elif kind == "GuiUpdateMessage":
            el = self.gui.get(msg["uuid"])
            if el is not None:
                for k, v in msg.get("updates", {}).items():
                    if k == "value":
                        el["value"] = v
                    else:
                        el["props"][k] = v
        elif kind.startswith("Gui") and "uuid" in msg and "props" in msg:
            self.gui[msg["uuid"]] = {
                "type": kind,
                "props": dict(msg["props"]),
                "value": msg.get("value"),
                "container": msg.get("container_uuid"),
            }

    def send(self, kind: str, **fields: object) -> None:
        """Send one message of type `kind` (viser's message class name)."""
        self.ws.send(self._msgpack.encode({"type": kind, **fields}))

    def elements(self, kind: str | None = None) -> dict[str, dict]:
        """GUI elements seen so far (of one message type, e.g. 'GuiButtonMessage')."""
        with self._lock:
            return {
                u: {**e, "props": dict(e["props"])}
                for u, e in self.gui.items()
                if kind is None or e["type"] == kind
            }

    def find(self, label: str, kind: str | None = None, timeout: float = 20.0) -> str:
        """The uuid of the element labelled `label` (waits for it)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for u, e in self.elements(kind).items():
                if e["props"].get("label") == label:
                    return u
            time.sleep(0.05)
        raise AssertionError(f"no GUI element labelled {label!r} within {timeout} s")

    def value(self, uuid: str) -> object:
        """The latest value the server sent for an element."""
        with self._lock:
            return self.gui[uuid]["value"]

    def set(self, uuid: str, value: object) -> None:
        """Send a new value for an input (no range or type check, as a hostile page)."""
        self.send("GuiUpdateMessage", uuid=uuid, updates={"value": value})

    def click(self, uuid: str) -> None:
        """Press a button (disabled or not)."""
        self.send("GuiUpdateMessage", uuid=uuid, updates={"value": True})

    def close(self) -> None:
        """Close the connection."""
        self._closed = True
        try:
            self.ws.close()
        except Exception:
            pass
        self._thread.join(2.0)
