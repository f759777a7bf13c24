"""Files a user names on the command line: output paths checked before any work, outputs written all or none.

Bad input loses nothing already good: every output file (CSV, calibration, plots, reports) is written to a
temporary file beside its final name and renamed into place (``os.replace``, atomic on POSIX) only when every output of
the command has been written. A failure part-way (a plot that cannot be drawn, a full disk) leaves the previous files as
they were. Recordings are the exception: they are written as they happen and stay readable after a crash
(docs/recording.md); their path is still checked before the run starts.
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path

from legnet.config import ConfigError


class FileArgumentError(ConfigError):
    """A file named on the command line that cannot be used: missing, a directory, unreadable, not of its format, or an
    output whose folder is missing (the message names the option or the file)."""


def check_output_path(path: str | os.PathLike, option: str) -> Path:
    """The output path as a Path, or FileArgumentError if it is a directory or its folder is missing or read-only."""
    p = Path(path)
    if p.is_dir():
        raise FileArgumentError(f"{option} {p}: is a directory; give a file name")
    folder = p.parent
    if not folder.is_dir():
        raise FileArgumentError(f"{option} {p}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise FileArgumentError(f"{option} {p}: folder {folder} is not writable")
    return p


def check_input_file(path: str | os.PathLike, what: str) -> Path:
    """An input file that exists and is a regular file, or FileArgumentError naming ``what`` it should have been."""
    p = Path(path)
    if not p.exists():
        raise FileArgumentError(f"{what} {p} not found")
    if p.is_dir():
        raise FileArgumentError(f"{what} {p} is a directory, not a file")
    if not os.access(p, os.R_OK):
        raise FileArgumentError(f"{what} {p} is not readable")
    return p


def check_plot_path(path: str | os.PathLike, option: str = "--plot") -> Path:
    """A plot's output path: check_output_path, and an extension matplotlib can write (it picks the format by it)."""
    p = check_output_path(path, option)
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()
    if p.suffix.lstrip(".").lower() not in kinds:
        raise FileArgumentError(f"{option} {p}: cannot draw a {p.suffix or 'file without extension'}; "
                                f"use one of {', '.join('.' + k for k in sorted(kinds))}")
    return p


_TEMP_COUNTER = itertools.count()


def temporary_beside(final: Path) -> Path:
    """A name for a temporary file in ``final``'s folder (same suffix: writers that go by the extension still work)."""
    return final.with_name(f".{final.stem}.partial-{os.getpid()}-{next(_TEMP_COUNTER)}{final.suffix}")


def _naming(exc: OSError, final) -> OSError:
    """``exc`` as the same error on ``final`` (the user's path), or ``exc`` itself if it carries no errno."""
    return OSError(exc.errno, exc.strerror, str(final)) if exc.errno else exc


def _create(tmp: Path, final: Path) -> int:
    """Create ``tmp`` for writing with the mode any new file gets (0666 less the umask), never 0600 as mkstemp would;
    an error names ``final``, the path the user gave, never the temporary name."""
    try:
        return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as exc:
        raise _naming(exc, final) from None


def write_atomically(path: str | os.PathLike, write, binary: bool = False, fsync: bool = False) -> None:
    """One output written whole or not at all: ``write(f)`` fills a temporary file beside ``path``, which then replaces
    ``path``; on any error the temporary file is removed, ``path`` keeps what it held, and an OSError names ``path``.
    The file gets the umask's mode. ``fsync``: on disk before the rename (a results file a crash must not tear)."""
    final = Path(path)
    tmp = temporary_beside(final)
    fd = _create(tmp, final)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, final)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _naming(exc, final) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class AtomicOutputs:
    """Outputs written all or none. ``with AtomicOutputs() as out: write(out.path(final, "--out"))``: each ``path``
    checks the final path now and returns a temporary one beside it (same suffix, so writers that go by the extension
    still work); leaving the block normally renames every temporary file into place, an exception removes them."""

    def __init__(self):
        self._pending: list[tuple[Path, Path]] = []

    def path(self, final: str | os.PathLike, option: str, plot: bool = False) -> str:
        final = (check_plot_path if plot else check_output_path)(final, option)
        tmp = temporary_beside(final)
        try:  # can a file be made there at all (a read-only mount, /proc)? Found now, before any work
            os.close(_create(tmp, final))
            tmp.unlink()
        except OSError as exc:
            raise FileArgumentError(f"{option} {final}: cannot write there: {exc.strerror}") from None
        self._pending.append((tmp, final))
        return str(tmp)

    def __enter__(self) -> "AtomicOutputs":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        finals = {str(tmp): final for tmp, final in self._pending}
        self.discard()
        if isinstance(exc, OSError) and str(exc.filename) in finals:  # name the user's path, not the temporary one
            raise _naming(exc, finals[str(exc.filename)]) from None

    def commit(self) -> None:
        """Rename every temporary file into place (FileArgumentError, and nothing renamed, if one was not written)."""
        pending, self._pending = self._pending, []
        missing = [str(final) for tmp, final in pending if not tmp.exists()]
        if missing:
            self._pending = pending
            self.discard()
            raise FileArgumentError(f"output {', '.join(missing)} was not written")
        for tmp, final in pending:
            try:
                os.replace(tmp, final)
            except OSError as exc:
                tmp.unlink(missing_ok=True)
                raise _naming(exc, final) from None

    def discard(self) -> None:
        """Remove the temporary files; the final paths keep what they held."""
        pending, self._pending = self._pending, []
        for tmp, _ in pending:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
