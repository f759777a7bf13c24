"""Files a user names on the command line: output paths checked before any work, outputs written all or none.

Bad input loses nothing already good: every output file (CSV, calibration, plots, reports) is written to a
temporary file beside its final name and renamed into place (``os.replace``, atomic on POSIX) only when every output of
the command has been written. A failure part-way (a plot that cannot be drawn, a full disk) leaves the previous files as
they were. Recordings are the exception: they are written as they happen and stay readable after a crash
(docs/recording.md); their path is still checked before the run starts.
"""
from __future__ import annotations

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


class AtomicOutputs:
    """Outputs written all or none. ``with AtomicOutputs() as out: write(out.path(final, "--out"))``: each ``path``
    checks the final path now and returns a temporary one beside it (same suffix, so writers that go by the extension
    still work); leaving the block normally renames every temporary file into place, an exception removes them."""

    def __init__(self):
        self._pending: list[tuple[Path, Path]] = []

    def path(self, final: str | os.PathLike, option: str, plot: bool = False) -> str:
        final = (check_plot_path if plot else check_output_path)(final, option)
        tmp = final.with_name(f".{final.stem}.partial-{os.getpid()}-{len(self._pending)}{final.suffix}")
        self._pending.append((tmp, final))
        return str(tmp)

    def __enter__(self) -> "AtomicOutputs":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()

    def commit(self) -> None:
        """Rename every temporary file into place (FileArgumentError, and nothing renamed, if one was not written)."""
        pending, self._pending = self._pending, []
        missing = [str(final) for tmp, final in pending if not tmp.exists()]
        if missing:
            self._pending = pending
            self.discard()
            raise FileArgumentError(f"output {', '.join(missing)} was not written")
        for tmp, final in pending:
            os.replace(tmp, final)

    def discard(self) -> None:
        """Remove the temporary files; the final paths keep what they held."""
        pending, self._pending = self._pending, []
        for tmp, _ in pending:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
