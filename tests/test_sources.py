"""Strain sources: signal values, CSV playback and its errors, the robot adapter and the spec factory."""

import math

import pytest

from firmware_sim.robot import RobotParams, VirtualRobot
from firmware_sim.sources import (
    ConstantStrain,
    CsvStrain,
    RobotLegStrain,
    SineStrain,
    StrainSource,
    strain_source_from_spec,
)

MS = 1_000_000  # ns per ms


def test_constant():
    assert ConstantStrain(100.0).strain_ue(987_654_321) == 100.0


def test_sine_values_including_a_long_run():
    s = SineStrain(400.0, 2.0, offset_ue=100.0)
    assert s.strain_ue(0) == pytest.approx(100.0)
    assert s.strain_ue(125 * MS) == pytest.approx(500.0)  # quarter period of 2 Hz
    assert s.strain_ue(375 * MS) == pytest.approx(-300.0)
    assert s.strain_ue(3_600_000 * MS + 125 * MS) == pytest.approx(500.0, abs=1e-9)  # one hour later
    shifted = SineStrain(1.0, 1.0, phase_rad=math.pi / 2)
    assert shifted.strain_ue(0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="frequency_hz"):
        SineStrain(1.0, -1.0)


def write(tmp_path, text, name="strain.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_csv_with_time_column_interpolates_loops_and_holds(tmp_path):
    # Times start at 5 s: the first sample plays at link time 0.
    path = write(tmp_path, "time, leg0\n5.0,0\n5.1,100\n\n5.3,300\n")
    looped = CsvStrain.from_file(path, "leg0", time_column="time")
    assert looped.strain_ue(50 * MS) == pytest.approx(50.0)
    assert looped.strain_ue(200 * MS) == pytest.approx(200.0)
    assert looped.duration_s == pytest.approx(0.45)  # span 0.3 s + the mean interval 0.15 s
    assert looped.strain_ue(375 * MS) == pytest.approx(150.0)  # halfway from the last value back to the first
    assert looped.strain_ue(500 * MS) == pytest.approx(50.0)  # second pass
    held = CsvStrain.from_file(path, "leg0", time_column="time", loop=False)
    assert held.strain_ue(1000 * MS) == 300.0 and held.strain_ue(-5 * MS) == 0.0


def test_csv_with_fixed_rate(tmp_path):
    path = write(tmp_path, "leg0,leg1\n0,7\n10,7\n20,7\n")
    looped = CsvStrain.from_file(path, "leg0", rate_hz=100.0)
    assert looped.strain_ue(5 * MS) == pytest.approx(5.0)
    assert looped.strain_ue(25 * MS) == pytest.approx(10.0)  # 20 -> 0 over the closing 10 ms
    assert looped.strain_ue(35 * MS) == pytest.approx(5.0)
    held = CsvStrain.from_file(path, "leg0", rate_hz=100.0, loop=False)
    assert held.strain_ue(25 * MS) == 20.0


@pytest.mark.parametrize("text, kwargs, where", [
    ("time,leg0\n0,1\n", {"column": "leg9", "time_column": "time"}, [":1:", "'leg9'"]),
    ("time,leg0\n0,1\n0.1,abc\n", {"column": "leg0", "time_column": "time"}, [":3:", "'leg0'", "'abc'"]),
    ("time,leg0\n0,1\n0.1,2\n0.1,3\n", {"column": "leg0", "time_column": "time"}, [":4:", "'time'"]),
    ("time,leg0\n0,1\n0.1\n", {"column": "leg0", "time_column": "time"}, [":3:", "'leg0'"]),  # short row
    ("leg0\n1\nnan\n", {"column": "leg0", "rate_hz": 300.0}, [":3:", "'leg0'"]),
    ("", {"column": "leg0", "rate_hz": 300.0}, ["empty"]),
    ("leg0\n", {"column": "leg0", "rate_hz": 300.0}, ["no data"]),
    ("leg0\n1\n", {"column": "leg0"}, ["exactly one"]),
])
def test_malformed_csv_names_file_line_and_column(tmp_path, text, kwargs, where):
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        CsvStrain.from_file(path, **kwargs)
    message = str(info.value)
    assert str(path) in message
    for fragment in where:
        assert fragment in message


def test_robot_leg_strain_is_the_sampler_value():
    sampler = VirtualRobot(RobotParams()).sampler()
    source = RobotLegStrain(sampler, 4)
    assert isinstance(source, StrainSource)
    for t in (0, 77 * MS, 1234 * MS):
        assert source.strain_ue(t) == sampler.strain_ue(4, t)
    with pytest.raises(ValueError, match="leg"):
        RobotLegStrain(sampler, 6)


def test_spec_factory_builds_each_kind(tmp_path):
    sampler = VirtualRobot(RobotParams()).sampler()
    sine = strain_source_from_spec({"kind": "sine", "amplitude_ue": 400, "frequency_hz": 2})
    assert sine.strain_ue(125 * MS) == pytest.approx(400.0)
    assert strain_source_from_spec({"kind": "constant", "value_ue": 100}).strain_ue(0) == 100.0
    write(tmp_path, "leg0\n0\n10\n", name="rec.csv")
    csv_source = strain_source_from_spec({"kind": "csv", "path": "rec.csv", "column": "leg0", "rate_hz": 100},
                                         base_dir=tmp_path)
    assert csv_source.strain_ue(5 * MS) == pytest.approx(5.0)
    own_leg = strain_source_from_spec({"kind": "robot"}, sampler, leg=2)
    named_leg = strain_source_from_spec({"kind": "robot", "leg": 3}, sampler, leg=2)
    assert (own_leg.leg, named_leg.leg) == (2, 3)
    for source in (sine, csv_source, own_leg):
        assert isinstance(source, StrainSource)


@pytest.mark.parametrize("spec, key", [
    ({"kind": "sine", "amplitude_ue": 400, "frequency_hz": 2, "freq": 3}, "'freq'"),
    ({"kind": "sine", "amplitude_ue": 400}, "'frequency_hz'"),
    ({"kind": "sine", "amplitude_ue": "big", "frequency_hz": 2}, "'amplitude_ue'"),
    ({"kind": "triangle"}, "'kind'"),
    ({"value_ue": 1}, "'kind'"),
    ({"kind": "csv", "path": "x.csv", "column": "a"}, "'time_column'"),
    ({"kind": "csv", "path": "x.csv", "column": "a", "rate_hz": 300, "loop": "yes"}, "'loop'"),
    ({"kind": "robot", "leg": 7}, "'leg'"),
    ({"kind": "robot"}, "'leg'"),  # no leg in the spec and none given
])
def test_spec_factory_names_the_bad_key(spec, key):
    sampler = VirtualRobot(RobotParams()).sampler()
    with pytest.raises(ValueError, match=key):
        strain_source_from_spec(spec, sampler)


def test_robot_spec_needs_a_sampler():
    with pytest.raises(ValueError, match="sampler"):
        strain_source_from_spec({"kind": "robot", "leg": 0})
