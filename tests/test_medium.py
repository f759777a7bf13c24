"""The emulated radio medium (legnet/boards/medium.py) on its own: airtime, key-up, collisions, bit errors, seeds."""
from __future__ import annotations

from legnet.boards.medium import RadioMedium
from legnet.links.radio import COLLISION_BYTE, ChannelParams
from protocol.params import ProtocolParams

PARAMS = ProtocolParams()
CHAR = 200_000  # 10 bits at 50 kbaud


def heard(deliveries, node):
    return [(t, d) for n, t, d in deliveries if n == node]


def test_a_frame_reaches_every_other_node_at_its_vote_and_not_its_sender():
    m = RadioMedium(PARAMS, nodes=[0, 1, 2, 9])
    m.transmit(9, 1_000_000, b"\x10\x20\x30")
    assert m.deliveries(1_000_000 + 190_000 - 1) == []  # the first stop-bit vote is not yet due
    first = m.deliveries(1_000_000 + 190_000)
    assert sorted(n for n, _, _ in first) == [0, 1, 2] and all(d == b"\x10" for _, _, d in first)
    rest = m.deliveries(2_000_000)
    for node in (0, 1, 2):
        assert heard(rest, node) == [(1_000_000 + CHAR, b"\x20\x30")]  # one run, its own first-bit time
    assert heard(first + rest, 9) == []
    assert m.counters.deliveries == 9 and m.counters.collisions == 0


def test_overlapping_transmitters_corrupt_each_other_at_every_receiver():
    """Slave 2 starts inside slave 1's character: every receiver gets one garbled stretch from slave 1's first bit,
    350 us long, so two garbage characters (a start bit is found again after the first stop bit)."""
    m = RadioMedium(PARAMS, nodes=[0, 1, 2, 9])
    m.transmit(1, 5_000_000, b"\x41")
    m.transmit(2, 5_000_000 + 150_000, b"\x42")
    m.transmit(0, 6_000_000, b"\x43")  # clear of both
    out = m.deliveries(7_000_000)
    garbled = (5_000_000, bytes([COLLISION_BYTE]) * 2)
    assert heard(out, 9) == [garbled, (6_000_000, b"\x43")]
    assert heard(out, 0) == [garbled]
    assert m.counters.collisions == 1 and m.counters.collided_frames == 2 and m.counters.late_overlaps == 0
    # a keyed transmitter does not hear: slave 1 misses the stretch while it is keyed, slave 2 the stretch's part
    # under its own key
    assert heard(out, 1) == [(5_200_000, bytes([COLLISION_BYTE])), (6_000_000, b"\x43")]
    assert heard(out, 2) == [(6_000_000, b"\x43")]


def test_two_replies_at_once_are_one_garbage_character_at_every_receiver():
    """Two one-character replies a few microseconds apart (two slaves in one slot): the master's UART sees one
    character, not two."""
    m = RadioMedium(PARAMS, nodes=[2, 3, 255])
    m.transmit(2, 1_550_000, b"\x1b")
    m.transmit(3, 1_550_000 + 3_000, b"\x2d")
    out = m.deliveries(3_000_000)
    assert heard(out, 255) == [(1_550_000, bytes([COLLISION_BYTE]))]
    assert m.counters.collided_chars == 2 and m.counters.collided_frames == 2


def test_key_up_counts_as_on_air_and_touching_frames_do_not_collide():
    lead = ChannelParams().keyup_lead_us * 1000
    m = RadioMedium(PARAMS, nodes=[0, 1, 9])
    m.transmit(0, 1_000_000, b"\x01")
    # slave 1's carrier comes up before slave 0's stop bit ends: that stop bit is lost, slave 1's own first bit is
    # after slave 0's key drops, so its character is heard
    m.transmit(1, 1_000_000 + CHAR + int(lead) - 1, b"\x02")
    m.transmit(0, 3_000_000, b"\x03")
    m.transmit(1, 3_000_000 + CHAR + int(lead), b"\x04")  # carrier up exactly as slave 0's character ends
    out = heard(m.deliveries(5_000_000), 9)
    assert [d for _, d in out] == [bytes([COLLISION_BYTE]), b"\x02", b"\x03", b"\x04"]


def test_a_collider_reported_after_the_decision_is_counted_late():
    m = RadioMedium(PARAMS, nodes=[0, 1, 9])
    m.transmit(0, 1_000_000, b"\x01")
    m.deliveries(1_000_000 + 190_000)
    m.transmit(1, 1_000_000 + 180_000, b"\x02")
    assert m.counters.late_overlaps == 1
    assert heard(m.deliveries(2_000_000), 9) == [(1_180_000, bytes([COLLISION_BYTE]))]


def run_noisy(seed, ber=1e-2, n=400):
    m = RadioMedium(PARAMS, ChannelParams(ber=ber), seed=seed, nodes=[0, 1, 9])
    out = []
    for k in range(n):
        m.transmit(9, k * 3_000_000, bytes(range(1, 9)))
        out += m.deliveries(k * 3_000_000 + 2_500_000)
    return out, m.counters


def test_bit_errors_follow_the_link_model_and_the_seed():
    a, ca = run_noisy(1)
    b, _ = run_noisy(1)
    c, _ = run_noisy(2)
    assert a == b and a != c
    chars = 400 * 8 * 2
    assert 0.5 * chars * 10 * 1e-2 < ca.bit_errors < 1.5 * chars * 10 * 1e-2
    wrong = sum(x != y for _, _, d in a for x, y in zip(d, bytes(range(1, 9))))
    assert wrong > 0
    clean, cc = run_noisy(1, ber=0.0)
    assert cc.bit_errors == 0 and all(d == bytes(range(1, 9)) for _, _, d in clean)


def test_frame_reports_say_who_heard_what():
    """With ``reports`` on, each transmission is reported once decided: receivers, and the receivers that got it
    changed with the fault and the bytes (the recording's frame channel)."""
    m = RadioMedium(PARAMS, ChannelParams(ber=0.02), seed=5, nodes=[0, 1, 9])
    m.reports = []
    m.transmit(9, 1_000_000, bytes(range(1, 9)))
    m.transmit(0, 3_000_000, b"\x41")
    m.transmit(1, 3_000_000 + 2_000, b"\x42")
    m.deliveries(5_000_000)
    sync, a, b = sorted(m.reports, key=lambda r: r.t_start_ns)
    assert sync.sender == 9 and sync.receivers == (0, 1) and sync.t_end_ns == 1_000_000 + 8 * CHAR
    assert sync.faults  # 160 bits at 2 %: this seed flips some
    for node, kind, got in sync.faults:
        assert kind == "bit_errors" and got != sync.sent and len(got) == 8
    assert a.receivers == (9,) and b.receivers == (9,)  # each transmitter was keyed through the other's character
    assert [f[1].startswith("collision") and f[2] != a.sent for f in a.faults] == [True]
    m2 = RadioMedium(PARAMS, nodes=[0, 9])
    m2.reports = []
    m2.transmit(9, 0, b"\x01\x02")
    m2.deliveries(1_000_000)
    assert m2.reports[0].faults == () and m2.reports[0].receivers == (0,)
