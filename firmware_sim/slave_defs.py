"""What the slave firmware model's reference path (``slave.py``) and its fast paths (``slave_fast.py``) share: the
register numbers and receiver states as plain constants, the byte lookups, and ``Transmission``."""
from __future__ import annotations

from enum import Enum
from functools import lru_cache
from typing import NamedTuple

from protocol.coding import Control, lookup_symbol
from protocol.frames import SampleStatus, encode_sample
from protocol.mgmt import Mode, Reg, RequestAssembler

_SYNC_BYTE = int(Control.SYNC)
# plain ints for the per-cycle path (IntEnum members hash and compare more slowly)
_MODE, _SLOT, _GAIN, _OFFSET, _STATUS, _CALIBRATED = (int(r) for r in (Reg.MODE, Reg.SLOT, Reg.ADC_GAIN, Reg.ADC_OFFSET, Reg.STATUS, Reg.CALIBRATED))
_STATUS_SATURATED = 0x04  # STATUS bit 2: the last sample saturated (protocol/mgmt.py Reg.STATUS)
_RUN, _TEST_PATTERN = int(Mode.RUN), int(Mode.TEST_PATTERN)


class Transmission(NamedTuple):
    t_start_ns: int  # first bit on air, in the caller's time base
    data: bytes
    kind: str  # "sample" or "mgmt"

_encode_sample_cached = lru_cache(maxsize=8192)(encode_sample)


class _Rx(Enum):
    HUNT = 0  # waiting for SYNC
    SEQ = 1  # SYNC seen, expecting SEQ
    MGMT = 2  # SEQ seen, expecting MGMT


# enum members as module constants: attribute access on an Enum class is slow on the per-cycle path
_HUNT, _SEQ, _MGMTPOS = _Rx.HUNT, _Rx.SEQ, _Rx.MGMT
_C_SYNC, _C_IDLE = Control.SYNC, Control.IDLE
_OK, _SAT_LOW, _SAT_HIGH, _NOT_CAL = SampleStatus.OK, SampleStatus.SAT_LOW, SampleStatus.SAT_HIGH, SampleStatus.NOT_CALIBRATED
_LOST = RequestAssembler.LOST
_IDLE_BYTE = int(Control.IDLE)
# received byte -> its data symbol, None for anything else (controls, non-codewords): the fast path's one lookup
_DATA_OF_BYTE = tuple(None if (sym := lookup_symbol(b)) is None or isinstance(sym, Control) else sym for b in range(256))
