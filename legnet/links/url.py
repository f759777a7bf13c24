"""Link URLs (pyserial style) and the factory that opens a transport for one (python-can's interface-by-name)."""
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


SCHEMES = ("serial", "loop", "pty", "tcp", "tcp-listen", "udp", "can", "virtual", "avr")

# the options each scheme reads (docs/hil.md); anything else is a typo the user must hear about, not silently ignored
TRANSPORT_OPTIONS = {"latency_us", "allowance_us", "pace", "framing"}  # legnet/links/transport.py, every transport
STREAM_OPTIONS = TRANSPORT_OPTIONS | {"key", "clock"}  # key=PATH: authenticated timed frames; clock=peer: the peer's
# CLOCK_MONOTONIC is another machine's (transport.py); neither on CAN's own framing
OPTIONS = {
    "serial": STREAM_OPTIONS | {"baud"},
    "loop": STREAM_OPTIONS | {"baud"},
    "pty": STREAM_OPTIONS | {"link"},
    "tcp": STREAM_OPTIONS,
    "tcp-listen": STREAM_OPTIONS,
    "udp": STREAM_OPTIONS | {"listen", "bind"},
    "can": TRANSPORT_OPTIONS,
    "virtual": {"ids"},  # the conformance suite's in-process slaves
    "avr": {"ids", "fault", "vcd", "crystal_ppm"},  # emulated AVR boards in lock-step (legnet/conformance/driver.py)
}


def parse_link_url(url: str) -> LinkSpec:
    """``serial:///dev/ttyUSB0?baud=50000``, ``serial:///dev/pts/3``, ``loop://``, ``tcp://127.0.0.1:5760``,
    ``tcp-listen://127.0.0.1:5760``, ``udp://127.0.0.1:5761?listen=5762``, ``can://virtual/bench``, ``virtual://``.
    Common options: ``latency_us``, ``allowance_us``, ``pace`` (0/1)."""
    parts = urlsplit(url)
    scheme = parts.scheme
    if scheme not in SCHEMES:
        raise LinkError(f"link {url!r}: scheme must be one of {', '.join(s + '://' for s in SCHEMES)}")
    options = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
    unknown = sorted(set(options) - OPTIONS[scheme])
    if unknown:
        raise LinkError(f"link {url!r}: unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                        f"{scheme}:// takes {', '.join(sorted(OPTIONS[scheme]))}")
    if scheme in ("serial",):
        target = parts.netloc + parts.path
        if not target:
            raise LinkError(f"link {url!r}: expected serial:///dev/PATH")
    elif scheme in ("tcp", "tcp-listen", "udp"):
        target = parts.netloc
        host, _, port = target.rpartition(":")
        if not host or not port.isdigit():
            raise LinkError(f"link {url!r}: expected {scheme}://HOST:PORT")
        if not 1 <= int(port) <= 65535:
            raise LinkError(f"link {url!r}: port {int(port)} is outside 1..65535")
    elif scheme == "can":
        target = (parts.netloc + parts.path).strip("/")
        if "/" not in target:
            raise LinkError(f"link {url!r}: expected can://INTERFACE/CHANNEL, e.g. can://virtual/bench or can://socketcan/can0")
    else:
        target = parts.netloc + parts.path
    if scheme == "udp" and "listen" in options and not (options["listen"].isdigit() and int(options["listen"]) <= 65535):
        raise LinkError(f"link {url!r}: listen={options['listen']!r} must be a local port 0..65535")
    return LinkSpec(url, scheme, target, options)
