"""Links over real transports, addressed by URL (pyserial style): serial and ptys, TCP, UDP, CAN (python-can).

Every transport carries LegNet characters as they would be on the radio's UART: raw bytes, no extra framing (a real bench
board speaks nothing else). What a byte stream loses is timing, so the link keeps it (realtime.md):

- sending: with ``pace`` on (ptys, sockets, CAN: media that ignore the baud rate) a frame is written when its last bit
  would have left the UART, start + airtime; on a real serial port at the protocol's baud the UART itself takes the
  airtime, so the frame is written at its start;
- receiving: each chunk that arrives is one frame, stamped on arrival; its end on the link is the arrival time minus the
  link's modelled latency (``latency_us``: USB-serial adapters hold data up to their latency timer), its start the end
  minus its airtime;
- the master widens its acceptance windows by the link's ``allowance_us`` (a PC on the far side of a pty or a USB cable
  cannot hit the radio's +-15 us; SPEC 5.4), never beyond half the slot spacing.

A transport that goes down is reopened with bounded exponential back-off (never a busy loop); while it is down, sends are
dropped and counted and nothing is received: the master keeps its cycle and marks samples missing.
"""
from __future__ import annotations

import asyncio
import heapq
import os
import socket
import struct
import time
from dataclasses import dataclass, field
from urllib.parse import parse_qs, urlsplit

from protocol import linkframe
from protocol.params import ProtocolParams

from legnet.links.base import Link, RxFrame

BACKOFF_FIRST_S = 0.05
BACKOFF_MAX_S = 2.0
MAX_CHUNK = 4096  # one read; LegNet frames are a few characters
CAN_ID_MASTER = 0x100  # SPEC 11: LegNet frames on CAN, one CAN frame per LegNet frame
CAN_ID_SLAVE_BASE = 0x110  # slave node n sends with 0x110 + n


class LinkError(ValueError):
    """A link URL or option that cannot be used; the message names it."""


@dataclass
class LinkSpec:
    url: str
    scheme: str
    target: str  # path, host:port, interface/channel
    options: dict = field(default_factory=dict)

    def opt(self, name: str, default, cast=float):
        if name not in self.options:
            return default
        try:
            return cast(self.options[name])
        except ValueError:
            raise LinkError(f"{self.url}: option {name}={self.options[name]!r} is not a valid {cast.__name__}") from None


SCHEMES = ("serial", "loop", "pty", "tcp", "tcp-listen", "udp", "can", "virtual")


def parse_link_url(url: str) -> LinkSpec:
    """``serial:///dev/ttyUSB0?baud=50000``, ``serial:///dev/pts/3``, ``loop://``, ``tcp://127.0.0.1:5760``,
    ``tcp-listen://127.0.0.1:5760``, ``udp://127.0.0.1:5761?listen=5762``, ``can://virtual/bench``, ``virtual://``.
    Common options: ``latency_us``, ``allowance_us``, ``pace`` (0/1)."""
    parts = urlsplit(url)
    scheme = parts.scheme
    if scheme not in SCHEMES:
        raise LinkError(f"link {url!r}: scheme must be one of {', '.join(s + '://' for s in SCHEMES)}")
    options = {k: v[-1] for k, v in parse_qs(parts.query).items()}
    if scheme in ("serial",):
        target = parts.netloc + parts.path
    elif scheme in ("tcp", "tcp-listen", "udp"):
        target = parts.netloc
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit():
            raise LinkError(f"link {url!r}: expected {scheme}://HOST:PORT")
    elif scheme == "can":
        target = (parts.netloc + parts.path).strip("/")
        if "/" not in target:
            raise LinkError(f"link {url!r}: expected can://INTERFACE/CHANNEL, e.g. can://virtual/bench or can://socketcan/can0")
    else:
        target = parts.netloc + parts.path
    return LinkSpec(url, scheme, target, options)


class TransportLink(Link):
    """A Link over one transport (subclasses open it). ``node`` is what this side sends as (CAN ids)."""

    kind = "stream"

    def __init__(self, spec: LinkSpec, params: ProtocolParams, clock, *, default_pace: bool = True,
                 default_framing: str = "timed"):
        self.spec = spec
        self.params = params
        self.clock = clock
        self.framing = spec.options.get("framing", default_framing)
        if self.framing not in ("raw", "timed"):
            raise LinkError(f"{spec.url}: framing={self.framing!r}: must be raw or timed")
        self.timed = self.framing == "timed"
        self._decoder = linkframe.Decoder() if self.timed else None
        self._garbage_seen = 0
        self.latency_ns = int(spec.opt("latency_us", 0.0) * 1000)
        slot_spacing = params.airtime_ns(params.reply_symbols) + round(params.slot_guard_us * 1000)
        # timed frames carry their own link time: the radio's windows hold exactly; raw bytes need an allowance
        allowance = int(spec.opt("allowance_us", 0.0 if self.timed else 100.0) * 1000)
        self.allowance_ns = max(0, min(allowance, slot_spacing // 2 - round(params.slot_guard_us * 500) - 1))
        self.pace = bool(spec.opt("pace", 1.0 if default_pace else 0.0)) and not self.timed
        self.state = "connecting"
        self.counters = {"frames_in": 0, "bytes_in": 0, "frames_out": 0, "dropped_out": 0, "connects": 0, "disconnects": 0,
                         "errors": 0, "garbage_bytes": 0, "bad_crc": 0, "half_frames": 0}
        self.last_error: str | None = None
        self._rx: list[RxFrame] = []
        self.rx_event = asyncio.Event()  # set when a frame arrives (the slaves' board waits on it)
        self._out: list[tuple[int, int, bytes, int | None]] = []  # heap of (write time, order, data, sender)
        self._out_event = asyncio.Event()
        self._order = 0
        self._tasks: list[asyncio.Task] = []
        self._up = asyncio.Event()
        self._closing = False
        self.send_while_down = False  # a pty with no peer yet still takes writes (PtyLink)

    # ---- the Link interface (called from the event loop) ----
    def send(self, data: bytes, t_start_ns: int, sender: int | None = None) -> None:
        """Queue a frame whose first bit is at t_start_ns; ``sender`` is the slave node it comes from (CAN ids)."""
        if self.state != "up" and not self.send_while_down:
            self.counters["dropped_out"] += 1
            return
        if self.timed:  # the frame carries its time: write it now
            try:
                self._write_timed(data, t_start_ns, sender)
                self.counters["frames_out"] += 1
            except OSError as exc:
                self._connection_lost(f"write failed: {exc}")
            return
        t_write = t_start_ns + self.params.airtime_ns(len(data)) if self.pace else t_start_ns
        self._order += 1
        heapq.heappush(self._out, (t_write, self._order, data, sender))
        self._out_event.set()

    def receive(self, until_ns: int) -> list[RxFrame]:
        if not self._rx:
            return []
        out = [f for f in self._rx if f.t_end_ns <= until_ns]
        if len(out) == len(self._rx):
            self._rx = []
        else:
            self._rx = [f for f in self._rx if f.t_end_ns > until_ns]
        return out

    def _write_timed(self, data: bytes, t_start_ns: int, sender: int | None) -> None:
        self._write(linkframe.encode(linkframe.TimedFrame(linkframe.SENDER_MASTER if sender is None else sender,
                                                          t_start_ns, data)), sender)

    def _on_bytes(self, data: bytes, t_arrival_ns: int) -> None:
        self.counters["bytes_in"] += len(data)
        if self.timed:
            dec = self._decoder
            horizon = t_arrival_ns + 1_000_000_000  # a frame more than a second ahead is not a frame of this link
            for f in dec.feed(data):
                if not t_arrival_ns - 60_000_000_000 < f.t_start_ns < horizon:
                    self.counters["garbage_bytes"] += len(f.data)
                    continue
                self.counters["frames_in"] += 1
                sender = None if f.sender == linkframe.SENDER_MASTER else f.sender
                self._rx.append(RxFrame(f.t_start_ns, f.t_start_ns + self.params.airtime_ns(len(f.data)), f.data, "", sender))
            self.counters["bad_crc"] = dec.bad_crc
            self.counters["garbage_bytes"] += dec.garbage - self._garbage_seen
            self._garbage_seen = dec.garbage
        else:
            t_end = t_arrival_ns - self.latency_ns
            self.counters["frames_in"] += 1
            self._rx.append(RxFrame(t_end - self.params.airtime_ns(len(data)), t_end, bytes(data)))
        if self._rx:
            self.rx_event.set()

    def take_all(self) -> list[RxFrame]:
        """Every frame received so far (the slaves' board reacts to frames as they come)."""
        out, self._rx = self._rx, []
        self.rx_event.clear()
        return out

    # ---- lifecycle ----
    async def start(self) -> None:
        """Start connecting (in the background, with back-off) and the paced writer."""
        loop = asyncio.get_running_loop()
        self._tasks = [loop.create_task(self._connect_loop()), loop.create_task(self._writer())]

    async def wait_up(self, timeout: float) -> bool:
        try:
            await asyncio.wait_for(self._up.wait(), timeout)
            return True
        except asyncio.TimeoutError:
            return False

    async def aclose(self) -> None:
        self._closing = True
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        self._tasks = []
        self._teardown()
        self.state = "closed"

    def close(self) -> None:
        self._closing = True
        for t in self._tasks:
            t.cancel()
        self._teardown()
        self.state = "closed"

    async def _connect_loop(self) -> None:
        delay = BACKOFF_FIRST_S
        while not self._closing:
            try:
                await self._open()
            except (OSError, ValueError) as exc:
                self._down(f"open failed: {exc}")
                await asyncio.sleep(delay)
                delay = min(delay * 2, BACKOFF_MAX_S)  # bounded back-off, never zero (peers.md: pymodbus #1794)
                continue
            delay = BACKOFF_FIRST_S
            self.state = "up"
            self.counters["connects"] += 1
            self._up.set()
            await self._lost.wait()
            self._teardown()
            if not self._closing:
                await asyncio.sleep(BACKOFF_FIRST_S)

    def _down(self, why: str) -> None:
        if self.state == "up":
            self.counters["disconnects"] += 1
        self.state = "down"
        self.last_error = why
        self._up.clear()

    def _connection_lost(self, why: str) -> None:
        self.counters["errors"] += 1
        if self._decoder is not None and self._decoder.pending:
            self.counters["half_frames"] += 1  # a frame the peer did not finish writing
            self.counters["garbage_bytes"] += self._decoder.reset()
            self._garbage_seen = self._decoder.garbage
        self._down(why)
        self._lost.set()

    async def _writer(self) -> None:
        """Write queued frames in time order, each at its write time (a precise wake: replies are 230 us apart)."""
        out = self._out
        while True:
            while not out:
                self._out_event.clear()
                await self._out_event.wait()
            t_write = out[0][0]
            if t_write > self.clock.now_ns():
                await self.clock.sleep_until(t_write, precise=True)
                if out[0][0] < t_write:  # an earlier frame was queued meanwhile
                    continue
            _, _, data, sender = heapq.heappop(out)
            if self.state != "up" and not self.send_while_down:
                self.counters["dropped_out"] += 1
                continue
            try:
                self._write(data, sender)
                self.counters["frames_out"] += 1
            except OSError as exc:
                self._connection_lost(f"write failed: {exc}")

    # ---- per transport ----
    async def _open(self) -> None:
        raise NotImplementedError

    def _write(self, data: bytes, sender: int | None) -> None:
        raise NotImplementedError

    def _teardown(self) -> None:
        pass


class SerialLink(TransportLink):
    """pyserial: device paths, ptys, and any pyserial URL (``loop://`` included)."""

    def __init__(self, spec, params, clock):
        path = spec.target if spec.scheme == "serial" else spec.url.split("?")[0]
        is_pty = path.startswith("/dev/pts/") or path.startswith("/dev/pty") or "://" in path
        pty = is_pty or _is_pty(path)
        # a real serial device is a bench board: raw characters; a pty is another legnet process: timed frames
        super().__init__(spec, params, clock, default_pace=pty or not os.path.exists(path),
                         default_framing="timed" if pty and "://" not in path else "raw")
        self.path = path
        self.baud = int(spec.opt("baud", params.baud, int))
        self._serial = None
        self._poll: asyncio.Task | None = None

    async def _open(self) -> None:
        import serial

        self._lost = asyncio.Event()
        try:
            self._serial = serial.serial_for_url(self.path, baudrate=self.baud, timeout=0, write_timeout=0)
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None
        loop = asyncio.get_running_loop()
        try:
            fd = self._serial.fileno()
            loop.add_reader(fd, self._readable)
            self._fd = fd
        except (AttributeError, NotImplementedError, OSError, ValueError):
            self._fd = None  # loop:// and other URL handlers: poll
            self._poll = loop.create_task(self._poll_loop())

    def _readable(self) -> None:
        t = time.monotonic_ns()
        try:
            data = os.read(self._fd, MAX_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:  # the far end of a pty closed (EIO), a USB adapter unplugged
            self._connection_lost(f"read failed: {exc}")
            return
        if not data:
            self._connection_lost("end of file")
            return
        self._on_bytes(data, t)

    async def _poll_loop(self) -> None:
        while True:
            try:
                data = self._serial.read(MAX_CHUNK)
            except Exception as exc:  # pyserial raises its own types per handler
                self._connection_lost(f"read failed: {exc}")
                return
            if data:
                self._on_bytes(data, time.monotonic_ns())
            await asyncio.sleep(0.0005)

    def _write(self, data: bytes, sender: int | None) -> None:
        try:
            self._serial.write(data)
        except Exception as exc:
            raise OSError(str(exc)) from None

    def _teardown(self) -> None:
        if self._poll is not None:
            self._poll.cancel()
            self._poll = None
        if self._serial is not None:
            if getattr(self, "_fd", None) is not None:
                try:
                    asyncio.get_event_loop().remove_reader(self._fd)
                except Exception:
                    pass
                self._fd = None
            try:
                self._serial.close()
            except Exception:
                pass
            self._serial = None


def _is_pty(path: str) -> bool:
    try:
        real = os.path.realpath(path)
        return real.startswith("/dev/pts/")
    except OSError:
        return False


class _SocketProtocol(asyncio.Protocol):
    def __init__(self, link: "TcpLink"):
        self.link = link

    def connection_made(self, transport):
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # one frame, one segment, now

    def data_received(self, data: bytes) -> None:
        if self.link._transport is self.transport:
            self.link._on_bytes(data, time.monotonic_ns())

    def connection_lost(self, exc) -> None:
        if self.link._transport is self.transport:  # not a peer the link already replaced
            self.link._connection_lost(f"connection lost: {exc or 'peer closed'}")


class TcpLink(TransportLink):
    """``tcp://HOST:PORT`` connects; ``tcp-listen://HOST:PORT`` accepts one peer at a time (a new one replaces it)."""

    def __init__(self, spec, params, clock):
        super().__init__(spec, params, clock)
        host, _, port = spec.target.rpartition(":")
        self.host, self.port = host.strip("[]"), int(port)
        self.listen = spec.scheme == "tcp-listen"
        self._transport = None
        self._server = None

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        self._lost = asyncio.Event()
        if not self.listen:
            proto = _SocketProtocol(self)
            self._transport = None
            transport, _ = await loop.create_connection(lambda: proto, self.host, self.port)
            self._transport = transport
            return
        self._accepted = asyncio.Event()
        if self._transport is not None and not self._transport.is_closing():
            return  # a peer connected while the previous one was being torn down

        def factory():
            proto = _SocketProtocol(self)
            original = proto.connection_made

            def made(transport):
                original(transport)
                if self._transport is not None:
                    self._transport.close()  # the newest peer wins
                self._transport = transport  # the replaced peer's loss is ignored (_SocketProtocol.connection_lost)
                self._accepted.set()

            proto.connection_made = made
            return proto

        if self._server is None:
            self._server = await loop.create_server(factory, self.host, self.port, reuse_address=True)
        await self._accepted.wait()

    def _write(self, data: bytes, sender: int | None) -> None:
        if self._transport is None or self._transport.is_closing():
            raise OSError("not connected")
        self._transport.write(data)

    def _teardown(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._closing and self._server is not None:
            self._server.close()
            self._server = None


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, link):
        self.link = link

    def datagram_received(self, data, addr):
        self.link._on_bytes(data, time.monotonic_ns())

    def error_received(self, exc):
        self.link.counters["errors"] += 1


class UdpLink(TransportLink):
    """``udp://HOST:PORT?listen=LOCALPORT``: each datagram is one frame; sends to HOST:PORT, receives on LOCALPORT."""

    def __init__(self, spec, params, clock):
        super().__init__(spec, params, clock)
        host, _, port = spec.target.rpartition(":")
        self.remote = (host, int(port))
        self.local_port = int(spec.opt("listen", 0, int))
        self._transport = None

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        self._lost = asyncio.Event()
        # listen on loopback for a loopback peer, on every interface otherwise (``bind=ADDR`` to choose)
        bind = self.spec.options.get("bind", "127.0.0.1" if self.remote[0] in ("127.0.0.1", "localhost", "::1") else "0.0.0.0")
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _DatagramProtocol(self), local_addr=(bind, self.local_port))

    def _write(self, data: bytes, sender: int | None) -> None:
        self._transport.sendto(data, self.remote)

    def _teardown(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class CanLink(TransportLink):
    """``can://INTERFACE/CHANNEL`` through python-can. One LegNet frame per CAN frame (SPEC 11): the master sends with
    id 0x100, slave node n with 0x110 + n; the data field is the LegNet characters (at most 8)."""

    def __init__(self, spec, params, clock, node: int | None = None):
        # a CAN frame is its own boundary: raw characters in a classic frame by default (a real CAN bench board);
        # framing=timed sends CAN FD frames carrying the first bit's link time too (emulators on one host)
        super().__init__(spec, params, clock, default_framing="timed" if spec.target.startswith("virtual/") else "raw")
        self.interface, _, self.channel = spec.target.partition("/")
        self.send_id = CAN_ID_MASTER if node is None else CAN_ID_SLAVE_BASE + node
        self._bus = None
        self._notifier = None

    async def _open(self) -> None:
        import can

        self._lost = asyncio.Event()
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False,
                                fd=self.timed)
        except (can.CanError, ImportError, ValueError) as exc:
            raise OSError(str(exc)) from None
        loop = asyncio.get_running_loop()
        self._notifier = can.Notifier(self._bus, [self._on_message], loop=loop)

    def _on_message(self, msg) -> None:
        is_master = self.send_id == CAN_ID_MASTER
        cid = msg.arbitration_id
        if msg.is_error_frame or msg.is_extended_id or (
            not CAN_ID_SLAVE_BASE <= cid < CAN_ID_SLAVE_BASE + 15 if is_master else cid != CAN_ID_MASTER
        ):
            return  # SPEC 11.3: the master hears 0x110..0x11e, the slaves hear 0x100; other traffic on the bus is not ours
        t = time.monotonic_ns()
        if not self.timed:
            self._on_bytes(bytes(msg.data), t)
            return
        data = bytes(msg.data)
        n = data[0] if data else 0
        if len(data) < 9 + n or not 1 <= n <= 8:
            self.counters["garbage_bytes"] += len(data)
            return
        (t_start,) = struct.unpack_from("<q", data, 1)
        self.counters["bytes_in"] += n
        self.counters["frames_in"] += 1
        self._rx.append(RxFrame(t_start, t_start + self.params.airtime_ns(n), data[9 : 9 + n]))
        self.rx_event.set()

    def _write(self, data: bytes, sender: int | None) -> None:
        import can

        if len(data) > (64 if self.timed else 8):
            raise OSError(f"{len(data)} bytes do not fit a CAN frame")
        can_id = self.send_id if sender is None else CAN_ID_SLAVE_BASE + sender
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=self.timed))
        except can.CanError as exc:
            raise OSError(str(exc)) from None

    def _write_timed(self, data: bytes, t_start_ns: int, sender: int | None) -> None:
        if len(data) > 8:
            raise OSError(f"LegNet frame of {len(data)} characters does not fit the CAN mapping")
        # CAN FD payload: LEN, T_START (8 bytes little-endian), the characters, padded to an FD length (SPEC 11.3)
        payload = bytes([len(data)]) + struct.pack("<q", t_start_ns) + data
        payload += bytes(_fd_length(len(payload)) - len(payload))
        self._write(payload, sender)

    def _teardown(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None


class PtyLink(TransportLink):
    """``pty://[?link=PATH]``: make a pseudo-terminal and serve on its master side; the peer opens the printed
    ``/dev/pts/N`` (or the symlink PATH) as ``serial://``. The pty outlives its peers, so a peer that dies and comes back
    on the same path is reconnected (a read error while no peer has it open is "down", retried with back-off)."""

    def __init__(self, spec, params, clock):
        super().__init__(spec, params, clock)
        import tty

        self._fd, peer_fd = os.openpty()
        tty.setraw(peer_fd)
        self.path = os.ttyname(peer_fd)
        os.close(peer_fd)
        os.set_blocking(self._fd, False)
        self.send_while_down = True  # syncs go out before any peer has opened the pty, so a new peer hears them at once
        self.symlink = spec.options.get("link")
        if self.symlink:
            try:
                os.unlink(self.symlink)
            except FileNotFoundError:
                pass
            os.symlink(self.path, self.symlink)
        self._reading = False

    async def _open(self) -> None:
        self._lost = asyncio.Event()  # never set: the pty outlives its peers
        self.peer = False
        self._peer_delay = BACKOFF_FIRST_S
        self._add_reader()

    def _add_reader(self) -> None:
        if not self._closing and not self._reading:
            asyncio.get_running_loop().add_reader(self._fd, self._readable)
            self._reading = True

    def _readable(self) -> None:
        t = time.monotonic_ns()
        try:
            data = os.read(self._fd, MAX_CHUNK)
        except BlockingIOError:
            return
        except OSError:  # EIO: no process has the peer side open (yet, or any more): look again later, backing off
            if self.peer:
                self.counters["disconnects"] += 1
                self.last_error = "peer closed the pty"
            self.peer = False
            asyncio.get_running_loop().remove_reader(self._fd)
            self._reading = False
            asyncio.get_running_loop().call_later(self._peer_delay, self._add_reader)
            self._peer_delay = min(self._peer_delay * 2, 0.5)  # a returning peer is found within half a second
            return
        if not self.peer:
            self.peer = True
            self.counters["connects"] += 1
            self._peer_delay = BACKOFF_FIRST_S
        self._on_bytes(data, t)

    def _write(self, data: bytes, sender: int | None) -> None:
        try:
            os.write(self._fd, data)
        except (BlockingIOError, OSError):
            self.counters["dropped_out"] += 1  # no peer: the pty's buffer is full or closed; not a link failure

    def _teardown(self) -> None:
        if self._reading:
            asyncio.get_event_loop().remove_reader(self._fd)
            self._reading = False
        if self._closing:
            os.close(self._fd)
            if self.symlink:
                try:
                    os.unlink(self.symlink)
                except OSError:
                    pass


def _fd_length(n: int) -> int:
    for size in (8, 12, 16, 20, 24, 32, 48, 64):
        if n <= size:
            return size
    raise OSError(f"{n} bytes do not fit a CAN FD frame")


def open_link(url: str, params: ProtocolParams, clock, *, node: int | None = None) -> TransportLink:
    """A link for a URL (not yet started: ``await link.start()``). ``virtual://`` is handled by the caller."""
    spec = parse_link_url(url)
    if spec.scheme in ("serial", "loop"):
        return SerialLink(spec, params, clock)
    if spec.scheme == "pty":
        return PtyLink(spec, params, clock)
    if spec.scheme in ("tcp", "tcp-listen"):
        return TcpLink(spec, params, clock)
    if spec.scheme == "udp":
        return UdpLink(spec, params, clock)
    if spec.scheme == "can":
        return CanLink(spec, params, clock, node)
    raise LinkError(f"link {url!r}: {spec.scheme}:// is not a transport link")
