"""Timed link frames: LegNet frames carried over a byte stream between two legnet processes (SPEC 11.2).

A pty or a socket loses both the frame boundaries and the timing of the radio. Between emulators on one host (which share
CLOCK_MONOTONIC) each LegNet frame is therefore wrapped with its first bit's link time and a CRC:

    0xA5 0x5A | LEN (1..32) | SENDER (0xff master, else slave node) | T_START (8 bytes, little-endian ns) | DATA | CRC16

CRC16 is CRC-16/CCITT-FALSE (poly 0x1021, init 0xffff) over LEN..DATA. The decoder is sans-I/O: feed it bytes, it returns
complete frames, resynchronises on the magic after garbage, and counts what it dropped. Random bytes on the stream are
never a frame unless they carry the magic, a length, and a matching CRC (probability about 2^-32 per attempt).

Authenticated frames (SPEC 11.2, protocol 1.1): with a shared key, every frame carries a 16-byte tag after its CRC,

    TAG = HMAC-SHA256(key, 0xA5 0x5A | LEN | SENDER | T_START | DATA | CRC16), first 16 bytes

and a keyed decoder delivers only frames whose tag verifies (``bad_tag`` counts the rest; it resynchronises after one
as after a bad CRC, so a tag cut short never swallows the next frame). The tag covers T_START, so a
receiver that also refuses a sender's frame not later than that sender's last one rejects replays (legnet/links/
transport.py does, with a freshness window). A keyed and an unkeyed side do not understand each other, by design.
"""
from __future__ import annotations

import binascii
import hashlib
import hmac
import struct
from typing import NamedTuple

from .stream import StreamDecoder

MAGIC = b"\xa5\x5a"
MAX_DATA = 32
HEADER = struct.Struct("<BBq")  # LEN, SENDER, T_START
SENDER_MASTER = 0xFF
TAG_BYTES = 16  # HMAC-SHA256 truncated to 128 bits (RFC 2104 section 5: truncation to at least half the output is fine)
MIN_KEY_BYTES = 16


def crc16_ccitt_bitwise(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE bit by bit, as the module docstring defines it (the reference ``crc16_ccitt`` is tested against)."""
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, MSB first, no reflection, no final xor) from ``crc``: the standard library's
    ``binascii.crc_hqx`` is that CRC in C. Every timed frame a master sends is encoded between its cycle start and its
    write, so this is on the writer's path: 0.07 us for a sync frame's 14 bytes here, 11 us bit by bit in Python."""
    return binascii.crc_hqx(data, crc)


class TimedFrame(NamedTuple):
    sender: int  # SENDER_MASTER or a slave node
    t_start_ns: int
    data: bytes


def tag(key: bytes, frame_bytes: bytes) -> bytes:
    """The authentication tag of one encoded frame (magic to CRC)."""
    return hmac.new(key, frame_bytes, hashlib.sha256).digest()[:TAG_BYTES]


def encode(frame: TimedFrame, key: bytes | None = None) -> bytes:
    if not 1 <= len(frame.data) <= MAX_DATA:
        raise ValueError(f"link frame of {len(frame.data)} bytes: must be 1..{MAX_DATA}")
    body = HEADER.pack(len(frame.data), frame.sender, frame.t_start_ns) + frame.data
    out = MAGIC + body + struct.pack("<H", crc16_ccitt(body))
    return out if key is None else out + tag(key, out)


class Decoder(StreamDecoder):
    """Feed bytes; get TimedFrames. ``garbage`` counts bytes skipped, ``bad_crc`` frames rejected (protocol/stream.py:
    ``pending``, ``reset``)."""

    MAGIC = MAGIC

    def __init__(self, key: bytes | None = None):
        super().__init__()
        self.bad_crc = 0
        self.bad_tag = 0  # CRC-valid frames whose authentication tag did not verify (keyed decoder only)
        self._key = key
        self._tag = 0 if key is None else TAG_BYTES

    def _complete_frame_at(self, buf: bytearray, pos: int) -> int:
        """Length of a complete, CRC-valid frame starting at ``pos``; 0 if there is none (yet)."""
        if len(buf) < pos + 2 + HEADER.size:
            return 0
        n = buf[pos + 2]
        total = 2 + HEADER.size + n + 2 + self._tag
        if not 1 <= n <= MAX_DATA or len(buf) < pos + total:
            return 0
        end = pos + total - self._tag  # the CRC's end
        (crc,) = struct.unpack_from("<H", buf, end - 2)
        if crc != crc16_ccitt(bytes(buf[pos + 2 : end - 2])):
            return 0
        if self._key is not None and not hmac.compare_digest(tag(self._key, bytes(buf[pos:end])), bytes(buf[end:pos + total])):
            return 0
        return total

    def _valid_frame_inside(self, buf: bytearray, end: int) -> int:
        """The first magic after position 0 and ending before ``end`` that starts a complete valid frame, or -1. Such a frame
        means the one at 0 was truncated (its writer stopped mid-frame): a complete frame validates by chance with
        probability 2^-32 (magic and CRC), a truncated one swallowing the next with 2^-16 (its CRC alone)."""
        pos = buf.find(MAGIC, 1, end)
        while pos >= 0:
            if self._complete_frame_at(buf, pos):
                return pos
            pos = buf.find(MAGIC, pos + 1, end)
        return -1

    def feed(self, data: bytes) -> list[TimedFrame]:
        """Resynchronises on every candidate magic: a frame cut short by its writer never holds back, swallows or
        corrupts the valid frame after it."""
        buf = self._buf
        buf += data
        out = []
        while True:
            if not self._skip_to_magic():
                return out
            if len(buf) < 2 + HEADER.size:
                return out
            n, sender, t_start = HEADER.unpack_from(buf, 2)
            if not 1 <= n <= MAX_DATA:
                self.garbage += 1
                del buf[:1]  # not a frame: look for the next magic
                continue
            total = 2 + HEADER.size + n + 2 + self._tag
            inner = self._valid_frame_inside(buf, total + len(MAGIC) - 1)  # a magic that starts inside this frame
            if inner > 0:  # a truncated frame, followed by a whole one: drop the stub, deliver the frame now
                self.garbage += inner
                del buf[:inner]
                continue
            if len(buf) < total:
                return out
            end = total - self._tag
            body = bytes(buf[2 : end - 2])
            (crc,) = struct.unpack_from("<H", buf, end - 2)
            if crc != crc16_ccitt(body):
                self.bad_crc += 1
                self.garbage += 1
                del buf[:1]
                continue
            if self._key is not None and not hmac.compare_digest(tag(self._key, bytes(buf[:end])), bytes(buf[end:total])):
                # well-formed, but not from a holder of the key, or its tag was cut short and what follows it is the
                # next frame's start: skip its first byte only and resynchronise, as after a bad CRC, so a cut tag never
                # costs the next frame (dropping the whole span swallowed it in 77 % of trials)
                self.bad_tag += 1
                self.garbage += 1
                del buf[:1]
                continue
            out.append(TimedFrame(sender, t_start, body[HEADER.size :]))
            self.frames += 1
            del buf[:total]
