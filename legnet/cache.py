"""What legnet computes once and reads back at later starts (start-up): the robot sampler's strain tables
here, the default calibration in legnet/analysis/calibration_cache.py.

Every file's name holds a key: a sha256 over what the content depends on, including the source text of the packages
that compute it (protocol/, firmware_sim/, host/, legnet/), so a stored file is never stale; old files are simply not
read again. That digest of the sources is itself stored (``sources-*.txt``), keyed by every source file's name, size and
modification time: an edit is seen by its new modification time, as Python's own bytecode cache sees it. Where: ``$LEGNET_CACHE_DIR``, else ``$XDG_CACHE_HOME/legnet``, else ``~/.cache/legnet``;
``LEGNET_CACHE_DIR=off`` disables the cache. Trust boundary: the directory is the user's own; a file there is read by a
validating loader (no pickles) and its own key; anything unreadable or invalid is rebuilt and replaced (written
atomically), and a directory that cannot be written only costs the rebuild.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("protocol", "firmware_sim", "host", "legnet")


def cache_dir() -> Path | None:
    env = os.environ.get("LEGNET_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "no") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "legnet"


def _python_files(folder: str, rel: tuple[str, ...], out: list) -> None:
    """Every .py file under ``folder`` as (its path's parts below the root, its path, its os.DirEntry): os.scandir,
    not Path.rglob (a third of the key's cost at every start)."""
    with os.scandir(folder) as entries:
        for entry in entries:
            if entry.is_dir(follow_symlinks=False):  # as rglob: a linked folder is not walked
                _python_files(entry.path, (*rel, entry.name), out)
            elif entry.name.endswith(".py") and entry.is_file():
                out.append(((*rel, entry.name), entry.path, entry))


def _source_files() -> list:
    files: list = []
    for pkg in _PACKAGES:
        found: list = []
        _python_files(str(_ROOT / pkg), (pkg,), found)
        files += sorted(found, key=lambda f: f[0])  # the order of sorted Paths: part by part
    return files


def _sources_digest_of(files: list) -> str:
    h = hashlib.sha256()
    for parts, path, _ in files:
        h.update("/".join(parts).encode())
        with open(path, "rb") as f:
            h.update(f.read())
    return h.hexdigest()


def _sources_digest_uncached() -> str:
    return _sources_digest_of(_source_files())


def _sources_digest_stored(files: list) -> str:
    """The sources digest, read back from the cache when no source file's name, size or modification time (ns)
    changed since it was computed (the same test as Python's own bytecode cache); else computed, and stored under the
    key of those stat fields. Reading the 1.4 MB of sources and hashing them costs ~3 ms of every start; their stat
    fields, ~0.3 ms. ``LEGNET_CACHE_DIR=off``: computed every time."""
    folder = cache_dir()
    if folder is None:
        return _sources_digest_of(files)
    key = hashlib.sha256()
    for parts, _, entry in files:
        st = entry.stat()
        key.update(f"{'/'.join(parts)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    path = folder / f"sources-{key.hexdigest()}.txt"
    try:
        stored = path.read_text(encoding="ascii")
        if len(stored) == 64 and all(c in "0123456789abcdef" for c in stored):
            return stored
    except (OSError, ValueError):
        pass  # not there yet, or not ours: computed and replaced below
    digest = _sources_digest_of(files)
    store_in_cache(folder, path, lambda f: f.write(digest.encode("ascii")))
    return digest


_SOURCES_DIGEST: list = []  # computed once per process: the sources do not change under a running program


def sources_digest() -> str:
    """sha256 over the source text of protocol/, firmware_sim/, host/ and legnet/: part of every cache key, so a stored
    file is never stale (``_sources_digest_stored``: read back while no source file's stat fields changed)."""
    if not _SOURCES_DIGEST:
        _SOURCES_DIGEST.append(_sources_digest_stored(_source_files()))
    return _SOURCES_DIGEST[0]


def store_in_cache(folder: Path, path: Path, write) -> None:
    """Write a new cache file whole (legnet.files.write_atomically, binary); a read-only or full cache only costs the
    rebuild (this run rebuilt it, the next one will too)."""
    from legnet.files import write_atomically  # only to write a new file

    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_atomically(path, write, binary=True)
    except (OSError, ValueError):
        return
    prune(folder, path.name.split("-", 1)[0] + "-", path.suffix)


KEEP_FILES = 16  # per kind: a new key for every change of the sources must not make the cache grow without bound


def prune(folder: Path, prefix: str, suffix: str, keep: int = KEEP_FILES) -> None:
    """Delete all but the ``keep`` newest ``prefix*suffix`` files of the cache (their keys are of older sources or
    other configurations: rebuilt if ever needed again)."""
    try:
        files = sorted((e.stat().st_mtime, e.path) for e in os.scandir(folder)
                       if e.name.startswith(prefix) and e.name.endswith(suffix) and e.is_file(follow_symlinks=False))
        for _, old in files[:-keep]:
            os.unlink(old)
    except OSError:
        pass  # another process pruned first, or the folder went away: nothing is lost


def cached_robot_sampler(robot, table_step_s: float | None = None):
    """``robot.sampler()`` with its strain tables read back from the cache when they were solved before (they
    cost ~0.1 s of every start). The tables depend only on the robot's parameters, the table step and the code, which make
    the key; they are stored as a NumPy ``.npy`` file (float64, exact), read without pickles and checked for shape and
    finiteness by the sampler; anything else is solved again and replaced."""
    from firmware_sim.robot import DEFAULT_TABLE_STEP_S

    step = DEFAULT_TABLE_STEP_S if table_step_s is None else table_step_s
    folder = cache_dir()
    if folder is None:
        return robot.sampler(step)
    import numpy as np

    text = json.dumps({"robot": repr(robot.params), "step": repr(step), "sources": sources_digest()}, sort_keys=True)
    path = folder / f"sampler-{hashlib.sha256(text.encode()).hexdigest()}.npy"
    if path.is_file():
        try:
            return robot.sampler(step, tables=np.load(path, allow_pickle=False))
        except (OSError, ValueError, EOFError):
            pass  # damaged or not ours: solved again and replaced below
    sampler = robot.sampler(step)
    store_in_cache(folder, path, lambda f: np.save(f, sampler.tables, allow_pickle=False))
    return sampler
