"""UDP links: one datagram a frame."""
from __future__ import annotations

import asyncio
import time

from legnet.links.transport import TransportLink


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

    @property
    def came_up(self) -> bool:
        """Connectionless: the socket is bound at once; the link is up once the peer has been heard."""
        return self.counters["frames_in"] > 0

    def never_up_reason(self) -> str:
        return self.last_error or f"listening on port {self.local_port}, nothing was received from its peer"

    def _write(self, data: bytes, sender: int | None) -> None:
        self._transport.sendto(data, self.remote)

    def _teardown(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


