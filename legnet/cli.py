"""The legnet command line: a thin layer over the library (docs/cli.md documents every verb and option)."""
from __future__ import annotations

import argparse
import json
import sys
import time

from . import __version__
from .config import ConfigError, load


def _config_from_args(args, extra: dict | None = None):
    overrides: dict = {"run": {}, "link": {}}
    if getattr(args, "seed", None) is not None:
        overrides["run"]["seed"] = args.seed
    if getattr(args, "clock", None) is not None:
        overrides["run"]["clock"] = args.clock
    if getattr(args, "duration", None) is not None:
        overrides["run"]["duration_s"] = args.duration
    if getattr(args, "status_interval", None) is not None:
        overrides["run"]["status_interval_s"] = args.status_interval
    if getattr(args, "ber", None) is not None:
        overrides["link"]["ber"] = args.ber
    for section, table in (extra or {}).items():
        overrides.setdefault(section, {}).update(table)
    return load(args.config, overrides)


def _status_reporter(stream, tty: bool):
    """A status task: every status_interval_s of link time, one line (rewritten in place on a terminal)."""

    async def status(net):
        from .master import STATUS_KEYS  # noqa: F401  (documented order of the counters)

        master, clock = net.master, net.clock
        interval_ns = int(net.config.run.status_interval_s * 1e9)
        last_cycles = 0
        last_ok = [0] * len(master.counters)
        last_lat = 0
        wall0 = time.perf_counter()
        t_next = net.epoch_ns + interval_ns
        while True:
            await clock.sleep_until(t_next)
            t_next += interval_ns
            cycles = master.cycles - last_cycles
            last_cycles = master.cycles
            oks = []
            for i, c in enumerate(master.counters):
                oks.append(100.0 * (c["ok"] - last_ok[i]) / cycles if cycles else 0.0)
                last_ok[i] = c["ok"]
            lat = master.lateness_ns[last_lat:]
            last_lat = len(master.lateness_ns)
            lat_sorted = sorted(lat)
            p99 = lat_sorted[min(len(lat_sorted) - 1, int(0.99 * len(lat_sorted)))] / 1e3 if lat_sorted else 0.0
            link_s = master.cycles / net.config.protocol.cycle_hz
            speed = link_s / max(time.perf_counter() - wall0, 1e-9)
            line = (
                f"t={link_s:8.1f}s  {cycles / net.config.run.status_interval_s:6.1f} Hz  ok% "
                + " ".join(f"{o:5.1f}" for o in oks)
                + f"  lateness p99 {p99:7.1f} us max {max(lat, default=0) / 1e3:7.1f} us  overruns {master.overruns}"
                + f"  x{speed:.1f} real time"
            )
            if tty:
                stream.write("\r" + line)
            else:
                stream.write(line + "\n")
            stream.flush()

    return status


def _print_summary(summary: dict, out) -> None:
    out.write(
        f"cycles {summary['cycles']}  link {summary['link_seconds']:.2f} s  wall {summary['wall_seconds']:.2f} s  "
        f"clock {summary['clock']}  seed {summary['seed']}  ber {summary['ber']}\n"
    )
    keys = [k for k in next(iter(summary["slaves"].values()))]
    out.write("slave " + " ".join(f"{k:>14}" for k in keys) + "\n")
    for sid, c in summary["slaves"].items():
        out.write(f"{sid:>5} " + " ".join(f"{c[k]:>14}" for k in keys) + "\n")
    lat = summary["lateness_us"]
    out.write(
        f"lateness p50 {lat['p50']:.1f} us  p99 {lat['p99']:.1f} us  max {lat['max']:.1f} us  overruns {summary['overruns']}\n"
        f"undetected errors {summary['undetected_errors']} (spec predicts {summary['undetected_expected']})  "
        f"slack {100 * summary['slack_fraction']:.1f} %\n"
        f"stream digest {summary['stream_digest']}\n"
    )


def cmd_run(args) -> int:
    from .clocks import RealtimeClock, VirtualClock
    from .network import run_virtual_network

    cfg = _config_from_args(args)
    clock = VirtualClock() if cfg.run.clock == "virtual" else RealtimeClock(cfg.run.spin_us)
    n_cycles = round(cfg.run.duration_s * cfg.protocol.cycle_hz) if cfg.run.duration_s > 0 else None
    status = None if args.quiet else _status_reporter(sys.stderr, sys.stderr.isatty())
    _, summary = run_virtual_network(cfg, clock, n_cycles, status=status)
    if status is not None and sys.stderr.isatty():
        sys.stderr.write("\n")
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_summary(summary, sys.stdout)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="legnet", description="LegNet emulator and firmware tooling")
    parser.add_argument("--version", action="version", version=f"legnet {__version__}")
    sub = parser.add_subparsers(dest="verb", required=True)

    run = sub.add_parser("run", help="the whole network: master, six virtual slaves on the virtual robot, virtual radio")
    run.add_argument("--duration", type=float, metavar="SECONDS", help="link seconds to run (default: until Ctrl-C)")
    run.add_argument("--clock", choices=("realtime", "virtual"), help="default realtime")
    run.add_argument("--seed", type=int, help="seed of every random decision (default 0)")
    run.add_argument("--ber", type=float, help="bit error rate of the radio (default 0)")
    run.add_argument("--config", metavar="FILE", help="TOML configuration (docs/config.md)")
    run.add_argument("--json", action="store_true", help="print one JSON summary object at the end")
    run.add_argument("--quiet", action="store_true", help="no live status lines")
    run.add_argument("--status-interval", type=float, metavar="SECONDS", help="link seconds between status lines")
    run.set_defaults(func=cmd_run)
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


if __name__ == "__main__":
    sys.exit(main())
