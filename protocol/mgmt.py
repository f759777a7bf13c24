"""The management path: register reads and writes carried one symbol per cycle (SPEC.md section 6).

Requests travel in the MGMT position of successive sync frames, responses in the management reply slot after the six sample
slots, so management never costs a sample slot. A message is a run of 6-bit data symbols ending in a CRC-12; messages are
separated by at least one IDLE, which is also how a receiver re-frames after an error (SPEC 6.3).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from .errors import ProtocolError
from .identity import crc_init

PROTOCOL_VERSION = (1, 1)  # SPEC.md version 1.1
BROADCAST = 15  # address of every slave; only WRITE may be broadcast (SPEC 6.2)
CRC12_POLY = 0x80F  # CRC-12 x^12+x^11+x^3+x^2+x+1 (the telecom CRC-12); init = network_id, no reflection (SPEC 6.5)


class Op(IntEnum):
    READ = 0
    WRITE = 1
    # 2 and 3 are reserved: a slave answers them with BAD_COMMAND (SPEC 6.6)


class Status(IntEnum):
    OK = 0
    BAD_REGISTER = 1
    READ_ONLY = 2
    BAD_COMMAND = 3  # reserved op, value out of range, or broadcast READ


class Mode(IntEnum):
    IDLE = 0  # no sample replies, management only
    RUN = 1  # sample replies (power-up mode)
    TEST_PATTERN = 2  # deterministic sample sequence (SPEC 7.5)


class Reg(IntEnum):
    """16-bit registers (SPEC 6.7)."""

    PROTOCOL_VERSION = 0x00  # RO, major << 8 | minor
    FIRMWARE_ID = 0x01  # RO
    MODE = 0x02  # RW, Mode
    SLOT = 0x03  # RW, 0..14
    ADC_GAIN = 0x04  # RW, unsigned Q4.12, 1..65535 (4096 = 1.0)
    ADC_OFFSET = 0x05  # RW, signed Q12.4 counts, two's complement
    STATUS = 0x06  # RO, bit0 calibrated, bit1 ADC fault, bit2 last sample saturated
    CALIBRATED = 0x07  # RW, 0 or 1
    SYNCS_MISSED = 0x08  # RO, counter mod 2^16
    RX_ERRORS = 0x09  # RO, non-codewords and framing errors seen, mod 2^16
    MGMT_ERRORS = 0x0A  # RO, aborted or bad-CRC management messages, mod 2^16 (a foreign master's requests count here)
    FOREIGN_SYNCS = 0x0B  # RO, syncs rejected as not of this network (SPEC 5.9), mod 2^16; protocol 1.1
    NETWORK_ID = 0x0C  # RO, the network this slave belongs to (SPEC 4.5); protocol 1.1
    RESETS = 0x0D  # RO, low byte watchdog resets, high byte brown-out resets since power-on (each up to 255)
    CAL_0 = 0x10  # RW, CAL_0..CAL_15: calibration coefficients, meaning defined by the host


N_CAL_REGISTERS = 16
# the cycle announcement (SPEC 6.10): a broadcast WRITE to this number carries the master's cycle count above SEQ. It is
# not a slave register (not in VALID_REGISTERS): a slave answers a unicast to it BAD_REGISTER and ignores the broadcast
CYCLE_ANNOUNCE = 0x0E
CYCLE_COUNT_BITS = 22  # SEQ's 6 bits (SPEC 4.3) and the announcement's 16-bit value above them
READ_ONLY = frozenset({Reg.PROTOCOL_VERSION, Reg.FIRMWARE_ID, Reg.STATUS, Reg.SYNCS_MISSED, Reg.RX_ERRORS, Reg.MGMT_ERRORS,
                       Reg.FOREIGN_SYNCS, Reg.NETWORK_ID, Reg.RESETS})
VALID_REGISTERS = frozenset(int(r) for r in Reg if r is not Reg.CAL_0) | frozenset(range(0x10, 0x10 + N_CAL_REGISTERS))

REQUEST_LENGTH = {Op.READ: 4, Op.WRITE: 7}  # symbols including the CRC (SPEC 6.5)
RESERVED_OP_LENGTH = 4
RESPONSE_LENGTH = 7


def crc12(symbols, init: int = 0) -> int:
    """CRC-12 over a sequence of 6-bit symbols, most significant bit first, from ``init`` (the network id, SPEC 6.5)."""
    crc = init & 0xFFF
    for s in symbols:
        for bit in range(5, -1, -1):
            fb = ((crc >> 11) & 1) ^ ((s >> bit) & 1)
            crc = (crc << 1) & 0xFFF
            if fb:
                crc ^= CRC12_POLY & 0xFFF
    return crc


def _value_symbols(value: int) -> list[int]:
    if not 0 <= value <= 0xFFFF:
        raise ProtocolError(f"register value {value} outside 0..65535", "6.5")
    return [(value >> 12) & 63, (value >> 6) & 63, value & 63]


def _with_crc(body: list[int], network_id: int) -> list[int]:
    c = crc12(body, crc_init(network_id))
    return body + [c >> 6, c & 63]


@dataclass(frozen=True)
class Request:
    """A management request: READ or WRITE of one register of one slave, or a WRITE to all (BROADCAST) (SPEC 6.2-6.5)."""

    address: int  # 0..14, or BROADCAST
    op: int  # Op, or a reserved value 2/3 (for conformance tests)
    register: int
    value: int = 0  # WRITE only

    def symbols(self, network_id: int = 0) -> list[int]:
        if not 0 <= self.address <= BROADCAST:
            raise ProtocolError(f"address {self.address} outside 0..15", "6.2")
        if not 0 <= self.op <= 3 or not 0 <= self.register <= 63:
            raise ProtocolError("op or register out of range", "6.5")
        body = [(self.address << 2) | self.op, self.register]
        if self.op == Op.WRITE:
            body += _value_symbols(self.value)
        return _with_crc(body, network_id)


@dataclass(frozen=True)
class Response:
    address: int
    status: Status
    register: int
    value: int

    def symbols(self, network_id: int = 0) -> list[int]:
        return _with_crc([(self.address << 2) | int(self.status), self.register] + _value_symbols(self.value), network_id)


def cycle_announcement(cycle: int) -> Request:
    """The announcement a master sends with its first symbol (HDR) in cycle ``cycle`` (SPEC 6.10): a broadcast WRITE
    of CYCLE_ANNOUNCE with that cycle's count above SEQ, ``cycle >> 6`` mod 2^16."""
    if cycle < 0:
        raise ProtocolError(f"cycle {cycle} before cycle 0 is not announced", "6.10")
    return Request(BROADCAST, Op.WRITE, CYCLE_ANNOUNCE, (cycle >> 6) & 0xFFFF)


def announced_cycle(request: Request, seq: int, near: int) -> int | None:
    """The master's cycle count at the sync with SEQ ``seq`` that carried ``request``'s first symbol (HDR), if
    ``request`` is a cycle announcement (SPEC 6.10), else None. The announcement gives the count modulo 2^22 (3.9 h at
    300 Hz); of the counts it allows, the one nearest ``near`` (the receiver's own count for that sync) is returned."""
    if request.address != BROADCAST or request.op != Op.WRITE or request.register != CYCLE_ANNOUNCE:
        return None
    modulus = 1 << CYCLE_COUNT_BITS
    k = (request.value << 6) | (seq & 63)
    return near + (k - near + modulus // 2) % modulus - modulus // 2


def request_length(header: int) -> int:
    op = header & 3
    return REQUEST_LENGTH.get(op, RESERVED_OP_LENGTH)


def parse_request(symbols: list[int], network_id: int = 0) -> Request:
    if len(symbols) < 4 or len(symbols) != request_length(symbols[0]):
        raise ProtocolError(f"request of {len(symbols)} symbols", "6.5")
    if crc12(symbols[:-2], crc_init(network_id)) != (symbols[-2] << 6 | symbols[-1]):
        raise ProtocolError("request CRC mismatch (or a foreign network's request)", "6.5")
    header = symbols[0]
    value = 0
    if header & 3 == Op.WRITE:
        v0, v1, v2 = symbols[2:5]
        if v0 > 15:
            raise ProtocolError("register value wider than 16 bits", "6.5")
        value = v0 << 12 | v1 << 6 | v2
    return Request(address=header >> 2, op=header & 3, register=symbols[1], value=value)


def parse_response(symbols: list[int], network_id: int = 0) -> Response:
    if len(symbols) != RESPONSE_LENGTH:
        raise ProtocolError(f"response of {len(symbols)} symbols, expected {RESPONSE_LENGTH}", "6.4")
    if crc12(symbols[:-2], crc_init(network_id)) != (symbols[-2] << 6 | symbols[-1]):
        raise ProtocolError("response CRC mismatch (or a foreign network's response)", "6.5")
    v0, v1, v2 = symbols[2:5]
    if v0 > 15:
        raise ProtocolError("register value wider than 16 bits", "6.5")
    return Response(symbols[0] >> 2, Status(symbols[0] & 3), symbols[1], v0 << 12 | v1 << 6 | v2)


class RequestAssembler:
    """Sans-I/O receiver for requests, fed one MGMT position per received sync (SPEC 6.3).

    feed(symbol) with a data value, None for IDLE, or ``LOST`` for a corrupted symbol or a missed sync. Returns a complete
    Request when its CRC checks, else None. After any error it waits for an IDLE before it takes a new header.
    """

    LOST = -1

    def __init__(self, network_id: int = 0):
        self.network_id = network_id  # requests are checked with this network's CRC (SPEC 6.5)
        self.buffer: list[int] = []
        self.need_idle = True  # power-up: frame only after an IDLE
        self.errors = 0

    def feed(self, symbol: int | None) -> Request | None:
        if symbol is None:  # IDLE
            if self.buffer:
                self.errors += 1  # truncated message
                self.buffer = []
            self.need_idle = False
            return None
        if symbol == self.LOST:
            if self.buffer:
                self.errors += 1
            self.buffer = []
            self.need_idle = True
            return None
        if self.need_idle:
            return None
        self.buffer.append(symbol)
        if len(self.buffer) < request_length(self.buffer[0]):
            return None
        symbols, self.buffer = self.buffer, []
        self.need_idle = True  # the master sends IDLE between messages (SPEC 6.3)
        try:
            return parse_request(symbols, self.network_id)
        except ProtocolError:
            self.errors += 1
            return None
