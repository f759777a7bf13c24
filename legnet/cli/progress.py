"""Progress and human tables for the verbs (rich): progress only on a terminal, never with --json or when piped.

``progress(total, what, enabled)`` is a context manager giving ``advance(n)``; on a terminal (stderr a TTY) it draws a
rich progress bar on stderr, otherwise it does nothing, so piped output and ``--json`` stay exactly one object.
``table(title, columns, rows)`` prints a rich table to stdout (plain text when stdout is not a terminal).
"""
from __future__ import annotations

import contextlib
import sys


def interactive(as_json: bool = False, quiet: bool = False) -> bool:
    """Whether to draw progress: a terminal on stderr, and neither --json nor --quiet."""
    return not as_json and not quiet and sys.stderr.isatty()


@contextlib.contextmanager
def progress(total: float | None, what: str, enabled: bool):
    """Yields ``advance(n=1)`` (and ``advance.update(description=...)``); a no-op unless ``enabled``."""
    if not enabled:
        def advance(n: float = 1, description: str | None = None) -> None:
            return None

        yield advance
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TimeRemainingColumn(), console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(what, total=total)

        def advance(n: float = 1, description: str | None = None) -> None:
            bar.update(task, advance=n, **({"description": description} if description else {}))

        yield advance


def table(title: str | None, columns: list[str], rows: list[list], out=None) -> None:
    """A human table on stdout (rich: plain text without colour codes when stdout is not a terminal)."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, title_justify="left", box=None, pad_edge=False)
    for i, c in enumerate(columns):
        t.add_column(c, justify="left" if i == 0 else "right")
    for r in rows:
        t.add_row(*("" if v is None else str(v) for v in r))
    Console(file=out or sys.stdout, width=160, soft_wrap=False).print(t)
