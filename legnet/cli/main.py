"""The legnet command line: a thin layer over the library (docs/cli.md documents every verb and option). Each verb
group is a module with its commands and a ``register(sub)`` that adds their options."""
from __future__ import annotations

import argparse
import sys

from legnet import __version__
from legnet.cli import estimation, export, firmware, hil, monitor, records, replay, run, slip
from legnet.config import ConfigError

VERB_GROUPS = (run, records, hil, estimation, replay, export, slip, monitor, firmware)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="legnet", description="LegNet emulator and firmware tooling")
    parser.add_argument("--version", action="version", version=f"legnet {__version__}")
    sub = parser.add_subparsers(dest="verb", required=True)

    for group in VERB_GROUPS:
        group.register(sub)
    from legnet.cli.examples import add_examples

    add_examples(sub)
    return parser


def user_error_message(exc: BaseException) -> str | None:
    """One line for the errors a user can meet (bad configuration, a link that cannot be used, a path that cannot be
    read or written, a file that is not what it should be); None for anything else. Exit status 2 for all of them."""
    from legnet.files import FileArgumentError
    from legnet.links.url import LinkError

    if isinstance(exc, BaseExceptionGroup):  # raised inside a TaskGroup: the first of its errors, if it is a user's
        messages = [user_error_message(e) for e in exc.exceptions]
        return messages[0] if all(messages) else None
    if isinstance(exc, FileArgumentError):
        return str(exc)
    if isinstance(exc, ConfigError):
        return f"configuration error: {exc}"
    if isinstance(exc, LinkError):
        return f"link error: {exc}"
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text (byte {exc.start}): {exc.reason}"
    if isinstance(exc, OSError) and not isinstance(exc, (BrokenPipeError, ConnectionError)):
        where = f"{exc.filename}: " if exc.filename else ""
        return f"{where}{exc.strerror or exc}"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `legnet ... | head`: the reader went away; not an error of ours
        sys.stderr.close()
        return 0
    except Exception as exc:
        message = user_error_message(exc)
        if message is None:
            raise  # a defect of ours: the traceback is what a bug report needs
        print(f"legnet: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

