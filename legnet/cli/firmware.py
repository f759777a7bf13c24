"""Firmware tooling: `legnet codegen c --out DIR` (the protocol as a C header for slave firmware)."""
from __future__ import annotations

from pathlib import Path

from legnet.cli.verbs import verb_help
from legnet.config import ConfigError


def cmd_codegen(args) -> int:
    from protocol.c_header import HEADER_NAME, render_c_header

    from legnet.cli.common import config_from_args
    from legnet.files import write_atomically

    cfg = config_from_args(args)
    out = Path(args.out)
    if not out.is_dir():
        raise ConfigError(f"--out {args.out}: not a directory")
    text = render_c_header(cfg.protocol)
    target = out / HEADER_NAME
    try:
        write_atomically(target, lambda f: f.write(text))  # never a half-written header
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: {exc.strerror}") from None
    if getattr(args, "json", False):
        from legnet.cli.output import emit

        emit({"language": args.language, "header": str(target), "bytes": len(text.encode())}, True)
    else:
        print(target)
    return 0


def register(sub) -> None:
    codegen = sub.add_parser("codegen", help=verb_help("codegen"))
    codegen.add_argument("language", choices=["c"], help="c: legnet_protocol.h for slave firmware")
    codegen.add_argument("--out", required=True, metavar="DIR", help="folder to write legnet_protocol.h into")
    codegen.add_argument("--config", metavar="FILE", help="protocol parameters from this TOML file (default: SPEC defaults)")
    codegen.add_argument("--json", action="store_true", help="print one JSON object")
    codegen.set_defaults(func=cmd_codegen, clock=None, ber=None, seed=None, duration=None, status_interval=None)
