"""The default calibration of `legnet run`, built once and then read back (start-up).

``virtual_calibration`` rebuilds the live pose's calibration from a virtual benchtop, a system identification and a
10 s labelled walk: about 0.3 s at every start. What it gives depends only on the configuration (every section except
the run's clock, duration, queue and status settings), the seed, and the code that computes it; so the result is
stored as a calibration file (host/calibration.py's JSON, floats at repr precision: a load returns them exactly) under a
key made of exactly those: a sha256 over the configuration's relevant parts, the seed, and the source text of the
packages that produce it (protocol/, firmware_sim/, host/, legnet/). Any change to one of them is another key, so a
stored file is never stale; old files are simply not read again.

Where: ``$LEGNET_CACHE_DIR``, else ``$XDG_CACHE_HOME/legnet``, else ``~/.cache/legnet``; ``LEGNET_CACHE_DIR=off``
disables the cache. Trust boundary: the directory is the user's own; a file there is read through the calibration
file's validating loader and its own key; anything unreadable or invalid is rebuilt and replaced (written atomically),
and a directory that cannot be written only costs the rebuild. A configuration with a CSV strain source is never
cached (the file's content is not part of the key).
"""
from __future__ import annotations

import hashlib
import json

from host.calibration import Calibration, CalibrationError, calibration_to_dict, load_calibration
from legnet.cache import cache_dir, sources_digest, store_in_cache
from legnet.config import Config

__all__ = ["cache_dir", "calibration_key", "cached_virtual_calibration"]

def calibration_key(config: Config, seed: int) -> str | None:
    """The cache key of ``virtual_calibration(config, seed)``; None where it cannot be cached (a CSV source)."""
    if any(s.source.get("kind") == "csv" for s in config.slaves):
        return None
    doc = config.to_dict()
    doc["run"] = {"seed": seed}  # the walk runs on its own seed (seed + 1000) and clock; nothing else of [run] enters
    text = json.dumps({"config": doc, "seed": seed, "sources": sources_digest()}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def cached_virtual_calibration(config: Config, seed: int = 0) -> Calibration:
    """``virtual_calibration(config, seed)[0]``, read from the cache when it was built before (module docstring)."""
    key = calibration_key(config, seed)
    folder = cache_dir()
    path = None if key is None or folder is None else folder / f"calibration-{key}.json"
    if path is not None and path.is_file():
        try:
            return load_calibration(path)
        except (CalibrationError, OSError):
            pass  # damaged: rebuilt and replaced below
    from legnet.analysis.estimation import virtual_calibration

    cal = virtual_calibration(config, seed=seed)[0]
    if path is not None:
        store_in_cache(folder, path, lambda f: f.write(
            json.dumps(calibration_to_dict(cal), indent=1, allow_nan=False).encode("utf-8")))
    return cal
