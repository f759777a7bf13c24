"""The body unit's IMU stream: BMI088 samples from the body unit to the master over a byte stream (docs/hil.md
"The IMU stream"). Sans-I/O: ``encode_*`` make frames, ``Decoder.feed(bytes)`` returns the complete ones.

The IMU sits on the body unit beside the master and does not use the radio; the body unit reads the BMI088 at its
output data rate on its own clock and writes one frame per sample on a serial line (or a pty / socket in emulation).
Every frame, little-endian (the BMI088's own register order, LSB first: datasheet BST-BMI088-DS001 5.3.4, 5.5.2):

    0xB0 0x88 | TYPE (1) | LEN (1, payload bytes) | PAYLOAD (LEN) | CRC16 (2)

CRC16 is CRC-16/CCITT-FALSE (poly 0x1021, init 0xffff, no reflection, protocol/linkframe.py's) over TYPE, LEN and
PAYLOAD.

TYPE 0x01, a sample (LEN 18): SEQ (u16, +1 per sample, wraps) | T_US (u32, the body unit's clock at the sample's data
ready, microseconds, wraps every 2^32 us = 71.6 min) | GYRO x, y, z (i16, raw counts) | ACCEL x, y, z (i16, raw counts).
The counts are the part's register values: rate = count * gyro_range / 2^(bits-1), specific force likewise with the
accelerometer's range (BMI088: +-32767 is the full range, 5.5.2 and 5.3.4; -32768 also occurs).

TYPE 0x02, the body unit's info (LEN 32), sent before its first sample and then once a second, so a master that
connects later learns it: VERSION (u8, 1) | BITS (u8) | reserved (u16, 0) | RATE_HZ (f32, the nominal output data
rate) | GYRO_RANGE_DPS (f32) | ACCEL_RANGE_G (f32) | GYRO_BIAS x, y, z (f32, rad/s: the mean of the body unit's gyro
at standstill before the run; NaN: it measured none) | GYRO_BIAS_SIGMA (f32, rad/s, that mean's one-sigma error).

The decoder resynchronises on the magic after garbage: a frame whose CRC fails, whose LEN is not its TYPE's, or whose
TYPE is unknown is dropped (counted), and the search for the next magic restarts one byte after the rejected one's
start, so a damaged frame never swallows the next. Random bytes are taken for a frame only with the magic, a known
type and length, and a matching CRC (about 2^-32 per attempt after the magic).
"""
from __future__ import annotations

import binascii
import math
import struct
from typing import NamedTuple

from .stream import StreamDecoder


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (check value 0x29b1 over b"123456789"): the standard library's table-driven crc_hqx with
    init 0xffff, the same as protocol/linkframe.py's bitwise one (tests/test_imulink.py), some 30x faster."""
    return binascii.crc_hqx(data, 0xFFFF)

MAGIC = b"\xb0\x88"
TYPE_SAMPLE = 0x01
TYPE_INFO = 0x02
INFO_VERSION = 1
_HEAD = struct.Struct("<BB")
SAMPLE = struct.Struct("<HI3h3h")
INFO = struct.Struct("<BBHfff3ff")
LENGTHS = {TYPE_SAMPLE: SAMPLE.size, TYPE_INFO: INFO.size}
OVERHEAD = len(MAGIC) + _HEAD.size + 2
SAMPLE_FRAME_BYTES = OVERHEAD + SAMPLE.size  # 24
INFO_FRAME_BYTES = OVERHEAD + INFO.size  # 38
COUNT_MIN, COUNT_MAX = -32768, 32767


class ImuSampleFrame(NamedTuple):
    seq: int  # u16
    t_us: int  # u32, the body unit's clock
    gyro: tuple[int, int, int]  # raw counts
    accel: tuple[int, int, int]


class ImuInfoFrame(NamedTuple):
    bits: int
    rate_hz: float
    gyro_range_dps: float
    accel_range_g: float
    gyro_bias_rps: tuple[float, float, float] | None  # None: no standstill measured (NaN on the wire)
    gyro_bias_sigma_rps: float
    version: int = INFO_VERSION

    def gyro_lsb_dps(self) -> float:
        return self.gyro_range_dps / 2.0 ** (self.bits - 1)

    def accel_lsb_g(self) -> float:
        return self.accel_range_g / 2.0 ** (self.bits - 1)


def _frame(kind: int, payload: bytes) -> bytes:
    body = _HEAD.pack(kind, len(payload)) + payload
    return MAGIC + body + struct.pack("<H", crc16_ccitt(body))


def encode_sample(f: ImuSampleFrame) -> bytes:
    for c in (*f.gyro, *f.accel):
        if not COUNT_MIN <= c <= COUNT_MAX:
            raise ValueError(f"IMU count {c}: outside the 16-bit register's {COUNT_MIN}..{COUNT_MAX}")
    return _frame(TYPE_SAMPLE, SAMPLE.pack(f.seq & 0xFFFF, f.t_us & 0xFFFFFFFF, *f.gyro, *f.accel))


def encode_info(f: ImuInfoFrame) -> bytes:
    if not 2 <= f.bits <= 16:
        raise ValueError(f"IMU info: {f.bits} bits does not fit the stream's 16-bit counts")
    bias = (math.nan,) * 3 if f.gyro_bias_rps is None else tuple(f.gyro_bias_rps)
    return _frame(TYPE_INFO, INFO.pack(f.version, f.bits, 0, f.rate_hz, f.gyro_range_dps, f.accel_range_g, *bias,
                                       f.gyro_bias_sigma_rps))


def _decode_payload(kind: int, payload: bytes):
    if kind == TYPE_SAMPLE:
        seq, t_us, gx, gy, gz, ax, ay, az = SAMPLE.unpack(payload)
        return ImuSampleFrame(seq, t_us, (gx, gy, gz), (ax, ay, az))
    version, bits, _, rate, gr, ar, bx, by, bz, sigma = INFO.unpack(payload)
    bias = None if any(math.isnan(v) for v in (bx, by, bz)) else (bx, by, bz)
    return ImuInfoFrame(bits, rate, gr, ar, bias, sigma, version)


class Decoder(StreamDecoder):
    """Bytes in, frames out (``ImuSampleFrame`` / ``ImuInfoFrame``), in stream order; counters of what was dropped:
    ``garbage`` bytes skipped while looking for a frame (protocol/stream.py), ``bad_crc`` frames, ``bad_length`` (a known type with
    another LEN), ``unknown_type``, ``bad_info`` (an info frame of another version or impossible figures)."""

    MAGIC = MAGIC

    def __init__(self) -> None:
        super().__init__()
        self.bad_crc = 0
        self.bad_length = 0
        self.unknown_type = 0
        self.bad_info = 0

    def feed(self, data: bytes) -> list:
        buf = self._buf
        buf += data
        out = []
        while True:
            if not self._skip_to_magic():
                break
            if len(buf) < len(MAGIC) + _HEAD.size:
                break
            kind, n = buf[2], buf[3]
            expected = LENGTHS.get(kind)
            if expected is None or n != expected:
                if expected is None:
                    self.unknown_type += 1
                else:
                    self.bad_length += 1
                self.garbage += 1
                del buf[:1]  # resynchronise from the next byte
                continue
            end = OVERHEAD + n
            if len(buf) < end:
                break
            body = bytes(buf[2:4 + n])
            (crc,) = struct.unpack_from("<H", buf, 4 + n)
            if crc16_ccitt(body) != crc:
                self.bad_crc += 1
                self.garbage += 1
                del buf[:1]
                continue
            del buf[:end]
            frame = _decode_payload(kind, body[2:])
            if isinstance(frame, ImuInfoFrame) and not _info_ok(frame):
                self.bad_info += 1
                self.garbage += end  # a whole frame of figures no body unit sends
                continue
            self.frames += 1
            out.append(frame)
        return out  # what is held is under one frame: a magic, and fewer bytes than its TYPE's frame


def _info_ok(f: ImuInfoFrame) -> bool:
    figures = (f.rate_hz, f.gyro_range_dps, f.accel_range_g, f.gyro_bias_sigma_rps)
    return (f.version == INFO_VERSION and 2 <= f.bits <= 16 and all(math.isfinite(v) for v in figures)
            and f.rate_hz > 0 and f.gyro_range_dps > 0 and f.accel_range_g > 0 and f.gyro_bias_sigma_rps >= 0)
