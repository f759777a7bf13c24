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
