"""The default calibration's cache (legnet/analysis/calibration_cache.py): what is read back is what would be built."""
import dataclasses

import pytest

import legnet.analysis.estimation as estimation
from host.calibration import calibration_to_dict, load_calibration
from legnet.analysis.calibration_cache import cached_virtual_calibration, calibration_key
from legnet.config import from_dict


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGNET_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_read_back_equals_the_built_calibration_and_skips_the_build(cache, monkeypatch):
    cfg = from_dict({"run": {"clock": "virtual", "seed": 3}})
    built = calibration_to_dict(cached_virtual_calibration(cfg, seed=3))  # a cold cache: virtual_calibration's own
    [stored] = cache.glob("calibration-*.json")

    def no_build(*a, **k):
        raise AssertionError("rebuilt although cached")

    with monkeypatch.context() as m:
        m.setattr(estimation, "virtual_calibration", no_build)
        assert calibration_to_dict(cached_virtual_calibration(cfg, seed=3)) == built  # read back, exactly
    # a damaged file is rebuilt and replaced, not trusted
    stored.write_text('{"format": "legnet-calibration", "version": 1, "legs": [')
    assert calibration_to_dict(cached_virtual_calibration(cfg, seed=3)) == built
    assert calibration_to_dict(load_calibration(stored)) == built


def test_key_follows_what_the_calibration_depends_on():
    base = from_dict({"run": {"clock": "virtual"}})
    k = calibration_key(base, 0)
    assert calibration_key(from_dict({"run": {"clock": "realtime", "duration_s": 60.0, "queue_length": 8}}), 0) == k
    assert calibration_key(base, 1) != k
    assert calibration_key(from_dict({"link": {"ber": 1e-4}}), 0) != k
    assert calibration_key(from_dict({"adc": {"noise_ue_rms": 4.0}}), 0) != k
    assert calibration_key(from_dict({"robot": {"forward_speed_mps": 0.3}}), 0) != k
    assert calibration_key(dataclasses.replace(base, slaves=base.slaves[:5] + (dataclasses.replace(base.slaves[5], clock_ppm=10.0),)), 0) != k


def test_disabled_cache_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGNET_CACHE_DIR", "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    builds = []
    monkeypatch.setattr(estimation, "virtual_calibration", lambda cfg, seed: builds.append(seed) or ("cal", {}))
    assert cached_virtual_calibration(from_dict({"run": {"clock": "virtual"}}), seed=0) == "cal"
    assert cached_virtual_calibration(from_dict({"run": {"clock": "virtual"}}), seed=0) == "cal"
    assert builds == [0, 0] and list(tmp_path.iterdir()) == []  # built every time, stored nowhere


def test_robot_sampler_tables_are_solved_once_then_read_back_exactly(cache, monkeypatch):
    """legnet/cache.py: the sampler's strain tables (~0.1 s of Newton solves at every start) come back bit for bit; a
    damaged, foreign or misshapen file is solved again and replaced, never trusted; no cache, no file."""
    import numpy as np

    from firmware_sim.robot import VirtualRobot
    from legnet.cache import cached_robot_sampler

    robot = VirtualRobot(from_dict({}).robot)
    solved = robot.sampler()
    first = cached_robot_sampler(robot)
    [stored] = cache.glob("sampler-*.npy")
    assert np.array_equal(first.tables, solved.tables)

    def no_solve(*a, **k):
        raise AssertionError("solved again although cached")

    with monkeypatch.context() as m:
        m.setattr(VirtualRobot, "_signed_compression_m", no_solve)
        again = cached_robot_sampler(robot)
    t = np.arange(0, 2 * 10**9, 777_777, dtype=np.int64)
    for leg in range(6):
        assert again.strain_many(leg, t).tolist() == solved.strain_many(leg, t).tolist()
    assert again.tables.tobytes() == solved.tables.tobytes()
    for damage in (b"\x93NUMPY garbage", None, np.zeros((6, 5))):
        if damage is None:
            stored.write_bytes(stored.read_bytes()[:200])  # truncated
        elif isinstance(damage, bytes):
            stored.write_bytes(damage)
        else:
            np.save(stored, damage)  # a valid .npy of the wrong shape
        assert cached_robot_sampler(robot).tables.tobytes() == solved.tables.tobytes()
        assert np.load(stored).tobytes() == solved.tables.tobytes()  # replaced by the good tables
    other = VirtualRobot(from_dict({"robot": {"bob_amplitude_m": 0.002}}).robot)
    cached_robot_sampler(other)
    assert len(list(cache.glob("sampler-*.npy"))) == 2  # another robot, another key
    monkeypatch.setenv("LEGNET_CACHE_DIR", "off")
    cached_robot_sampler(robot)
    assert len(list(cache.glob("sampler-*.npy"))) == 2


def test_the_cache_keeps_only_the_newest_files_of_each_kind(cache):
    import os

    from legnet.cache import KEEP_FILES, store_in_cache

    for i in range(KEEP_FILES + 5):
        store_in_cache(cache, cache / f"sampler-{i:03d}.npy", lambda f: f.write(b"x"))
        os.utime(cache / f"sampler-{i:03d}.npy", (1e9 + i, 1e9 + i))
    (cache / "calibration-keep.json").write_text("{}")
    kept = sorted(p.name for p in cache.glob("sampler-*.npy"))
    assert len(kept) == KEEP_FILES and kept[-1] == f"sampler-{KEEP_FILES + 4:03d}.npy" and "sampler-000.npy" not in kept
    assert (cache / "calibration-keep.json").exists()


def test_the_sources_digest_is_read_back_only_while_no_source_file_changed(cache, tmp_path, monkeypatch):
    import os

    import legnet.cache as lc

    root = tmp_path / "tree"
    for pkg in lc._PACKAGES:
        (root / pkg / "sub").mkdir(parents=True)
        (root / pkg / "a.py").write_text(f"A = '{pkg}'\n")
        (root / pkg / "sub" / "b.py").write_text("B = 1\n")
    monkeypatch.setattr(lc, "_ROOT", root)
    first = lc._sources_digest_stored(lc._source_files())
    assert first == lc._sources_digest_uncached()
    assert [p.read_text() for p in cache.glob("sources-*.txt")] == [first]
    # read back: the stored text is what is returned (a wrong one planted under the same key is believed)
    (stored,) = cache.glob("sources-*.txt")
    stored.write_text("f" * 64)
    assert lc._sources_digest_stored(lc._source_files()) == "f" * 64
    stored.write_text("not a digest")  # not ours: computed again and replaced
    assert lc._sources_digest_stored(lc._source_files()) == first and stored.read_text() == first
    # an edit of the same size: its new modification time makes a new key, and the digest of the new text
    edited = root / "host" / "sub" / "b.py"
    st = edited.stat()
    edited.write_text("B = 2\n")
    os.utime(edited, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    second = lc._sources_digest_stored(lc._source_files())
    assert second != first and second == lc._sources_digest_uncached()
    assert sorted(p.read_text() for p in cache.glob("sources-*.txt")) == sorted([first, second])
    monkeypatch.setenv("LEGNET_CACHE_DIR", "off")  # no cache: computed, nothing written
    (root / "legnet" / "c.py").write_text("C = 3\n")
    assert lc._sources_digest_stored(lc._source_files()) == lc._sources_digest_uncached()
    assert len(list(cache.glob("sources-*.txt"))) == 2
