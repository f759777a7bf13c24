"""Sans-I/O model of a LegNet slave unit's firmware (SPEC.md sections 5-7).

The model is given the characters it received with their arrival times and answers with the transmissions it wants to
make and when. It owns no clock and does no I/O, so the same object runs under the virtual radio, on a pty, over TCP or
over CAN. Its own oscillator may run fast or slow (``clock_ppm``): every interval it measures is scaled by it.
"""
from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass

from protocol.coding import PREAMBLE_BYTE, Control, lookup_symbol
from protocol.identity import LOCK_HOLD_CYCLES, LOCK_SYNCS, seq_dewhitening
from protocol.frames import SEQ_MODULUS, encode_mgmt_reply, pattern_mode_value
from protocol.mgmt import (
    BROADCAST,
    N_CAL_REGISTERS,
    PROTOCOL_VERSION,
    READ_ONLY,
    VALID_REGISTERS,
    Mode,
    Op,
    Reg,
    Request,
    RequestAssembler,
    Response,
    Status,
)
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

from .adc import AdcModel
from .slave_defs import (
    _C_IDLE,
    _C_SYNC,
    _CALIBRATED,
    _DATA_OF_BYTE,
    _GAIN,
    _HUNT,
    _IDLE_BYTE,
    _LOST,
    _MGMTPOS,
    _MODE,
    _NOT_CAL,
    _OFFSET,
    _OK,
    _RUN,
    _SAT_HIGH,
    _SAT_LOW,
    _SEQ,
    _SLOT,
    _STATUS,
    _STATUS_SATURATED,
    _SYNC_BYTE,
    _TEST_PATTERN,
    Transmission,
    _encode_sample_cached,
)
from .slave_fast import OrdinaryCyclePaths

DEFAULT_FIRMWARE_ID = 0x4C01  # 'L', model version 1


@dataclass
class SlaveFaults:
    """Deliberate misbehaviour, to test the testers. All off by default."""

    late_reply_ns: int = 0  # every sample reply this much late
    drop_p: float = 0.0  # probability a sample reply is not sent
    corrupt_p: float = 0.0  # probability a sample reply has one bit flipped
    ignore_commands: bool = False  # management requests are never acted on or answered
    stuck_sample: bool = False  # the reply value stops updating after the first latch (in RUN and TEST_PATTERN)


LOCK_CANDIDATES = 4  # sync streams tracked while acquiring the network lock: own and foreign syncs may interleave (SPEC 5.9)


class SlaveFirmware(OrdinaryCyclePaths):
    def __init__(
        self,
        address: int,
        params: ProtocolParams,
        strain,
        adc: AdcModel,
        *,
        clock_ppm: float = 0.0,
        calibrated: bool = True,
        firmware_id: int = DEFAULT_FIRMWARE_ID,
        faults: SlaveFaults | None = None,
        rng: random.Random | None = None,
    ):
        if not 0 <= address < BROADCAST:
            raise ValueError(f"slave address {address} outside 0..14")
        self.address = address
        self.params = params
        self.schedule = CycleSchedule(params)
        self.strain = strain  # StrainSource: strain_ue(t_ns)
        self.adc = adc
        self.clock_ppm = clock_ppm
        self.faults = faults or SlaveFaults()
        self.rng = rng or random.Random(address)
        self.registers: dict[int, int] = {int(r): 0 for r in VALID_REGISTERS}
        self.registers.update(
            {
                Reg.PROTOCOL_VERSION: PROTOCOL_VERSION[0] << 8 | PROTOCOL_VERSION[1],
                Reg.FIRMWARE_ID: firmware_id,
                Reg.MODE: int(Mode.RUN),  # power-up mode (SPEC 6.8)
                Reg.SLOT: address,
                Reg.ADC_GAIN: 4096,
                Reg.ADC_OFFSET: adc.factory_offset_register(),
                Reg.CALIBRATED: int(calibrated),
                Reg.NETWORK_ID: params.network_id,
            }
        )
        self.assembler = RequestAssembler(params.network_id)
        self._dewhiten = seq_dewhitening(params.network_id)
        self._locked = False
        self._candidates: list[list[int]] = []  # [t_latch, seq, streak] of sync streams while acquiring the lock
        self._rx = _HUNT
        self._last_char_t: int | None = None
        self._latch_t = 0
        self._seq: int | None = None
        self._last_sync_t: int | None = None
        self._last_seq: int | None = None
        self._response: list[int] = []
        self._response_t = 0  # latch time of the cycle that completed the request
        self._stuck: tuple | None = None
        self.deaf_until_ns = 0  # receiver off from a complete sync frame to the end of the reply window (SPEC 5.6)
        self.latch_log: deque = deque(maxlen=4)  # (latch time, status, value): ground truth for undetected-error counts
        self.counters = {"syncs": 0, "syncs_missed": 0, "rx_errors": 0, "replies": 0, "mgmt_requests": 0, "foreign_syncs": 0}
        char = self.schedule.char_ns
        scale = 1.0 / (1.0 + clock_ppm * 1e-6)  # our timer runs (1+ppm) fast: a local interval D takes D/(1+ppm)
        self._slot_delay = [round((w.start_ns - self.schedule.latch_offset_ns) * scale) for w in self.schedule.slots]
        self._deaf_delay = round((self.schedule.collect_ns - self.schedule.latch_offset_ns) * scale)
        self._period = self.schedule.period_ns
        # SPEC 5.7: each character must end within 1.5 character times of the previous one (over half a character of silence ends a frame)
        self._gap_ns = char + char // 2
        self._pre_len = params.preamble_chars
        self._bits = params.sample_bits
        self._char_ns = char
        self._pre_bytes = bytes([PREAMBLE_BYTE] * params.preamble_chars)
        self._n_sample_slots = len(self._slot_delay) - 1
        self._sync_seq: dict[bytes, int] = {}  # plan_ordinary_cycles: sync frame -> its SEQ, -1 if not ordinary

    @property
    def faults(self) -> SlaveFaults:
        return self._faults

    @faults.setter
    def faults(self, faults: SlaveFaults) -> None:
        self._faults = faults
        self._faulty = bool(faults.drop_p or faults.corrupt_p)  # the per-cycle path checks one flag
        self._plain = not (self._faulty or faults.stuck_sample)  # no fault that changes a RUN cycle's sample

    # --- registers ---
    @property
    def mode(self) -> Mode:
        return Mode(self.registers[Reg.MODE])

    def _status_word(self) -> int:
        return self.registers[Reg.CALIBRATED] | (int(self.adc.fault) << 1) | (self.registers[Reg.STATUS] & _STATUS_SATURATED)

    def read_register(self, reg: int) -> tuple[Status, int]:
        if reg not in self.registers:
            return Status.BAD_REGISTER, 0
        if reg == Reg.STATUS:
            return Status.OK, self._status_word()
        if reg == Reg.SYNCS_MISSED:
            return Status.OK, self.counters["syncs_missed"] & 0xFFFF
        if reg == Reg.RX_ERRORS:
            return Status.OK, self.counters["rx_errors"] & 0xFFFF
        if reg == Reg.MGMT_ERRORS:
            return Status.OK, self.assembler.errors & 0xFFFF
        if reg == Reg.FOREIGN_SYNCS:
            return Status.OK, self.counters["foreign_syncs"] & 0xFFFF
        return Status.OK, self.registers[reg]

    def write_register(self, reg: int, value: int) -> tuple[Status, int]:
        """Apply a write; the result is what a READ returns afterwards (SPEC 6.7)."""
        if reg not in self.registers:
            return Status.BAD_REGISTER, 0
        if reg in READ_ONLY:
            return Status.READ_ONLY, self.read_register(reg)[1]
        allowed = {
            Reg.MODE: value in tuple(Mode),
            Reg.SLOT: 0 <= value < self.params.n_slaves,
            Reg.ADC_GAIN: value >= 1,
            Reg.CALIBRATED: value in (0, 1),
        }.get(reg, True)
        if not allowed:
            return Status.BAD_COMMAND, self.registers[reg]
        self.registers[reg] = value
        return Status.OK, value

    def _execute(self, req: Request) -> Response | None:
        self.counters["mgmt_requests"] += 1
        if self.faults.ignore_commands:
            return None
        if req.address == BROADCAST:
            if req.op == Op.WRITE:
                self.write_register(req.register, req.value)
            return None  # never answered: six answers would collide (SPEC 6.2)
        if req.address != self.address:
            return None
        if req.op == Op.READ:
            status, value = self.read_register(req.register)
        elif req.op == Op.WRITE:
            status, value = self.write_register(req.register, req.value)
        else:
            status, value = Status.BAD_COMMAND, 0
        return Response(self.address, status, req.register, value)

    # --- receiving ---
    def deliver(self, data: bytes, t_start_ns: int, t_end_ns: int, fault: str) -> list[Transmission]:
        """The virtual radio's node interface (legnet/links/radio.py): a frame heard whole, ending at t_end_ns."""
        return self.receive(data, t_end_ns)

    def receive(self, data: bytes, t_end_ns: int) -> list[Transmission]:
        """Characters received back to back, the last one ending at t_end_ns (a UART burst). Returns what to send."""
        n = len(data)
        pre = self._pre_len
        if (n == pre + 3 and self._rx is _HUNT and data[pre] == _SYNC_BYTE and data[:pre] == self._pre_bytes
                and data[pre + 1] != _SYNC_BYTE):
            regs = self.registers
            if (data[pre + 2] == _IDLE_BYTE and regs[_MODE] == _RUN and regs[_CALIBRATED] and self._plain
                    and not self._response and not self.assembler.buffer):
                seq = _DATA_OF_BYTE[data[pre + 1]]
                t = t_end_ns - 2 * self._char_ns
                last = self._last_sync_t
                if seq is not None and self._locked and round((t - last) / self._period) == 1:
                    seq = self._dewhiten[seq]
                    if seq == (self._last_seq + 1) % SEQ_MODULUS:  # our network's next sync (SPEC 5.9)
                        return self._ordinary_cycle(seq, t, t_end_ns)
            # a whole sync frame in one burst (the common case): the same steps as _on_char, without the per-character loop
            self._on_sync(t_end_ns - 2 * self._char_ns)
            self._take_seq(lookup_symbol(data[pre + 1]))
            self._last_char_t = t_end_ns
            self._rx = _HUNT
            return self._end_of_sync_frame(lookup_symbol(data[pre + 2]), t_end_ns) or []
        out: list[Transmission] = []
        char = self.schedule.char_ns
        for i, byte in enumerate(data):
            tx = self._on_char(byte, t_end_ns - (n - 1 - i) * char)
            if tx:
                out.extend(tx)
        # a sync frame completed inside the burst (characters followed it): nothing can be sent before the burst's end
        return [tx if tx.t_start_ns >= t_end_ns else tx._replace(t_start_ns=t_end_ns) for tx in out]

    def _on_char(self, byte: int, t: int):
        if self._rx is not _HUNT and self._last_char_t is not None and t - self._last_char_t > self._gap_ns:
            self._rx = _HUNT  # truncated sync frame: no reply this cycle (SPEC 5.7)
            self.assembler.feed(_LOST)
        self._last_char_t = t
        sym = lookup_symbol(byte)
        state = self._rx
        if state is _HUNT:
            if sym is None:
                self.counters["rx_errors"] += 1
            elif sym is _C_SYNC:
                self._on_sync(t)
            return None
        if state is _SEQ:
            if sym is _C_SYNC:
                # SEQ is never SYNC: this is the real SYNC after a preamble hit into SYNC (0xf0 and 0xd8 are two bits
                # apart): restart the frame here, latching at this SYNC (SPEC 4.2)
                self._on_sync(t)
                return None
            self._take_seq(sym)
            self._rx = _MGMTPOS
            return None
        self._rx = _HUNT  # state MGMT: the sync frame is complete
        return self._end_of_sync_frame(sym, t)

    def _take_seq(self, sym) -> None:
        if sym is None:
            self.counters["rx_errors"] += 1
        self._seq = sym if (sym is not None and not isinstance(sym, Control)) else None

    def _end_of_sync_frame(self, sym, t: int):
        if sym is _C_IDLE:
            mgmt = None
        elif sym is None or isinstance(sym, Control):
            if sym is None:
                self.counters["rx_errors"] += 1
            mgmt = _LOST
        else:
            mgmt = sym
        return self._on_cycle(mgmt, t)

    def _on_sync(self, t: int) -> None:
        self.counters["syncs"] += 1
        self._latch_t = t
        self._rx = _SEQ

    def _network_check(self, seq: int | None, t_latch: int) -> int | None:
        """The SEQ of this cycle if the sync is our network's and we are locked on it, else None (SPEC 5.9)."""
        last_t = self._last_sync_t
        if self._locked:
            cycles = round((t_latch - last_t) / self._period)
            if cycles <= LOCK_HOLD_CYCLES:
                if cycles == 0 or (seq is not None and seq != (self._last_seq + cycles) % SEQ_MODULUS):
                    self.counters["foreign_syncs"] += 1
                    return None
                if cycles > 1:
                    self.counters["syncs_missed"] += cycles - 1
                    self.assembler.feed(_LOST)  # a management symbol may have been lost with the sync
                if seq is None:
                    seq = (self._last_seq + cycles) % SEQ_MODULUS  # flywheel over a corrupted SEQ (SPEC 4.3)
                self._last_sync_t, self._last_seq = t_latch, seq
                return seq
            self._locked = False  # too long without a sync to count cycles exactly: acquire again
            self.counters["syncs_missed"] += cycles - 1
            self.assembler.feed(_LOST)
        if seq is None:
            return None  # a corrupted SEQ cannot be checked while acquiring
        # acquiring takes LOCK_SYNCS syncs in consecutive cycles, each SEQ one above the last: a stream that misses a
        # cycle starts over, so only a window of LOCK_SYNCS consecutive whitened SEQs can lock, and no network's table
        # shares one with another's (SPEC 5.9; tests/test_identity.py checks every pair)
        live = [c for c in self._candidates if round((t_latch - c[0]) / self._period) == 1]
        for c in live:
            if seq == (c[1] + 1) % SEQ_MODULUS:
                c[0], c[1], c[2] = t_latch, seq, c[2] + 1
                break
        else:
            c = [t_latch, seq, 1]
            live.append(c)
        self._candidates = live[-LOCK_CANDIDATES:]
        if c[2] < LOCK_SYNCS:
            return None
        self._locked, self._candidates = True, []
        self._last_sync_t, self._last_seq = t_latch, seq
        return seq

    def _on_cycle(self, mgmt, t_end: int) -> list[Transmission]:
        t_latch = self._latch_t
        raw = self._seq
        seq = self._network_check(None if raw is None else self._dewhiten[raw], t_latch)
        if seq is None:
            return []  # not (yet) our network's sync: no reply, and its MGMT symbol is not ours (SPEC 5.9)
        out: list[Transmission] = []
        # the response symbol due in this cycle, for a request completed in an earlier one (SPEC 6.4)
        if self._response:
            j = round((t_latch - self._response_t) / self._period) - 1
            if 0 <= j < len(self._response):
                out.append(Transmission(t_latch + self._slot_delay[-1], encode_mgmt_reply(self._response[j]), "mgmt"))
            if j >= len(self._response) - 1:
                self._response = []
        # the sample (SPEC 7)
        regs = self.registers
        mode = regs[_MODE]
        sample = None
        if mode == _RUN:
            if self.faults.stuck_sample and self._stuck is not None:
                status, value = self._stuck
            elif not regs[_CALIBRATED]:
                status, value = _NOT_CAL, None
            else:
                status, value = self.adc.convert(self.strain.strain_ue(t_latch), regs[_GAIN], regs[_OFFSET])
                self._stuck = (status, value)
            regs[_STATUS] = _STATUS_SATURATED if status is _SAT_LOW or status is _SAT_HIGH else 0
            sample = _encode_sample_cached(value, status, self._bits)
        elif mode == _TEST_PATTERN and seq is not None:
            if self.faults.stuck_sample and self._stuck is not None:
                status, value = self._stuck  # a stuck output register: the test pattern shows it (SPEC 7.5)
            else:
                status, value = _OK, pattern_mode_value(seq, self.address, self._bits)
                self._stuck = (status, value)
            sample = _encode_sample_cached(value, status, self._bits)
        if sample is not None:
            self.latch_log.append((t_latch, status, value))
            slot = regs[_SLOT]
            if slot < len(self._slot_delay) - 1:
                if self._faulty:
                    sample = self._apply_faults(sample)
                if sample is not None:
                    self.counters["replies"] += 1
                    out.append(Transmission(t_latch + self._slot_delay[slot] + self.faults.late_reply_ns, sample, "sample"))
        # a request completed in this cycle acts after this cycle's sample: writes take effect from the next cycle (SPEC 6.7)
        request = self.assembler.feed(mgmt)
        if request is not None:
            response = self._execute(request)
            if response is not None:
                self._response, self._response_t = response.symbols(self.params.network_id), t_latch  # CRC from the network id (SPEC 6.5)
        self.deaf_until_ns = t_latch + self._deaf_delay
        for i, tx in enumerate(out):
            if tx.t_start_ns < t_end:  # slot time already past (tiny turnaround, fast clock): the firmware sends now
                out[i] = tx._replace(t_start_ns=t_end)
        if len(out) > 1:
            out.sort(key=lambda tx: tx.t_start_ns)
        return out

    def _apply_faults(self, frame: bytes) -> bytes | None:
        f = self.faults
        if f.drop_p and self.rng.random() < f.drop_p:
            return None
        if f.corrupt_p and self.rng.random() < f.corrupt_p:
            b = bytearray(frame)
            b[0] ^= 1 << self.rng.randrange(8)
            return bytes(b)
        return frame


__all__ = ["SlaveFirmware", "SlaveFaults", "Transmission", "N_CAL_REGISTERS"]
