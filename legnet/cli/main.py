"""The legnet command line: a thin layer over the library (docs/cli.md documents every verb and option). Each verb
group is a module with its commands and a ``register(sub)`` that adds their options."""
from __future__ import annotations

import argparse
import sys

from legnet import __version__
from legnet.cli import estimation, firmware, hil, records, run
from legnet.config import ConfigError

VERB_GROUPS = (run, records, hil, estimation, firmware)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="legnet", description="LegNet emulator and firmware tooling")
    parser.add_argument("--version", action="version", version=f"legnet {__version__}")
    sub = parser.add_subparsers(dest="verb", required=True)

    for group in VERB_GROUPS:
        group.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"legnet: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `legnet ... | head`: the reader went away; not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())

