"""Mutation fuzzers over whole files a user hands to legnet: a complete TOML configuration and a complete recording.

Each starts from a valid file, applies a few random mutations (seeded: every run makes the same mutants) and feeds the
mutant to the reader; the reader must either accept it or fail with its own one-line error. Any other exception is a
traceback a user would see: the fuzzers return those (with the mutant) so a test can show the first one.
tests/test_mutation_fuzz.py runs them within a fixed number of mutants (bounded time).
"""
from __future__ import annotations

import math
import random
import re

# hostile values for a TOML value position: huge integers (beyond a float, beyond 64 bits), non-finite and extreme floats,
# every TOML type in the wrong place
HOSTILE_VALUES = (
    "9" * 400, "-" + "9" * 400, str(2**63), str(-(2**63) - 1), str(2**64), "1e400", "-1e400", "1e308", "-1e308", "5e-324",
    "inf", "-inf", "+inf", "nan", "-nan", "0", "-0", "0.0", "-1", "1", "7", "65535", "4096", "1e20", "-1e20", "0x7fffffffffffffff",
    "true", "false", '"x"', '""', '"nan"', "[]", "[1e400]", "[" + "9" * 400 + "]", "[nan, nan, nan]", "{}",
    '{kind = "sine", amplitude_ue = ' + "9" * 400 + "}", '{kind = "sine", frequency_hz = nan}',
    '{kind = "constant", value_ue = inf}', '{kind = "csv", path = "/"}', "1979-05-27", "12:00:00",
)


def toml_value(v) -> str:
    """One value as TOML (the subset a Config dict holds)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"no TOML for {v!r}")


def full_config_toml() -> str:
    """Every key of the default configuration, as a TOML file (the seed of the config mutants)."""
    from legnet.config import Config

    data = Config().to_dict()
    lines = []
    slaves = data.pop("slaves")
    for section, table in data.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in table.items() if v is not None]
        lines.append("")
    lines.append("[slaves]")
    lines += [f"{k} = {toml_value(v)}" for k, v in slaves[0].items()]
    for i, unit in enumerate(slaves[1:3], start=1):
        lines.append(f"[slaves.unit.{i}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in unit.items()]
    return "\n".join(lines) + "\n"


# the mutations of a file's bytes both mutators make, in place (``data`` a bytearray, not empty but for _insert_random)
def _cut_span(data: bytearray, rng: random.Random, most: int) -> None:
    i = rng.randrange(len(data))
    del data[i:i + rng.randint(1, most)]


def _repeat_span(data: bytearray, rng: random.Random, most: int) -> None:
    i = rng.randrange(len(data))
    data[i:i] = data[i:i + rng.randint(1, most)]


def _insert_random(data: bytearray, rng: random.Random, most: int) -> None:
    i = rng.randrange(len(data) + 1)
    data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, most)))


def _cut_short(data: bytearray, rng: random.Random) -> None:
    del data[rng.randrange(len(data)):]


_VALUE_RE = re.compile(rb"(?m)^([A-Za-z_][A-Za-z0-9_]*\s*=\s*)(.*)$")


def mutate_toml(text: bytes, rng: random.Random) -> bytes:
    """One to four mutations: a value replaced by a hostile one (most often), a byte flipped, a span deleted or
    duplicated, random bytes inserted, two lines swapped, the file cut short."""
    data = bytearray(text)
    for _ in range(rng.randint(1, 4)):
        op = rng.random()
        if op < 0.55:
            spans = [m for m in _VALUE_RE.finditer(bytes(data))]
            if spans:
                m = rng.choice(spans)
                new = rng.choice(HOSTILE_VALUES)
                if rng.random() < 0.2:  # an integer of any length
                    new = str(rng.choice((-1, 1)) * rng.randrange(10 ** rng.randint(1, 500)))
                data[m.start(2):m.end(2)] = new.encode()
        elif op < 0.65 and data:
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        elif op < 0.75 and data:
            _cut_span(data, rng, 40)
        elif op < 0.82 and data:
            _repeat_span(data, rng, 80)
        elif op < 0.9:
            _insert_random(data, rng, 8)
        elif op < 0.96:
            lines = bytes(data).split(b"\n")
            a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[a], lines[b] = lines[b], lines[a]
            data = bytearray(b"\n".join(lines))
        elif data:
            _cut_short(data, rng)
    return bytes(data)


def fuzz_config(path, n: int, seed: int = 0) -> tuple[int, list[tuple[bytes, BaseException]]]:
    """n mutants of the full config, each written to ``path`` and loaded. Returns (how many loaded as a Config, the
    mutants that raised anything but a one-line ConfigError)."""
    from legnet.config import ConfigError, load

    rng = random.Random(seed)
    seed_text = full_config_toml().encode()
    load_ok, crashes = 0, []
    for _ in range(n):
        mutant = mutate_toml(seed_text, rng)
        with open(path, "wb") as f:
            f.write(mutant)
        try:
            load(path)
            load_ok += 1
        except ConfigError as exc:
            if not str(exc) or "\n" in str(exc).strip():
                crashes.append((mutant, AssertionError(f"not one line: {exc!r}")))
        except Exception as exc:  # noqa: BLE001 - the point: anything else is a traceback
            crashes.append((mutant, exc))
    return load_ok, crashes


# ---------------------------------------------------------------- whole recordings (docs/recording.md)

RECORDING_VERBS = (
    ("inspect", "--json"),
    ("timing", "--json"),
    ("replay", "--fast", "--json"),
    ("export", "--to", "csv", "--channels", "cycles", "frames", "pose", "--out", "{out}", "--json"),
    ("evaluate", "--recording"),
)


def mutate_bytes(data: bytes, rng: random.Random, hot: tuple[int, int] | None = None) -> bytes:
    """One to four mutations of a binary file: a byte changed (often a digit to another digit, or inside ``hot``, the
    metadata's span), a span cut or repeated, random bytes inserted, the file cut short."""
    out = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.random()
        if not out:
            break
        if op < 0.5:
            lo, hi = hot if hot is not None and rng.random() < 0.6 else (0, len(out))
            i = rng.randrange(lo, min(hi, len(out))) if lo < min(hi, len(out)) else rng.randrange(len(out))
            if 0x30 <= out[i] <= 0x39 and rng.random() < 0.5:
                out[i] = 0x30 + rng.randrange(10)  # 300 Hz read back as 900 Hz, unless something checks
            else:
                out[i] = rng.randrange(256)
        elif op < 0.65:
            _cut_span(out, rng, 64)
        elif op < 0.75:
            _repeat_span(out, rng, 64)
        elif op < 0.85:
            _insert_random(out, rng, 16)
        elif op < 0.95:
            i = rng.randrange(len(out))  # a length or an offset: one of the 8 bytes of a little-endian uint64
            out[i] = 0xFF if rng.random() < 0.5 else 0
        else:
            _cut_short(out, rng)
    return bytes(out)


def run_verb(argv: list[str]) -> tuple[int | None, str, BaseException | None]:
    """``legnet ARGV`` in this process: (exit status, stderr, the exception that escaped main or None)."""
    import contextlib
    import io

    from legnet.cli import main

    err = io.StringIO()
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            rc = main(argv)
        return rc, err.getvalue(), None
    except SystemExit as exc:  # argparse
        return exc.code, err.getvalue(), None
    except Exception as exc:  # noqa: BLE001 - a traceback
        return None, err.getvalue(), exc


def fuzz_recording(seed_path, work, n: int, seed: int = 0, verbs=RECORDING_VERBS) -> tuple[dict, list]:
    """n mutants of the recording at ``seed_path``, each read by every verb in ``verbs`` (in this process). Returns
    ({exit status: count}, [(mutant, verb, what went wrong)]): a traceback, more than one line on stderr for a failure,
    or a verb that exits 0 reporting a configuration other than the recorded one."""
    import json
    from pathlib import Path

    work = Path(work)
    rng = random.Random(seed)
    data = Path(seed_path).read_bytes()
    meta_at = data.find(b"tool_version")
    hot = (max(meta_at - 64, 0), meta_at + 3000) if meta_at >= 0 else None
    true_hz = None
    statuses: dict = {}
    problems = []
    path = work / "mutant.mcap"
    for k in range(n):
        mutant = mutate_bytes(data, rng, hot)
        path.write_bytes(mutant)
        for verb in verbs:
            argv = [verb[0]] + ([str(path)] if verb[0] != "evaluate" else []) + [
                a.replace("{out}", str(work / f"out{k}")) for a in verb[1:]] + ([str(path)] if verb[0] == "evaluate" else [])
            rc, err, exc = run_verb(argv)
            statuses[(verb[0], rc)] = statuses.get((verb[0], rc), 0) + 1
            if exc is not None:
                problems.append((mutant, verb[0], f"{type(exc).__name__}: {exc}"))
            elif rc not in (0, None) and len([ln for ln in err.splitlines() if ln.strip()]) > 1 and rc == 2:
                problems.append((mutant, verb[0], f"more than one line: {err[:300]}"))
            elif verb[0] == "inspect" and rc == 0:
                import contextlib
                import io

                from legnet.cli import main

                buf = io.StringIO()
                with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
                    main(["inspect", str(path), "--json"])
                info = json.loads(buf.getvalue())
                if true_hz is None:
                    true_hz = _recorded_hz(seed_path)
                if info["config"]["protocol"]["cycle_hz"] != true_hz:
                    problems.append((mutant, "inspect", f"complete, but {info['config']['protocol']['cycle_hz']} Hz"))
    return statuses, problems


def _recorded_hz(path) -> float:
    from legnet.records.recording import read_recording

    return read_recording(path).config["protocol"]["cycle_hz"]


def fuzz_read(seed_path, work, n: int, seed: int = 0) -> list:
    """n mutants read by ``read_recording`` alone (cheap: many more mutants than fuzz_recording's verbs): it returns a
    Recording or raises ValueError (not a recording), and the configuration is the recorded one or RecordingDamage."""
    from pathlib import Path

    from legnet.records.recording import RecordingDamage, read_recording

    rng = random.Random(seed)
    data = Path(seed_path).read_bytes()
    true = read_recording(seed_path).config
    meta_at = data.find(b"tool_version")
    hot = (max(meta_at - 64, 0), meta_at + 3000) if meta_at >= 0 else None
    path = Path(work) / "read-mutant.mcap"
    problems = []
    for _ in range(n):
        mutant = mutate_bytes(data, rng, hot)
        path.write_bytes(mutant)
        try:
            rec = read_recording(path)
        except ValueError:
            continue
        except Exception as exc:  # noqa: BLE001
            problems.append((mutant, "read_recording", f"{type(exc).__name__}: {exc}"))
            continue
        try:
            if rec.config != true:
                problems.append((mutant, "config", "a configuration other than the recorded one, unreported"))
            rec.records()
        except RecordingDamage:
            pass
        except Exception as exc:  # noqa: BLE001
            problems.append((mutant, "config", f"{type(exc).__name__}: {exc}"))
    return problems
