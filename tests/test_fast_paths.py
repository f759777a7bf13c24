"""The fused fast paths of the virtual clock against the general paths they shortcut: same outputs, same state.

Each fast path is taken only where it is provably the same as the general one; these tests drive both on the same
seeded input, which mixes ordinary cycles with everything that leaves the fast path (management requests and their
responses, missed syncs, corrupted characters, mode and calibration changes, faults), and check that the fast path
was really taken.
"""
from __future__ import annotations

import random

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import SlaveFaults, SlaveFirmware
from protocol.frames import encode_sync
from protocol.mgmt import BROADCAST, Mode, Op, Reg, Request
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

P = ProtocolParams()
SCH = CycleSchedule(P)
T0 = 1_000_000_000


class Wave:
    def strain_ue(self, t_ns: int) -> float:
        return 700.0 + 650.0 * ((t_ns // 1_000_000) % 37 - 18) / 18.0  # sweeps into both saturations


def _slave(address: int) -> SlaveFirmware:
    adc = AdcModel(AdcParams(noise_ue_rms=30.0), P.sample_bits, random.Random(address))
    return SlaveFirmware(address, P, Wave(), adc, clock_ppm=150.0 * address, rng=random.Random(7 + address))


def _state(s: SlaveFirmware) -> tuple:
    a = s.assembler
    return (dict(s.counters), dict(s.registers), s._rx, s._seq, s._last_seq, s._last_sync_t, s._latch_t,
            s._last_char_t, s.deaf_until_ns, list(s.latch_log), s._stuck, list(s._response), s._response_t,
            list(a.buffer), a.need_idle, a.errors)


def test_slave_ordinary_cycle_fast_path_equals_the_general_path():
    rng = random.Random(12)
    for address in (0, 5):
        fast, slow = _slave(address), _slave(address)
        slow._plain = False  # never takes the fused path; everything else identical
        taken = 0
        original = fast._ordinary_cycle

        def counting(*a, _orig=original):
            nonlocal taken
            taken += 1
            return _orig(*a)

        fast._ordinary_cycle = counting
        pending: list[int] = []
        for k in range(2000):
            r = rng.random()
            if r < 0.03:
                continue  # a lost sync
            if not pending and r < 0.05:  # a management request, one symbol per cycle (SPEC 6.3)
                op = rng.choice(["read", "write_mode", "write_cal", "broadcast"])
                target = address if rng.random() < 0.8 else (address + 1) % 6
                if op == "read":
                    req = Request(target, Op.READ, rng.choice([Reg.MODE, Reg.STATUS, Reg.SYNCS_MISSED, Reg.CAL_0]))
                elif op == "write_mode":
                    req = Request(target, Op.WRITE, Reg.MODE, rng.choice([int(Mode.RUN)] * 6 + [int(Mode.IDLE), int(Mode.TEST_PATTERN)]))
                elif op == "write_cal":
                    req = Request(target, Op.WRITE, Reg.CALIBRATED, rng.choice([1] * 6 + [0]))
                else:
                    req = Request(BROADCAST, Op.WRITE, Reg.ADC_GAIN, rng.choice([4096, 5000]))
                pending = [None, *req.symbols()]
            mgmt = pending.pop(0) if pending else None
            frame = bytearray(encode_sync(k % 64, mgmt, P.preamble_chars))
            if rng.random() < 0.03:
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)  # a bit error anywhere
            if rng.random() < 0.01:
                faults = dict(stuck_sample=rng.random() < 0.2, late_reply_ns=rng.choice([0, 20_000]))
                fast.faults, slow.faults = SlaveFaults(**faults), SlaveFaults(**faults)
                slow._plain = False
            end = T0 + P.cycle_start_ns(k) + SCH.sync_end_ns
            assert fast.receive(bytes(frame), end) == slow.receive(bytes(frame), end), (address, k)
            assert _state(fast) == _state(slow), (address, k)
        assert taken > 300, taken  # the fast path carried a good share of the cycles



def _net_digest(general_radio: bool, collide: bool = False, n_cycles: int = 600) -> tuple:

    from legnet.clocks import VirtualClock
    from legnet.config import from_dict
    from legnet.network import VirtualNetwork

    clock = VirtualClock()
    net = VirtualNetwork(from_dict({"run": {"clock": "virtual"}}), clock)
    if collide:
        net.slaves[1].registers[int(Reg.SLOT)] = 2  # slave 1 answers in slave 2's slot: a collision every cycle
    deliveries = []
    if general_radio:
        net.radio.on_delivery = deliveries.append  # a delivery hook: the radio takes its general path for every frame

    async def main():
        await net.run(n_cycles)

    clock.run(main)
    s = net.summary(0.0)
    return s["stream_digest"], s["radio"], s["undetected_errors"], len(deliveries)


def test_radio_common_case_path_delivers_what_the_general_path_does():
    """The radio's shortcut for an error-free frame without collision or hooks, and its skip of the overlap scan for
    a frame that starts after every pending one: the same stream as the general path (which a delivery hook forces)."""
    fast, general = _net_digest(False), _net_digest(True)
    assert fast[:3] == general[:3] and general[3] > 600 * 6
    fast, general = _net_digest(False, collide=True), _net_digest(True, collide=True)
    assert fast[:3] == general[:3] and fast[1]["collisions"] == 600  # the overlap scan still finds every one
