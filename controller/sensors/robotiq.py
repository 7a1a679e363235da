"""Robotiq FT 300: the Modbus RTU request that starts its stream, the stream's frames and the
signal that stops it.

Layout, as Robotiq's BSD driver does it (`robotiq_ft_sensor/src/rq_sensor_com.cpp`:
`rq_com_start_stream`, `rq_com_send_fc_16_request`, `rq_com_listen_stream`,
`rq_com_send_jam_signal`, `rq_com_compute_crc`):

- 19200 baud, 8N1; the sensor is Modbus slave 9;
- the stream starts when 0x0200 is written to register 410 (0x019A) with function 16 (write
  multiple registers): ``09 10 01 9A 00 01 02 02 00`` + CRC; the sensor echoes
  ``09 10 01 9A 00 01`` + CRC, then streams;
- each stream frame is 16 bytes: ``0x20 0x4E``, six int16 little-endian (Fx, Fy, Fz in 1/100 N,
  Mx, My, Mz in 1/1000 N m), the CRC-16/Modbus of the first 14 bytes, low byte first;
- 50 bytes of 0xFF (the "jam signal") stop the stream and return the sensor to Modbus.

The stream is not itself a Modbus PDU (no slave address, no function code), so a Modbus
library's RTU framer does not parse it; the one request is built here from its layout and the
CRC comes from `fastcrc` (CRC-16/MODBUS).
"""

from __future__ import annotations

import struct
import time

import fastcrc
import numpy as np

from .common import FrameError, FrameScanner, FtSample, SerialLink, read_through

BAUD = 19200
SLAVE = 9
REGISTER_SELECT_OUTPUT = 410
STREAM_OUTPUT = 0x0200
HEADER = b"\x20\x4e"
FRAME = struct.Struct("<2s6hH")  # header, Fx..Mz counts, CRC
FRAME_LEN = FRAME.size  # 16
FORCE_PER_COUNT = 1 / 100  # N
TORQUE_PER_COUNT = 1 / 1000  # N m
JAM_SIGNAL = b"\xff" * 50
#: The FT 300's rated range (Robotiq's datasheet): +-300 N, +-30 N m.
FORCE_RANGE = 300.0
TORQUE_RANGE = 30.0


def crc16_modbus(data: bytes) -> int:
    """CRC-16/MODBUS (poly 0x8005 reflected, init 0xFFFF) of `data`."""
    return int(fastcrc.crc16.modbus(data))


def with_crc(data: bytes) -> bytes:
    """`data` followed by its CRC-16/Modbus, low byte first."""
    return data + struct.pack("<H", crc16_modbus(data))


def start_stream_request() -> bytes:
    """Function 16: 0x0200 into register 410 of slave 9 (one register, two bytes)."""
    pdu = struct.pack(">BBHHBH", SLAVE, 16, REGISTER_SELECT_OUTPUT, 1, 2, STREAM_OUTPUT)
    return with_crc(pdu)


def start_stream_echo() -> bytes:
    """The sensor's answer to start_stream_request: address, function, register, count, CRC."""
    return with_crc(struct.pack(">BBHH", SLAVE, 16, REGISTER_SELECT_OUTPUT, 1))


def counts_of(wrench: np.ndarray) -> tuple[int, ...]:
    """The int16 counts a sensor sends for `wrench` [N, N m] (rounded, clipped to int16)."""
    scaled = np.concatenate([np.asarray(wrench[:3]) * 100.0, np.asarray(wrench[3:]) * 1000.0])
    return tuple(int(c) for c in np.clip(np.rint(scaled), -32768, 32767))


def build_frame(counts: tuple[int, ...]) -> bytes:
    """The 16-byte stream frame of six counts."""
    body = HEADER + struct.pack("<6h", *counts)
    return with_crc(body)


def parse_frame(frame: bytes) -> FtSample:
    """One 16-byte frame decoded; FrameError (short, header, crc) when refused."""
    if len(frame) < FRAME_LEN:
        raise FrameError("short", f"robotiq: frame of {len(frame)} bytes, expected {FRAME_LEN}")
    header, *counts, crc = FRAME.unpack(frame[:FRAME_LEN])
    if header != HEADER:
        raise FrameError("header", f"robotiq: header {header.hex(' ')}, expected 20 4e")
    if crc != crc16_modbus(frame[:14]):
        raise FrameError("crc", f"robotiq: CRC 0x{crc:04X} does not match")
    c = np.array(counts, dtype=float)
    wrench = np.concatenate([c[:3] * FORCE_PER_COUNT, c[3:] * TORQUE_PER_COUNT])
    saturated = bool(
        np.any(np.abs(wrench[:3]) >= FORCE_RANGE) or np.any(np.abs(wrench[3:]) >= TORQUE_RANGE)
    )
    return FtSample(wrench=wrench, counts=tuple(counts), saturated=saturated)


def frame_scanner() -> FrameScanner:
    """A scanner of FT 300 stream frames (header 0x20 0x4E, then the CRC decides): after any
    refusal (a damaged frame, or 0x20 0x4E inside another) the search goes on one byte on."""
    return FrameScanner(HEADER, FRAME_LEN, parse_frame, lambda exc: True)


class RobotiqLink(SerialLink):
    """A Robotiq FT 300 on `port` (a tty; pyserial): stops any stream, starts it again with the
    Modbus request, then yields its samples; closing it stops the stream (the jam signal).
    SensorConfigError when the port does not open or the sensor does not echo the request."""

    kind = "robotiq"
    stop_stream = JAM_SIGNAL

    def __init__(self, port: str, *, timeout: float = 2.0) -> None:
        self.period = 0.01  # the FT 300 streams at 100 Hz
        self._open(port, BAUD, frame_scanner(), lambda: self._start(timeout))

    def _start(self, timeout: float) -> None:
        self._ser.write(JAM_SIGNAL)  # a sensor still streaming from before goes back to Modbus
        self._ser.flush()
        time.sleep(0.1)  # Robotiq's driver gives it 100 ms to switch
        self._ser.reset_input_buffer()
        self._ser.write(start_stream_request())
        rest = read_through(
            self._ser,
            start_stream_echo(),
            timeout,
            lambda got: (
                f"robotiq: {self.port} did not echo the start-stream request within "
                f"{timeout:g} s (got {got.hex(' ')!r})"
            ),
        )
        if rest:
            self._scanner.feed(rest)
