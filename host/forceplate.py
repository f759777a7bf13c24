"""Force-plate records: the CSV format ``legnet slip`` reads (docs/slip.md).

A header line ``t_s,fz_N,fy_N`` (exactly these three columns, in this order), then one row per sample: time in
seconds, vertical and fore/aft ground reaction force on the robot in newtons (the SLIP seed's plates sampled at
1 kHz, section 3.2). Lines starting with ``#`` and blank lines are skipped. Times must increase uniformly (within 1 %
of the median spacing). Anything else raises ``ForcePlateFormatError`` naming the file and the line.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

HEADER = ("t_s", "fz_N", "fy_N")
SAMPLING_TOLERANCE = 0.01  # uniform sampling: every spacing within 1 % of the median


class ForcePlateFormatError(ValueError):
    """A force-plate CSV that cannot be read; the message names the file and the line."""


class ForcePlateRecord(NamedTuple):
    t_s: np.ndarray  # (N,)
    fz_n: np.ndarray
    fy_n: np.ndarray
    rate_hz: float


def read_forceplate_csv(path: str | Path) -> ForcePlateRecord:
    """Read and check a force-plate CSV (module docstring)."""
    p = Path(path)
    if p.is_dir():
        raise ForcePlateFormatError(f"{p} is a directory, not a force-plate CSV")
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise ForcePlateFormatError(f"{p}: {exc.strerror or exc}") from None
    if b"\0" in raw[:4096]:
        raise ForcePlateFormatError(f"{p} is a binary file, not a force-plate CSV")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ForcePlateFormatError(f"{p} is not UTF-8 text") from None
    rows: list[tuple[float, float, float]] = []
    header_seen = False
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in s.split(",")]
        if not header_seen:
            if tuple(cells) != HEADER:
                raise ForcePlateFormatError(f"{p} line {lineno}: header must be {','.join(HEADER)}, got {s[:60]!r}")
            header_seen = True
            continue
        if len(cells) != 3:
            raise ForcePlateFormatError(f"{p} line {lineno}: expected 3 values, got {len(cells)}")
        try:
            values = tuple(float(c) for c in cells)
        except ValueError:
            raise ForcePlateFormatError(f"{p} line {lineno}: not a number in {s[:60]!r}") from None
        if not all(map(math.isfinite, values)):
            raise ForcePlateFormatError(f"{p} line {lineno}: values must be finite")
        rows.append(values)
    if not header_seen:
        raise ForcePlateFormatError(f"{p}: empty; expected the header {','.join(HEADER)}")
    if len(rows) < 3:
        raise ForcePlateFormatError(f"{p}: {len(rows)} samples, too few to analyse")
    data = np.asarray(rows)
    dt = np.diff(data[:, 0])
    med = float(np.median(dt))
    if not med > 0 or (dt <= 0).any():
        bad = int(np.flatnonzero(dt <= 0)[0]) if (dt <= 0).any() else 0
        raise ForcePlateFormatError(f"{p}: times must increase (sample {bad + 2} does not)")
    off = np.flatnonzero(np.abs(dt - med) > SAMPLING_TOLERANCE * med)
    if off.size:
        raise ForcePlateFormatError(f"{p}: sampling is not uniform: sample {int(off[0]) + 2} comes "
                                    f"{dt[off[0]] * 1e3:.3f} ms after the previous one, the median spacing is "
                                    f"{med * 1e3:.3f} ms")
    return ForcePlateRecord(data[:, 0], data[:, 1], data[:, 2], 1.0 / med)


def write_forceplate_csv(path: str | Path, t_s, fz_n, fy_n, comment: str = "") -> None:
    """Write a force-plate CSV atomically (a temporary file in the same folder, then renamed)."""
    p = Path(path)
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append(",".join(HEADER))
    lines += [f"{t:.6f},{fz:.4f},{fy:.4f}" for t, fz, fy in zip(t_s, fz_n, fy_n)]
    # host/ imports nothing of legnet/, so not legnet.files.write_atomically: the same steps, the umask's mode (not
    # mkstemp's 0600), and an error that names the user's path rather than the temporary one
    tmp = p.with_name(f".{p.name}.partial-{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "w") as f:
            f.write("\n".join(lines) + "\n")
        os.replace(tmp, p)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(p)) from None
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
