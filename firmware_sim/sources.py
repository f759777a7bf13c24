"""Strain sources: what the slave's ADC model measures, as a function of link time.

A source maps ``t_ns`` (integer link-time nanoseconds since run start) to a noise-free gauge strain in
microstrain; the slave ADC model adds noise, offset and quantisation. Sources are called once per sample
(300 Hz per slave, LegNet seed section 2), so ``strain_ue`` is plain Python with ``math`` and ``bisect``.

- ``ConstantStrain``, ``SineStrain``: test signals.
- ``CsvStrain``: a recorded column of microstrain, timed by a time column (s) or a fixed rate; linear
  interpolation; past the end it loops or holds.
- ``RobotLegStrain``: one leg of the virtual robot (``firmware_sim.robot.RobotSampler``).
- ``strain_source_from_spec``: build one of these from a config dict.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

NUM_LEGS = 6


@runtime_checkable
class StrainSource(Protocol):
    def strain_ue(self, t_ns: int) -> float:
        """Gauge strain (microstrain) at link time ``t_ns``."""
        ...


class LegStrainSampler(Protocol):
    """What ``RobotLegStrain`` needs from the robot (``RobotSampler`` satisfies it)."""

    def strain_ue(self, leg: int, t_ns: int) -> float: ...


@dataclass(frozen=True)
class ConstantStrain:
    value_ue: float

    def strain_ue(self, t_ns: int) -> float:
        return self.value_ue


@dataclass(frozen=True)
class SineStrain:
    """offset + amplitude sin(2 pi f t + phase), t = t_ns / 1e9."""

    amplitude_ue: float
    frequency_hz: float
    offset_ue: float = 0.0
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("amplitude_ue", "frequency_hz", "offset_ue", "phase_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"SineStrain.{name} must be finite, got {getattr(self, name)!r}")
        if self.frequency_hz < 0.0:
            raise ValueError(f"SineStrain.frequency_hz must be >= 0, got {self.frequency_hz!r}")

    def strain_ue(self, t_ns: int) -> float:
        # Reduce t modulo the period in integer ns first so long runs keep full phase precision.
        if self.frequency_hz == 0.0:
            return self.offset_ue + self.amplitude_ue * math.sin(self.phase_rad)
        cycles = (t_ns % 1_000_000_000) * 1e-9 * self.frequency_hz + (t_ns // 1_000_000_000) * self.frequency_hz
        return self.offset_ue + self.amplitude_ue * math.sin(2.0 * math.pi * (cycles % 1.0) + self.phase_rad)


class CsvStrain:
    """Piecewise-linear playback of recorded strain.

    The first sample plays at t = 0 (recorded times are shifted by their first value). Before t = 0 the
    first value holds. Past the last sample: with ``loop`` the record repeats with period span + one sample
    interval (the fixed-rate interval, or the record's mean interval), interpolating from the last value
    back to the first; without ``loop`` the last value holds.
    """

    __slots__ = ("_times_s", "_values", "_loop", "_period_s", "_rate_hz", "name")

    def __init__(self, times_s: Sequence[float], values_ue: Sequence[float], loop: bool = True,
                 name: str = "<array>") -> None:
        times = [float(t) for t in times_s]
        values = [float(v) for v in values_ue]
        if not values or len(times) != len(values):
            raise ValueError(f"{name}: need one or more samples and as many times as values")
        if not all(map(math.isfinite, times + values)):
            raise ValueError(f"{name}: times and values must be finite")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"{name}: times must be strictly increasing")
        t0 = times[0]
        self._times_s = [t - t0 for t in times]
        self._values = values
        self._loop = loop
        span = self._times_s[-1]
        self._period_s = span + (span / (len(times) - 1) if len(times) > 1 else 1.0)
        self._rate_hz = None
        self.name = name

    @classmethod
    def from_rate(cls, values_ue: Sequence[float], rate_hz: float, loop: bool = True,
                  name: str = "<array>") -> CsvStrain:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"{name}: rate_hz must be positive, got {rate_hz!r}")
        source = cls([i / rate_hz for i in range(len(values_ue))], values_ue, loop=loop, name=name)
        source._rate_hz = float(rate_hz)  # direct indexing instead of bisect
        source._period_s = len(values_ue) / rate_hz
        return source

    @classmethod
    def from_file(cls, path: str | Path, column: str, time_column: str | None = None,
                  rate_hz: float | None = None, loop: bool = True) -> CsvStrain:
        """Read ``column`` (microstrain) of a CSV with a header row, timed by ``time_column`` (seconds) or
        ``rate_hz``, exactly one of them. Blank lines are skipped. Malformed input raises ValueError
        naming the file, the line and the column."""
        if (time_column is None) == (rate_hz is None):
            raise ValueError(f"{path}: give exactly one of time_column and rate_hz")
        import csv  # (only a CSV source reads one)

        name = str(path)
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next((row for row in reader if row), None)
            if header is None:
                raise ValueError(f"{name}: empty file, expected a header row")
            header = [h.strip() for h in header]
            wanted = [column] if time_column is None else [time_column, column]
            index = {}
            for col in wanted:
                if col not in header:
                    raise ValueError(f"{name}:{reader.line_num}: no column {col!r} in header {header}")
                index[col] = header.index(col)
            times, values = [], []
            for row in reader:
                if not row or all(not cell.strip() for cell in row):
                    continue
                parsed = {}
                for col in wanted:
                    i = index[col]
                    cell = row[i].strip() if i < len(row) else ""
                    try:
                        parsed[col] = float(cell)
                    except ValueError:
                        parsed[col] = math.nan
                    if not math.isfinite(parsed[col]):
                        raise ValueError(f"{name}:{reader.line_num}: column {col!r}: {cell!r} is not a finite number")
                if time_column is not None:
                    t = parsed[time_column]
                    if times and t <= times[-1]:
                        raise ValueError(f"{name}:{reader.line_num}: column {time_column!r}: time {t!r} does not "
                                         f"increase (previous {times[-1]!r})")
                    times.append(t)
                values.append(parsed[column])
        if not values:
            raise ValueError(f"{name}: no data rows after the header")
        if time_column is None:
            return cls.from_rate(values, rate_hz, loop=loop, name=name)
        return cls(times, values, loop=loop, name=name)

    @property
    def duration_s(self) -> float:
        """One pass of the record, including the loop's closing interval."""
        return self._period_s

    def strain_ue(self, t_ns: int) -> float:
        values = self._values
        n = len(values)
        t = t_ns * 1e-9
        if t <= 0.0 and not self._loop:
            return values[0]
        if self._loop:
            t %= self._period_s
        elif t >= self._times_s[-1]:
            return values[-1]
        if self._rate_hz is not None:
            u = t * self._rate_hz
            i = min(int(u), n - 1)
            f = u - i
        else:
            i = bisect.bisect_right(self._times_s, t) - 1
            t_next = self._times_s[i + 1] if i + 1 < n else self._period_s
            f = (t - self._times_s[i]) / (t_next - self._times_s[i])
        a = values[i]
        b = values[i + 1] if i + 1 < n else values[0]  # only reached while looping
        return a + (b - a) * f


class RobotLegStrain:
    """The virtual robot's strain for one leg."""

    __slots__ = ("_sampler", "leg")

    def __init__(self, sampler: LegStrainSampler, leg: int) -> None:
        if not (isinstance(leg, int) and 0 <= leg < NUM_LEGS):
            raise ValueError(f"leg must be an integer 0..{NUM_LEGS - 1}, got {leg!r}")
        self._sampler = sampler
        self.leg = leg

    def strain_ue(self, t_ns: int) -> float:
        return self._sampler.strain_ue(self.leg, t_ns)


# kind -> (required keys, optional keys)
_SPEC_KEYS = {
    "constant": ({"value_ue"}, set()),
    "sine": ({"amplitude_ue", "frequency_hz"}, {"offset_ue", "phase_rad"}),
    "csv": ({"path", "column"}, {"time_column", "rate_hz", "loop"}),
    "robot": (set(), {"leg"}),
}


def _number(spec: dict, key: str) -> float:
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"strain source spec: {key!r} must be a finite number, got {value!r}")
    return float(value)


def strain_source_from_spec(spec: dict, robot_sampler: LegStrainSampler | None = None, *,
                            leg: int | None = None, base_dir: str | Path | None = None) -> StrainSource:
    """Build a source from a config dict, e.g. {"kind": "sine", "amplitude_ue": 400, "frequency_hz": 2},
    {"kind": "constant", "value_ue": 100}, {"kind": "csv", "path": "walk.csv", "column": "leg0",
    "rate_hz": 300}, {"kind": "robot"}. A robot source takes its leg from spec["leg"] or else ``leg`` (the
    slave's own leg). Relative CSV paths are resolved against ``base_dir``. Raises ValueError naming the
    bad key."""
    if not isinstance(spec, dict):
        raise ValueError(f"strain source spec must be a dict, got {type(spec).__name__}")
    kind = spec.get("kind")
    if kind not in _SPEC_KEYS:
        raise ValueError(f"strain source spec: 'kind' must be one of {sorted(_SPEC_KEYS)}, got {kind!r}")
    required, optional = _SPEC_KEYS[kind]
    for key in spec:
        if key != "kind" and key not in required | optional:
            raise ValueError(f"strain source spec: unknown key {key!r} for kind {kind!r}; "
                             f"allowed {sorted(required | optional)}")
    for key in sorted(required):
        if key not in spec:
            raise ValueError(f"strain source spec: missing key {key!r} for kind {kind!r}")
    if kind == "constant":
        return ConstantStrain(_number(spec, "value_ue"))
    if kind == "sine":
        opt = {k: _number(spec, k) for k in ("offset_ue", "phase_rad") if k in spec}
        frequency = _number(spec, "frequency_hz")
        if frequency < 0.0:
            raise ValueError(f"strain source spec: 'frequency_hz' must be >= 0, got {frequency!r}")
        return SineStrain(_number(spec, "amplitude_ue"), frequency, **opt)
    if kind == "csv":
        for key in ("path", "column", "time_column"):
            if key in spec and not isinstance(spec[key], str):
                raise ValueError(f"strain source spec: {key!r} must be a string, got {spec[key]!r}")
        if "loop" in spec and not isinstance(spec["loop"], bool):
            raise ValueError(f"strain source spec: 'loop' must be true or false, got {spec['loop']!r}")
        if ("time_column" in spec) == ("rate_hz" in spec):
            raise ValueError("strain source spec: give exactly one of 'time_column' and 'rate_hz' for kind 'csv'")
        path = Path(spec["path"])
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        rate = _number(spec, "rate_hz") if "rate_hz" in spec else None
        if rate is not None and rate <= 0.0:
            raise ValueError(f"strain source spec: 'rate_hz' must be positive, got {rate!r}")
        return CsvStrain.from_file(path, spec["column"], time_column=spec.get("time_column"), rate_hz=rate,
                                   loop=spec.get("loop", True))
    # kind == "robot"
    if robot_sampler is None:
        raise ValueError("strain source spec: kind 'robot' needs a robot sampler")
    chosen = spec.get("leg", leg)
    if isinstance(chosen, bool) or not isinstance(chosen, int) or not 0 <= chosen < NUM_LEGS:
        raise ValueError(f"strain source spec: 'leg' must be an integer 0..{NUM_LEGS - 1}, got {chosen!r}")
    return RobotLegStrain(robot_sampler, chosen)
