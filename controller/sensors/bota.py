"""Bota Systems serial sensors (Rokubi, SensONE; the paper's rig): the binary stream and the ASCII
configuration.

Layout, as Bota's own serial example reads it (Bota Systems' `bota_serial_example.py`, its
`BotaSerialSensor` class) and as ArduPilot's `BotaForceTorqueSensorComm` declares it:

- the link runs at 460800 baud, 8N1;
- configuration is ASCII, each command answered by ``r,0,<letter>,0``: ``C`` (to CONFIG mode),
  ``c,<temp. compensation>,<use calibration>,<data format>,<baud code>`` (communication setup;
  data format 0 = binary, baud code 4 = 460800), ``f,<sinc length>,<chop>,<fast>,<FIR disable>``
  (filter setup: one sample every 1.953125e-5 s x sinc length, so 512 gives 100 Hz), ``R`` (RUN);
- in RUN mode each sample is a frame of 37 bytes: the header ``0xAA``, then 34 bytes little-endian
  (u16 status, six f32 Fx, Fy, Fz, Mx, My, Mz [N, N m], u32 timestamp [µs], f32 temperature
  [°C]), then the CRC-16/X-25 of those 34 bytes, little-endian;
- status bits (ArduPilot's ``DataStatus``): bit 0 the application took too long, bit 1 over
  range, bit 2 invalid measurements, bit 3 raw measurements (calibration not applied).

The CRC comes from `fastcrc` (CRC-16/IBM-SDLC, the catalogue's name of CRC-16/X-25).
"""

from __future__ import annotations

import struct
from functools import partial

import fastcrc
import numpy as np

from .common import FrameError, FrameScanner, FtSample, SerialLink, read_through

BAUD = 460800
HEADER = 0xAA
PAYLOAD = struct.Struct("<H6fIf")  # status, Fx..Mz, timestamp [µs], temperature [°C]
FRAME_LEN = 1 + PAYLOAD.size + 2  # 37
SAMPLE_PERIOD_PER_SINC = 1.953125e-5  # s per sinc tap (Bota's example: time_step)
SINC_LENGTH = 512  # 512 taps: 10 ms, the paper's 100 Hz

STATUS_TOOK_TOO_LONG = 1 << 0
STATUS_OVERRANGE = 1 << 1
STATUS_INVALID = 1 << 2
STATUS_RAW = 1 << 3
#: Bits that make a sample unusable: not a measurement, or not in N / N m.
STATUS_REFUSED = STATUS_INVALID | STATUS_RAW


def crc16_x25(data: bytes) -> int:
    """CRC-16/X-25 (poly 0x1021 reflected, init and xorout 0xFFFF) of `data`."""
    return int(fastcrc.crc16.ibm_sdlc(data))


def build_frame(
    wrench: np.ndarray, *, status: int = 0, time_us: int = 0, temperature: float = 25.0
) -> bytes:
    """The 37-byte frame of one sample (the simulator's side of the wire)."""
    body = PAYLOAD.pack(status, *(float(x) for x in wrench), time_us & 0xFFFFFFFF, temperature)
    return bytes([HEADER]) + body + struct.pack("<H", crc16_x25(body))


def parse_frame(frame: bytes) -> FtSample:
    """One 37-byte frame decoded; FrameError (short, header, crc, status) when refused."""
    if len(frame) < FRAME_LEN:
        raise FrameError("short", f"bota: frame of {len(frame)} bytes, expected {FRAME_LEN}")
    if frame[0] != HEADER:
        raise FrameError("header", f"bota: header 0x{frame[0]:02X}, expected 0xAA")
    body = frame[1 : 1 + PAYLOAD.size]
    (crc,) = struct.unpack_from("<H", frame, 1 + PAYLOAD.size)
    if crc != crc16_x25(body):
        raise FrameError("crc", f"bota: CRC 0x{crc:04X} does not match 0x{crc16_x25(body):04X}")
    status, fx, fy, fz, tx, ty, tz, time_us, _temperature = PAYLOAD.unpack(body)
    if status & STATUS_REFUSED:
        raise FrameError("status", f"bota: status 0x{status:04X} (invalid or raw measurements)")
    return FtSample(
        wrench=np.array([fx, fy, fz, tx, ty, tz]),
        status=status,
        time_us=time_us,
        saturated=bool(status & STATUS_OVERRANGE),
    )


def frame_scanner() -> FrameScanner:
    """A scanner of Bota frames: each 0xAA that starts a frame whose CRC matches gives a sample;
    after a bad CRC (not a frame there, or a damaged one) the search goes on one byte on."""
    return FrameScanner(bytes([HEADER]), FRAME_LEN, parse_frame, lambda exc: exc.reason == "crc")


def command_reply(command: bytes) -> bytes:
    """The sensor's answer to a configuration command (its first letter: C, c, f, R)."""
    return b"r,0," + command[:1] + b",0"


def configuration_commands(sinc_length: int = SINC_LENGTH) -> list[bytes]:
    """The commands that set a sensor up for the binary stream at 460800 baud, calibrated, with
    the given sinc filter, then run it (the order of Bota's example)."""
    return [
        b"C",
        b"c,0,1,0,4",  # no temperature compensation, calibration on, binary, 460800 baud
        f"f,{sinc_length},0,0,1".encode(),  # sinc, no chop, not fast, FIR off
        b"R",
    ]


class BotaSerialLink(SerialLink):
    """A Bota serial sensor on `port` (a tty; pyserial): configures it, then yields its samples;
    closing it puts it back in CONFIG mode (it stops streaming).

    A port that does not open or a sensor that does not answer its configuration raises
    SensorConfigError naming the port and the command.
    """

    kind = "bota"
    stop_stream = b"C"

    def __init__(self, port: str, *, sinc_length: int = SINC_LENGTH, timeout: float = 2.0) -> None:
        self.sinc_length = sinc_length
        self.period = SAMPLE_PERIOD_PER_SINC * sinc_length
        self._open(port, BAUD, frame_scanner(), partial(self._configure, timeout))

    def _configure(self, timeout: float) -> None:
        self._ser.reset_input_buffer()
        for cmd in configuration_commands(self.sinc_length):
            self._ser.write(cmd)
            want = command_reply(cmd)
            said = (
                f"bota: {self.port} did not answer {cmd.decode()!r} with {want.decode()!r} "
                f"within {timeout:g} s"
            )
            rest = read_through(self._ser, want, timeout, partial("{} (got {!r})".format, said))
            # Bytes after the answer to R are the stream's first frames.
            if cmd == b"R" and rest:
                self._scanner.feed(rest)
