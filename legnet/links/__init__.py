"""Links: the ``Link`` abstraction, the virtual radio, and one transport per module, found by URL scheme in one registry
(legnet/links/url.py: REGISTRY; python-can's interface-by-name). ``open_link(url, ...)`` is the one way in."""
from __future__ import annotations

import importlib

from legnet.links.url import LOCKSTEP, REGISTRY, TRANSPORT, LinkError, LinkSpec, Scheme, parse_link_url, scheme_of
from protocol.params import ProtocolParams

__all__ = ["LOCKSTEP", "REGISTRY", "TRANSPORT", "LinkError", "LinkSpec", "Scheme", "open_link", "parse_link_url",
           "scheme_of"]


def open_link(url: str, params: ProtocolParams, clock, *, node: int | None = None):
    """A link for a URL (not yet started: ``await link.start()``). A lock-step scheme (``virtual://``, ``avr://``) is
    no transport: its caller steps the target itself (``scheme_of(spec).kind == LOCKSTEP``)."""
    spec = parse_link_url(url)
    entry = scheme_of(spec)
    if not entry.transport:
        raise LinkError(f"{url}: {spec.scheme}:// is not a transport link (a target stepped in lock-step in this process)")
    module, _, name = entry.opener.partition(":")
    cls = getattr(importlib.import_module(module), name)
    return cls(spec, params, clock, node) if entry.needs_node else cls(spec, params, clock)
