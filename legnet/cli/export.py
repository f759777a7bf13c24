"""After the run: `legnet export` (CSV / Parquet tables) and `legnet plot` (the seed's figures from a recording)."""
from __future__ import annotations

import argparse
import json
import sys

from legnet.cli.common import read_recording_or_exit
from legnet.cli.progress import table
from legnet.config import ConfigError

EXPORT_EXAMPLES = """examples:
  legnet export run.mcap --to csv --out cycles.csv                    # the cycle records, one row a cycle
  legnet export run.mcap --to parquet --out run/ --channels cycles pose legs link
  legnet export run.mcap --to csv --out frames.csv --channels frames  # every frame on the link
channels: cycles, frames, pose, legs, link, or any JSON topic of the recording (docs/recording.md lists the columns)
"""


def cmd_export(args) -> int:
    from legnet.records.export import ExportError, export

    rec = read_recording_or_exit(args.file)
    try:
        written = export(rec, args.to, args.out, args.channels)
    except ExportError as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: {exc.strerror or exc}") from None
    result = {"file": str(args.file), "integrity": "complete" if rec.complete else "truncated", "format": args.to,
              "written": written}
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    else:
        if not rec.complete:
            print(f"recording truncated ({rec.error}); exported what was recovered")
        table(None, ["channel", "file", "rows", "columns"],
              [[t, w["path"], w["rows"], w["columns"]] for t, w in written.items()])
    return 0


def register(sub) -> None:
    ex = sub.add_parser("export", help="a recording's channels as CSV or Parquet tables",
                        epilog=EXPORT_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("file", metavar="FILE.mcap")
    ex.add_argument("--to", required=True, choices=("csv", "parquet"))
    ex.add_argument("--out", required=True, metavar="PATH", help="the file (one channel) or a folder (several)")
    ex.add_argument("--channels", nargs="+", metavar="NAME", help="cycles (default), frames, pose, legs, link or a topic")
    ex.add_argument("--json", action="store_true", help="print one JSON object")
    ex.set_defaults(func=cmd_export)
