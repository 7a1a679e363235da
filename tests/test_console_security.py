"""Who can do what with the console's pages, against the real processes.

- Both pages bind 127.0.0.1 unless told otherwise, and then ask for nothing.
- Bound to any other address (here 0.0.0.0, reached through 127.0.0.1 only), the dashboard asks
  every client for the access token printed at start; a client without it receives none of the
  dashboard's elements, and even one that speaks viser's protocol directly, ignores the modal
  and knows the elements' ids, changes nothing (no callback, no widget value, no file, no
  controller command). The token shows once in the console's output and nowhere else.
  (What such a client receives, message by message, on a lab address and over HTTPS:
  tests/test_console_lan.py.)
- The subject page holds no experimenter control, and whatever a client sends to it cannot
  start or stop a trial.
- viser's share button is absent on both pages, and share requests sent anyway are dropped.
- Subject and session IDs typed in the page are refused with an in-page message unless they are
  safe pseudonyms; nothing is created outside the data folder.
- An exported archive carries the pseudonym only: no host, user, folder path or token.
"""

from __future__ import annotations

import getpass
import io
import json
import re
import socket
import time
import zipfile
from pathlib import Path

import pytest
import viser

from data.study.ledger import Ledger
from data.trialfiles.reader import read_trial
from server.access import TokenChecker, check_token, is_loopback
from tests.console_support import (
    RawViserClient,
    Stack,
    button,
    fill_text,
    free_port,
    free_ports,
    need_browser,
    open_page,
    screenshot,
    select_option,
    start_process,
    stop_process,
    wait_for_text,
    wait_until,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SHARE_ICON = "svg.tabler-icon-share"  # viser's share button (ControlPanel.tsx, IconShare)
EXPERIMENTER_CONTROLS = (
    "Plan or open a session first",
    "Abort trial...",
    "Pause",
    "Move on",
    "Skip questionnaire...",
    "Ask the TLX again",
    "Create subject",
    "Plan session",
    "Release safety hold",
    "Tare F/T sensor",
    "Download export (zip)",
    "Run practice trial",
)
TLX_BUTTONS = {
    "Continue to the comparisons",
    "Back",
    "Submit questionnaire",
    "Back to the comparisons",
    "A",
    "B",
}


def listening(port: int) -> set[str]:
    """Local addresses with a listening TCP socket on `port` (from /proc/net/tcp{,6})."""
    out = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, hexport = local.split(":")
            if state != "0A" or int(hexport, 16) != port:
                continue
            if width == 8:
                out.add(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
            else:
                raw = b"".join(bytes.fromhex(addr[i : i + 8])[::-1] for i in range(0, 32, 8))
                out.add(socket.inet_ntop(socket.AF_INET6, raw))
    return out


def files_under(root: Path) -> set[str]:
    """Every path under root except logs (they grow) and the ledger's journal files."""
    return {
        str(p.relative_to(root))
        for p in root.rglob("*")
        if not p.name.endswith(".log")
        and "-journal" not in p.name
        and "-wal" not in p.name
        and "-shm" not in p.name
    }


def unlock(page, token: str) -> None:
    """Enter the access token in the dashboard's modal (if it still asks), then wait for the
    dashboard: it only starts to arrive now (as a page load does on loopback)."""
    if not page.get_by_text("Access token required").is_visible():
        return
    fill_text(page, "Access token", token)
    button(page, "Unlock").click()
    page.get_by_text("Access token required").wait_for(state="hidden", timeout=60000)
    page.get_by_text("Create subject").first.wait_for(timeout=60000)


# --------------------------------------------------------------------------------------------
# In-process pieces
# --------------------------------------------------------------------------------------------


def test_token_rules_and_checker() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert not is_loopback("lab-pc.local")  # a name may resolve to anything
    for bad, why in (("short", "12-256"), ("has a space in it", "printable"), ("é" * 12, "ASCII")):
        with pytest.raises(ValueError, match=why) as err:
            check_token(bad)
        assert bad not in str(err.value)  # the refusal never echoes the token
    now = [0.0]
    checker = TokenChecker("right-token-123", max_failures=3, window=60.0, clock=lambda: now[0])
    assert checker.check("10.0.0.1", "right-token-123").ok
    assert "wrong token" in checker.check("10.0.0.1", "right-token-12").message
    assert not checker.check("10.0.0.1", "right-token-1234").ok
    assert not checker.check("10.0.0.1", "").ok
    # Budget spent: even the right token is refused, unchecked, for that address only.
    assert "too many" in checker.check("10.0.0.1", "right-token-123").message
    assert checker.check("10.0.0.2", "right-token-123").ok
    now[0] = 61.0
    assert checker.check("10.0.0.1", "right-token-123").ok


def test_share_requests_are_dropped(monkeypatch) -> None:
    """A client that sends ShareUrlRequest (no button needed) opens no tunnel on a console
    page; on a plain viser server the same message would (the test's positive control). The
    tunnel call is replaced, so nothing ever leaves this machine."""
    from server.app import open_page_server

    calls: list[str] = []
    plain = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    console = open_page_server("127.0.0.1", free_port(), "dashboard")
    clients = []
    try:
        for name, srv in (("plain", plain), ("console", console)):
            monkeypatch.setattr(srv, "request_share_url", lambda n=name: calls.append(n))
            c = RawViserClient(f"ws://127.0.0.1:{srv.get_port()}")
            clients.append(c)
            wait_until(lambda c=c: "ReplayDoneMessage" in c.types, 10)
            c.send("ShareUrlRequest")
        wait_until(lambda: "plain" in calls, 10)
        time.sleep(0.5)
        assert calls == ["plain"]
    finally:
        for c in clients:
            c.close()
        plain.stop()
        console.stop()


def test_default_bind_is_loopback_without_token(tmp_path) -> None:
    zport, port, sport = free_ports(3)
    proc = start_process(
        ["server", "--port", str(port), "--subject-port", str(sport), "--data",
         str(tmp_path / "data"), "--rig", f"lb{zport}", "--zenoh-port", str(zport)],
        tmp_path / "console.log",
        "phri console: dashboard",
    )  # fmt: skip
    try:
        assert listening(port) == {"127.0.0.1"} and listening(sport) == {"127.0.0.1"}
        text = (tmp_path / "console.log").read_text()
        assert "access token" not in text and "phri: warning" not in text
        raw = RawViserClient(f"ws://127.0.0.1:{port}")
        try:
            fill = raw.find("New subject ID")
            raw.set(fill, "sub-03")
            raw.click(raw.find("Create subject"))
            with Ledger(tmp_path / "data") as led:
                wait_until(lambda: "sub-03" in led.subjects(), 15)
            assert not raw.modals  # nothing asked on loopback
        finally:
            raw.close()
    finally:
        assert stop_process(proc) == 0


# --------------------------------------------------------------------------------------------
# Bound to another address: one controller and one console for the tests below, in order
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    need_browser()
    s = Stack(
        tmp_path_factory.mktemp("security"),
        period=3.0,
        settle=0.5,
        console_args=("--host", "0.0.0.0"),
    )
    yield s
    rc = s.close()
    assert rc[0] == 0, s.console_log.read_text()[-3000:]


@pytest.fixture(scope="module")
def dash(stack, ctx):
    """One dashboard tab for the module (it starts locked)."""
    return open_page(ctx, stack.dashboard_url, "Access token required")


def test_dashboard_asks_for_the_token_subject_page_has_no_controls(stack, ctx, dash) -> None:
    assert listening(stack.port) == {"0.0.0.0"} and listening(stack.subject_port) == {"0.0.0.0"}
    token = stack.token
    assert len(token) >= 20
    page = dash
    screenshot(page, "security_token_modal")
    page.keyboard.press("Escape")  # the modal cannot be dismissed
    page.mouse.click(30, 30)
    time.sleep(0.3)
    assert page.get_by_text("Access token required").is_visible()
    fill_text(page, "Access token", token[:-1] + ("x" if token[-1] != "x" else "y"))
    button(page, "Unlock").click()
    wait_for_text(page, "wrong token")
    unlock(page, token)
    fill_text(page, "New subject ID", "sub-01")
    button(page, "Create subject").click()
    wait_for_text(page, "subject sub-01 created")
    assert token not in page.url
    # The token is printed once (the start banner) and written nowhere else.
    log = stack.console_log.read_text()
    assert log.count(token) == 1 and f"dashboard access token {token}" in log
    for f in stack.root.rglob("*"):
        if f.is_file() and f != stack.console_log:
            assert token.encode() not in f.read_bytes(), f

    # The subject page: no experimenter control in its DOM, no token asked, no share button.
    subject = open_page(ctx, stack.subject_url, "Please wait")
    for name in EXPERIMENTER_CONTROLS:
        assert subject.get_by_text(name, exact=True).count() == 0, name
    names = {b.inner_text().strip() for b in subject.get_by_role("button").all()}
    assert names <= TLX_BUTTONS | {""}, names
    assert subject.locator("input[type=text], textarea, select").count() == 0
    assert subject.get_by_text("Access token required").count() == 0

    # viser's share button: present on a plain viser page (so the check can fail), absent here.
    plain = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        other = ctx.new_page()
        other.goto(f"http://127.0.0.1:{plain.get_port()}")
        other.locator(SHARE_ICON).first.wait_for(timeout=30000)
        other.close()
    finally:
        plain.stop()
    assert page.locator(SHARE_ICON).count() == 0 and subject.locator(SHARE_ICON).count() == 0
    subject.close()


def _hostile_values(raw: RawViserClient, elements: dict[str, dict] | None = None) -> None:
    """From `raw`, set every input to a hostile value and press every button: of `elements`
    (ids learnt elsewhere), by default of the elements `raw` has received."""
    for uuid, el in (raw.elements() if elements is None else elements).items():
        kind, props = el["type"], el["props"]
        if kind == "GuiButtonMessage":
            raw.click(uuid)
        elif kind == "GuiTextMessage":
            raw.set(uuid, "../../fuzz")
        elif kind == "GuiNumberMessage":
            raw.set(uuid, 10_000)
        elif kind == "GuiCheckboxMessage":
            raw.set(uuid, not el["value"])
        elif kind == "GuiSliderMessage":
            raw.set(uuid, (props.get("max") or 0) + 1000)
        elif kind == "GuiDropdownMessage":
            raw.set(uuid, "../x")


def test_a_client_without_the_token_changes_nothing(stack) -> None:
    owner = RawViserClient(f"ws://127.0.0.1:{stack.port}")  # unlocks: it sees the true values
    intruder = RawViserClient(f"ws://127.0.0.1:{stack.port}")
    try:
        wait_until(lambda: "Access token required" in owner.modals.values(), 15)
        (owner_modal,) = owner.modals
        owner.set(owner.find("Access token"), stack.token)
        owner.click(owner.find("Unlock"))
        wait_until(lambda: not owner.modals, 15)
        wait_until(lambda: "Access token required" in intruder.modals.values(), 15)
        owner.find("Plan or open a session first")
        time.sleep(1.0)  # every element has arrived
        elements = {
            u: e
            for u, e in owner.elements().items()
            if u != owner_modal and e["container"] != owner_modal
        }
        shared = set(elements)
        # The intruder has its own modal and nothing else; it sends to the ids the owner got.
        (intruder_modal,) = intruder.modals
        assert all(e["container"] == intruder_modal for e in intruder.elements().values())
        before_values = {u: e["value"] for u, e in elements.items()}
        before_files = files_under(stack.root)
        before_status = stack.status()
        with Ledger(stack.data) as led:
            before_subjects = led.subjects()
        assert len([e for e in elements.values() if e["type"] == "GuiButtonMessage"]) > 15

        _hostile_values(intruder, elements)
        time.sleep(2.0)

        after_values = {u: e["value"] for u, e in owner.elements().items() if u in shared}
        assert after_values == before_values
        assert files_under(stack.root) == before_files
        with Ledger(stack.data) as led:
            assert led.subjects() == before_subjects
            assert led.sessions("sub-01") == []
        st = stack.status()
        assert (st.trial_state, st.protocol, st.force_source, st.strategy) == (
            before_status.trial_state,
            before_status.protocol,
            before_status.force_source,
            before_status.strategy,
        )
        # Positive control: the same messages from the client that entered the token act.
        owner.set(owner.find("New subject ID"), "sub-09")
        owner.click(owner.find("Create subject"))
        with Ledger(stack.data) as led:
            wait_until(lambda: "sub-09" in led.subjects(), 15)
    finally:
        intruder.close()
        owner.close()


BAD_SUBJECTS = ["../x", "sub-01/..", "sub-../x", "/etc/passwd", "Anna Smith", "sub 01",
                "sub-01\\..\\x", "sub-anna1", "sub-19850312"]  # fmt: skip


def test_subject_ids_never_reach_the_file_system(stack, dash) -> None:
    page = dash
    unlock(page, stack.token)
    parent = stack.root.parent
    outside_before = {p.name for p in parent.iterdir()}
    inside_before = files_under(stack.root)
    with Ledger(stack.data) as led:
        subjects_before = led.subjects()
    msg = page.get_by_test_id("study-message")
    for bad in BAD_SUBJECTS:
        fill_text(page, "New subject ID", bad)
        button(page, "Create subject").click()
        # The refusal names the value as typed (its repr) and says which rule it breaks.
        wait_until(lambda b=bad: f"subject id {b!r}" in msg.inner_text(), 10)
        assert msg.evaluate("e => getComputedStyle(e).color") == "rgb(201, 42, 42)", bad
        if bad == "../x":
            screenshot(page, "security_bad_subject_id")
    # A session ID that is a path is refused in the page too.
    select_option(page, "Subject", "sub-01")
    select_option(page, "Protocol", "short_line")
    fill_text(page, "Session ID", "ses-01/../../x")
    button(page, "Plan session").click()
    wait_for_text(page, re.compile(r"session id .* is not of the form ses-"))
    # An export of a subject that is a path (a value no dropdown offers, sent raw) is refused.
    raw = RawViserClient(f"ws://127.0.0.1:{stack.port}")
    try:
        wait_until(lambda: raw.modals, 15)
        raw.set(raw.find("Access token"), stack.token)
        raw.click(raw.find("Unlock"))
        wait_until(lambda: not raw.modals, 15)
        raw.set(raw.find("Export subject"), "../../x")
        raw.click(raw.find("Download export (zip)"))
        page.get_by_role("tab", name="Export").click()
        wait_for_text(page, re.compile(r"subject id '\.\./\.\./x' is not of the form"))
        page.get_by_role("tab", name="Study").click()
    finally:
        raw.close()
    with Ledger(stack.data) as led:
        assert led.subjects() == subjects_before
        assert led.sessions("sub-01") == []
    assert {p.name for p in parent.iterdir()} == outside_before
    assert files_under(stack.root) == inside_before


def test_subject_page_cannot_run_trials_export_is_pseudonymous(stack, dash) -> None:
    page = dash
    unlock(page, stack.token)
    select_option(page, "Subject", "sub-01")
    select_option(page, "Protocol", "short_line")
    fill_text(page, "Session ID", "ses-01")
    button(page, "Plan session").click()
    wait_for_text(page, "sub-01 ses-01 planned on short_line")
    raw = RawViserClient(f"ws://127.0.0.1:{stack.subject_port}")
    try:
        raw.find("Submit questionnaire")
        labels = {e["props"].get("label") for e in raw.elements().values()}
        assert not labels & set(EXPERIMENTER_CONTROLS), labels
        assert not raw.modals  # no token on the subject page
        # A practice trial (no questionnaire after it) on the 6.5 s protocol.
        select_option(page, "Protocol", "short_pnf")
        button(page, "Run practice trial").click()
        wait_until(lambda: stack.status().trial_state == "running", 60)
        # While it runs, a client of the subject page sends everything it can.
        for _ in range(3):
            _hostile_values(raw)
            time.sleep(0.2)
        assert stack.status().trial_state == "running"
    finally:
        raw.close()
    wait_for_text(page, re.compile("trial complete: FLA"), 40)
    with Ledger(stack.data) as led:
        (practice,) = [t for t in led.trials("sub-01") if t.order_index is None]
        assert practice.status == "complete"
        assert led.questionnaires("sub-01") == []

    # The archive carries the pseudonym only.
    page.get_by_role("tab", name="Export").click()
    select_option(page, "Export subject", "sub-01")
    with page.expect_download(timeout=60000) as dl:
        button(page, "Download export (zip)").click()
    data = Path(dl.value.path()).read_bytes()
    page.get_by_role("tab", name="Study").click()
    zf = zipfile.ZipFile(io.BytesIO(data))
    names = zf.namelist()
    assert any(n.endswith(".mcap") for n in names), names
    texts = {"(names)": "\n".join(names)}
    tmp = stack.root / "export-check"
    tmp.mkdir(exist_ok=True)
    for n in names:
        blob = zf.read(n)
        if n.endswith(".mcap"):
            f = tmp / Path(n).name
            f.write_bytes(blob)
            td = read_trial(f)
            texts[n] = json.dumps(
                {"metadata": td.metadata, "attachments": sorted(td.attachments),
                 "events": td.events.astype(str).to_dict("records")}, default=str
            )  # fmt: skip
        else:
            texts[n] = blob.decode("utf-8", "replace")
    participants = texts[next(n for n in names if n.endswith("participants.tsv"))]
    assert participants.split() == ["participant_id", "sub-01"]
    forbidden = {
        "host name": socket.gethostname(),
        "data folder": str(stack.data.resolve()),
        "test folder": str(stack.root.resolve()),
        "token": stack.token,
    }
    user = getpass.getuser()
    if len(user) >= 5:  # short account names (root, lab) are ordinary words in the files
        forbidden["user"] = user
    home = str(Path.home())
    if len(home) > 6:
        forbidden["home"] = home
    for name, text in texts.items():
        for what, value in forbidden.items():
            assert value not in text, f"{what} ({value}) in {name}"
        ids = set(re.findall(r"sub-[A-Za-z0-9]+", text))
        assert ids <= {"sub-01"}, (name, ids)
