"""Fuzz targets: every decoder in protocol/, every link reader in legnet/links/ (and the slave's receiver), the config loader.

Each target takes one byte string and either returns or raises AssertionError (a property the SPEC or the docs state was
broken); any other exception escaping a target is a crash. The same targets run three ways:

- under hypothesis in the test suite (tests/test_fuzz.py, a few hundred inputs each, within the CI budget);
- under atheris for millions of inputs (tools/fuzz.py, docs/testing.md), coverage-guided;
- on the regression corpus tests/corpus/TARGET/*: inputs that once crashed a target, replayed by a normal test.

The bytes are read through ``Input`` (a tiny, pure-Python FuzzedDataProvider), so a target builds structured input
(valid frames among garbage, a TOML file with the real keys and hostile values) and both fuzzers reach deep code.
"""
from __future__ import annotations

import os
import random
import tempfile
import types

from protocol import imuframe, linkframe
from protocol.coding import Control, decode_symbol, encode_data, lookup_symbol
from protocol.errors import ProtocolError
from protocol.frames import (
    SampleStatus,
    decode_mgmt_reply,
    decode_sample,
    decode_sync,
    encode_mgmt_reply,
    encode_sample,
    encode_sync,
)
from protocol.mgmt import RequestAssembler, parse_request, parse_response, request_length
from protocol.params import ProtocolParams

PARAMS = ProtocolParams()
MAX_LINK_FRAME = 2 + linkframe.HEADER.size + linkframe.MAX_DATA + 2  # SPEC 11.2: magic, header, data, CRC16


class Input:
    """Consumes a byte string as a sequence of choices; past its end every choice is the smallest one."""

    def __init__(self, data: bytes):
        self.data = data
        self.pos = 0

    @property
    def left(self) -> int:
        return len(self.data) - self.pos

    def byte(self) -> int:
        if self.pos >= len(self.data):
            return 0
        self.pos += 1
        return self.data[self.pos - 1]

    def int(self, lo: int, hi: int) -> int:
        """An integer in lo..hi (inclusive) from as few bytes as it needs."""
        span = hi - lo
        value, nbytes = 0, 0
        while span >> (8 * nbytes):
            value = value << 8 | self.byte()
            nbytes += 1
        return lo + (value % (span + 1) if span else 0)

    def bytes(self, n: int) -> bytes:
        out = self.data[self.pos : self.pos + n]
        self.pos += len(out)
        return out

    def rest(self) -> bytes:
        return self.bytes(self.left)

    def choice(self, seq):
        return seq[self.int(0, len(seq) - 1)]


def _clause(exc: ProtocolError) -> None:
    assert exc.clause, f"SPEC 9.1: every error names its clause: {exc}"


# ---------------------------------------------------------------- protocol/coding.py (SPEC 3)


def target_coding(data: bytes) -> None:
    """Every byte decodes to the data value or control symbol it encodes, or is a code violation (SPEC 3.2-3.4)."""
    for b in data:
        sym = lookup_symbol(b)
        try:
            decoded = decode_symbol(b)
        except ProtocolError as exc:
            _clause(exc)
            assert sym is None and bin(b).count("1") != 4, b  # all 70 weight-4 words are codewords (SPEC 3.2-3.3)
            continue
        assert decoded is sym
        if isinstance(decoded, Control):
            assert int(decoded) == b
        else:
            assert 0 <= decoded < 64 and encode_data(decoded) == b
        assert bin(b).count("1") == 4  # SPEC 3.2: every codeword has weight 4
    for i in range(0, len(data) - 1, 2):  # ints that are not bytes (no negative indexing, no IndexError)
        value = int.from_bytes(data[i : i + 2], "little", signed=True)
        if not 0 <= value <= 255:
            for decode in (decode_symbol, lookup_symbol):
                try:
                    decode(value)
                except ProtocolError as exc:
                    _clause(exc)
                else:
                    raise AssertionError(f"{decode.__name__}({value}) did not raise")


# ---------------------------------------------------------------- protocol/frames.py (SPEC 4, 6.4, 7)


def target_frames(data: bytes) -> None:
    """Sync frames, sample replies and management replies: a frame decodes only if it is the canonical encoding of what
    it decoded to (preamble excepted, SPEC 4.2), else ProtocolError naming a clause (SPEC 9.1)."""
    inp = Input(data)
    pre = inp.int(0, 8)
    bits = inp.int(1, 12)
    network = inp.choice((0, 1, 4095, inp.int(0, 4095)))  # SPEC 4.5: SEQ whitening per network
    frame = inp.rest()
    try:
        sync = decode_sync(frame, pre, network)
    except ProtocolError as exc:
        _clause(exc)
    else:
        assert 0 <= sync.seq < 64 and (sync.mgmt is None or 0 <= sync.mgmt < 64)
        assert encode_sync(sync.seq, sync.mgmt, pre, network)[pre:] == frame[pre:]
    try:
        status, value = decode_sample(frame, bits)
    except ProtocolError as exc:
        _clause(exc)
    else:
        assert (value is not None) == (status is SampleStatus.OK)  # SPEC 8.3: a value only for OK
        assert value is None or 0 <= value < 1 << bits  # SPEC 7.1
        assert encode_sample(value, status, bits) == frame
    try:
        symbol = decode_mgmt_reply(frame)
    except ProtocolError as exc:
        _clause(exc)
    else:
        assert encode_mgmt_reply(symbol) == frame


# ---------------------------------------------------------------- protocol/mgmt.py (SPEC 6)


def target_mgmt(data: bytes) -> None:
    """Requests and responses parse only if they re-encode to the same symbols (CRC and all, SPEC 6.5); the request
    assembler never raises and only ever returns what a well-formed run of symbols after an IDLE carried (SPEC 6.3)."""
    inp = Input(data)
    network = inp.choice((0, 1, 4095, inp.int(0, 4095)))  # SPEC 6.5: the CRC starts from network_id
    n = inp.int(0, 10)
    symbols = [b & 63 for b in inp.bytes(n)]
    for parse in (parse_request, parse_response):
        try:
            msg = parse(symbols, network)
        except ProtocolError as exc:
            _clause(exc)
        else:
            assert msg.symbols(network) == symbols
            if network:  # SPEC 6.5: a message of one network always fails another's CRC
                other = network ^ (1 << inp.int(0, 11))
                try:
                    parse(symbols, other)
                except ProtocolError:
                    pass
                else:
                    raise AssertionError(f"a message of network {network} parsed for network {other}")
    assembler = RequestAssembler(network)
    fed: list[int | None] = []
    errors = 0
    while inp.left:
        b = inp.byte()
        symbol = None if b >= 250 else RequestAssembler.LOST if b >= 240 else b & 63
        request = assembler.feed(symbol)
        fed.append(symbol)
        assert assembler.errors >= errors  # a counter, never decremented
        errors = assembler.errors
        if request is not None:
            length = request_length(request.symbols(network)[0])
            assert fed[-length:] == request.symbols(network)
            assert len(fed) == length or fed[-length - 1] is None  # SPEC 6.3: started at the first symbol after IDLE


# ---------------------------------------------------------------- protocol/imuframe.py (docs/hil.md "The IMU stream")


def _as_sent(inp, kind: int, raw: bytes) -> bytes:
    """A framed stream's frame as it reaches the decoder: whole (kind <= 2), cut short (3: the writer stopped
    mid-frame), or with one byte after the magic corrupted (4)."""
    if kind <= 2:
        return raw
    if kind == 3:
        return raw[: inp.int(1, len(raw) - 1)]
    hit = bytearray(raw)
    hit[inp.int(2, len(raw) - 1)] ^= inp.int(1, 255)
    return bytes(hit)


def _noise(inp, kind: int, magic: bytes) -> bytes:
    """What a framed stream carries between frames: a magic that starts nothing (kind 5), or garbage."""
    return magic + inp.bytes(inp.int(0, 16)) if kind == 5 else inp.bytes(inp.int(0, 24))


def _frame_stream(inp: Input, max_parts: int, frame, magic: bytes) -> tuple[bytes, list]:
    """A byte stream of the frames ``frame(inp)`` makes (its encoding, and what stands for it among the intact ones),
    each sent whole, cut or hit (_as_sent), with what lies between frames (_noise); with the intact frames' spans
    (start, end, what stands for it)."""
    stream = bytearray()
    intact = []
    for _ in range(inp.int(0, max_parts)):
        kind = inp.int(0, 7)
        if kind <= 4:
            raw, item = frame(inp)
            if kind <= 2:
                intact.append((len(stream), len(stream) + len(raw), item))
            stream += _as_sent(inp, kind, raw)
        else:
            stream += _noise(inp, kind, magic)
    return bytes(stream), intact


def _imu_stream(inp: Input, max_parts: int = 12):
    """A byte stream of the body unit's IMU frames (samples, infos), cut ones, corrupted ones and garbage; with the
    intact frames' spans."""

    def frame(inp):
        if inp.int(0, 3):
            raw = imuframe.encode_sample(imuframe.ImuSampleFrame(inp.int(0, 0xFFFF), inp.int(0, 0xFFFFFFFF),
                                                                 tuple(inp.int(-32768, 32767) for _ in range(3)),
                                                                 tuple(inp.int(-32768, 32767) for _ in range(3))))
        else:
            bias = None if inp.int(0, 1) else (inp.int(-100, 100) / 64, 0.5, -0.25)
            raw = imuframe.encode_info(imuframe.ImuInfoFrame(inp.int(2, 16), float(inp.int(1, 4000)), 2000.0, 24.0,
                                                             bias, 0.001))
        return raw, raw

    return _frame_stream(inp, max_parts, frame, imuframe.MAGIC)


def target_imuframe(data: bytes) -> None:
    """The IMU stream's decoder on frames, cut and corrupted frames and garbage, in arbitrary chunks: it never raises,
    holds less than one frame, gives the same frames whatever the chunking, every frame it gives is in the stream in
    order, every intact sample frame that no given frame overlaps is given (unless it waits behind an unfinished frame
at the stream's end), and every byte is a frame's, garbage or pending."""
    inp = Input(data)
    stream, intact = _imu_stream(inp)

    def decode(chunks):
        dec = imuframe.Decoder()
        out = []
        for chunk in chunks:
            out += dec.feed(chunk)
            assert dec.pending < imuframe.INFO_FRAME_BYTES
        return out, dec

    whole, dec_whole = decode([stream])
    chunked, dec = decode(_chunks(inp, stream))
    assert chunked == whole, "the frames must not depend on how the bytes were cut"
    assert (dec.garbage, dec.frames) == (dec_whole.garbage, dec_whole.frames)
    spans, pos = [], 0
    for f in chunked:
        raw = imuframe.encode_sample(f) if isinstance(f, imuframe.ImuSampleFrame) else None
        if raw is None:  # an info frame: its NaN bias may have had any payload; find it by its position instead
            continue
        at = stream.find(raw, pos)
        assert at >= 0, "a given frame is in the stream, after the previous one"
        spans.append((at, at + len(raw)))
        pos = at + len(raw)
    samples_given = {(a, b) for a, b in spans}
    held = len(stream) - dec.pending  # bytes behind an unfinished frame at the end wait for the bytes still to come
    for a, b, raw in intact:
        if raw[2] == imuframe.TYPE_SAMPLE and b <= held and not any(x < b and a < y for x, y in spans):
            assert (a, b) in samples_given or stream.find(raw) < a, "an intact sample frame was lost"
    lengths = sum(imuframe.SAMPLE_FRAME_BYTES if isinstance(f, imuframe.ImuSampleFrame) else imuframe.INFO_FRAME_BYTES
                  for f in chunked)
    assert dec.garbage + dec.pending + lengths == len(stream)


# ---------------------------------------------------------------- protocol/linkframe.py (SPEC 11.2)


def _link_stream(inp: Input, max_parts: int = 12) -> tuple[bytes, list[tuple[int, int, linkframe.TimedFrame]]]:
    """A byte stream of intact timed frames, truncated ones, corrupted ones and garbage; with the intact frames' spans."""

    def frame(inp):
        n = inp.int(1, linkframe.MAX_DATA)
        timed = linkframe.TimedFrame(inp.byte(), inp.int(-(2**63), 2**63 - 1), inp.bytes(n).ljust(n, b"\0"))
        return linkframe.encode(timed), timed

    return _frame_stream(inp, max_parts, frame, linkframe.MAGIC)


def _chunks(inp: Input, stream: bytes) -> list[bytes]:
    out, i = [], 0
    while i < len(stream):
        n = inp.int(1, 64)
        out.append(stream[i : i + n])
        i += n
    return out


def _decode_all(chunks: list[bytes]) -> tuple[list[linkframe.TimedFrame], linkframe.Decoder]:
    dec = linkframe.Decoder()
    out = []
    for chunk in chunks:
        out += dec.feed(chunk)
        assert dec.pending < MAX_LINK_FRAME  # bounded: never more than one unfinished frame is held
    return out, dec


def target_linkframe(data: bytes) -> None:
    """The timed link-frame decoder (SPEC 11.2) on a stream of frames and garbage, cut into arbitrary chunks: it never
    raises, holds less than one frame, emits only frames whose exact encoding is in the stream, the same whatever the
    chunking, and counts every byte it skipped."""
    inp = Input(data)
    stream, _ = _link_stream(inp)
    whole, dec_whole = _decode_all([stream])
    chunked, dec = _decode_all(_chunks(inp, stream))
    assert chunked == whole, "the frames must not depend on how the bytes were cut"
    # (bad_crc may differ: a half-written frame whose successor is not complete yet fails its CRC when cut early, and is
    # skipped as garbage when the successor is already in; either way its bytes count as garbage)
    assert (dec.garbage, dec.frames) == (dec_whole.garbage, dec_whole.frames)
    assert dec.frames == len(chunked)
    pos = 0
    for f in chunked:
        assert 1 <= len(f.data) <= linkframe.MAX_DATA
        raw = linkframe.encode(f)
        at = stream.find(raw, pos)
        assert at >= 0, "an emitted frame is in the stream, after the previous one"
        pos = at + len(raw)
    assert dec.garbage + dec.pending + sum(len(linkframe.encode(f)) for f in chunked) == len(stream)


def target_linkframe_resync(data: bytes) -> None:
    """SPEC 11.2 (resynchronise on every candidate magic): every intact frame that no emitted frame overlaps is
    delivered as soon as its last byte is in, whatever garbage or half-written frame came before it."""
    inp = Input(data)
    stream, intact = _link_stream(inp)
    dec = linkframe.Decoder()
    emitted: list[tuple[int, int, linkframe.TimedFrame]] = []
    out = dec.feed(stream)
    pos = 0
    for f in out:
        raw = linkframe.encode(f)
        at = stream.find(raw, pos)
        emitted.append((at, at + len(raw), f))
        pos = at + len(raw)
    for start, end, frame in intact:
        if any(s < end and start < e for s, e, _ in emitted if (s, e) != (start, end)):
            continue  # overlapped by another frame that was emitted (e.g. a frame inside another's data)
        assert (start, end, frame) in emitted, f"intact frame at {start}..{end} not delivered"


def target_linkframe_keyed(data: bytes) -> None:
    """Authenticated timed link frames (SPEC 11.2, the shared key): a keyed decoder emits only frames whose tag its key
    made, whatever else (frames without a tag, with another key's tag, cut short anywhere, the tag included, garbage) is
    on the stream, and never raises; and, as the unkeyed decoder does, it delivers every intact keyed frame that no
    emitted frame overlaps, whatever came before it (a cut tag never costs the next frame)."""
    inp = Input(data)
    key, other = b"k" * 16, b"o" * 16
    stream, sent, intact = bytearray(), [], []
    for _ in range(inp.int(0, 8)):
        n = inp.int(1, linkframe.MAX_DATA)
        frame = linkframe.TimedFrame(inp.byte(), inp.int(0, 2**40), inp.bytes(n).ljust(n, b"\0"))
        which = inp.int(0, 5)
        if which == 4:  # a keyed frame its writer stopped writing, often inside its tag
            raw = linkframe.encode(frame, key)
            raw = raw[: inp.int(max(1, len(raw) - 2 * linkframe.TAG_BYTES), len(raw) - 1)]
        elif which == 5:
            raw = inp.bytes(inp.int(0, 30))
        else:
            raw = linkframe.encode(frame, (key, other, None, key)[which])
        if which in (0, 3):
            sent.append(frame)
            intact.append((len(stream), len(stream) + len(raw), frame))
        stream += raw
    dec = linkframe.Decoder(key)
    out = []
    for chunk in _chunks(inp, bytes(stream)):
        out += dec.feed(chunk)
        assert dec.pending < MAX_LINK_FRAME + linkframe.TAG_BYTES
    assert all(f in sent for f in out), "a frame without this key's tag was delivered"
    emitted, pos = [], 0
    for f in out:
        raw = linkframe.encode(f, key)
        at = bytes(stream).find(raw, pos)
        assert at >= 0
        emitted.append((at, at + len(raw), f))
        pos = at + len(raw)
    for start, end, frame in intact:
        if any(s < end and start < e for s, e, _ in emitted if (s, e) != (start, end)):
            continue
        assert (start, end, frame) in emitted, f"intact keyed frame at {start}..{end} not delivered"


# ---------------------------------------------------------------- protocol/uart.py: the bit-level 8N1 receiver


def target_uart(data: bytes) -> None:
    """The 8N1 receiver of the bit-level PHY (protocol/uart.py, SPEC 1.5, 10): on any line (characters at any bit time,
    glitches, either idle level) it never raises, returns characters in time order inside its window, decodes a clean
    mark-idle waveform exactly, and decodes the same characters whether the line is read in one window or two."""
    from protocol import uart

    inp = Input(data)
    bit_ns = inp.choice((20_000.0, 20_000.5, 8_680.5))
    payload = inp.bytes(inp.int(0, 6))
    t0 = 1_000_000
    clean = uart.waveform(payload, t0, bit_ns)
    end = t0 + (len(payload) + 1) * 10 * bit_ns
    chars, _ = uart.receive(clean, 0, end, bit_ns)
    assert [c.byte for c in chars] == list(payload) and all(c.framing_ok for c in chars)
    segments = [(t, lv) for t, lv in clean.changes]
    for _ in range(inp.int(0, 6)):  # glitches: a level for a while, anywhere
        t = t0 + inp.int(-20_000, int(end - t0))
        segments += [(t, inp.int(0, 1)), (t + inp.int(1, 30_000), inp.int(0, 1))]
    line = uart.line_from_levels(inp.int(0, 1), sorted(segments))
    whole, _ = uart.receive(line, 0, end + 20 * bit_ns, bit_ns)
    assert [c.t_edge_ns for c in whole] == sorted(c.t_edge_ns for c in whole)
    assert all(0 <= c.t_edge_ns <= end + 20 * bit_ns and 0 <= c.byte <= 255 for c in whole)
    cut = inp.int(0, int(end))
    first, resume = uart.receive(line, 0, cut, bit_ns)
    rest, _ = uart.receive(line, resume, end + 20 * bit_ns, bit_ns)
    assert first + rest == whole, "reading in two windows must decode what one window does"


# ---------------------------------------------------------------- legnet/links/: the transports' byte handling


def _transport(url: str):
    from legnet.links.url import parse_link_url
    from legnet.links.transport import TransportLink

    return TransportLink(parse_link_url(url), PARAMS, clock=None)


def target_transport_reader(data: bytes) -> None:
    """A transport link's receive path (TCP, UDP datagrams, serial and pty reads all end in TransportLink._on_bytes):
    whatever arrives, raw or timed, it never raises and every frame it hands the master is well formed (SPEC 11.1-11.2)."""
    inp = Input(data)
    timed = inp.int(0, 1) == 1
    link = _transport("tcp://127.0.0.1:9" + ("" if timed else "?framing=raw&latency_us=100"))
    t = 10**12
    if timed:
        stream, _ = _link_stream(inp)
        chunks = _chunks(inp, stream)
    else:
        chunks = [inp.bytes(inp.int(1, 64)) for _ in range(inp.int(0, 8))]
        chunks = [c for c in chunks if c]
    for chunk in chunks:
        t += inp.int(0, 10**7)
        link._on_bytes(chunk, t)
        for f in link.take_all():
            assert isinstance(f.data, bytes) and f.data
            assert f.t_end_ns - f.t_start_ns == PARAMS.airtime_ns(len(f.data))
            if timed:
                assert len(f.data) <= linkframe.MAX_DATA
                assert t - 60 * 10**9 < f.t_start_ns < t + 10**9  # frames far from now are not of this link
                assert f.sender is None or 0 <= f.sender < 0xFF
            else:
                assert f.t_end_ns == t - 100_000  # stamped on arrival, less the link's latency (SPEC 11.1)
    assert all(v >= 0 for v in link.counters.values())
    assert link.counters["bytes_in"] == sum(map(len, chunks))


def target_can_reader(data: bytes) -> None:
    """The CAN link's receive path (SPEC 11.3): any frame on the bus, any id, any data; only LegNet ids are taken, a
    timed frame only when its LEN and time fit, and nothing raises."""
    from legnet.links.can import CAN_ID_MASTER, CAN_ID_SLAVE_BASE, CanLink
    from legnet.links.url import parse_link_url

    inp = Input(data)
    timed = inp.int(0, 1) == 1
    is_master = inp.int(0, 1) == 1
    url = "can://virtual/fuzz" if timed else "can://socketcan/can0"
    link = CanLink(parse_link_url(url), PARAMS, clock=None, node=None if is_master else inp.int(0, 14))
    for _ in range(inp.int(0, 8)):
        ids = (CAN_ID_MASTER, CAN_ID_SLAVE_BASE + inp.int(0, 15), inp.int(0, 0x7FF), inp.int(0, 2**29 - 1))
        msg = types.SimpleNamespace(
            arbitration_id=inp.choice(ids), is_error_frame=inp.int(0, 7) == 0, is_extended_id=inp.int(0, 7) == 0,
            data=bytearray(inp.bytes(inp.int(0, 64))),
        )
        link._on_message(msg)
        for f in link.take_all():
            cid = msg.arbitration_id
            assert not msg.is_error_frame and not msg.is_extended_id
            assert (CAN_ID_SLAVE_BASE <= cid < CAN_ID_SLAVE_BASE + 15) if is_master else cid == CAN_ID_MASTER
            if timed:
                assert 1 <= len(f.data) <= 8 and f.data == bytes(msg.data[9 : 9 + len(f.data)])
            else:
                assert f.data == bytes(msg.data)
    assert all(v >= 0 for v in link.counters.values())


def target_slave_receiver(data: bytes) -> None:
    """The slave firmware's receiver on any byte stream at any timing (SPEC 5.7, 9.2): it never raises, answers at most
    one sample and one management symbol per SYNC it received, never before the bytes that caused them, and every
    sample it sends is a valid reply."""
    from firmware_sim.adc import AdcModel, AdcParams
    from firmware_sim.slave import SlaveFirmware

    inp = Input(data)
    params = ProtocolParams(preamble_chars=inp.int(0, 2), sample_bits=inp.choice((6, 8, 12)),
                            network_id=inp.choice((0, 7)))
    adc = AdcModel(AdcParams(), params.sample_bits, random.Random(0))
    strain = types.SimpleNamespace(strain_ue=lambda t_ns: 300.0)
    slave = SlaveFirmware(inp.int(0, 5), params, strain, adc, rng=random.Random(1))
    t = 10**9
    char = params.airtime_ns(1)
    while inp.left:
        kind = inp.int(0, 3)
        if kind == 0:  # a sync frame of this network or of another one (SPEC 5.9)
            burst = encode_sync(inp.int(0, 63), inp.choice((None, inp.int(0, 63))), params.preamble_chars,
                                inp.choice((params.network_id, 0, 7)))
        else:
            burst = inp.bytes(inp.int(1, 8))
        t += len(burst) * char + inp.choice((0, 1, char // 2, char, params.airtime_ns(20), int(PARAMS.period)))
        syncs_before = slave.counters["syncs"]
        out = slave.receive(burst, t)
        syncs = slave.counters["syncs"] - syncs_before
        assert syncs <= burst.count(int(Control.SYNC))
        assert sum(tx.kind == "sample" for tx in out) <= max(syncs, 0) + 1
        assert sum(tx.kind == "mgmt" for tx in out) <= max(syncs, 0) + 1
        for tx in out:
            assert tx.t_start_ns >= t - len(burst) * char  # never before the frame that caused it ended
            if tx.kind == "sample":
                decode_sample(tx.data, params.sample_bits)
            else:
                decode_mgmt_reply(tx.data)


# ---------------------------------------------------------------- legnet/config.py (docs/config.md)

# a palette of hostile TOML values (every type TOML has, out-of-range and non-finite numbers)
_VALUES = ("0", "1", "-1", "6", "15", "16", "300", "1e308", "-1e308", "inf", "-inf", "nan", "0.5", "2.5", "true", "false",
           '"x"', '"robot"', '"csv"', '"virtual"', '""', "[]", "[1, 2]", '["a"]', "{}", '{kind = "constant"}',
           '{kind = "csv"}', '{kind = "sine", amplitude_ue = "big"}', '{kind = "csv", path = "/nonexistent.csv"}',
           '{kind = "csv", path = "/"}', "9223372036854775807", "-9223372036854775808", "1979-05-27", "12:00:00",
           "9" * 400, "-" + "9" * 400, "1e400", '{kind = "sine", amplitude_ue = ' + "9" * 400 + '}')


def _config_text(inp: Input) -> bytes:
    from legnet.config import Config, SlaveParams
    import dataclasses

    cfg = Config()
    sections = {f.name: [g.name for g in dataclasses.fields(getattr(cfg, f.name))]
                for f in dataclasses.fields(cfg) if f.name != "slaves"}
    sections["slaves"] = [f.name for f in dataclasses.fields(SlaveParams)]
    lines = []
    if inp.int(0, 7) == 0:  # the slaves as a list of tables (the form Config.to_dict writes)
        lines.append(f"slaves = [{', '.join(inp.choice(('{}', '{clock_ppm = 1}', '{calibrated = 3}', '5', '[]')) for _ in range(inp.int(0, 7)))}]".encode())
    for _ in range(inp.int(0, 6)):
        kind = inp.int(0, 9)
        if kind == 9:
            lines.append(inp.bytes(inp.int(0, 40)))  # raw bytes: broken TOML, bad UTF-8
            continue
        section = inp.choice(list(sections) + ["slaves.unit." + str(inp.int(0, 16)), "bogus", "slaves.unit"])
        keys = sections.get(section.split(".")[0], ["x"]) + ["unit", "bogus"]
        lines.append(f"[{section}]".encode())
        for _ in range(inp.int(1, 4)):
            lines.append(f"{inp.choice(keys)} = {inp.choice(_VALUES)}".encode())
    return b"\n".join(lines) + b"\n"


def target_config(data: bytes, *, utf8: bool = True) -> None:
    """The config loader (legnet/config.py, docs/config.md): any text file is a Config or one ConfigError naming the
    problem, never another exception (the project rule: bad input gets one clear line, never a traceback)."""
    from legnet.config import ConfigError, load

    inp = Input(data)
    text = _config_text(inp) if inp.int(0, 3) else inp.rest()
    if utf8:
        text = text.decode("utf-8", "replace").encode()
    fd, path = tempfile.mkstemp(suffix=".toml")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(text)
        try:
            load(path)
        except ConfigError as exc:
            assert str(exc) and "\n" not in str(exc).strip(), "one line"
    finally:
        os.unlink(path)


def target_config_bytes(data: bytes) -> None:
    """The config loader on any bytes, not only UTF-8 text (a binary file given as --config): one ConfigError."""
    target_config(data, utf8=False)


TARGETS = {
    "coding": target_coding,
    "frames": target_frames,
    "mgmt": target_mgmt,
    "imuframe": target_imuframe,
    "linkframe": target_linkframe,
    "linkframe_resync": target_linkframe_resync,
    "linkframe_keyed": target_linkframe_keyed,
    "uart": target_uart,
    "transport_reader": target_transport_reader,
    "can_reader": target_can_reader,
    "slave_receiver": target_slave_receiver,
    "config": target_config,
    "config_bytes": target_config_bytes,
}
