"""HTTPS for the console's pages (``--tls-cert``, ``--tls-key``).

viser 1.1.1 has no TLS option, but the web server it runs (``websockets.asyncio.server.serve``,
which serves the page and its WebSocket on one port) takes an SSL context, and viser's page
switches to ``wss://`` by itself when it was loaded over ``https://``. :func:`serving_tls` hands
the context to the viser server started inside it for one host and port, through a wrapper of
``websockets.asyncio.server.serve`` installed once: every other server is passed through
unchanged. A plain-HTTP request to such a port gets no page (the TLS handshake fails).
"""

from __future__ import annotations

import contextlib
import ssl
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import websockets.asyncio.server as ws_server


class TlsError(ValueError):
    """A certificate or key that cannot serve the pages; the message names the file and why."""


def _readable(flag: str, path: Path, marker: str, what: str) -> None:
    if not path.is_file():
        raise TlsError(f"{flag} {path}: no such file")
    try:
        text = path.read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise TlsError(f"{flag} {path}: cannot be read ({exc.strerror})") from None
    if marker not in text:
        raise TlsError(f"{flag} {path}: not a PEM {what} (no '{marker}' line)")


def load_tls(cert: Path, key: Path) -> ssl.SSLContext:
    """A server SSL context (TLS 1.2 or newer) from a PEM certificate chain and its unencrypted
    PEM key; TlsError naming the file when one is missing, unreadable, not PEM, encrypted, or
    when the key does not belong to the certificate."""
    cert, key = Path(cert), Path(key)
    _readable("--tls-cert", cert, "-----BEGIN CERTIFICATE-----", "certificate")
    _readable("--tls-key", key, "PRIVATE KEY-----", "private key")

    def no_password() -> str:
        raise TlsError(
            f"--tls-key {key}: the key is encrypted; the console needs it unencrypted "
            "(readable by its own user only: chmod 600)"
        )

    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        context.load_cert_chain(cert, key, password=no_password)
    except ssl.SSLError as exc:
        reason = str(exc.reason or exc)
        if "KEY_VALUES_MISMATCH" in reason:
            raise TlsError(
                f"--tls-key {key} does not belong to the certificate --tls-cert {cert}"
            ) from None
        raise TlsError(
            f"--tls-cert {cert} / --tls-key {key} cannot be used: {reason.lower()}"
        ) from None
    return context


_contexts: dict[tuple[str, int], ssl.SSLContext] = {}
_lock = threading.Lock()
_original_serve = ws_server.serve


def _serve(handler: Any, host: Any = None, port: Any = None, **kwargs: Any) -> Any:
    """``websockets.asyncio.server.serve`` with the SSL context registered for host:port."""
    with _lock:
        context = _contexts.get((host, port))
    if context is not None:
        kwargs["ssl"] = context
    return _original_serve(handler, host, port, **kwargs)


@contextlib.contextmanager
def serving_tls(host: str, port: int, context: ssl.SSLContext | None) -> Iterator[None]:
    """Within this block, a viser server started on `host`:`port` speaks TLS with `context`
    (None: plain, nothing changes)."""
    if context is None:
        yield
        return
    with _lock:
        ws_server.serve = _serve  # type: ignore[misc, assignment]
        _contexts[(host, port)] = context
    try:
        yield
    finally:
        with _lock:
            _contexts.pop((host, port), None)
