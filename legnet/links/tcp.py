"""TCP links: a client (tcp://) or a listener that re-accepts peers (tcp-listen://)."""
from __future__ import annotations

import asyncio
import os
import socket
import time

from legnet.links.transport import TransportLink
from legnet.links.url import LinkError

# what may wait in the kernel's and asyncio's send buffers for a peer that does not read: about 1.8 s of a board's
# replies (1800 timed frames a second of 20 bytes); beyond it frames are dropped and counted (``dropped_unread``)
MAX_UNSENT_BYTES = 64 * 1024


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
        self.counts_own_connects = self.listen  # every accepted peer, not every pass of the connect loop
        self._transport = None
        self._server = None

    async def start(self) -> None:
        """A listener binds its port before anything else: a port that is taken or an address not of this host is a
        user's error, found at once, not a peer that never comes for the whole of ``--duration``."""
        if self.listen and self._server is None:
            self._accepted = asyncio.Event()
            try:
                self._server = await asyncio.get_running_loop().create_server(
                    self._accept_factory, self.host, self.port, reuse_address=True)
            except OSError as exc:
                raise LinkError(f"{self.spec.url}: cannot listen there: {os.strerror(exc.errno) if exc.errno else exc}") from None
        await super().start()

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
        if self._server is None:
            self._server = await loop.create_server(self._accept_factory, self.host, self.port, reuse_address=True)
        await self._accepted.wait()

    def _accept_factory(self):
        proto = _SocketProtocol(self)
        original = proto.connection_made

        def made(transport):
            original(transport)
            self.counters["connects"] += 1
            if self._transport is not None:
                self._transport.close()  # the newest peer wins
                self.counters["displaced"] += 1
            self._drop_half_frame()  # the previous peer's unfinished frame is not the start of this one's
            self._transport = transport  # the replaced peer's loss is ignored (_SocketProtocol.connection_lost)
            self._accepted.set()

        proto.connection_made = made
        return proto

    def _drop_half_frame(self) -> None:
        if self._decoder is not None and self._decoder.pending:
            self.counters["half_frames"] += 1
            self.counters["garbage_bytes"] += self._decoder.reset()
            self._garbage_seen = self._decoder.garbage

    def _connection_lost(self, why: str) -> None:
        # the lost peer's transport goes now: the connect loop's teardown must not close a peer accepted meanwhile
        lost, self._transport = self._transport, None
        if lost is not None:
            lost.close()
        super()._connection_lost(why)

    def _peer_reading(self) -> bool:
        t = self._transport
        return t is None or t.get_write_buffer_size() <= MAX_UNSENT_BYTES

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


