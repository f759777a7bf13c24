"""The bit-level physical layer: an 8N1 UART receiver (protocol/uart.py) and the bit-level virtual radio
(legnet/links/bitphy.py, `[link] phy = "bits"`). SPEC 1.5, 4.1, 5.3, 10."""
import asyncio

import pytest
from hypothesis import given, settings, strategies as st

from legnet.clocks import VirtualClock
from legnet.config import ConfigError, from_dict
from legnet.network import VirtualNetwork
from protocol.coding import PREAMBLE_BYTE, PREAMBLE_BYTE_V1_0
from protocol.frames import encode_sync
from protocol.mgmt import Reg
from protocol.uart import MARK, SPACE, char_levels, line_from_levels, receive, waveform

BIT = 20_000  # ns at 50 kbaud
T0 = 1_000_000


def _frames_sync(pre: int, n_pre: int, idle: int, wake_bits: float) -> bool:
    """Does a receiver that starts hunting wake_bits after the frame's first bit frame SYNC, SEQ and MGMT as sent?"""
    body = encode_sync(5, None, 0)
    line = waveform(bytes([pre] * n_pre) + body, T0, BIT, idle_before=idle)
    chars, _ = receive(line, T0 + wake_bits * BIT, T0 + (n_pre + 4) * 10 * BIT, BIT)
    want = [(T0 + (n_pre + i) * 10 * BIT, b, True) for i, b in enumerate(body)]
    return [tuple(c) for c in chars if c.t_edge_ns >= want[0][0]] == want and \
        all(c.t_edge_ns + 9.5 * BIT < want[0][0] for c in chars if c.t_edge_ns < want[0][0])


@pytest.mark.parametrize("n_pre", [1, 2])
def test_the_old_preamble_misframes_from_most_start_phases_the_new_one_from_none(n_pre):
    """SPEC 4.1: a receiver waking at the middle of any bit of the preamble (or half a bit before it, where the idle
    level counts): 0x55 lets SYNC frame from 3 of 11 phases (5 of 21 with two), 0xf0 from every one, either idle level."""
    phases = [p - 0.5 for p in range(10 * n_pre + 1)]
    old = sum(_frames_sync(PREAMBLE_BYTE_V1_0, n_pre, MARK, p) for p in phases)
    assert old == {1: 3, 2: 5}[n_pre]
    assert sum(_frames_sync(PREAMBLE_BYTE_V1_0, n_pre, SPACE, p) for p in phases) < len(phases) // 2
    for idle in (MARK, SPACE):
        assert all(_frames_sync(PREAMBLE_BYTE, n_pre, idle, p) for p in phases)
    # and from any phase at all, not only mid-bit: a tenth-of-a-bit grid over the whole preamble
    assert all(_frames_sync(PREAMBLE_BYTE, n_pre, idle, p / 10) for idle in (MARK, SPACE) for p in range(-5, 100 * n_pre))


def test_uart_checks_the_start_bit_at_its_middle_and_reports_a_bad_stop_bit():
    glitch = line_from_levels(MARK, [(T0, SPACE), (T0 + BIT // 3, MARK)])  # shorter than half a bit
    assert receive(glitch, 0, T0 + 20 * BIT, BIT)[0] == []
    # 0xa5 whose stop bit is space: a framing error, the byte still read
    line = waveform(bytes([0xA5]), T0, BIT)
    bits = char_levels(0xA5, T0, BIT)
    broken = line_from_levels(MARK, bits[:-1] + [(T0 + 9 * BIT, SPACE), (T0 + 10 * BIT, MARK)])
    (c,), _ = receive(broken, 0, T0 + 20 * BIT, BIT)
    assert (c.t_edge_ns, c.byte, c.framing_ok) == (T0, 0xA5, False)
    assert [tuple(x) for x in receive(line, 0, T0 + 20 * BIT, BIT)[0]] == [(T0, 0xA5, True)]


def test_uart_decodes_the_same_in_two_windows_as_in_one():
    line = waveform(bytes([0x0F, 0xD8, 0x33, 0xE1]), T0, BIT)
    whole, _ = receive(line, 0, T0 + 50 * BIT, BIT)
    first, resume = receive(line, 0, T0 + 23 * BIT, BIT)  # the third character is not finished yet
    second, _ = receive(line, resume, T0 + 50 * BIT, BIT)
    assert len(first) == 2 and first + second == whole and [c.byte for c in whole] == [0x0F, 0xD8, 0x33, 0xE1]


def _run(link: dict, n_cycles: int, body=None):
    cfg = from_dict({"run": {"clock": "virtual", "seed": 4}, "link": link})
    clock = VirtualClock()
    net = VirtualNetwork(cfg, clock)
    out = {}

    async def main():
        async with asyncio.TaskGroup() as tg:
            if body:
                tg.create_task(body(net, out))
            await net.run(n_cycles)

    clock.run(main)
    return net, out


async def _management(net, out):
    m = net.master
    out["read"] = (await m.read_register(2, Reg.PROTOCOL_VERSION)).value
    out["write"] = (await m.write_register(4, Reg.CAL_0, 777)).value
    out["back"] = (await m.read_register(4, Reg.CAL_0)).value


def test_both_physical_layers_give_the_same_stream_on_a_clean_channel():
    """SPEC 10: with mark idle and the SPEC's key-up, every UART frames every character as sent: the bit-level PHY's
    stream (records, management) is the frame model's, digest for digest."""
    frames, fo = _run({}, 240, _management)
    bits, bo = _run({"phy": "bits"}, 240, _management)
    assert fo == bo == {"read": 0x0101, "write": 777, "back": 777}
    assert bits.digest.hexdigest() == frames.digest.hexdigest()
    assert [c["ok"] for c in bits.master.counters] == [240] * 6
    assert bits.radio.misframed == 0 and bits.radio.framing_errors == 0


def test_silence_read_as_space_frames_no_reply():
    """SPEC 1.5: if silence were space, a reply's start bit would have no edge: the slaves answer every sync, yet the
    master frames not one reply."""
    net, _ = _run({"phy": "bits", "idle": "space"}, 60)
    assert sum(fw.counters["replies"] for fw in net.slaves) == 6 * 60
    assert sum(c["ok"] for c in net.master.counters) == 0 and net.radio.misframed > 0


def test_a_transmitter_keying_up_at_its_slot_misframes():
    """SPEC 5.3: a transmitter that starts keying up at its first bit loses 12 us of its start bit to the key-up; the
    receiver samples every bit 0.6 bit late. The SPEC's lead (keying up 12 us early) frames everything."""
    late, _ = _run({"phy": "bits", "keyup_lead_us": 0.0}, 60)
    assert sum(c["ok"] for c in late.master.counters) == 0 and late.radio.misframed > 0


def test_noise_in_silence_the_new_preamble_still_frames_every_sync():
    """SPEC 1.5, 4.1: with noise on the medium between transmissions the slaves' UARTs are inside noise characters when
    a sync starts; 0xf0 still lets every slave frame every SYNC (each answered); the replies, which follow silence
    without a preamble, are what noise breaks, hence the squelch 1.5 requires."""
    net, _ = _run({"phy": "bits", "idle": "noise"}, 60)
    assert sum(fw.counters["replies"] for fw in net.slaves) == 6 * 60
    ok = sum(c["ok"] for c in net.master.counters)
    assert ok < 6 * 60 * 3 // 4 and net.radio.misframed > 6 * 60 // 4  # a reply the master's UART meets mid-noise is lost


def test_phy_and_idle_are_checked_config_keys():
    with pytest.raises(ConfigError, match="link.phy"):
        from_dict({"link": {"phy": "waves"}})
    with pytest.raises(ConfigError, match="link.idle"):
        from_dict({"link": {"idle": "hum"}})


@settings(max_examples=60, deadline=None)
@given(data=st.binary(min_size=1, max_size=8), bit_ns=st.floats(1_000.0, 833_334.0),
       t0=st.integers(0, 10**12), lead=st.floats(0.5, 30.0))
def test_uart_frames_any_characters_sent_back_to_back_after_mark(data, bit_ns, t0, lead):
    """SPEC 3.1: whatever the bytes and the baud, a receiver hunting on a mark line before the first start bit frames
    exactly the characters sent, each at its own start edge (to the ns rounding of the bit edges)."""
    line = waveform(data, t0, bit_ns)
    chars, _ = receive(line, t0 - lead * bit_ns, t0 + (len(data) * 10 + 1) * bit_ns, bit_ns)
    assert [c.byte for c in chars] == list(data) and all(c.framing_ok for c in chars)
    assert all(abs(c.t_edge_ns - (t0 + i * 10 * bit_ns)) <= 1 for i, c in enumerate(chars))
