"""The console's Lab Streaming Layer outlets: the controller's state and the trial's markers.

``phri server --lsl-out`` opens two streams (source ids carry the rig's name):

- ``phri-state-<rig>`` (type ``RobotState``, 100 Hz nominal, double): one sample per controller
  tick, the channels of :data:`STATE_CHANNELS` (labels, units and types in the stream's
  ``desc/channels`` as the XDF conventions ask; the phase codes in ``desc/phase_codes``). Each
  sample's timestamp is the tick's own time (the frame's ``t_ns``, Unix ns) mapped to LSL's
  clock, not the time the console forwarded it.
- ``phri-markers-<rig>`` (type ``Markers``, irregular, one string channel): one JSON object per
  marker, ``{"event": ..., ...}`` (see :class:`server.lsl_bridge.LslHub`).

liblsl reads its configuration when first used: the console points ``LSLAPICFG`` at its own
``server/lsl_api.cfg`` (streams found on this machine only) unless the variable is set already,
so a lab widens discovery with a file of its own.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

from data.wire.frames import StateFrame

#: The console's default liblsl configuration (discovery on this machine only).
LSL_CONFIG = Path(__file__).with_name("lsl_api.cfg")

#: Code of each protocol phase on the state stream's ``phase_code`` channel (-1: other).
PHASE_CODES: dict[str, int] = {
    "idle": 0,
    "settle": 1,
    "assist": 2,
    "resist": 3,
    "hold": 4,
    "done": 5,
}

#: The state stream's channels: (label, unit, type).
STATE_CHANNELS: tuple[tuple[str, str, str], ...] = (
    *((f"q{i}", "rad", "JointPosition") for i in range(1, 8)),
    *((f"ee_{a}", "m", "Position") for a in "xyz"),
    *((f"ref_{a}", "m", "ReferencePosition") for a in "xyz"),
    *((f"des_{a}", "m", "DesiredPosition") for a in "xyz"),
    *((f"f_{a}", "N", "Force") for a in "xyz"),
    *((f"K_{a}", "N/m", "Stiffness") for a in "xyz"),
    *((f"D_{a}", "N*s/m", "Damping") for a in "xyz"),
    ("p_in", "W", "Power"),
    ("p_store", "W", "Power"),
    ("p_diss", "W", "Power"),
    ("p_out", "W", "Power"),
    ("storage", "J", "Energy"),
    ("phase_code", "", "PhaseCode"),
    ("cycle", "", "Cycle"),
    ("trial_time", "s", "Time"),
)

STATE_RATE = 100.0


class LslError(RuntimeError):
    """LSL cannot be used (pylsl or liblsl missing, a stream cannot be opened)."""


def load_pylsl() -> ModuleType:
    """pylsl, configured by the console's ``lsl_api.cfg`` unless ``LSLAPICFG`` names another
    file. LslError when pylsl or its liblsl cannot be loaded."""
    os.environ.setdefault("LSLAPICFG", str(LSL_CONFIG))
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:
        raise LslError(
            f"the Lab Streaming Layer needs pylsl with its liblsl (pip install pylsl): {exc}"
        ) from None
    return pylsl


class ClockMap:
    """This machine's LSL clock against Unix time: ``lsl = unix + offset``, measured by
    bracketing one ``local_clock()`` between two ``time.time_ns()`` readings (the narrowest of
    a few tries) and measured again every `refresh` seconds (NTP may slew the wall clock)."""

    def __init__(self, local_clock: Callable[[], float], refresh: float = 5.0) -> None:
        self._clock = local_clock
        self._refresh = refresh
        self._lock = threading.Lock()
        self._offset = self._measure()
        self._at = time.monotonic()

    def _measure(self) -> float:
        best = None
        for _ in range(7):
            a = time.time_ns()
            lsl = self._clock()
            b = time.time_ns()
            if best is None or b - a < best[0]:
                best = (b - a, lsl - (a + b) / 2e9)
        assert best is not None
        return best[1]

    @property
    def offset(self) -> float:
        """[s] LSL clock minus Unix time (re-measured when older than `refresh`)."""
        with self._lock:
            if time.monotonic() - self._at > self._refresh:
                self._offset = self._measure()
                self._at = time.monotonic()
            return self._offset

    def to_lsl(self, t_ns: int) -> float:
        """A Unix time [ns] on this machine's LSL clock [s]."""
        return t_ns / 1e9 + self.offset

    def lsl_to_unix(self) -> float:
        """[s] to add to a local LSL time to get Unix time."""
        return -self.offset


def state_sample(frame: StateFrame) -> list[float]:
    """One frame as a sample of the state stream (:data:`STATE_CHANNELS` order)."""
    q = list(frame.robot.q)[:7]
    q += [float("nan")] * (7 - len(q))
    g, p = frame.gains, frame.power
    return [
        *q,
        *frame.ee.p,
        *frame.poses.p_r,
        *frame.poses.p_d,
        *frame.wrench.f,
        *g.K,
        *g.D,
        p.p_in,
        p.p_store,
        p.p_diss,
        p.p_out,
        p.storage,
        float(PHASE_CODES.get(frame.phase, -1)),
        float(frame.cycle),
        frame.t,
    ]


def _describe(info: Any, rig: str, channels: tuple[tuple[str, str, str], ...]) -> None:
    desc = info.desc()
    acq = desc.append_child("acquisition")
    acq.append_child_value("manufacturer", "phri-console")
    acq.append_child_value("model", f"rig {rig}")
    chans = desc.append_child("channels")
    for label, unit, kind in channels:
        ch = chans.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", unit)
        ch.append_child_value("type", kind)


class LslOutlets:
    """The state and marker outlets of one console (see the module's docstring)."""

    def __init__(self, rig: str) -> None:
        pylsl = load_pylsl()
        self.clock = ClockMap(pylsl.local_clock)
        self._local_clock = pylsl.local_clock
        state = pylsl.StreamInfo(
            f"phri-state-{rig}",
            "RobotState",
            len(STATE_CHANNELS),
            STATE_RATE,
            pylsl.cf_double64,
            f"phri-console-{rig}-state",
        )
        _describe(state, rig, STATE_CHANNELS)
        codes = state.desc().append_child("phase_codes")
        for phase, code in PHASE_CODES.items():
            codes.append_child_value(phase, str(code))
        markers = pylsl.StreamInfo(
            f"phri-markers-{rig}",
            "Markers",
            1,
            pylsl.IRREGULAR_RATE,
            pylsl.cf_string,
            f"phri-console-{rig}-markers",
        )
        _describe(markers, rig, (("marker", "", "Marker"),))
        try:
            self.state = pylsl.StreamOutlet(state, chunk_size=1)
            self.markers = pylsl.StreamOutlet(markers)
        except Exception as exc:  # liblsl raises RuntimeError for a port it cannot bind
            raise LslError(f"cannot open the LSL outlets: {exc}") from None
        self._lock = threading.Lock()
        self._open = True

    def push_frame(self, frame: StateFrame) -> None:
        """One state sample, stamped with the frame's tick time on LSL's clock."""
        sample, stamp = state_sample(frame), self.clock.to_lsl(frame.t_ns)
        with self._lock:
            if self._open:
                self.state.push_sample(sample, stamp)

    def push_marker(self, event: str, t_ns: int | None = None, **fields: Any) -> None:
        """One marker ``{"event": event, **fields}`` at Unix time `t_ns` (default now)."""
        text = json.dumps({"event": event, **fields}, separators=(",", ":"), default=str)
        stamp = self._local_clock() if t_ns is None else self.clock.to_lsl(t_ns)
        with self._lock:  # from the ingest thread and the manager's worker
            if self._open:
                self.markers.push_sample([text], stamp)

    def close(self) -> None:
        """Close both outlets (their consumers see the streams end)."""
        with self._lock:
            self._open = False
            del self.state, self.markers
