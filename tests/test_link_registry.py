"""One registry of link URL schemes (legnet/links/url.py): every scheme documented, one line for an unknown one, the
lock-step targets never opened as transports, and ``Link`` an abstract class every transport implements."""
import importlib
import re
from pathlib import Path

import pytest

from legnet.cli import main
from legnet.links import LOCKSTEP, REGISTRY, TRANSPORT, LinkError, open_link
from legnet.links.base import Link
from protocol.params import ProtocolParams

ROOT = Path(__file__).resolve().parents[1]


def test_every_registered_scheme_is_in_the_links_table_of_hil_md():
    section = (ROOT / "docs" / "hil.md").read_text().split("## Links (URLs)", 1)[1].split("\n## ", 1)[0]
    documented = set(re.findall(r"`([a-z-]+)://", section))
    assert set(REGISTRY) <= documented, sorted(set(REGISTRY) - documented)


def test_an_unknown_scheme_is_one_line_naming_the_known_ones(capsys):
    rc = main(["master", "--link", "bogus://x", "--duration", "1"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("legnet: bogus://x: unknown link scheme bogus://; known: "), lines[0]
    assert all(f"{name}://" in lines[0] for name in REGISTRY), lines[0]


def test_each_scheme_is_a_transport_with_a_link_class_or_a_lockstep_target():
    assert {n for n, s in REGISTRY.items() if s.kind == LOCKSTEP} == {"virtual", "avr"}
    for name, entry in REGISTRY.items():
        if entry.kind == TRANSPORT:
            module, _, cls = entry.opener.partition(":")
            assert issubclass(getattr(importlib.import_module(module), cls), Link), name
        else:
            assert entry.kind == LOCKSTEP and entry.target and not entry.opener, name


@pytest.mark.parametrize("url", ["virtual://", "avr://"])
def test_a_lockstep_target_is_not_opened_as_a_link(url):
    with pytest.raises(LinkError, match="not a transport link"):
        open_link(url, ProtocolParams(), clock=None)


def test_link_is_abstract():
    class Half(Link):
        def send(self, data, t_start_ns):
            pass

    with pytest.raises(TypeError):
        Half()
