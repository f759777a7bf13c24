"""After the run: `legnet export` (CSV / Parquet tables) and `legnet plot` (the seed's figures from a recording)."""
from __future__ import annotations

import argparse

from legnet.cli.common import read_recording_or_exit
from legnet.cli.progress import interactive, table
from legnet.cli.output import emit
from legnet.cli.verbs import verb_help
from legnet.config import ConfigError

EXPORT_EXAMPLES = """examples:
  legnet export run.mcap --to csv --out cycles.csv                    # the cycle records, one row a cycle
  legnet export run.mcap --to parquet --out run/ --channels cycles pose legs link
  legnet export run.mcap --to csv --out frames.csv --channels frames  # every frame on the link
  legnet export run.mcap --layout legnet-layout.json                  # the Foxglove layout, to import in Foxglove
channels: cycles, frames, pose, legs, link, mgmt, truth, or any JSON topic of the recording (docs/recording.md lists the columns)
"""


def cmd_export(args) -> int:
    from legnet.records.export import ExportError

    if (args.to is None) != (args.out is None) or (args.to is None and not args.layout):
        raise ConfigError("legnet export needs --to and --out (or --layout OUT.json alone)")
    from legnet.records.export import ColumnScan, export_streaming

    # a first pass finds each channel's columns (and, for Parquet, their types) and keeps no message; the rows stream
    # from a second pass (memory does not grow with the recording)
    scan = ColumnScan(args.channels)
    rec = read_recording_or_exit(args.file, interactive(args.json), on_message=scan)
    layout = None
    if args.layout:
        from importlib.resources import files

        from legnet.files import AtomicOutputs

        try:
            with AtomicOutputs() as outputs:
                with open(outputs.path(args.layout, "--layout"), "wb") as fh:
                    fh.write(layout_for(rec, files("legnet.records").joinpath("foxglove_layout.json").read_bytes()))
        except OSError as exc:
            raise ConfigError(f"--layout {args.layout}: {exc.strerror or exc}") from None
        layout = str(args.layout)
    if args.to is None:
        if args.json:
            emit({"file": str(args.file), "layout": layout}, True)
        else:
            print(f"Foxglove layout written to {layout} (Foxglove: Layouts, Import from file)")
        return 0
    try:
        written = export_streaming(rec, scan, args.out, args.channels, args.to)
    except ExportError as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: {exc.strerror or exc}") from None
    result = {"file": str(args.file), "integrity": rec.integrity, "format": args.to,
              "written": written, "layout": layout}
    if args.json:
        emit(result, True)
    else:
        if not rec.complete:
            print(f"recording truncated ({rec.error}); exported what was recovered")
        table(None, ["channel", "file", "rows", "columns"],
              [[t, w["path"], w["rows"], w["columns"]] for t, w in written.items()])
        if layout:
            print(f"Foxglove layout written to {layout}")
    return 0


FIGURES = ("leg-states", "pose", "timing", "link")
PLOT_EXAMPLES = """examples:
  legnet plot run.mcap --figure leg-states --out fig5.png   # seed Fig. 5: l and delta of each leg, estimate over truth
  legnet plot run.mcap --figure pose --out fig7.png         # seed Fig. 7: roll, pitch, yaw, height, x, y
  legnet plot master.mcap --figure link --out link.png      # valid samples per second per slot, lateness vs slack
  legnet plot run.mcap --figure timing --out timing.png     # measured frame timing over the budget
"""


def cmd_plot(args) -> int:
    """Streamed: the estimate and truth channels as typed columns (analysis/channels.py), the cycles as per-cycle
    arrays, the timing through StreamingTiming; no frame or cycle message is kept (a `legnet bridge` recording's
    records are rebuilt as its frames stream: records/replay.py)."""
    from legnet.analysis import figures
    from legnet.analysis.channels import ChannelReader
    from legnet.files import AtomicOutputs
    from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC
    from legnet.records.replay import recording_config

    out = args.out or f"{args.figure}.png"
    info = {"file": str(args.file), "figure": args.figure, "out": str(out)}
    if args.figure == "timing":
        from legnet.analysis.plots import timing_plot
        from legnet.analysis.timing import protocol_params
        from legnet.cli.records import timing_streamed
        from protocol.budget import analyse

        with AtomicOutputs() as outputs:
            tmp = outputs.path(out, "--out", plot=True)
            t, rec, starts, st = timing_streamed(args.file, interactive(args.json), plot=True)
            timing_plot(t, analyse(protocol_params(rec.config)), starts, st.lateness, tmp)
        return _plot_done(args, info, out)
    cycles = figures.CycleArrays()
    seen = {FRAMES_TOPIC: 0}
    from legnet.analysis.bodylive import BODY_TOPIC, BodyColumns

    body = BodyColumns()  # the fused body state, where recorded: drawn beside the tripod pose

    def also(topic, m):
        if topic == CYCLES_TOPIC:
            cycles.add(m)
        elif topic == BODY_TOPIC:
            body.add(m)
        elif topic in seen:
            seen[topic] += 1

    if args.figure == "link":  # the cycles only
        from legnet.analysis.channels import RecordedChannels

        rec = read_recording_or_exit(args.file, interactive(args.json), on_message=also)
        channels = RecordedChannels(None, None)
    else:
        reader = ChannelReader(also=also)
        rec = read_recording_or_exit(args.file, interactive(args.json), on_message=reader)
        channels = reader.result()
    cfg = recording_config(rec)
    title = f"{args.file}" + ("" if rec.complete else " (truncated)")
    with AtomicOutputs() as outputs:
        tmp = outputs.path(out, "--out", plot=True)
        if not cycles.n and (channels.estimates is None or args.figure == "link") and not seen[FRAMES_TOPIC]:
            raise ConfigError(f"{args.file}: no records to plot")
        records = None
        if (channels.estimates is None and args.figure in ("leg-states", "pose")) or (args.figure == "link" and not cycles.n):
            records = _records(args.file, rec, cfg, cycles.n)
        if args.figure in ("leg-states", "pose"):
            from legnet.cli.replay import calibration_for

            cal = None if channels.estimates is not None else calibration_for(rec, cfg, args.calibration)[0]
            est, est_source = figures.estimates(rec, cfg, cal, channels, records)
            if len(est.cycle) == 0:
                raise ConfigError(f"{args.file}: no records to plot")
            tru, tru_source = figures.truth(rec, cfg, est, channels, cycles.first)
            if args.figure == "leg-states":
                figures.leg_states_figure(est, tru, tmp, title, tru_source)
            else:
                figures.pose_figure(est, tru, tmp, title, tru_source, fused=body.at(est.cycle))
            info.update(estimates=est_source, truth=tru_source)
        else:
            if records is not None:
                cycles = figures.CycleArrays.of_records(records)
            if not cycles.n:
                raise ConfigError(f"{args.file}: no records to plot")
            figures.link_figure(cycles, cfg, tmp, title)
    return _plot_done(args, info, out)


def _records(path, rec, cfg, n_cycles: int):
    """The recording's CycleRecords, streamed from its cycles; a recording without (a bridge's) has them rebuilt
    from its frames as they stream (records/replay.py)."""
    from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC, iter_messages, record_from_json
    from legnet.records.replay import records_from_frames

    if n_cycles:
        return [record_from_json(m) for _, m in iter_messages(path, topics={CYCLES_TOPIC})]
    return records_from_frames((m for _, m in iter_messages(path, topics={FRAMES_TOPIC})), cfg)


def _plot_done(args, info: dict, out) -> int:
    if args.json:
        emit(info, True)
    else:
        print(f"{args.figure} figure of {args.file} written to {out}"
              + (f" (estimates: {info['estimates']}; truth: {info['truth'] or 'none in this recording'})"
                 if "estimates" in info else ""))
    return 0


def register(sub) -> None:
    ex = sub.add_parser("export", help=verb_help("export"),
                        epilog=EXPORT_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("file", metavar="FILE.mcap", help="the recording")
    ex.add_argument("--to", choices=("csv", "parquet"), help="table format, with --out (export tables; without both, --layout alone)")
    ex.add_argument("--out", metavar="PATH", help="the file (one channel) or a folder (several)")
    ex.add_argument("--layout", metavar="OUT.json", help="also write the Foxglove layout for legnet recordings")
    ex.add_argument("--channels", nargs="+", metavar="NAME", help="cycles (default), frames, pose, legs, link, mgmt, truth or a topic")
    ex.add_argument("--json", action="store_true", help="print one JSON object")
    ex.set_defaults(func=cmd_export)

    pl = sub.add_parser("plot", help=verb_help("plot"),
                        epilog=PLOT_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("file", metavar="FILE.mcap", help="the recording")
    pl.add_argument("--figure", required=True, choices=FIGURES, help="leg-states (seed Fig. 5), pose (Fig. 7), timing or link")  # legnet/analysis/figures.py FIGURES (not imported: matplotlib)
    pl.add_argument("--out", metavar="FILE.png", help="the image (default FIGURE.png); the extension picks the format")
    pl.add_argument("--calibration", metavar="FILE", help="for recordings without estimates (default: the stored one)")
    pl.add_argument("--json", action="store_true", help="print one JSON object")
    pl.set_defaults(func=cmd_plot)


_BODY_PANELS = ("Plot!body", "Plot!body_sigma")  # the fused body state's (/legnet/estimate/body)


def layout_for(rec, raw: bytes) -> bytes:
    """The packaged Foxglove layout for this recording: without the fused body state's panels when it has no
    ``/legnet/estimate/body`` messages (the kinematic robot, --no-body), each panel's place taken by its sibling."""
    import json

    from legnet.analysis.bodylive import BODY_TOPIC

    if rec.counts.get(BODY_TOPIC):
        return raw
    layout = json.loads(raw)
    for panel in _BODY_PANELS:
        layout["configById"].pop(panel, None)

    def prune(node):
        if not isinstance(node, dict):
            return None if node in _BODY_PANELS else node
        first, second = prune(node["first"]), prune(node["second"])
        if first is None or second is None:
            return first if second is None else second
        return {**node, "first": first, "second": second}

    layout["layout"] = prune(layout["layout"])
    return (json.dumps(layout, indent=2) + "\n").encode()
