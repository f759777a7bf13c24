"""Recordings and the budget: `legnet budget`, `legnet inspect`, `legnet timing`."""
from __future__ import annotations

from legnet.cli.common import (
    add_options,
    add_protocol_flags,
    config_from_args,
    protocol_overrides,
    read_recording_or_exit,
)
from legnet.cli.progress import interactive
from legnet.cli.output import emit
from legnet.cli.verbs import verb_help
from legnet.config import ConfigError
from legnet.files import AtomicOutputs


def cmd_budget(args) -> int:
    from protocol.budget import analyse, render

    cfg = config_from_args(args, protocol_overrides(args))
    check_budget_args(args)
    budget = analyse(
        cfg.protocol, ber=cfg.link.ber if args.ber is None else args.ber, drift_ppm=args.drift_ppm,
        timer_jitter_us=args.jitter_us, usb_latency_us=args.usb_latency_us, required_margin=args.margin,
    )
    if args.plot:
        from legnet.analysis.plots import budget_plot

        with AtomicOutputs() as out:
            budget_plot(budget, out.path(args.plot, "--plot", plot=True))
    emit(budget, args.json, lambda: print(render(budget)))
    return 0 if budget["verdict"] == "pass" else 1


def check_budget_args(args) -> None:
    """The budget's own figures: finite, and none a negative time; the margin a share of the cycle, 0 <= F < 1."""
    import math

    for flag, value, low in (("--drift-ppm", args.drift_ppm, None), ("--jitter-us", args.jitter_us, 0.0),
                             ("--usb-latency-us", args.usb_latency_us, 0.0)):
        if not math.isfinite(value) or (low is not None and value < low):
            raise ConfigError(f"{flag} {value:g}: must be a finite number" + ("" if low is None else " of 0 or more"))
    if not (math.isfinite(args.margin) and 0.0 <= args.margin < 1.0):
        raise ConfigError(f"--margin {args.margin:g}: must be a free share of the cycle, 0 <= F < 1 (default 0.25)")


def cmd_inspect(args) -> int:
    from collections import Counter

    from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC

    # streamed, message by message: memory does not grow with the recording (a 30-minute one is 440 MB)
    statuses: list[Counter] = []
    faults: Counter = Counter()
    span = {"cycles": 0, "c0": 0, "c1": 0, "frames": 0, "f0": None, "f1": None}

    def on_message(topic, m):
        if topic == CYCLES_TOPIC:
            if not statuses:
                statuses.extend(Counter() for _ in m["status"])
            for i, st in enumerate(m["status"][:len(statuses)]):
                statuses[i][st] += 1
            if not span["cycles"]:
                span["c0"] = m["sample_time_ns"]
            span["c1"] = m["sample_time_ns"]
            span["cycles"] += 1
        elif topic == FRAMES_TOPIC:
            faults.update(f.get("fault") for f in m.get("faults", []) if isinstance(f, dict))
            span["f0"] = m["t_start_ns"] if span["f0"] is None else min(span["f0"], m["t_start_ns"])
            span["f1"] = m["t_end_ns"] if span["f1"] is None else max(span["f1"], m["t_end_ns"])
            span["frames"] += 1

    rec = read_recording_or_exit(args.file, interactive(args.json), on_message=on_message)
    cfg = {} if rec.metadata_error else rec.config  # damaged metadata: reported, never read as another configuration
    t0, t1 = span["c0"], span["c1"]
    rate = cfg.get("protocol", {}).get("cycle_hz", 0) if isinstance(cfg.get("protocol"), dict) else 0
    rate = rate if isinstance(rate, (int, float)) and not isinstance(rate, bool) and rate > 0 else 0
    if not span["cycles"] and span["frames"]:  # a bridge records frames only: their span is the duration
        t0, t1 = span["f0"], span["f1"]
    info = {
        "file": str(rec.path),
        "size_bytes": rec.size,
        "integrity": rec.integrity,
        "error": rec.error,
        "metadata_error": rec.metadata_error,
        "data_crc": rec.data_crc,
        "damaged_chunks": rec.damaged_chunks,
        "recovered_bytes": rec.bytes_read,
        "tool_version": rec.metadata.get("tool_version"),
        "protocol_version": rec.metadata.get("protocol_version"),
        "seed": rec.seed,
        "duration_s": (t1 - t0) / 1e9 + (1 / rate if rate and span["cycles"] else 0),
        "channels": {FRAMES_TOPIC: span["frames"], CYCLES_TOPIC: span["cycles"], **dict(rec.counts)},
        "config": None if rec.metadata_error else {k: cfg.get(k) for k in ("protocol", "link", "run")},
        "per_slave": {str(i): dict(c) for i, c in enumerate(statuses)},
        "link_faults": dict(faults),
    }
    if args.json:
        emit(info, True)
        return 0 if rec.complete else 3
    p = cfg.get("protocol", {}) if isinstance(cfg.get("protocol"), dict) else {}
    print(f"{info['file']}: {info['size_bytes']} bytes, {info['integrity']}"
          + ("" if rec.complete else f" ({rec.error}; what is listed was recovered)" if info["integrity"] == "damaged"
             else f" (read stopped at byte {rec.bytes_read}: {rec.error}; what is listed was recovered)"))
    if rec.metadata_error:
        print(f"metadata: not shown, {rec.metadata_error}")
    else:
        run, link = (cfg.get(k) if isinstance(cfg.get(k), dict) else {} for k in ("run", "link"))
        print(f"legnet {info['tool_version']}, protocol {info['protocol_version']}, seed {info['seed']}"
              + ("" if rec.sealed else " (metadata unverified: recorded before metadata checksums)"))
        print(f"config: {p.get('n_slaves')} slaves, {p.get('cycle_hz')} Hz, {p.get('baud')} baud, {p.get('sample_bits')}-bit; "
              f"clock {run.get('clock')}, ber {link.get('ber')}")
    print(f"duration {info['duration_s']:.3f} s; " + ", ".join(f"{t} {n}" for t, n in info["channels"].items())
          + " messages")
    for i, c in info["per_slave"].items():
        print(f"  slave {i}: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    if faults:
        print("link faults: " + ", ".join(f"{k} {v}" for k, v in sorted(faults.items())))
    return 0 if rec.complete else 3


def cmd_timing(args) -> int:
    if args.file.lower().endswith((".vcd", ".csv")):
        return _capture_timing(args)
    if args.scope or args.channels or args.samplerate or args.config:  # a recording carries its own configuration
        raise ConfigError("--scope, --channels, --samplerate and --config are for a logic-analyzer capture (FILE.vcd, "
                          "FILE.csv); a recording is checked against its own configuration")
    from legnet.analysis.timing import protocol_params
    from protocol.budget import analyse

    out = AtomicOutputs()
    plot_path = out.path(args.plot, "--plot", plot=True) if args.plot else None
    # streamed: memory does not grow with the recording (the plot's frame starts are counted per distinct value)
    t, rec, starts, st = timing_streamed(args.file, interactive(args.json), plot=plot_path is not None)
    if plot_path:
        with out:
            from legnet.analysis.plots import timing_plot

            timing_plot(t, analyse(protocol_params(rec.config)), starts, st.lateness, plot_path)
    return _report_timing(args, t, rec)


def _report_timing(args, t: dict, rec) -> int:
    """The timing report of a recording (whole or streamed), a damaged one's integrity said first; exit 1 on a fail."""
    from legnet.analysis.timing import render_timing

    def human():
        if not rec.complete:
            print(f"recording {rec.integrity} ({rec.error}); analysing what was recovered")
        print(render_timing(t))

    emit(t, args.json, human)
    return 0 if t["verdict"] == "pass" else 1


def _capture_timing(args) -> int:
    """`legnet timing CAPTURE.vcd|.csv`: a board's slot timing at the bit level (legnet/analysis/capture.py)."""
    from legnet.analysis.capture import CaptureError, analyse_capture, read_capture, render_capture
    from legnet.cli.common import config_from_args

    names = (args.channels or "rxd,txd,key").split(",")
    if len(names) not in (2, 3) or not all(names):
        raise ConfigError(f"--channels {args.channels}: RXD,TXD[,KEY] channel names")
    if args.samplerate is not None and not 0 < args.samplerate < float("inf"):
        raise ConfigError(f"--samplerate {args.samplerate:g}: must be a finite number above 0 Hz")
    if args.plot:
        raise ConfigError("--plot is for a recording (FILE.mcap); a capture's report has no plot")
    cfg = config_from_args(args)
    try:
        a = analyse_capture(read_capture(args.file, args.samplerate), cfg.protocol, names[0], names[1],
                            names[2] if len(names) == 3 else None, args.scope)
    except CaptureError as exc:
        raise ConfigError(str(exc)) from None
    emit(a, args.json, lambda: print(render_capture(a)))
    return 0 if a["verdict"] == "pass" else 1


def timing_streamed(file, show: bool, plot: bool = False):
    """(timing report, Recording of its metadata and integrity, frame starts per slot or None, the StreamingTiming)
    of a recording read a record at a time; ``plot``: also the frames' starts, counted per value (timing_plot draws them)."""
    import os
    from contextlib import nullcontext
    from pathlib import Path

    from legnet.analysis.timing import StreamingTiming
    from legnet.files import FileArgumentError, check_input_file
    from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC, Recording, RecordingDamage, iter_messages

    check_input_file(file, "recording")
    rec = Recording(Path(file))
    st = None
    starts: dict | None = {} if plot else None
    if show:
        from legnet.cli.progress import progress as bar

        ctx = bar(os.path.getsize(file), f"reading {file}", True)
    else:
        ctx = nullcontext(None)
    try:
        with ctx as advance:
            done = [0]

            def moved(pos):
                if advance is not None:
                    advance(pos - done[0])
                    done[0] = pos

            for topic, m in iter_messages(file, rec, topics={FRAMES_TOPIC, CYCLES_TOPIC}, on_progress=moved):
                if st is None:
                    st = StreamingTiming(rec.config, starts=starts)  # the metadata comes before the first chunk
                (st.frame if topic == FRAMES_TOPIC else st.cycle)(m)
    except OSError as exc:
        raise FileArgumentError(f"recording {file}: {exc.strerror or exc}") from None
    except RecordingDamage:
        raise
    except ValueError as exc:
        raise FileArgumentError(str(exc)) from None
    if rec.metadata_error:  # (found at the end: an unsealed record in a file whose data CRC failed)
        raise RecordingDamage(f"recording {file}: {rec.metadata_error}")
    if st is None or not st.n_syncs:
        n_frames, n_cycles = (0, 0) if st is None else (st.n_frames, st.n_cycles)
        raise ConfigError(f"recording {file} holds no sync frame ({n_frames} frames, {n_cycles} cycles):"
                          " nothing to check against the budget")
    t = st.result()
    t["integrity"] = rec.integrity
    return t, rec, starts, st


def register(sub) -> None:
    from protocol.budget import (
        DEFAULT_REQUIRED_MARGIN,
        DEFAULT_TIMER_JITTER_US,
        DEFAULT_USB_LATENCY_US,
    )

    budget = sub.add_parser("budget", help=verb_help("budget"))
    add_options(budget, "--config")
    add_protocol_flags(budget)
    budget.add_argument("--ber", type=float, help="bit error rate for the undetected-error figures (default: link.ber)")
    budget.add_argument("--drift-ppm", type=float, default=0.0, help="slave clock error to check against the tolerance")
    budget.add_argument("--jitter-us", type=float, default=DEFAULT_TIMER_JITTER_US, help="host timer jitter, us (default 20: the p99 lateness of a timerfd wake-up followed by a spin)")
    budget.add_argument("--usb-latency-us", type=float, default=DEFAULT_USB_LATENCY_US, help="USB-serial latency of a HIL link")
    budget.add_argument("--margin", type=float, default=DEFAULT_REQUIRED_MARGIN, help="required free fraction of the cycle")
    add_options(budget, "--json")
    budget.add_argument("--plot", metavar="FILE.png", help="timeline of one cycle")
    budget.set_defaults(func=cmd_budget, seed=None, clock=None, duration=None, status_interval=None)

    inspect = sub.add_parser("inspect", help=verb_help("inspect"))
    inspect.add_argument("file", metavar="FILE.mcap", help="the recording")
    add_options(inspect, "--json")
    inspect.set_defaults(func=cmd_inspect)

    timing = sub.add_parser("timing", help=verb_help("timing"))
    timing.add_argument("file", metavar="FILE.mcap|FILE.vcd|FILE.csv",
                        help="a recording, or a logic-analyzer capture of a board (VCD, sigrok CSV)")
    add_options(timing, "--json")
    timing.add_argument("--plot", metavar="FILE.png", help="measured timeline over the budgeted one, and histograms")
    timing.add_argument("--channels", metavar="RXD,TXD[,KEY]", help="capture: the channel names (default rxd,txd,key)")
    timing.add_argument("--scope", metavar="NAME", help="capture: the VCD scope the channels are in (e.g. board2)")
    timing.add_argument("--samplerate", type=float, metavar="HZ", help="capture: a CSV's samplerate, if it has no time column")
    timing.add_argument("--config", metavar="FILE", help="capture: the protocol configuration (docs/config.md)")
    timing.set_defaults(func=cmd_timing, seed=None, clock=None, duration=None, status_interval=None)
