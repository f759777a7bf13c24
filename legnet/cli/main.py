"""The legnet command line: a thin layer over the library (docs/cli.md documents every verb and option)."""
from __future__ import annotations

import argparse
import json
import sys
import time

from legnet import __version__
from legnet.config import ConfigError, load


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


def _status_reporter(stream, tty: bool, extra=None):
    """A status task: every status_interval_s of link time, one line (rewritten in place on a terminal); ``extra``
    is a callable giving more text for the line (the live pose)."""

    async def status(net):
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
                + (f"  {extra()}" if extra is not None else "")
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
    if summary.get("pose"):
        p = summary["pose"]
        last = p["last_valid"]
        out.write(f"pose estimates {p['estimates']} ({p['valid']} valid in tripod support), update p99 {p['update_us']['p99']:.1f} us"
                  + (f"; last: roll {last['roll_deg']:+.2f} pitch {last['pitch_deg']:+.2f} deg, height {last['height_mm']:.1f} mm,"
                     f" yaw {last['yaw_deg']:+.1f} deg, x {last['position_m'][0]:.3f} m" if last else "") + "\n")
    out.write(
        f"lateness p50 {lat['p50']:.1f} us  p99 {lat['p99']:.1f} us  max {lat['max']:.1f} us  overruns {summary['overruns']}\n"
        f"undetected errors {summary['undetected_errors']} (spec predicts {summary['undetected_expected']})  "
        f"slack {100 * summary['slack_fraction']:.1f} %\n"
        f"stream digest {summary['stream_digest']}\n"
    )


def cmd_run(args) -> int:
    from legnet.clocks import RealtimeClock, VirtualClock
    from legnet.network import run_virtual_network

    cfg = _config_from_args(args)
    clock = VirtualClock() if cfg.run.clock == "virtual" else RealtimeClock(cfg.run.spin_us)
    n_cycles = round(cfg.run.duration_s * cfg.protocol.cycle_hz) if cfg.run.duration_s > 0 else None
    remote = {}
    for item in getattr(args, "remote_slave", None) or []:
        from legnet.links.transports import LinkError, parse_link_url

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
            cal = _load_calibration(args.calibration)
        else:
            cal = virtual_calibration(cfg, seed=cfg.run.seed)[0]  # the virtual benchtop, as `legnet sysid` would
        live = LivePose(cal, cfg.robot.hip_positions_m)
        consumers.append(lambda net: live.attach(net, cfg.run.queue_length))
    status = None if args.quiet else _status_reporter(sys.stderr, sys.stderr.isatty(), live.status if live else None)
    recorder = None
    if args.record:
        from legnet.records.recording import Recorder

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
        _print_summary(summary, sys.stdout)
    return 0


def _protocol_overrides(args) -> dict:
    table = {}
    for flag, key in (("rate", "cycle_hz"), ("slaves", "n_slaves"), ("baud", "baud"), ("bits", "sample_bits")):
        if getattr(args, flag, None) is not None:
            table[key] = getattr(args, flag)
    return {"protocol": table} if table else {}


def _add_protocol_flags(p) -> None:
    p.add_argument("--rate", type=float, metavar="HZ", help="cycle rate (protocol.cycle_hz)")
    p.add_argument("--slaves", type=int, metavar="N", help="number of slaves (protocol.n_slaves)")
    p.add_argument("--baud", type=int, help="channel bit rate (protocol.baud)")
    p.add_argument("--bits", type=int, help="sample resolution (protocol.sample_bits)")


def cmd_budget(args) -> int:
    from protocol.budget import analyse, render

    cfg = _config_from_args(args, _protocol_overrides(args))
    budget = analyse(
        cfg.protocol, ber=cfg.link.ber if args.ber is None else args.ber, drift_ppm=args.drift_ppm,
        timer_jitter_us=args.jitter_us, usb_latency_us=args.usb_latency_us, required_margin=args.margin,
    )
    if args.plot:
        from legnet.analysis.plots import budget_plot

        budget_plot(budget, args.plot)
    if args.json:
        json.dump(budget, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(render(budget))
    return 0 if budget["verdict"] == "pass" else 1


def _read(path):
    from legnet.records.recording import read_recording

    try:
        return read_recording(path)
    except FileNotFoundError:
        raise ConfigError(f"recording {path} not found") from None
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def cmd_inspect(args) -> int:
    from collections import Counter

    rec = _read(args.file)
    statuses = [Counter() for _ in range(len(rec.cycles[0]["status"]))] if rec.cycles else []
    for c in rec.cycles:
        for i, st in enumerate(c["status"]):
            statuses[i][st] += 1
    faults = Counter(f["fault"] for fr in rec.frames for f in fr.get("faults", []))
    cfg = rec.config
    t0 = rec.cycles[0]["sample_time_ns"] if rec.cycles else 0
    t1 = rec.cycles[-1]["sample_time_ns"] if rec.cycles else 0
    rate = cfg.get("protocol", {}).get("cycle_hz", 0)
    info = {
        "file": str(rec.path),
        "size_bytes": rec.size,
        "integrity": "complete" if rec.complete else "truncated",
        "error": rec.error,
        "recovered_bytes": rec.bytes_read,
        "tool_version": rec.metadata.get("tool_version"),
        "protocol_version": rec.metadata.get("protocol_version"),
        "seed": rec.seed,
        "duration_s": (t1 - t0) / 1e9 + (1 / rate if rate and rec.cycles else 0),
        "channels": {"/legnet/frames": len(rec.frames), "/legnet/cycles": len(rec.cycles)},
        "config": {k: cfg.get(k) for k in ("protocol", "link", "run")},
        "per_slave": {str(i): dict(c) for i, c in enumerate(statuses)},
        "link_faults": dict(faults),
    }
    if args.json:
        json.dump(info, sys.stdout)
        sys.stdout.write("\n")
        return 0 if rec.complete else 3
    p = cfg.get("protocol", {})
    print(f"{info['file']}: {info['size_bytes']} bytes, {info['integrity']}"
          + ("" if rec.complete else f" (read stopped at byte {rec.bytes_read}: {rec.error}; what is listed was recovered)"))
    print(f"legnet {info['tool_version']}, protocol {info['protocol_version']}, seed {info['seed']}")
    print(f"config: {p.get('n_slaves')} slaves, {p.get('cycle_hz')} Hz, {p.get('baud')} baud, {p.get('sample_bits')}-bit; "
          f"clock {cfg.get('run', {}).get('clock')}, ber {cfg.get('link', {}).get('ber')}")
    print(f"duration {info['duration_s']:.3f} s; /legnet/frames {len(rec.frames)} messages, /legnet/cycles {len(rec.cycles)} messages")
    for i, c in info["per_slave"].items():
        print(f"  slave {i}: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    if faults:
        print("link faults: " + ", ".join(f"{k} {v}" for k, v in sorted(faults.items())))
    return 0 if rec.complete else 3


def cmd_timing(args) -> int:
    from protocol.budget import analyse

    from legnet.analysis.timing import analyse_timing, protocol_params, render_timing

    rec = _read(args.file)
    starts: dict = {}
    t = analyse_timing(rec.config, rec.frames, rec.cycles, starts)
    t["integrity"] = "complete" if rec.complete else "truncated"
    if args.plot:
        from legnet.analysis.plots import timing_plot

        timing_plot(t, analyse(protocol_params(rec.config)), starts, [c.get("lateness_ns", 0) for c in rec.cycles], args.plot)
    if args.json:
        json.dump(t, sys.stdout)
        sys.stdout.write("\n")
    else:
        if not rec.complete:
            print(f"recording truncated ({rec.error}); analysing what was recovered")
        print(render_timing(t))
    return 0 if t["verdict"] == "pass" else 1


def _log(msg: str) -> None:
    sys.stderr.write(f"legnet: {msg}\n")
    sys.stderr.flush()


def _emit(summary: dict, as_json: bool) -> None:
    """A bench role's summary: one JSON line, or indented JSON for reading."""
    print(json.dumps(summary) if as_json else json.dumps(summary, indent=1))


def cmd_master(args) -> int:
    from legnet.roles.bench import MasterRun
    from legnet.links.transports import LinkError, parse_link_url

    try:
        spec = parse_link_url(args.link)
    except LinkError as exc:
        raise ConfigError(str(exc)) from None
    if spec.scheme == "virtual":  # the emulated radio with virtual slaves: the same as `legnet run`
        return cmd_run(args)
    cfg = _config_from_args(args)
    n_cycles = round(cfg.run.duration_s * cfg.protocol.cycle_hz) if cfg.run.duration_s > 0 else None
    recorder = None
    if args.record:
        from legnet.records.recording import Recorder

        recorder = Recorder(args.record, config={**cfg.to_dict(), "link_url": args.link}, seed=cfg.run.seed)
    run = MasterRun(cfg, args.link, recorder)
    status = None if args.quiet else _status_reporter(sys.stderr, sys.stderr.isatty())
    try:
        summary = run.run(n_cycles, status=status, log=_log, health_interval_s=args.health_interval)
    except LinkError as exc:
        raise ConfigError(str(exc)) from None
    finally:
        if recorder is not None:
            recorder.close()
    _emit(summary, args.json)
    return 0


def cmd_slaves(args) -> int:
    from legnet.roles.bench import parse_faults, parse_ids, run_slaves
    from legnet.links.transports import LinkError

    cfg = _config_from_args(args)
    try:
        ids = parse_ids(args.ids, cfg.protocol.n_slaves)
        faults = parse_faults(args.fault)
        summary = run_slaves(cfg, args.link, ids, faults, args.duration or cfg.run.duration_s or None, log=_log)
    except LinkError as exc:
        raise ConfigError(str(exc)) from None
    _emit(summary, args.json)
    return 0


def cmd_bridge(args) -> int:
    from legnet.roles.bench import run_bridge
    from legnet.links.transports import LinkError

    cfg = _config_from_args(args)
    recorder = None
    if args.record:
        from legnet.records.recording import Recorder

        recorder = Recorder(args.record, config=cfg.to_dict(), seed=cfg.run.seed)
    try:
        summary = run_bridge(cfg, args.link_a, args.link_b, args.duration or cfg.run.duration_s or None, recorder, log=_log)
    except LinkError as exc:
        raise ConfigError(str(exc)) from None
    finally:
        if recorder is not None:
            recorder.close()
    print(json.dumps(summary))
    return 0


def cmd_conformance(args) -> int:
    import os
    import subprocess
    import tempfile

    from legnet.links.transports import LinkError, parse_link_url

    try:
        parse_link_url(args.target)
    except LinkError as exc:
        raise ConfigError(str(exc)) from None
    fd, results_path = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--pyargs", "legnet.conformance",
           "--legnet-target", args.target, "--legnet-results", results_path, "-o", "console_output_style=classic"]
    if args.junit:
        cmd += ["--junitxml", args.junit]
    if args.k:
        cmd += ["-k", args.k]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    try:
        with open(results_path) as f:
            results = json.load(f)
    except (OSError, ValueError):
        results = []
    finally:
        os.unlink(results_path)
    if not results:
        sys.stderr.write(proc.stdout[-3000:] + proc.stderr[-3000:])
        raise ConfigError(f"conformance suite did not run against {args.target}")
    if args.json:
        json.dump({"target": args.target, "results": results, "exit_status": proc.returncode}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"conformance of {args.target}")
        print(f"{'clause':<8} {'verdict':<9} {'margin us':>9}  test / detail")
        for r in results:
            m = "" if r["margin_us"] is None else f"{r['margin_us']:.1f}"
            print(f"SPEC {r['clause']:<3} {r['verdict']:<9} {m:>9}  {r['test']}" + (f": {r['detail'][:110]}" if r["detail"] else ""))
        counts = {v: sum(r["verdict"] == v for r in results) for v in ("pass", "marginal", "fail")}
        print(f"{counts['pass']} pass, {counts['marginal']} marginal, {counts['fail']} fail"
              + (f"; JUnit XML in {args.junit}" if args.junit else ""))
    return proc.returncode


def cmd_bench(args) -> int:
    from firmware_sim.benchtop import BenchtopParams, run_benchtop_legs, write_csv

    from legnet.roles.bench import parse_ids
    from legnet.links.transports import LinkError

    cfg = _config_from_args(args)
    try:
        legs = parse_ids(args.legs, 6)
    except LinkError as exc:
        raise ConfigError(str(exc).replace("--ids", "--legs")) from None
    data = run_benchtop_legs(cfg.robot, legs=legs, params=BenchtopParams(), seed=cfg.run.seed)
    write_csv(args.out, data)
    print(f"{args.out}: {len(data.leg)} benchtop samples of legs {legs} (virtual rig, seed {cfg.run.seed})")
    return 0


def cmd_sysid(args) -> int:
    from host.calibration import calibration_from_sysid, fit_report_from_sysid, save_calibration
    from host.sysid import BenchtopFormatError, format_table1, identify, read_benchtop_csv

    from legnet.analysis.estimation import adc_conversion, calibrate_stance

    cfg = _config_from_args(args)
    try:
        data = read_benchtop_csv(args.bench)
    except FileNotFoundError:
        raise ConfigError(f"benchtop file {args.bench} not found") from None
    except BenchtopFormatError as exc:
        raise ConfigError(str(exc)) from None
    results = identify(data, friction_coefficient=args.mu)
    missing = [leg for leg in range(6) if leg not in results]
    cal = calibration_from_sysid(results, adc_conversion(cfg), source=f"legnet sysid {args.bench}",
                                 missing_legs_from=min(results) if missing else None)
    if not args.no_stance:
        cal = cal.with_stance(calibrate_stance(cfg, cal))
    save_calibration(args.out, cal)
    if args.plot:
        from legnet.analysis.plots import sysid_plot

        sysid_plot(data, results, args.plot, args.mu)
    if args.json:
        json.dump({"calibration": str(args.out), "legs": {str(k): fit_report_from_sysid(v) for k, v in results.items()},
                   "copied_legs": missing, "stance": cal.stance._asdict() if cal.stance else None}, sys.stdout)
        sys.stdout.write("\n")
    else:
        for leg in sorted(results):
            print(format_table1(results[leg]))
            print()
        if missing:
            print(f"legs {missing} were not on the bench: they take leg {min(results)}'s model")
        if cal.stance is not None:
            print(f"stance thresholds (calibrated on a labelled virtual walk): {cal.stance}")
        print(f"calibration written to {args.out}")
    return 0


def _load_calibration(path):
    from host.calibration import CalibrationError, load_calibration

    try:
        return load_calibration(path)
    except FileNotFoundError:
        raise ConfigError(f"calibration file {path} not found") from None
    except CalibrationError as exc:
        raise ConfigError(str(exc)) from None


def cmd_evaluate(args) -> int:
    from legnet.analysis.estimation import evaluate, evaluation_plot, render_evaluation

    cfg = _config_from_args(args)
    try:
        speeds = tuple(float(x) for x in args.speeds.split(","))
    except ValueError:
        raise ConfigError(f"--speeds {args.speeds!r}: expected numbers like 0.2,0.45") from None
    if not all(0 < v <= 1.5 for v in speeds):
        raise ConfigError("--speeds: each speed must be in (0, 1.5] m/s")
    cal = _load_calibration(args.calibration) if args.calibration else None
    report, traces = evaluate(cfg, speeds, args.runs, args.duration, args.ber if args.ber is not None else 1e-4, cal,
                              cfg.run.seed)
    if args.plot:
        evaluation_plot(traces, args.plot)
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(render_evaluation(report))
    return 0 if all(report["met"].values()) else 1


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
    run.add_argument("--record", metavar="FILE.mcap", help="record every frame and cycle record to an MCAP file")
    run.add_argument("--calibration", metavar="FILE", help="estimator calibration (default: the virtual benchtop's)")
    run.add_argument("--no-pose", action="store_true", help="do not run the pose estimator on the stream")
    run.add_argument("--remote-slave", action="append", metavar="ID=URL",
                     help="slave ID is a real unit (or a `legnet slaves` process) on URL, inside the virtual network")
    run.set_defaults(func=cmd_run)

    from protocol.budget import DEFAULT_REQUIRED_MARGIN, DEFAULT_TIMER_JITTER_US, DEFAULT_USB_LATENCY_US

    budget = sub.add_parser("budget", help="timing budget of a protocol configuration: airtime, slack, margins, limits")
    budget.add_argument("--config", metavar="FILE", help="TOML configuration (docs/config.md)")
    _add_protocol_flags(budget)
    budget.add_argument("--ber", type=float, help="bit error rate for the undetected-error figures (default: link.ber)")
    budget.add_argument("--drift-ppm", type=float, default=0.0, help="slave clock error to check against the tolerance")
    budget.add_argument("--jitter-us", type=float, default=DEFAULT_TIMER_JITTER_US, help="host timer jitter (realtime.md: 20)")
    budget.add_argument("--usb-latency-us", type=float, default=DEFAULT_USB_LATENCY_US, help="USB-serial latency of a HIL link")
    budget.add_argument("--margin", type=float, default=DEFAULT_REQUIRED_MARGIN, help="required free fraction of the cycle")
    budget.add_argument("--json", action="store_true")
    budget.add_argument("--plot", metavar="FILE.png", help="timeline of one cycle")
    budget.set_defaults(func=cmd_budget, seed=None, clock=None, duration=None, status_interval=None)

    inspect = sub.add_parser("inspect", help="what a recording holds: duration, channels, config, integrity")
    inspect.add_argument("file", metavar="FILE.mcap")
    inspect.add_argument("--json", action="store_true")
    inspect.set_defaults(func=cmd_inspect)

    timing = sub.add_parser("timing", help="measured link timing of a recording against its budget")
    timing.add_argument("file", metavar="FILE.mcap")
    timing.add_argument("--json", action="store_true")
    timing.add_argument("--plot", metavar="FILE.png", help="measured timeline over the budgeted one, and histograms")
    timing.set_defaults(func=cmd_timing)

    master = sub.add_parser("master", help="the emulated master on a link, against real or emulated slaves")
    master.add_argument("--link", required=True, metavar="URL", help="serial://, pty://, tcp://, tcp-listen://, udp://, can://, virtual://")
    master.add_argument("--duration", type=float, metavar="SECONDS")
    master.add_argument("--seed", type=int)
    master.add_argument("--config", metavar="FILE")
    master.add_argument("--json", action="store_true")
    master.add_argument("--quiet", action="store_true")
    master.add_argument("--status-interval", type=float, metavar="SECONDS")
    master.add_argument("--record", metavar="FILE.mcap")
    master.add_argument("--health-interval", type=float, default=0.0, metavar="SECONDS",
                        help="read every slave's SYNCS_MISSED and RX_ERRORS this often (management path; 0 = never)")
    master.set_defaults(func=cmd_master, clock=None, ber=None)

    slaves = sub.add_parser("slaves", help="a virtual bench board: emulated slaves behind one link")
    slaves.add_argument("--link", required=True, metavar="URL")
    slaves.add_argument("--ids", default="0-5", help="slave ids, e.g. 0-5 or 1,3 (default 0-5)")
    slaves.add_argument("--fault", action="append", metavar="FAULT",
                        help="late-reply-us=N, drop=P, corrupt=P, ignore-commands, stuck-sample (repeatable)")
    slaves.add_argument("--duration", type=float, metavar="SECONDS")
    slaves.add_argument("--seed", type=int)
    slaves.add_argument("--config", metavar="FILE")
    slaves.add_argument("--json", action="store_true")
    slaves.set_defaults(func=cmd_slaves, clock=None, ber=None, status_interval=None)

    bridge = sub.add_parser("bridge", help="join two links, forwarding frames with their timing")
    bridge.add_argument("link_a", metavar="URL")
    bridge.add_argument("link_b", metavar="URL")
    bridge.add_argument("--duration", type=float, metavar="SECONDS")
    bridge.add_argument("--config", metavar="FILE")
    bridge.add_argument("--record", metavar="FILE.mcap")
    bridge.set_defaults(func=cmd_bridge, clock=None, ber=None, seed=None, status_interval=None)

    conf = sub.add_parser("conformance", help="run the protocol conformance suite against the slaves at a link URL")
    conf.add_argument("target", metavar="URL", help="virtual://, serial://PATH, tcp://HOST:PORT, can://virtual/bench, ...")
    conf.add_argument("--junit", metavar="FILE.xml", help="JUnit XML report")
    conf.add_argument("--json", action="store_true")
    conf.add_argument("-k", metavar="EXPR", help="only tests matching the pytest expression")
    conf.set_defaults(func=cmd_conformance)

    bench = sub.add_parser("bench", help="write a virtual benchtop session (seed 4.1) as CSV, for legnet sysid")
    bench.add_argument("--out", required=True, metavar="BENCH.csv")
    bench.add_argument("--legs", default="0-5", help="legs on the bench, e.g. 0-5 or 0,3")
    bench.add_argument("--seed", type=int)
    bench.add_argument("--config", metavar="FILE")
    bench.set_defaults(func=cmd_bench, clock=None, ber=None, duration=None, status_interval=None)

    sysid = sub.add_parser("sysid", help="system identification from benchtop data: Table 1, calibration file, Fig. 4 plot")
    sysid.add_argument("bench", metavar="BENCH.csv")
    sysid.add_argument("--out", default="calibration.json", metavar="FILE", help="calibration file (default calibration.json)")
    sysid.add_argument("--plot", metavar="FILE.png", help="seed Figure 4: toe locus, l and delta against strain with the fits")
    sysid.add_argument("--mu", type=float, default=0.5, help="friction coefficient of the no-slip filter (seed: 0.5)")
    sysid.add_argument("--no-stance", action="store_true", help="do not calibrate the stance thresholds on a virtual walk")
    sysid.add_argument("--config", metavar="FILE")
    sysid.add_argument("--json", action="store_true")
    sysid.set_defaults(func=cmd_sysid, clock=None, ber=None, duration=None, status_interval=None, seed=None)

    ev = sub.add_parser("evaluate", help="estimators against the virtual robot's truth: Table 2, pose errors, stance")
    ev.add_argument("--speeds", default="0.2,0.45", help="walking speeds in m/s (seed: 0.2 and 0.45)")
    ev.add_argument("--runs", type=int, default=3, help="runs per speed (different seeds)")
    ev.add_argument("--duration", type=float, default=20.0, metavar="SECONDS", help="link seconds per run")
    ev.add_argument("--ber", type=float, help="bit error rate (default 1e-4)")
    ev.add_argument("--calibration", metavar="FILE", help="calibration file (default: from the virtual benchtop)")
    ev.add_argument("--seed", type=int)
    ev.add_argument("--config", metavar="FILE")
    ev.add_argument("--json", action="store_true")
    ev.add_argument("--plot", metavar="FILE.png", help="seed Figs. 5 and 7: estimated over true traces")
    ev.set_defaults(func=cmd_evaluate, clock=None, status_interval=None)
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
