"""Fuzz targets under hypothesis (CI), and the regression corpus of inputs that once crashed them.

The targets are in tests/fuzz_targets.py; tools/fuzz.py runs the same ones under atheris for millions of inputs
(docs/testing.md). Here each gets a few hundred inputs, so all of them together stay within a few seconds.
"""
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzz_targets import TARGETS

CORPUS = Path(__file__).parent / "corpus"
# examples per target: the cheap decoders get more, the config loader (a file per input) fewer
EXAMPLES = {"config": 150, "config_bytes": 50, "uart": 150, "linkframe_keyed": 200, "slave_receiver": 200, "transport_reader": 200, "can_reader": 200}
# findings whose fix belongs to another change: target -> reason (an xfail until the fix lands)
KNOWN_OPEN: dict[str, str] = {}


def _fuzz_test(name):
    target = TARGETS[name]

    @settings(max_examples=EXAMPLES.get(name, 400), deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(st.binary(max_size=512))
    def test(data):
        target(data)

    test.__name__ = f"test_fuzz_{name}"
    test.__doc__ = target.__doc__
    if name in KNOWN_OPEN:
        test = pytest.mark.xfail(reason=KNOWN_OPEN[name], strict=False)(test)
    return test


for _name in TARGETS:
    globals()[f"test_fuzz_{_name}"] = _fuzz_test(_name)


def _corpus():
    for p in sorted(CORPUS.glob("*/*")):
        if p.is_file() and p.parent.name in TARGETS:
            known = KNOWN_OPEN.get(p.parent.name)
            yield pytest.param(p, marks=[pytest.mark.xfail(reason=known, strict=False)] if known else [],
                               id=f"{p.parent.name}/{p.name[:14]}")


@pytest.mark.parametrize("path", list(_corpus()))
def test_corpus_input_no_longer_crashes(path):
    """Every input that once crashed a target (kept by tools/fuzz.py) passes it now."""
    TARGETS[path.parent.name](path.read_bytes())


def test_corpus_folders_name_targets():
    """A corpus folder that names no target would be skipped silently."""
    assert {p.name for p in CORPUS.iterdir() if p.is_dir()} <= set(TARGETS)
