"""Link URLs (pyserial style) and the one registry of their schemes: for each, whether it is a transport (a ``Link``
that ``open_link`` opens, python-can's interface-by-name) or a target stepped in lock-step in this process, and the
options it reads."""
from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import parse_qs, urlsplit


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


# the options each scheme reads (docs/hil.md); anything else is a typo the user must hear about, not silently ignored
TRANSPORT_OPTIONS = {"latency_us", "allowance_us", "pace", "framing"}  # legnet/links/transport.py, every transport
STREAM_OPTIONS = TRANSPORT_OPTIONS | {"key", "clock"}  # key=PATH: authenticated timed frames; clock=peer: the peer's
# CLOCK_MONOTONIC is another machine's (transport.py); neither on CAN's own framing

TRANSPORT = "transport"  # a Link over a medium the OS gives (open_link opens it; the peer runs elsewhere)
LOCKSTEP = "lockstep"  # a target in this process, stepped on a virtual timeline by its caller (no Link, no wall clock)


@dataclass(frozen=True)
class Scheme:
    """One link URL scheme: what it is, the options it reads, and how it is opened."""

    name: str
    kind: str  # TRANSPORT or LOCKSTEP
    options: frozenset
    opener: str = ""  # TRANSPORT: "module:Class" of its Link, imported when one is opened
    needs_node: bool = False  # the Link is told the node it sends as (CAN ids)
    target: str = ""  # LOCKSTEP: what runs in this process, "firmware-models" or "avr-boards"
    check: str = ""  # "module:function" that refuses bad options before anything starts (the AVR build's)

    @property
    def transport(self) -> bool:
        return self.kind == TRANSPORT


REGISTRY: dict[str, Scheme] = {s.name: s for s in (
    Scheme("serial", TRANSPORT, frozenset(STREAM_OPTIONS | {"baud"}), "legnet.links.serial:SerialLink"),
    Scheme("loop", TRANSPORT, frozenset(STREAM_OPTIONS | {"baud"}), "legnet.links.serial:SerialLink"),
    Scheme("pty", TRANSPORT, frozenset(STREAM_OPTIONS | {"link"}), "legnet.links.serial:PtyLink"),
    Scheme("tcp", TRANSPORT, frozenset(STREAM_OPTIONS), "legnet.links.tcp:TcpLink"),
    Scheme("tcp-listen", TRANSPORT, frozenset(STREAM_OPTIONS), "legnet.links.tcp:TcpLink"),
    Scheme("udp", TRANSPORT, frozenset(STREAM_OPTIONS | {"listen", "bind"}), "legnet.links.udp:UdpLink"),
    Scheme("can", TRANSPORT, frozenset(TRANSPORT_OPTIONS), "legnet.links.can:CanLink", needs_node=True),
    # the slave firmware models on the emulated radio (`legnet run`; the conformance suite's in-process slaves)
    Scheme("virtual", LOCKSTEP, frozenset({"ids"}), target="firmware-models"),
    # emulated AVR boards in lock-step with the conformance driver (legnet/conformance/driver.py)
    Scheme("avr", LOCKSTEP, frozenset({"ids", "fault", "vcd", "crystal_ppm"}), target="avr-boards",
           check="legnet.conformance.driver:check_avr_options"),
)}
SCHEMES = tuple(REGISTRY)
TRANSPORT_SCHEMES = tuple(n for n, s in REGISTRY.items() if s.kind == TRANSPORT)


def scheme_of(spec: "LinkSpec | str") -> Scheme:
    """The registry's entry for a parsed URL (or a scheme name known to be registered)."""
    return REGISTRY[spec if isinstance(spec, str) else spec.scheme]


def check_target(spec: "LinkSpec") -> None:
    """Refuse a target's bad options before anything starts, where its scheme has such a check (LinkError)."""
    entry = scheme_of(spec)
    if entry.check:
        import importlib

        module, _, func = entry.check.partition(":")
        getattr(importlib.import_module(module), func)(spec.options)


def parse_link_url(url: str) -> LinkSpec:
    """``serial:///dev/ttyUSB0?baud=50000``, ``serial:///dev/pts/3``, ``loop://``, ``tcp://127.0.0.1:5760``,
    ``tcp-listen://127.0.0.1:5760``, ``udp://127.0.0.1:5761?listen=5762``, ``can://virtual/bench``, ``virtual://``.
    Common options: ``latency_us``, ``allowance_us``, ``pace`` (0/1)."""
    parts = urlsplit(url)
    scheme = parts.scheme
    if scheme not in SCHEMES:
        what = f"unknown link scheme {scheme}://" if scheme else "not a link URL (no scheme://)"
        raise LinkError(f"{url}: {what}; known: {', '.join(s + '://' for s in SCHEMES)}")
    options = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
    unknown = sorted(set(options) - REGISTRY[scheme].options)
    if unknown:
        raise LinkError(f"{url}: unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                        f"{scheme}:// takes {', '.join(sorted(REGISTRY[scheme].options))}")
    if scheme in ("serial",):
        target = parts.netloc + parts.path
        if not target:
            raise LinkError(f"{url}: expected serial:///dev/PATH")
    elif scheme in ("tcp", "tcp-listen", "udp"):
        target = parts.netloc
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit():
            raise LinkError(f"{url}: expected {scheme}://HOST:PORT")
        if not 1 <= int(port) <= 65535:
            raise LinkError(f"{url}: port {int(port)} is outside 1..65535")
    elif scheme == "can":
        target = (parts.netloc + parts.path).strip("/")
        if "/" not in target:
            raise LinkError(f"{url}: expected can://INTERFACE/CHANNEL, e.g. can://virtual/bench or can://socketcan/can0")
    else:
        target = parts.netloc + parts.path
    if scheme == "udp" and "listen" in options and not (options["listen"].isdigit() and int(options["listen"]) <= 65535):
        raise LinkError(f"{url}: listen={options['listen']!r} must be a local port 0..65535")
    return LinkSpec(url, scheme, target, options)
