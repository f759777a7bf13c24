"""Line coding: 4-of-8 constant-weight symbols, one per UART character (SPEC.md section 3).

There are C(8,4) = 70 eight-bit words with exactly four ones. Each carries as much DC balance as a radio with an AC-coupled
data slicer needs (background.md#radio): every character on air (start bit 0, eight data bits LSB first, stop bit 1) has five ones
and five zeros, so the running disparity returns to zero at every character boundary. 64 of the words carry a 6-bit data value,
the other six are control symbols. A change of weight (every odd number of bit errors) is always detected (SPEC 3.4).
"""
from __future__ import annotations

from enum import IntEnum
from functools import lru_cache

from .errors import ProtocolError

CHAR_BITS = 10  # UART 8N1 on air: start bit, 8 data bits, stop bit (SPEC 3.1)
DATA_BITS_PER_SYMBOL = 6  # 64 data symbols (SPEC 3.2)
# 0 0000 1111 1 on air (SPEC 4.1, protocol 1.1): DC-balanced like every codeword, and its only falling edge is its own
# start bit, so a UART receiver that wakes at any bit phase on either idle polarity is framed by SYNC's start edge at the
# latest (0x55 of protocol 1.0 framed SYNC from 3 of 11 phases: its inner edges misframe and never realign; bitphy tests).
# The byte is also the NOT_CALIBRATED status symbol; a slave ignores every character outside a sync frame (SPEC 9.2).
PREAMBLE_BYTE = 0xF0
PREAMBLE_BYTE_V1_0 = 0x55  # protocol 1.0's preamble, kept to show what it did wrong (tests, bit-level PHY)


def air_bits(byte: int) -> list[int]:
    """The ten bits of one 8N1 character in transmission order."""
    return [0] + [(byte >> i) & 1 for i in range(8)] + [1]


def _max_run(bits: list[int]) -> int:
    longest = run = 1
    for a, b in zip(bits, bits[1:]):
        run = run + 1 if a == b else 1
        longest = max(longest, run)
    return longest


def _disparity_extremes(bits: list[int]) -> tuple[int, int]:
    d = lo = hi = 0
    for b in bits:
        d += 1 if b else -1
        lo, hi = min(lo, d), max(hi, d)
    return lo, hi


WEIGHT4_WORDS = tuple(w for w in range(256) if bin(w).count("1") == 4)


def _quality_key(w: int) -> tuple[int, int, int]:
    bits = air_bits(w)
    lo, hi = _disparity_extremes(bits)
    return (_max_run(bits), max(-lo, hi), w)


# The 64 words with the shortest runs and least disparity carry data; the remaining six (run 4-5) are control symbols.
_RANKED = sorted(WEIGHT4_WORDS, key=_quality_key)
DATA_CODEWORDS: tuple[int, ...] = tuple(sorted(_RANKED[:64]))  # data value v is sent as DATA_CODEWORDS[v] (SPEC 3.2)


class Control(IntEnum):
    """Control symbols (SPEC 3.3). The value is the byte on the wire."""

    SYNC = _RANKED[64]  # cycle sync: its stop bit is the sampling instant (SPEC 5.2)
    IDLE = _RANKED[65]  # nothing in a management position; padding after a status code (SPEC 6.1, 7.3)
    SAT_LOW = _RANKED[66]  # ADC below range (SPEC 7.2)
    SAT_HIGH = _RANKED[67]  # ADC above range
    ADC_FAULT = _RANKED[68]
    NOT_CALIBRATED = _RANKED[69]  # the one symbol with a 5-bit run; the rarest status goes here (SPEC 3.5)


USED_CODEWORDS: tuple[int, ...] = DATA_CODEWORDS + tuple(int(c) for c in Control)  # all 70 weight-4 words

_DECODE: dict[int, int | Control] = {w: v for v, w in enumerate(DATA_CODEWORDS)}
_DECODE.update({int(c): c for c in Control})
# keyed by byte value 0..255 only (None: not a codeword): an int outside a byte is a KeyError, never a negative index
_DECODE_TABLE: dict = {b: _DECODE.get(b) for b in range(256)}


def encode_data(value: int) -> int:
    """Byte for a 6-bit data value."""
    if not 0 <= value < 64:
        raise ProtocolError(f"data symbol value {value} outside 0..63", "3.2")
    return DATA_CODEWORDS[value]


def decode_symbol(byte: int) -> int | Control:
    """Data value (int 0..63) or Control member for a received byte; ProtocolError for a non-codeword (SPEC 3.4) or
    a value that is not a byte."""
    sym = lookup_symbol(byte)
    if sym is None:
        raise ProtocolError(f"byte 0x{byte:02x} is not a 4-of-8 codeword", "3.4")
    return sym


def lookup_symbol(byte: int):
    """Like decode_symbol but returns None for a non-codeword (the hot path avoids exceptions); a value outside
    0..255 is not a received byte: ProtocolError."""
    try:
        return _DECODE_TABLE[byte]
    except (KeyError, TypeError):
        raise ProtocolError(f"{byte!r} is not a byte value 0..255", "3.4") from None


@lru_cache(maxsize=1)
def code_properties() -> dict[str, int]:
    """Run-length and disparity bounds of the code, computed over every pair of consecutive characters (SPEC 3.5)."""
    data_and_frame = list(DATA_CODEWORDS) + [int(Control.SYNC), int(Control.IDLE)]
    every = list(USED_CODEWORDS)

    def worst(words):
        run = max(_max_run(air_bits(a) + air_bits(b)) for a in words for b in words)
        disp = max(max(-lo, hi) for lo, hi in (_disparity_extremes(air_bits(w)) for w in words))
        return run, disp

    run_d, disp_d = worst(data_and_frame)
    run_all, disp_all = worst(every)
    return {
        "max_run_data_bits": run_d,
        "max_disparity_data": disp_d,
        "max_run_all_bits": run_all,
        "max_disparity_all": disp_all,
    }


@lru_cache(maxsize=1)
def _codeword_error_patterns() -> tuple[tuple[tuple[int, bool], ...], ...]:
    """Per data codeword, in DATA_CODEWORDS' order: every error pattern on its data bits that makes another codeword of
    it, in increasing pattern order, as (bits flipped, whether the result is a data codeword). Any other pattern makes
    a word that is no codeword (detected): the other 69 weight-4 words are exactly the undetected results."""
    data = set(DATA_CODEWORDS)
    return tuple(
        tuple(((w ^ r).bit_count(), r in data) for r in sorted(USED_CODEWORDS, key=w.__xor__) if r != w)  # e = w ^ r
        for w in DATA_CODEWORDS
    )


def undetected_symbol_error_probability(ber: float) -> dict[str, float]:
    """Probability that one transmitted data symbol is received as a *different* codeword (SPEC 3.6).

    Exact, by enumeration of all 2^8 error patterns on the data bits of every data codeword, with independent bit errors
    at ``ber``; any error on the start or stop bit is a framing error and always detected. Returns the probability of
    a wrong data value (``to_data``) and of a data symbol turning into a control symbol (``to_control``), averaged over
    the 64 data values (uniform). Only the patterns that give another codeword add to the sums (the others add
    nothing), in the same order as the full enumeration: the same floats, bit for bit (tests/test_protocol.py).
    """
    if not 0.0 <= ber <= 0.5:
        raise ValueError(f"ber {ber} outside 0..0.5")
    if ber == 0.0:  # every pattern flips at least two bits: each term is 0.0 (the default run's channel)
        return {"to_data": 0.0, "to_control": 0.0}
    q = 1.0 - ber
    p_flipped = [ber**k * q ** (CHAR_BITS - k) for k in range(9)]  # k data bits flipped, start and stop bits intact
    to_data = to_control = 0.0
    for patterns in _codeword_error_patterns():
        for k, is_data in patterns:
            if is_data:
                to_data += p_flipped[k]
            else:
                to_control += p_flipped[k]
    return {"to_data": to_data / 64, "to_control": to_control / 64}
