"""`legnet run`: the whole network with virtual slaves and the live estimators."""
from __future__ import annotations

import json
import sys

from legnet.cli.common import (
    config_from_args,
    load_calibration_file,
    print_summary,
    status_reporter,
)
from legnet.config import ConfigError


def cmd_run(args) -> int:
    from legnet.clocks import RealtimeClock, VirtualClock
    from legnet.network import run_virtual_network

    cfg = config_from_args(args)
    clock = VirtualClock() if cfg.run.clock == "virtual" else RealtimeClock(cfg.run.spin_us)
    n_cycles = round(cfg.run.duration_s * cfg.protocol.cycle_hz) if cfg.run.duration_s > 0 else None
    remote = {}
    for item in getattr(args, "remote_slave", None) or []:
        from legnet.links.url import LinkError, parse_link_url

        addr, _, url = item.partition("=")
        if not addr.isdigit() or not 0 <= int(addr) < cfg.protocol.n_slaves or not url:
            raise ConfigError(f"--remote-slave {item!r}: expected ID=URL with ID 0..{cfg.protocol.n_slaves - 1}")
        try:
            parse_link_url(url)
        except LinkError as exc:
            raise ConfigError(str(exc)) from None
        remote[int(addr)] = url
    if remote and cfg.run.clock == "virtual":
        raise ConfigError("--remote-slave needs the real-time clock: a real peer does not run on virtual time")
    live = None
    consumers = []
    if not getattr(args, "no_pose", False):
        from legnet.analysis.estimation import LivePose, virtual_calibration

        if getattr(args, "calibration", None):
            cal = load_calibration_file(args.calibration)
        else:
            cal = virtual_calibration(cfg, seed=cfg.run.seed)[0]  # the virtual benchtop, as `legnet sysid` would
        live = LivePose(cal, cfg.robot.hip_positions_m)
        consumers.append(lambda net: live.attach(net, cfg.run.queue_length))
    status = None if args.quiet else status_reporter(sys.stderr, sys.stderr.isatty(), live.status if live else None)
    recorder = None
    if args.record:
        from legnet.files import check_output_path
        from legnet.records.recording import Recorder

        check_output_path(args.record, "--record")

        recorder = Recorder(args.record, config=cfg.to_dict(), seed=cfg.run.seed)
    try:
        _, summary = run_virtual_network(cfg, clock, n_cycles, status=status, recorder=recorder, consumers=consumers,
                                         remote_slaves=remote)
    finally:
        if recorder is not None:
            recorder.close()
    if recorder is not None:
        summary["recording"] = {"path": str(args.record), "frames": recorder.frames, "cycles": recorder.cycles}
    if live is not None:
        summary["pose"] = live.summary()
    if status is not None and sys.stderr.isatty():
        sys.stderr.write("\n")
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print_summary(summary, sys.stdout)
    return 0


def register(sub) -> None:
    run = sub.add_parser("run", help="the whole network: master, six virtual slaves on the virtual robot, virtual radio")
    run.add_argument("--duration", type=float, metavar="SECONDS", help="link seconds to run (default: until Ctrl-C)")
    run.add_argument("--clock", choices=("realtime", "virtual"), help="default realtime")
    run.add_argument("--seed", type=int, help="seed of every random decision (default 0)")
    run.add_argument("--ber", type=float, help="bit error rate of the radio (default 0)")
    run.add_argument("--config", metavar="FILE", help="TOML configuration (docs/config.md)")
    run.add_argument("--json", action="store_true", help="print one JSON summary object at the end")
    run.add_argument("--quiet", action="store_true", help="no live status lines")
    run.add_argument("--status-interval", type=float, metavar="SECONDS", help="link seconds between status lines")
    run.add_argument("--record", metavar="FILE.mcap", help="record every frame and cycle record to an MCAP file")
    run.add_argument("--calibration", metavar="FILE", help="estimator calibration (default: the virtual benchtop's)")
    run.add_argument("--no-pose", action="store_true", help="do not run the pose estimator on the stream")
    run.add_argument("--remote-slave", action="append", metavar="ID=URL",
                     help="slave ID is a real unit (or a `legnet slaves` process) on URL, inside the virtual network")
    run.set_defaults(func=cmd_run)

