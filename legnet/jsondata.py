"""Results as plain JSON data: the one sanitiser every JSON output (``--json``, summaries, results files) goes through."""
from __future__ import annotations

import math


def json_safe(obj):
    """``obj`` as plain JSON data, recursively: NaN and infinities become None (JSON has no such numbers, and a reader
    must be able to parse every output), NumPy scalars become Python numbers, tuples become lists."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if getattr(obj, "ndim", None) == 0 and hasattr(obj, "item"):  # a NumPy scalar (numpy is not imported for this)
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj
