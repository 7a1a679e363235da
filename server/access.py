"""Who may use the console's pages: loopback by default, an access token beyond it.

Viser has no login and shares one GUI between every browser that opens a page, so the console
guards its two servers itself:

- :func:`harden` (both pages): viser's share button is hidden by the theme, and the server also
  drops the share-tunnel messages, so no client (a modified page included) can open a public
  tunnel to this machine.
- :class:`AccessGate` (the experimenter dashboard, when it is bound beyond loopback or a token
  is given): every client that connects gets its own modal (a per-client viser GUI that the page
  cannot close) asking for the access token, and nothing else:

  * **Nothing goes out to it.** Everything the dashboard shows (panels, values, plots, the 3D
    scene) travels in viser's broadcast stream, which is withheld from a client until it has
    entered the token; only its own messages (the modal, the page's theme and title) reach it.
    Once it has, the broadcast stream starts for it as for a newly connected page: the current
    state first, then every change.
  * **Nothing it sends is handled.** Until it enters the token, every message it sends to the
    shared GUI or the scene is dropped **before viser handles it**: no callback runs, and no
    widget value changes for anyone (viser would otherwise store and broadcast a client's new
    value before any callback could refuse it). Only the client's own modal answers it.

  The comparison is constant-time (:func:`hmac.compare_digest` of SHA-256 digests, so neither
  content nor length leaks through timing), wrong tokens are counted per remote address (10 per
  5 minutes, then refused unchecked), and the token is never logged, never put in a URL and never
  sent to a browser.

Both hooks use private parts of viser 1.1.1 (pinned): the dispatch
``ViserServer._websock_server._handle_incoming_message`` and the broadcast buffer's
``window_generator``. tests/test_console_security.py and tests/test_console_lan.py fail if either
stops working.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import ipaddress
import logging
import secrets
import threading
import time
from collections import deque
from collections.abc import AsyncGenerator, Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import viser
from viser import _messages as vmsg

log = logging.getLogger("phri.console.access")

#: Messages dropped on every console page, whoever sends them (viser's public share tunnel).
SHARE_MESSAGES: tuple[type, ...] = (vmsg.ShareUrlRequest, vmsg.ShareUrlDisconnect)

MIN_TOKEN_LENGTH = 12
MAX_TOKEN_LENGTH = 256
MAX_FAILURES = 10  #: wrong tokens per remote address within FAILURE_WINDOW
FAILURE_WINDOW = 300.0  #: [s]


def is_loopback(host: str) -> bool:
    """Whether `host` (an address or ``localhost``) only accepts connections from this machine."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def new_token() -> str:
    """A random access token (144 bits, URL-safe characters)."""
    return secrets.token_urlsafe(18)


def check_token(token: str) -> str:
    """Return `token` if it can serve as an access token (12-256 printable ASCII characters, no
    spaces), else raise ValueError saying why (never echoing the token)."""
    if not isinstance(token, str):
        raise ValueError("the access token must be text")
    if not MIN_TOKEN_LENGTH <= len(token) <= MAX_TOKEN_LENGTH:
        raise ValueError(
            f"the access token must have {MIN_TOKEN_LENGTH}-{MAX_TOKEN_LENGTH} characters "
            f"(it has {len(token)}); leave --token out to get a random one"
        )
    if not all(33 <= ord(c) <= 126 for c in token):
        raise ValueError("the access token may hold printable ASCII characters only, no spaces")
    return token


def _digest(text: str) -> bytes:
    return hashlib.sha256(text.encode("utf-8", "surrogatepass")).digest()


@dataclass(frozen=True)
class Verdict:
    """The result of one token attempt: accepted, or the message to show."""

    ok: bool
    message: str = ""


class TokenChecker:
    """Constant-time token comparison with a per-address budget of wrong attempts."""

    def __init__(
        self,
        token: str,
        *,
        max_failures: int = MAX_FAILURES,
        window: float = FAILURE_WINDOW,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._digest = _digest(check_token(token))
        self._max = max_failures
        self._window = window
        self._clock = clock
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def check(self, address: str, attempt: str) -> Verdict:
        """Compare `attempt` with the token for a client at `address`."""
        now = self._clock()
        with self._lock:
            recent = self._failures.setdefault(address, deque())
            while recent and now - recent[0] > self._window:
                recent.popleft()
            if len(recent) >= self._max:
                wait = self._window - (now - recent[0])
                return Verdict(
                    False, f"too many wrong tokens from this address: try again in {wait:.0f} s"
                )
            if hmac.compare_digest(_digest(attempt), self._digest):
                recent.clear()
                return Verdict(True)
            recent.append(now)
            left = self._max - len(recent)
        return Verdict(False, f"wrong token ({left} more tries in the next {self._window:.0f} s)")


def harden(server: viser.ViserServer) -> None:
    """Drop viser's share-tunnel requests on `server`, whoever sends them."""
    _Hook.of(server).drop_always(SHARE_MESSAGES)


class _Hook:
    """The one wrapper of a server's incoming-message dispatch (shared by harden and the gate)."""

    def __init__(self, server: viser.ViserServer) -> None:
        ws = server._websock_server
        self._ws = ws
        self._inner = ws._handle_incoming_message
        self._drop: tuple[type, ...] = ()
        self.allow: Callable[[int], bool] = lambda _cid: True
        self.dropped = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiting: dict[int, asyncio.Event] = {}  #: withheld streams (event loop only)

        async def gated(client_id: Any, message: Any) -> None:
            if isinstance(message, self._drop) or not self.allow(int(client_id)):
                self.dropped += 1
                return
            await self._inner(client_id, message)

        ws._handle_incoming_message = gated  # type: ignore[method-assign]

    @classmethod
    def of(cls, server: viser.ViserServer) -> _Hook:
        hook = getattr(server, "_phri_hook", None)
        if hook is None:
            hook = cls(server)
            server._phri_hook = hook  # type: ignore[attr-defined]
        return hook

    def drop_always(self, types: tuple[type, ...]) -> None:
        self._drop = tuple({*self._drop, *types})

    def withhold_broadcasts(self) -> None:
        """From now on, start a client's broadcast stream only once :attr:`allow` accepts it
        (see :meth:`release`); connections already open are closed (their pages reconnect)."""
        buffer = self._ws._broadcast_buffer
        inner = buffer.window_generator
        self._loop = buffer.event_loop

        async def gated(client_id: int, done: Any) -> AsyncGenerator[Sequence[Any], None]:
            if not self.allow(client_id):
                wake = self._waiting[client_id] = asyncio.Event()
                try:
                    while not self.allow(client_id):
                        await wake.wait()
                        wake.clear()
                finally:
                    self._waiting.pop(client_id, None)
            # Created only now: the replay is the state at this moment, then every change.
            windows = inner(client_id, backlog_done_message=done)
            try:
                async for window in windows:
                    yield window
            finally:
                await windows.aclose()

        def window_generator(
            client_id: int, backlog_done_message: Any = None
        ) -> AsyncGenerator[Sequence[Any], None]:
            return gated(client_id, backlog_done_message)

        buffer.window_generator = window_generator  # type: ignore[method-assign]
        self._ws.disconnect_all_clients()  # none may keep an ungated stream

    def release(self, client_id: int) -> None:
        """Wake `client_id`'s withheld broadcast stream (from any thread)."""

        def wake() -> None:
            event = self._waiting.get(client_id)
            if event is not None:
                event.set()

        if self._loop is not None:
            self._loop.call_soon_threadsafe(wake)

    def remote(self, client_id: int) -> str:
        conn = self._ws._live_connections.get(client_id)
        try:
            return str(conn.remote_address[0])  # type: ignore[union-attr]
        except (AttributeError, IndexError, TypeError):
            return f"client {client_id}"


class AccessGate:
    """Asks every client of `server` for the access token before it may use the page.

    `token` None: open to everyone (loopback). Call :meth:`allowed` with a client to check it
    (the console's action dispatcher does, besides the transport-level drop). `theme` (keyword
    arguments of viser's ``configure_theme``) and `title` are sent to each waiting client on its
    own, so the prompt looks like the page it guards.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        token: str | None,
        *,
        page: str = "dashboard",
        theme: Mapping[str, Any] | None = None,
        title: str | None = None,
    ):
        self.server = server
        self.page = page
        self.required = token is not None
        self._checker = TokenChecker(token) if token is not None else None
        self._theme = dict(theme or {})
        self._title = title
        self._unlocked: set[int] = set()
        self._lock = threading.Lock()
        self._hook = _Hook.of(server)
        harden(server)
        if self.required:
            self._hook.allow = self._allowed_id
            self._hook.withhold_broadcasts()
            server.on_client_connect(self._on_connect)
            server.on_client_disconnect(self._on_disconnect)

    @property
    def dropped(self) -> int:
        """Messages dropped so far (share requests and locked clients' input)."""
        return self._hook.dropped

    def _allowed_id(self, client_id: int) -> bool:
        with self._lock:
            return client_id in self._unlocked

    def allowed(self, client: viser.ClientHandle | None) -> bool:
        """Whether `client` may act (None: a change made by the console itself)."""
        if not self.required or client is None:
            return True
        return self._allowed_id(client.client_id)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._unlocked.discard(client.client_id)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        gui.configure_theme(**self._theme)
        if self._title is not None:
            gui.set_panel_label(self._title)
        modal = gui.add_modal("Access token required")
        with modal:
            gui.add_markdown(
                "This console is reachable from the network. Enter the **access token** that "
                "`phri server` printed when it started (ask the experimenter who started it)."
            )
            box = gui.add_text("Access token", "")
            unlock = gui.add_button("Unlock", color="blue", icon=viser.Icon.LOCK_OPEN)
            note = gui.add_markdown("", visible=False)

        def on_unlock(event: viser.GuiEvent) -> None:
            if event.client is None or event.client.client_id != client.client_id:
                return
            attempt = box.value
            box.value = ""
            assert self._checker is not None
            address = self._hook.remote(client.client_id)
            verdict = self._checker.check(address, attempt)
            if verdict.ok:
                with self._lock:
                    self._unlocked.add(client.client_id)
                self._hook.release(client.client_id)
                modal.close()
                log.info("%s: client %d (%s) unlocked", self.page, client.client_id, address)
                return
            log.warning("%s: wrong access token from %s", self.page, address)
            note.content = f'<p style="color:#c92a2a;font-weight:600">{verdict.message}</p>'
            note.visible = True

        unlock.on_click(on_unlock)
