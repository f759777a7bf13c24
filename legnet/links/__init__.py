"""Links: the ``Link`` abstraction, the virtual radio, and one transport per module, found by URL scheme in one registry
(legnet/links/url.py: REGISTRY; python-can's interface-by-name). ``open_link(url, ...)`` is the one way in."""
from __future__ import annotations

import importlib

__all__ = ["LOCKSTEP", "REGISTRY", "TRANSPORT", "LinkError", "LinkSpec", "Scheme", "open_link", "parse_link_url",
           "scheme_of"]


def __getattr__(name):
    """The URL registry's names (legnet/links/url.py), loaded at their first use: importing the virtual radio
    (``legnet.links.radio``, every run) runs this package, and a run without a transport link never parses a URL."""
    if name in __all__:
        from legnet.links import url

        return getattr(url, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def open_link(url: str, params, clock, *, node: int | None = None):
    """A link for a URL (not yet started: ``await link.start()``). A lock-step scheme (``virtual://``, ``avr://``) is
    no transport: its caller steps the target itself (``scheme_of(spec).kind == LOCKSTEP``)."""
    from legnet.links.url import LinkError, parse_link_url, scheme_of

    spec = parse_link_url(url)
    entry = scheme_of(spec)
    if not entry.transport:
        raise LinkError(f"{url}: {spec.scheme}:// is not a transport link (a target stepped in lock-step in this process)")
    module, _, name = entry.opener.partition(":")
    cls = getattr(importlib.import_module(module), name)
    return cls(spec, params, clock, node) if entry.needs_node else cls(spec, params, clock)
