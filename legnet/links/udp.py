"""UDP links: one datagram a frame, to and from one configured peer.

Only datagrams from the configured peer (its address and port, resolved when the link opens) are taken; any other
source is dropped and counted (``foreign_datagrams``): a UDP socket otherwise accepts anyone who can reach its port. The
socket binds loopback unless ``bind=ADDR`` says otherwise; a peer that is not on loopback needs ``bind=`` (the local
address to listen on, 0.0.0.0 for every interface), so that listening beyond this host is always a choice someone made.
docs/security.md: an address is not an identity (UDP sources can be forged by anyone on the path); ``key=`` is.
"""
from __future__ import annotations

import asyncio
import ipaddress
import socket
import time

from legnet.links.transport import TransportLink
from legnet.links.url import LinkError

LOOPBACK_NAMES = ("localhost",)


def _is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, link):
        self.link = link

    def datagram_received(self, data, addr):
        t = time.monotonic_ns()
        if tuple(addr[:2]) not in self.link.peer_addrs:
            self.link.counters["foreign_datagrams"] += 1  # not our peer: never a frame of this link
            return
        self.link._on_bytes(data, t)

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
        self.counters["foreign_datagrams"] = 0
        self.peer_addrs: set[tuple] = set()
        if "bind" not in spec.options and not _is_loopback(host):
            raise LinkError(f"{spec.url}: the peer {host} is not on this host: say which local address to listen on with "
                            "bind=ADDR (0.0.0.0 for every interface; see docs/security.md)")
        self.bind = spec.options.get("bind", "127.0.0.1")

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        self._lost = asyncio.Event()
        # the peer's addresses as datagrams from it will show them (a name may resolve to several)
        infos = await loop.getaddrinfo(self.remote[0].strip("[]"), self.remote[1], type=socket.SOCK_DGRAM)
        self.peer_addrs = {tuple(info[4][:2]) for info in infos}
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _DatagramProtocol(self), local_addr=(self.bind, self.local_port))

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


