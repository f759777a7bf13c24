"""Configuration: documented defaults, and every bad value rejected before anything starts, naming the key."""
import pytest

from legnet.config import ConfigError, Config, from_dict, load


def test_defaults_are_the_papers():
    cfg = Config()
    p = cfg.protocol
    assert (p.baud, p.cycle_hz, p.n_slaves, p.sample_bits) == (50_000, 300.0, 6, 6)
    assert len(cfg.slaves) == 6 and cfg.run.clock == "realtime" and cfg.link.ber == 0.0


@pytest.mark.parametrize(
    "data,key",
    [
        ({"link": {"ber": 2}}, "link.ber"),
        ({"link": {"ber": "high"}}, "link.ber"),
        ({"protocol": {"baud": 10}}, "protocol.baud"),
        ({"protocol": {"n_slaves": 99}}, "protocol.n_slaves"),
        ({"protocol": {"sample_bits": 6.5}}, "protocol.sample_bits"),
        ({"run": {"clock": "fast"}}, "run.clock"),
        ({"run": {"seed": -1}}, "run.seed"),
        ({"link": {"bogus": 1}}, "link.bogus"),
        ({"nonsense": {}}, "nonsense"),
        ({"robot": {"duty_factor": 2.0}}, "duty_factor"),
        ({"slaves": {"clock_ppm": 1e9}}, "slaves.clock_ppm"),
        ({"slaves": {"unit": {"7": {}}}}, "slaves.unit.7"),
        ({"slaves": {"unit": {"2": {"calibrated": "yes"}}}}, "slaves.unit.2.calibrated"),
        ({"slaves": {"source": {"kind": "magic"}}}, "slaves.source.kind"),
        ({"adc": {"noise_ue_rms": -1}}, "adc.noise_ue_rms"),
        ({"run": {"rt_priority": 100}}, "run.rt_priority"),
        ({"run": {"rt_priority": -1}}, "run.rt_priority"),
        ({"run": {"rt_priority": 1.5}}, "run.rt_priority"),
        ({"run": {"rt_priority": "high"}}, "run.rt_priority"),
    ],
)
def test_bad_values_name_the_key(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        from_dict(data)


def test_range_is_in_the_message():
    with pytest.raises(ConfigError, match=r"1\.\.15"):
        from_dict({"protocol": {"n_slaves": 0}})


def test_toml_file_and_overrides(tmp_path):
    f = tmp_path / "bench.toml"
    f.write_text(
        """
[protocol]
cycle_hz = 200
[link]
ber = 1e-4
[slaves]
clock_ppm = 100.0
[slaves.unit.3]
clock_ppm = -2000
source = { kind = "sine", amplitude_ue = 300, frequency_hz = 2, offset_ue = 400 }
[run]
seed = 9
"""
    )
    cfg = load(f, {"run": {"clock": "virtual"}})
    assert cfg.protocol.cycle_hz == 200.0 and cfg.link.ber == 1e-4 and cfg.run.seed == 9 and cfg.run.clock == "virtual"
    assert cfg.slaves[0].clock_ppm == 100.0 and cfg.slaves[3].clock_ppm == -2000.0
    assert cfg.slaves[3].source["kind"] == "sine"


def test_unreadable_files_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[protocol\nbaud = ")
    with pytest.raises(ConfigError, match="bad.toml"):
        load(bad)
