"""What the three sensor wires share: a decoded sample, the refusal of a bad frame, the counters
a sensor process reports, and the mount transform between a vendor's measuring frame and the
project's sensor frame."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

SensorKind = Literal["bota", "ati", "robotiq"]
KINDS: tuple[SensorKind, ...] = ("bota", "ati", "robotiq")

#: Why a frame was refused: a frame cut short, a checksum that does not match, a header or
#: length that is not the layout's, a status word with an error bit, a scale that cannot be.
Refusal = Literal["short", "crc", "header", "status"]


class FrameError(ValueError):
    """A frame refused; `reason` is one of Refusal and the message says what was wrong."""

    def __init__(self, reason: Refusal, message: str) -> None:
        super().__init__(message)
        self.reason: Refusal = reason


class SensorConfigError(ValueError):
    """A sensor that cannot be used as configured (a scale of zero, an unknown unit, a port
    that does not open); the message names what is wrong."""


def read_through(ser: Any, want: bytes, timeout: float, describe: Callable[[bytes], str]) -> bytes:
    """Read the serial port `ser` until `want` has arrived; the bytes after it (the stream's
    first frames, often). SensorConfigError(describe(the last bytes read)) after `timeout` [s]."""
    got = bytearray()
    deadline = time.monotonic() + timeout
    while want not in got:
        if time.monotonic() > deadline:
            raise SensorConfigError(describe(bytes(got[-40:])))
        got += ser.read(64)
    return bytes(got[got.index(want) + len(want) :])


class SerialLink:
    """What the two serial sensors' links share: the port opened 8N1 at its baud rate (pyserial;
    SensorConfigError naming the port when it does not open), the frames scanned as they
    arrive, and the port closed after the bytes that stop the sensor's stream. A subclass sets
    `kind` and `stop_stream` and calls :meth:`_open` with its start-up."""

    kind = ""
    stop_stream = b""

    def _open(self, port: str, baud: int, scanner: FrameScanner, start: Callable[[], None]) -> None:
        """Open `port`, then run `start` (configure the sensor, start its stream); the port is
        closed again when `start` raises."""
        import serial  # pyserial

        self.port = port
        try:
            self._ser = serial.Serial(port, baud, bytesize=8, parity="N", stopbits=1, timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SensorConfigError(f"{self.kind}: cannot open {port}: {exc}") from None
        self._scanner = scanner
        try:
            start()
        except Exception:
            self._ser.close()
            raise

    def read(self) -> list[FtSample | FrameError]:
        """What arrived since the last call (waits up to 50 ms for a first byte)."""
        n = max(1, self._ser.in_waiting)
        return self._scanner.feed(self._ser.read(n))

    def close(self) -> None:
        """Stop the stream (`stop_stream`), then close the port."""
        try:
            self._ser.write(self.stop_stream)
            self._ser.flush()
        except Exception:
            pass
        self._ser.close()


class FrameScanner:
    """Finds fixed-length frames that start with `header` in a byte stream and parses each
    with `parse`; a refused frame is reported, and where `resync(refusal)` says so (a header
    that was not one: the CRC decides) the search goes on from the next byte instead of after
    it. Bytes of a frame not yet complete wait for the next call, as do the last
    ``len(header) - 1`` bytes (a header split between two reads)."""

    def __init__(
        self,
        header: bytes,
        frame_len: int,
        parse: Callable[[bytes], FtSample],
        resync: Callable[[FrameError], bool],
    ) -> None:
        self.header, self.frame_len = header, frame_len
        self._parse, self._resync = parse, resync
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[FtSample | FrameError]:
        """Samples (and refusals) of the frames completed by `data`."""
        self._buf += data
        out: list[FtSample | FrameError] = []
        buf, n = self._buf, self.frame_len
        i = 0
        while True:
            i = buf.find(self.header, i)
            if i < 0:
                del buf[: max(0, len(buf) - (len(self.header) - 1))]
                return out
            if len(buf) - i < n:
                del buf[:i]
                return out
            try:
                out.append(self._parse(bytes(buf[i : i + n])))
            except FrameError as exc:
                out.append(exc)
                if self._resync(exc):
                    i += 1
                    continue
            i += n

    def pending(self) -> int:
        """Bytes waiting for the rest of their frame."""
        return len(self._buf)


@dataclass(frozen=True)
class FtSample:
    """One reading as it came off the wire.

    wrench: [fx, fy, fz, tx, ty, tz] [N, N m] in the vendor's measuring frame.
    status: the vendor's status word (0 where the wire carries none).
    seq: the sensor's own sample counter where its wire has one (ATI's rdt_sequence), else None.
    time_us: the sensor's own clock [µs] where its wire has one (Bota), else None.
    counts: the raw integer counts where the wire carries integers (ATI, Robotiq), else None.
    saturated: the sensor says (or its counts show) that an axis is at its range.
    """

    wrench: np.ndarray
    status: int = 0
    seq: int | None = None
    time_us: int | None = None
    counts: tuple[int, ...] | None = None
    saturated: bool = False


@dataclass
class FtCounters:
    """What a sensor process has seen since it started."""

    received: int = 0  # frames that decoded (published or refused for their status)
    published: int = 0  # samples put on driver/wrench
    short: int = 0  # frames cut short (a datagram too small, a stream that stopped mid-frame)
    crc_errors: int = 0
    header_errors: int = 0  # wrong header, wrong length
    status_errors: int = 0  # frames refused for an error bit of their status word
    status_flags: int = 0  # frames published with a non-zero status word (warning bits only)
    saturated: int = 0
    seq_gaps: int = 0  # places where the sensor's sequence (or clock) jumped
    lost: int = 0  # samples missing in those jumps
    silences: int = 0  # times the sensor went silent for longer than the silence limit

    def refuse(self, err: FrameError) -> None:
        """Count a refused frame under its reason."""
        name = {
            "short": "short",
            "crc": "crc_errors",
            "header": "header_errors",
            "status": "status_errors",
        }[err.reason]
        setattr(self, name, getattr(self, name) + 1)

    def as_dict(self) -> dict[str, int]:
        """The counters by name (for the status record and the logs)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def quat_to_matrix(quat: tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z); the quaternion is normalized."""
    w, x, y, z = np.asarray(quat, dtype=float) / float(np.linalg.norm(quat))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class Mount:
    """Where the vendor's measuring frame sits in the project's sensor frame (controller/
    DRIVER.md: aligned with the end effector): rotation R (vendor -> project) and the vendor
    origin's offset p [m] in the project frame."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def of(
        cls, quat: tuple[float, float, float, float], offset: tuple[float, float, float]
    ) -> Mount:
        """The mount of a (w, x, y, z) quaternion and an offset [m]."""
        return cls(quat_to_matrix(quat), np.asarray(offset, dtype=float))

    def to_project(self, wrench: np.ndarray) -> np.ndarray:
        """A wrench of the vendor frame expressed in the project frame, about its origin."""
        f = self.rotation @ wrench[:3]
        t = self.rotation @ wrench[3:] + np.cross(self.offset, f)
        return np.concatenate([f, t])

    def to_vendor(self, wrench: np.ndarray) -> np.ndarray:
        """The inverse of to_project (what a sensor so mounted reads)."""
        f = wrench[:3]
        t = wrench[3:] - np.cross(self.offset, f)
        return np.concatenate([self.rotation.T @ f, self.rotation.T @ t])
