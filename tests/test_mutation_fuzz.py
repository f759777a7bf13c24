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
    assert out.stderr.startswith("legnet: ") and expect in out.stderr and out.stderr.count("\n") == 1, out.stderr


# what a default `legnet run --record` writes (docs/recording.md)
SEED_CHANNELS = ("/legnet/frames", "/legnet/cycles", "/legnet/truth/state", "/legnet/link", "/legnet/estimate/pose",
                 "/legnet/estimate/legs", "/legnet/scene", "/tf", "/legnet/pose")


@pytest.fixture(scope="module")
def seed_recording(tmp_path_factory):
    """0.2 s of `legnet run --record` (every channel: frames, cycles, estimates, truth, views, calibration): the
    smallest recording that still holds a message on every channel, since reading a mutant takes time in proportion
    to its size (0.5 s took 2.5 times as long, with nothing more to mutate)."""
    from legnet.records.recording import read_recording

    path = tmp_path_factory.mktemp("seed") / "seed.mcap"
    out = subprocess.run(LEGNET + ["run", "--clock", "virtual", "--duration", "0.2", "--record", str(path), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    counts = read_recording(path).counts
    assert all(counts.get(topic) for topic in SEED_CHANNELS), counts
    return path


def test_recording_mutants_read_back_as_recorded_or_report_damage(seed_recording, tmp_path):
    """800 mutants through read_recording: a Recording or ValueError (not MCAP), and its configuration is the
    recorded one or RecordingDamage, never another one in silence."""
    problems = mutation.fuzz_read(seed_recording, tmp_path, 800, seed=3)
    assert not problems, _first(problems)


def test_recording_mutants_through_every_reading_verb_give_no_traceback(seed_recording, tmp_path):
    """100 mutants through inspect, timing, replay, export and evaluate --recording (in this process). Before: 55
    problems in 100 mutants (JSONDecodeError tracebacks from the metadata, 900 Hz reported for 300)."""
    statuses, problems = mutation.fuzz_recording(seed_recording, tmp_path, 100, seed=2)
    assert not problems, _first(problems)
    assert statuses.get(("inspect", 3), 0) > 90  # the mutants are damaged, and inspect says so


def test_a_changed_digit_in_the_metadata_is_reported_not_read(seed_recording, tmp_path):
    """300 Hz changed to 900 Hz in the metadata record: inspect says damaged (status 3) and shows no configuration;
    timing and replay stop with one line (status 2). Before: `complete`, 900 Hz."""
    import json

    data = bytearray(seed_recording.read_bytes())
    at = data.find(b'"cycle_hz": 300')
    assert at > 0
    data[at + 12] = ord("9")
    bad = tmp_path / "900.mcap"
    bad.write_bytes(bytes(data))
    rc, err, exc = mutation.run_verb(["inspect", str(bad)])
    assert exc is None and rc == 3
    out = subprocess.run(LEGNET + ["inspect", str(bad), "--json"], capture_output=True, text=True, timeout=60)
    info = json.loads(out.stdout)
    assert out.returncode == 3 and info["integrity"] == "damaged" and info["config"] is None
    assert "sha256 does not match" in info["metadata_error"] and info["data_crc"] == "mismatch"
    for verb in (["timing"], ["replay", "--fast"]):
        out = subprocess.run(LEGNET + verb + [str(bad)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
        assert "metadata record 'legnet' is damaged: its sha256 does not match" in out.stderr


def test_the_data_section_crc_is_written_and_the_mcap_library_checks_it(seed_recording, tmp_path):
    """Before: DataEnd's data_section_crc was 0 ("not computed")."""
    import zlib

    from mcap.records import DataEnd
    from mcap.stream_reader import CRCValidationError, StreamReader

    from legnet.records.recording import read_recording

    data = seed_recording.read_bytes()
    ends = [r for r in StreamReader(__import__("io").BytesIO(data), validate_crcs=True).records if isinstance(r, DataEnd)]
    assert len(ends) == 1 and ends[0].data_section_crc != 0
    rec = read_recording(seed_recording)
    assert rec.data_crc == "ok" and rec.complete and rec.sealed
    assert ends[0].data_section_crc == zlib.crc32(data[:data.find(b"\x0f" + (4).to_bytes(8, "little") +
                                                                  ends[0].data_section_crc.to_bytes(4, "little"))])
    # a byte changed in the header's library string (no chunk holds it, no seal covers it): the data CRC catches it
    damaged = bytearray(data)
    at = damaged.find(b"metadata sha256")
    damaged[at] ^= 0x20
    with pytest.raises(CRCValidationError):
        list(StreamReader(__import__("io").BytesIO(bytes(damaged)), validate_crcs=True).records)
    (tmp_path / "h.mcap").write_bytes(bytes(damaged))
    rec = read_recording(tmp_path / "h.mcap")
    assert rec.data_crc == "mismatch" and rec.integrity == "damaged"
