"""Mutation fuzzers over whole user files (tests/mutation.py): a complete TOML configuration and whole recordings. A
fixed number of seeded mutants each, so the time is bounded; the assertion is 0 tracebacks (every mutant is accepted or
refused with the reader's own one-line error)."""
import subprocess
import sys

import pytest

import mutation

LEGNET = [sys.executable, "-m", "legnet"]


def _first(crashes):
    if not crashes:
        return ""
    mutant, exc = crashes[0]
    return f"{len(crashes)} tracebacks; first {type(exc).__name__}: {exc} on {mutant[:400]!r}"


def test_the_full_config_seed_loads(tmp_path):
    from legnet.config import Config, load

    (tmp_path / "full.toml").write_text(mutation.full_config_toml())
    assert load(tmp_path / "full.toml") == Config()


def test_config_mutants_never_raise_anything_but_one_config_error(tmp_path):
    """3000 mutants of a config holding every key: huge integers (400 digits, beyond 64 bits), inf, nan, wrong types,
    flipped and cut bytes. Before: 113 of them ended in an OverflowError traceback."""
    loaded, crashes = mutation.fuzz_config(tmp_path / "m.toml", 3000, seed=1)
    assert not crashes, _first(crashes)
    assert loaded > 0  # some mutants are still valid configurations: the fuzzer does not only make garbage


@pytest.mark.parametrize("line, expect", [
    ("[robot]\nbody_mass_kg = " + "9" * 400, "robot.body_mass_kg = 999999... (400 digits): too large for any key"),
    ("[robot]\nbody_mass_kg = inf", "robot.body_mass_kg = inf: must be finite"),
    ("[robot]\nbody_mass_kg = nan", "robot.body_mass_kg = nan: must be finite"),
    ("[run]\nseed = " + str(2**64), "run.seed = 184467... (20 digits): too large"),
    ("[slaves]\nsource = {kind = \"sine\", amplitude_ue = " + "9" * 400 + "}", "slaves.source.amplitude_ue = 999999..."),
    ("[physics]\nbody_size_m = [1e400, 0.2, 0.1]", "physics.body_size_m[0] = inf: must be finite"),
])
def test_a_number_no_key_can_use_is_one_line(tmp_path, line, expect):
    """Before: `body_mass_kg = 999...9` (400 digits) ended in an OverflowError traceback."""
    p = tmp_path / "c.toml"
    p.write_text(line + "\n")
    out = subprocess.run(LEGNET + ["run", "--config", str(p), "--duration", "0.1", "--clock", "virtual", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "Traceback" not in out.stderr, out.stderr
    assert out.stderr.startswith("legnet: configuration error: ") and expect in out.stderr, out.stderr
