"""The live rig in Foxglove: the channels of a trial file, served as they come through Foxglove's
WebSocket protocol (``phri server --foxglove PORT``; the Foxglove app opens
``ws://127.0.0.1:PORT``).

Loopback only: the WebSocket server has no token, so it binds 127.0.0.1 and nothing else (a
remote viewer reaches it through an SSH tunnel, which carries the lab's own access rules).
Every state frame goes out as the trial files record it (data/trialfiles/writer.py): its parts
on their channels with their JSON schemas, ``/tf`` and ``/scene`` (data/trialfiles/foxglove.py).
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from data.trialfiles.foxglove import FoxgloveScene
from data.trialfiles.layout import ChannelSpec
from data.trialfiles.writer import split_frame
from data.wire.frames import StateFrame
from data.wire.geometry import RobotGeometry

log = logging.getLogger("phri.foxglove")

HOST = "127.0.0.1"


class FoxgloveError(RuntimeError):
    """The Foxglove WebSocket server could not start (port taken, bad port)."""


class FoxgloveLive:
    """A Foxglove WebSocket server on ``127.0.0.1:port`` fed with every state frame."""

    def __init__(self, port: int) -> None:
        import foxglove

        if not 0 <= port <= 65535:
            raise FoxgloveError(f"--foxglove port must be in 0..65535, got {port}")
        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="phri console", host=HOST, port=port, context=self._context
            )
        except Exception as exc:  # the SDK raises its own error types for a taken port
            raise FoxgloveError(f"cannot serve Foxglove on {HOST}:{port}: {exc}") from None
        self._channels: dict[str, Any] = {}
        self._scene = FoxgloveScene()
        self._lock = threading.Lock()
        self.frames = 0

    @property
    def port(self) -> int:
        """The port the server listens on (the one asked, or the one chosen for 0)."""
        return int(self._server.port)

    def set_geometry(self, geometry: RobotGeometry | None) -> None:
        """Draw this arm from now on (None: no arm, only the end-effector frames)."""
        with self._lock:
            self._scene = FoxgloveScene(geometry, self._scene.path, self._scene.closed)

    def set_path(self, points: np.ndarray | None, closed: bool) -> None:
        """Draw this protocol path from now on (None: no path)."""
        with self._lock:
            self._scene = FoxgloveScene(self._scene.geometry, points, closed)

    def _channel(self, topic: str, spec: ChannelSpec) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            schema = self._foxglove.Schema(
                name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema
            )
            ch = self._foxglove.Channel(
                topic, schema=schema, message_encoding=spec.message_encoding, context=self._context
            )
            self._channels[topic] = ch
        return ch

    def on_frame(self, frame: StateFrame) -> None:
        """Send one state frame on every channel (any one thread; a bad frame is logged)."""
        with self._lock:
            try:
                messages = split_frame(frame, self._scene)
            except (TypeError, ValueError) as exc:
                log.warning("frame seq %d not sent to Foxglove: %s", frame.seq, exc)
                return
            for topic, spec, data in messages:
                self._channel(topic, spec).log(data, log_time=frame.t_ns)
            self.frames += 1

    def close(self) -> None:
        """Stop the server."""
        self._server.stop()
