"""The console on a lab address, over HTTPS, as a colleague on the lab network meets it.

A network namespace made for this module has one interface, its loopback, which also carries
a private lab address (10.254.9.x/32); this test process enters it for the module (its main
thread only: ``setns``), so the controller, the console, the raw WebSocket clients and the
headless Chromium it starts all live there, and no packet leaves it. The console is bound to
the lab address (not loopback: it asks for the access token) with a certificate made at test
time for that address, so both pages are served over HTTPS only.

- Plain HTTP and ``ws://`` on the pages' ports get no page; the certificate verifies against the
  test's CA for the lab address.
- A raw client speaking viser's protocol without the token records every message from before a
  subject is created until a trial has run for 10 s: only its own token prompt arrives, and
  no message carries the subject or session id, a state value, a scene node or a file name.
  The experimenter's client, recording at the same time, receives all of them (so the check
  can fail). Buttons it presses with ids it learnt elsewhere (Export among them) do nothing,
  and it receives no file.
- No URL serves data: guessed paths of the data folder, the trial file and an archive are 404.
- A browser without the token shows only the prompt (screenshot); with it, the dashboard over
  ``wss://``; the subject view loads over HTTPS.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import socket
import ssl
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from data.study.ledger import Ledger
from tests.console_support import (
    START,
    RawViserClient,
    Stack,
    browser,
    button,
    fill_text,
    need_browser,
    screenshot,
    wait_for_text,
    wait_until,
)
from tests.test_zenoh_tls import make_certificates

pytestmark = [pytest.mark.browser, pytest.mark.slow]

CLONE_NEWNET = 0x40000000
SUBJECT, SESSION = "sub-77", "ses-01"
RECORD_RUNNING = 10.0  # [s] of a running trial the unauthenticated client records
#: What a client without the token may receive: its own modal and the page's look.
PROMPT_TYPES = {
    "GuiModalMessage",
    "GuiMarkdownMessage",
    "GuiTextMessage",
    "GuiButtonMessage",
    "GuiUpdateMessage",
    "ThemeConfigurationMessage",
    "SetGuiPanelLabelMessage",
}


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


def _setns(fd: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns: {os.strerror(err)}")


@pytest.fixture(scope="module")
def lab_address() -> Iterator[str]:
    """This process's main thread inside a fresh namespace whose only interface is its
    loopback, carrying a lab address too; that address."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CI runs this as root)")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 is not installed (scripts/setup.sh --test installs it)")
    name = f"phri-lan-{os.getpid() % 100000}"
    made = _ip("netns", "add", name)
    if made.returncode != 0:
        pytest.skip(f"ip netns is not available here: {made.stderr.strip()}")
    address = f"10.254.9.{1 + os.getpid() % 250}"
    home = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        for args in (("link", "set", "lo", "up"), ("addr", "add", f"{address}/32", "dev", "lo")):
            res = _ip("-n", name, *args)
            assert res.returncode == 0, res.stderr
        fd = os.open(f"/run/netns/{name}", os.O_RDONLY)
        try:
            _setns(fd)
        finally:
            os.close(fd)
        try:
            links = _ip("-o", "link", "show").stdout.splitlines()
            assert len(links) == 1 and ": lo:" in links[0], links  # nothing leads out
            yield address
        finally:
            _setns(home)
    finally:
        os.close(home)
        _ip("netns", "del", name)


@pytest.fixture(scope="module")
def certs(lab_address: str, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test's CA and a server certificate (controller.pem/.key) for the lab address."""
    d = tmp_path_factory.mktemp("lan-certs")
    make_certificates(d, server_ip=lab_address)
    return d


@pytest.fixture(scope="module")
def stack(lab_address: str, certs: Path, tmp_path_factory: pytest.TempPathFactory):
    need_browser()
    s = Stack(
        tmp_path_factory.mktemp("lan"),
        period=14.0,  # one 14 s cycle: the trial runs for longer than the recording
        settle=0.5,
        console_args=(
            "--host",
            lab_address,
            "--tls-cert",
            str(certs / "controller.pem"),
            "--tls-key",
            str(certs / "controller.key"),
        ),
        host=lab_address,
        scheme="https",
    )
    yield s
    rc = s.close()
    assert rc[0] == 0, s.console_log.read_text()[-3000:]


@pytest.fixture(scope="module")
def trusted(certs: Path) -> ssl.SSLContext:
    """A client context that trusts only the test's CA (and checks the address)."""
    return ssl.create_default_context(cafile=str(certs / "ca.pem"))


def unlocked_client(stack: Stack, trusted: ssl.SSLContext, record: bool = False):
    """A raw dashboard client that has entered the access token."""
    raw = RawViserClient(stack.ws_url(stack.port), record=record, ssl=trusted)
    wait_until(lambda: "Access token required" in raw.modals.values(), 20)
    raw.set(raw.find("Access token"), stack.token)
    raw.click(raw.find("Unlock"))
    wait_until(lambda: not raw.modals, 20)
    return raw


def test_only_https_is_served(stack: Stack, trusted: ssl.SSLContext, certs: Path) -> None:
    log = stack.console_log.read_text()
    assert f"dashboard https://{stack.host}:{stack.port}" in log
    assert "the pages are over HTTPS" in log and "plain HTTP" not in log
    for port in (stack.port, stack.subject_port):
        # Plain HTTP: the TLS server answers no page (the handshake fails, the link closes).
        with socket.create_connection((stack.host, port), timeout=10) as s:
            s.sendall(f"GET / HTTP/1.1\r\nHost: {stack.host}\r\n\r\n".encode())
            s.settimeout(10)
            reply = b""
            try:
                while chunk := s.recv(65536):
                    reply += chunk
            except (ConnectionResetError, TimeoutError):
                pass
        assert not reply.startswith(b"HTTP/") and b"<html" not in reply.lower(), reply[:200]
        with pytest.raises(Exception):  # noqa: B017 - any failure: no plain WebSocket
            RawViserClient(f"ws://{stack.host}:{port}", timeout=10)
        # HTTPS: the page, with a certificate the test's CA signed for this address.
        with urllib.request.urlopen(
            f"https://{stack.host}:{port}/", context=trusted, timeout=20
        ) as resp:
            assert resp.status == 200 and b"<html" in resp.read().lower()
        # A client that does not trust the lab's CA refuses the page.
        with pytest.raises(urllib.error.URLError, match="CERTIFICATE_VERIFY_FAILED"):
            urllib.request.urlopen(
                f"https://{stack.host}:{port}/", context=ssl.create_default_context(), timeout=20
            )


def _recorded_text(raw: RawViserClient) -> bytes:
    with raw._lock:
        return b"\n".join(raw.frames)


def test_a_client_without_the_token_receives_only_its_prompt(
    stack: Stack, trusted: ssl.SSLContext
) -> None:
    intruder = RawViserClient(stack.ws_url(stack.port), record=True, ssl=trusted)
    owner = unlocked_client(stack, trusted, record=True)
    try:
        wait_until(lambda: "Access token required" in intruder.modals.values(), 20)
        owner.set(owner.find("New subject ID"), SUBJECT)
        owner.click(owner.find("Create subject"))
        with Ledger(stack.data) as led:
            wait_until(lambda: SUBJECT in led.subjects(), 20)
        owner.set(owner.find("Protocol"), "short_line")
        time.sleep(0.5)
        owner.click(owner.find("Plan session"))
        with Ledger(stack.data) as led:
            wait_until(lambda: SESSION in led.sessions(SUBJECT), 20)

        def start_button() -> str | None:
            for uuid, el in owner.elements("GuiButtonMessage").items():
                label = el["props"].get("label") or ""
                if START.match(label) and not el["props"].get("disabled"):
                    return uuid
            return None

        # Enabled once the controller is ready and the plan has reached this client; on a
        # starved machine that can take a while.
        try:
            wait_until(lambda: start_button() is not None, 90)
        except AssertionError as e:
            buttons = [
                (el["props"].get("label"), el["props"].get("disabled"))
                for el in owner.elements("GuiButtonMessage").values()
            ]
            raise AssertionError(
                f"no enabled start button; buttons {buttons}\n"
                f"console: {stack.console_log.read_text()[-3000:]}\n"
                f"controller: {(stack.root / 'controller.log').read_text()[-3000:]}"
            ) from e
        owner.click(start_button())

        # The trial's state from the ledger (running from when its file opens), not from
        # stack.status(): Zenoh keeps one runtime per process, its threads in the network
        # namespace of the process's first session (an earlier test's, outside this one).
        def running_trial():
            with Ledger(stack.data) as led:
                found = [t for t in led.trials(SUBJECT, SESSION) if t.status == "running"]
                return found[0] if found else None

        wait_until(lambda: running_trial() is not None, 60)
        trial = running_trial()
        with Ledger(stack.data) as led:
            trial_file = led.mcap_file(trial)
        # While it runs, the intruder presses everything it has learnt of (Export included).
        shared = {u: e for u, e in owner.elements().items() if e["props"].get("label") != "Unlock"}
        for uuid, el in shared.items():
            if el["props"].get("label") == "Export subject":
                intruder.set(uuid, SUBJECT)
        for uuid, el in shared.items():
            if el["type"] == "GuiButtonMessage":
                intruder.click(uuid)
        time.sleep(RECORD_RUNNING)
        recorded_until = datetime.now(UTC)
    finally:
        intruder.close()
        owner.close()

    # Both clients recorded at least RECORD_RUNNING s of the running trial (it started after
    # they connected; it ran until the recording ended, or ended within it).
    with Ledger(stack.data) as led:
        done = led.trial(trial.trial_id)
    assert done.status in ("running", "complete") and done.started_at is not None, done
    started = datetime.fromisoformat(done.started_at)
    ended = datetime.fromisoformat(done.ended_at) if done.ended_at else recorded_until
    overlap = (min(ended, recorded_until) - started).total_seconds()
    assert overlap >= RECORD_RUNNING - 0.5, (overlap, done)

    seen, control = _recorded_text(intruder), _recorded_text(owner)
    forbidden = {
        "subject id": SUBJECT.encode(),
        "session id": SESSION.encode(),
        "state value": b"running",
        "strategy": b"FLA",
        "protocol": b"short_line",
        "scene node": b"/arm/links",
        "trial file": trial_file.name.encode(),
        "file suffix": b".mcap",
    }
    for what, value in forbidden.items():
        assert value in control, f"the experimenter's client got no {what} ({value!r})"
        assert value not in seen, f"{what} ({value!r}) sent to a client without the token"
    types = {m.get("type") for m in intruder.messages}
    assert types <= PROMPT_TYPES, types - PROMPT_TYPES
    modals = [m["uuid"] for m in intruder.messages if m.get("type") == "GuiModalMessage"]
    assert len(modals) == 1
    for m in intruder.messages:
        if "container_uuid" in m:
            assert m["container_uuid"] == modals[0], m
    own = {m["uuid"] for m in intruder.messages if "uuid" in m and "props" in m}
    for m in intruder.messages:
        if m.get("type") == "GuiUpdateMessage":
            assert m["uuid"] in own, m  # updates of its own prompt only
    assert sum(map(len, intruder.frames)) < 20_000  # the prompt, not a dashboard
    assert "FileTransferStartDownload" not in types
    with Ledger(stack.data) as led:
        assert led.subjects() == [SUBJECT] and led.sessions(SUBJECT) == [SESSION]
    assert not list(stack.root.rglob("*.zip"))  # the intruder's Export press made no archive


def test_no_url_serves_data(stack: Stack, trusted: ssl.SSLContext) -> None:
    with Ledger(stack.data) as led:
        (trial,) = [t for t in led.trials(SUBJECT, SESSION) if t.mcap_path]
        rel = str(trial.mcap_path)
    assert (stack.data / rel).is_file()
    guesses = [
        f"/{rel}",
        f"/{stack.data.name}/{rel}",
        f"/data/{rel}",
        f"/../{stack.data.name}/{rel}",
        "/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        f"/{SUBJECT}.zip",
        f"/exports/{SUBJECT}.zip",
        "/ledger.sqlite",
        f"/{Path(rel).name}",
    ]
    for path in guesses:
        for port in (stack.port, stack.subject_port):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(
                    f"https://{stack.host}:{port}{path}", context=trusted, timeout=20
                )
            assert err.value.code == 404, path
            assert b"MCAP" not in err.value.read()


def _spki_hash(cert: Path) -> str:
    """base64(SHA-256(SubjectPublicKeyInfo)) of a PEM certificate: the key Chromium trusts."""
    pub = subprocess.run(
        ["openssl", "x509", "-in", str(cert), "-pubkey", "-noout"],
        capture_output=True,
        check=True,
    ).stdout
    der = subprocess.run(
        ["openssl", "pkey", "-pubin", "-outform", "der"], input=pub, capture_output=True, check=True
    ).stdout
    import base64
    import hashlib

    return base64.b64encode(hashlib.sha256(der).digest()).decode()


def test_a_browser_without_the_token_shows_only_the_prompt(stack: Stack, certs: Path) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command (scripts/setup.sh --test installs it)")
    trust = f"--ignore-certificate-errors-spki-list={_spki_hash(certs / 'controller.pem')}"
    with browser(args=[trust]) as ctx:
        page = ctx.new_page()  # type: ignore[attr-defined]
        page.goto(stack.dashboard_url)
        page.get_by_text("Access token required").wait_for(timeout=60000)
        time.sleep(3.0)  # whatever else would come has come
        screenshot(page, "lan_token_prompt")
        text = page.locator("body").inner_text()
        for word in (SUBJECT, SESSION, "Study", "Create subject", "controller", "Tracking"):
            assert word not in text, f"{word!r} shown without the token"
        assert page.locator(".uplot").count() == 0 and page.get_by_role("tab").count() == 0
        # With the token: the whole dashboard arrives over wss://.
        fill_text(page, "Access token", stack.token)
        button(page, "Unlock").click()
        # The dashboard only starts to arrive now (as a page load does on loopback).
        page.get_by_text("Access token required").wait_for(state="hidden", timeout=60000)
        wait_for_text(page, re.compile(rf"{SUBJECT} {SESSION}"), 60)
        screenshot(page, "lan_dashboard_unlocked")
        assert page.locator(".uplot").count() > 0 and page.get_by_role("tab").count() > 0
        assert page.url.startswith("https://")
        subject = ctx.new_page()  # type: ignore[attr-defined]
        subject.goto(stack.subject_url)
        wait_for_text(subject, re.compile("Please wait|Get ready|A few questions|finished"), 60)
        assert subject.get_by_text("Access token required").count() == 0
        screenshot(subject, "lan_subject_view")


def test_certificate_files_are_checked(tmp_path: Path) -> None:
    """A missing, non-PEM, encrypted or mismatched certificate or key stops the console before
    it opens anything, with a message naming the flag and the file."""
    from server.app import ConsoleApp, ConsoleError, ConsoleOptions

    make_certificates(tmp_path)
    cert, key, other = (tmp_path / n for n in ("controller.pem", "controller.key", "ca.key"))
    garbage = tmp_path / "notes.txt"
    garbage.write_text("not a certificate\n")
    cases: list[tuple[Path | None, Path | None, str]] = [
        (tmp_path / "missing.pem", key, f"--tls-cert {tmp_path / 'missing.pem'}: no such file"),
        (cert, tmp_path, f"--tls-key {tmp_path}: no such file"),
        (garbage, key, f"--tls-cert {garbage}: not a PEM certificate"),
        (cert, garbage, f"--tls-key {garbage}: not a PEM private key"),
        (cert, other, f"--tls-key {other} does not belong to the certificate --tls-cert {cert}"),
        (cert, None, "--tls-cert needs --tls-key too"),
        (None, key, "--tls-key needs --tls-cert too"),
    ]
    if shutil.which("openssl") is not None:
        locked = tmp_path / "locked.key"
        subprocess.run(
            ["openssl", "pkey", "-in", str(key), "-aes256", "-passout", "pass:secret-pass",
             "-out", str(locked)],
            check=True,
            capture_output=True,
        )  # fmt: skip
        cases.append((cert, locked, f"--tls-key {locked}: the key is encrypted"))
    data = tmp_path / "data"
    for c, k, message in cases:
        with pytest.raises(ConsoleError) as err:
            ConsoleApp(ConsoleOptions(data_dir=data, tls_cert=c, tls_key=k))
        assert message in str(err.value), (str(err.value), message)
    assert not data.exists()  # refused before the data folder was opened
    app = ConsoleApp(ConsoleOptions(data_dir=data, tls_cert=cert, tls_key=key))
    try:
        assert app.tls is not None and app.urls[0].startswith("https://127.0.0.1:")
    finally:
        app.ledger.close()
