"""How a verb prints its result: a human table by default, one JSON object with ``--json`` (docs/cli.md)."""
from __future__ import annotations

import json
import sys

from legnet.jsondata import json_safe


def _scalar(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e6 else f"{v:.6g}"
    return "-" if v is None else str(v)


def _flat(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out += _flat(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


def render_summary(summary: dict) -> str:
    """A bench role's summary (master, slaves, bridge) for reading: scalars on one line, per-slave counters as a
    table, every other section on a line of its own, lists one item a line."""
    lines = []
    scalars = [(k, v) for k, v in summary.items() if not isinstance(v, (dict, list))]
    if scalars:
        lines.append("  ".join(f"{k} {_scalar(v)}" for k, v in scalars))
    for key, v in summary.items():
        if isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()) and key in ("slaves", "health", "frames_per_slave"):
            cols: dict[str, None] = {}
            for row in v.values():
                for c, x in _flat(row):
                    cols.setdefault(c, None)
            width = {c: max(len(c), *(len(_scalar(dict(_flat(r)).get(c))) for r in v.values())) for c in cols}
            lines.append(f"{key}:")
            lines.append(f"  {'':>5} " + " ".join(f"{c:>{width[c]}}" for c in cols))
            for name, row in v.items():
                flat = dict(_flat(row))
                lines.append(f"  {name:>5} " + " ".join(f"{_scalar(flat.get(c)):>{width[c]}}" for c in cols))
        elif isinstance(v, dict):
            if v:
                lines.append(f"{key}: " + ", ".join(f"{k} {_scalar(x)}" for k, x in _flat(v)))
        elif isinstance(v, list) and all(not isinstance(x, (dict, list)) for x in v):
            lines.append(f"{key}: " + (" ".join(_scalar(x) for x in v) if v else "(none)"))
        elif isinstance(v, list):
            lines.append(f"{key}: {len(v)}" + ("" if v else " (none)"))
            for item in v[:20]:
                lines.append("  " + (", ".join(f"{k} {_scalar(x)}" for k, x in _flat(item)) if isinstance(item, dict) else _scalar(item)))
            if len(v) > 20:
                lines.append(f"  ... {len(v) - 20} more (--json has them all)")
    return "\n".join(lines)


def emit(result: dict, as_json: bool, human=None, out=None) -> None:
    """The one way a verb prints its result: with --json one JSON object on one line (NaN and infinities as null),
    else ``human``: a string, or a function that prints the result itself; by default ``render_summary(result)``."""
    out = out or sys.stdout
    if as_json:
        out.write(json.dumps(json_safe(result)) + "\n")
    elif callable(human):
        human()
    else:
        out.write((render_summary(result) if human is None else human) + "\n")
