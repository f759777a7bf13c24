"""Links: the ``Link`` abstraction, the virtual radio, and one transport per module, found by URL scheme (python-can's
interface-by-name). ``open_link(url, ...)`` is the one way in."""
from __future__ import annotations

from legnet.links.url import LinkError, LinkSpec, parse_link_url
from protocol.params import ProtocolParams

__all__ = ["LinkError", "LinkSpec", "open_link", "parse_link_url"]


def open_link(url: str, params: ProtocolParams, clock, *, node: int | None = None):
    """A link for a URL (not yet started: ``await link.start()``). ``virtual://`` is handled by the caller."""
    from legnet.links.can import CanLink
    from legnet.links.serial import PtyLink, SerialLink
    from legnet.links.tcp import TcpLink
    from legnet.links.udp import UdpLink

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
