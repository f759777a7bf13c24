"""Frame codec: the sync frame (master -> all) and the one-character replies (slave -> master) (SPEC.md sections 4, 7).

Every decoder raises ProtocolError, and only ProtocolError, for any malformed or corrupted input (SPEC 9.1).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from .coding import DATA_BITS_PER_SYMBOL, PREAMBLE_BYTE, Control, encode_data, lookup_symbol
from .errors import ProtocolError
from .identity import seq_dewhitening, seq_whitening

SEQ_MODULUS = 64  # SEQ is one data symbol (SPEC 4.3)


class SampleStatus(IntEnum):
    """Per-sample status in a CycleRecord. 0-4 come from the slave (SPEC 7.2); 5-8 are the master's verdict (SPEC 8.3)."""

    OK = 0
    SAT_LOW = 1
    SAT_HIGH = 2
    ADC_FAULT = 3
    NOT_CALIBRATED = 4
    MISSING = 5  # nothing started inside the slot's window
    CORRUPT = 6  # something arrived but is not a valid reply (bad codeword, framing error, collision, bad padding)
    LATE = 7  # a valid reply whose first bit fell outside the acceptance window
    OVERRUN = 8  # the master did not send this cycle's sync on time (cycle skipped)


# SampleStatus by its value, as a tuple (the batch paths turn arrays of values back into members: no Enum lookup)
STATUS_BY_VALUE: tuple[SampleStatus, ...] = tuple(SampleStatus(i) for i in range(len(SampleStatus)))

_STATUS_SYMBOL = {
    SampleStatus.SAT_LOW: Control.SAT_LOW,
    SampleStatus.SAT_HIGH: Control.SAT_HIGH,
    SampleStatus.ADC_FAULT: Control.ADC_FAULT,
    SampleStatus.NOT_CALIBRATED: Control.NOT_CALIBRATED,
}
_SYMBOL_STATUS = {v: k for k, v in _STATUS_SYMBOL.items()}


@dataclass(frozen=True)
class SyncFrame:
    seq: int  # cycle number mod 64 (SPEC 4.3)
    mgmt: int | None  # one management symbol 0..63, or None for IDLE (SPEC 6.1)


def encode_sync(seq: int, mgmt: int | None, preamble_chars: int = 1, network_id: int = 0) -> bytes:
    """PRE* SYNC SEQ MGMT (SPEC 4.1), SEQ whitened with the network's permutation (SPEC 4.5)."""
    return bytes(
        [PREAMBLE_BYTE] * preamble_chars
        + [int(Control.SYNC), encode_data(seq_whitening(network_id)[seq % SEQ_MODULUS]),
           int(Control.IDLE) if mgmt is None else encode_data(mgmt)]
    )


def decode_sync(data: bytes, preamble_chars: int = 1, network_id: int = 0) -> SyncFrame:
    """Whole-frame decoder for a sync frame. Preamble characters are for the slicer and are not checked (SPEC 4.2).
    SEQ is de-whitened with ``network_id``'s permutation (SPEC 4.5): a foreign sync decodes, to a SEQ out of step."""
    expected = preamble_chars + 3
    if len(data) != expected:
        raise ProtocolError(f"sync frame has {len(data)} characters, expected {expected}", "4.1")
    sync, seq, mgmt = (lookup_symbol(b) for b in data[preamble_chars:])
    if sync is not Control.SYNC:
        raise ProtocolError(f"sync frame character {preamble_chars} is 0x{data[preamble_chars]:02x}, not SYNC", "4.1")
    if not isinstance(seq, int) or isinstance(seq, Control):
        raise ProtocolError("SEQ is not a data symbol", "4.3")
    seq = seq_dewhitening(network_id)[seq]
    if mgmt is Control.IDLE:
        return SyncFrame(seq, None)
    if mgmt is None or isinstance(mgmt, Control):
        raise ProtocolError("MGMT is neither a data symbol nor IDLE", "6.1")
    return SyncFrame(seq, mgmt)


def encode_sample(value: int | None, status: SampleStatus, sample_bits: int = 6) -> bytes:
    """A sample reply: ceil(bits/6) data symbols, most significant first; or a status symbol padded with IDLE (SPEC 7.1-7.3)."""
    n = -(-sample_bits // DATA_BITS_PER_SYMBOL)
    if status is SampleStatus.OK:
        if value is None or not 0 <= value < (1 << sample_bits):
            raise ProtocolError(f"sample value {value} outside 0..{(1 << sample_bits) - 1}", "7.1")
        return bytes(encode_data((value >> (DATA_BITS_PER_SYMBOL * (n - 1 - i))) & 63) for i in range(n))
    if status not in _STATUS_SYMBOL:
        raise ProtocolError(f"{status.name} is not a status a slave sends", "7.2")
    return bytes([int(_STATUS_SYMBOL[status])] + [int(Control.IDLE)] * (n - 1))


def decode_sample(data: bytes, sample_bits: int = 6) -> tuple[SampleStatus, int | None]:
    """(status, value) of a sample reply; value is None unless status is OK. ProtocolError if corrupted (SPEC 7.4)."""
    n = -(-sample_bits // DATA_BITS_PER_SYMBOL)
    if len(data) != n:
        raise ProtocolError(f"sample reply has {len(data)} characters, expected {n}", "7.1")
    first = lookup_symbol(data[0])
    if first is None:
        raise ProtocolError(f"byte 0x{data[0]:02x} is not a codeword", "3.4")
    if isinstance(first, Control):
        status = _SYMBOL_STATUS.get(first)
        if status is None:
            raise ProtocolError(f"{first.name} is not a sample status", "7.2")
        if any(lookup_symbol(b) is not Control.IDLE for b in data[1:]):
            raise ProtocolError("status symbol not padded with IDLE", "7.3")
        return status, None
    value = first
    for b in data[1:]:
        sym = lookup_symbol(b)
        if sym is None or isinstance(sym, Control):
            raise ProtocolError(f"byte 0x{b:02x} is not a data symbol", "7.1")
        value = (value << DATA_BITS_PER_SYMBOL) | sym
    if value >= 1 << sample_bits:
        raise ProtocolError(f"sample value {value} exceeds {sample_bits} bits", "7.1")
    return SampleStatus.OK, value


def encode_mgmt_reply(symbol: int | None) -> bytes:
    """One character in the management reply slot: a data symbol of a response message, or IDLE (SPEC 6.4)."""
    return bytes([int(Control.IDLE) if symbol is None else encode_data(symbol)])


def decode_mgmt_reply(data: bytes) -> int | None:
    if len(data) != 1:
        raise ProtocolError(f"management reply has {len(data)} characters, expected 1", "6.4")
    sym = lookup_symbol(data[0])
    if sym is Control.IDLE:
        return None
    if sym is None or isinstance(sym, Control):
        raise ProtocolError(f"byte 0x{data[0]:02x} is neither a data symbol nor IDLE", "6.4")
    return sym


def pattern_mode_value(seq: int, address: int, sample_bits: int = 6) -> int:
    """The value a slave in TEST_PATTERN mode latches at the sync with this SEQ (SPEC 7.5).

    5 is odd, so successive cycles visit all 64 values; 13 * address separates the slaves, so six slaves that latched
    the same sync satisfy value_i - 13*i = const (mod 64), and one that latched another sync does not.
    """
    return (5 * seq + 13 * address + 7) % (1 << sample_bits)
