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

    from legnet.files import FileArgumentError, check_output_path

    if args.out is not None:  # what can be checked before the recording is read (it may be large)
        from pathlib import Path

        out = Path(args.out)
        if not out.parent.is_dir():
            raise FileArgumentError(f"--out {out}: folder {out.parent} does not exist")
        if len(args.channels or ["cycles"]) == 1 and out.is_dir():
            raise FileArgumentError(f"--out {out} is a folder: give a file name for one channel")
    if args.layout:
        check_output_path(args.layout, "--layout")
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
    """Streamed, in memory that does not grow with the recording: the estimate and truth channels joined block by
    block (analysis/channels.py ChannelStream) into what the figure draws (figures.EstimateFigure: the cycles shown
    and the scores' sums; figures.LinkFigure: per-second shares and lateness as min/max-decimated traces), the timing
    through StreamingTiming; no frame or cycle message is kept. A recording without estimates has the pose estimator
    run over its records block by block in a second pass (a `legnet bridge` recording's records are rebuilt from its
    frames, records/replay.py)."""
    from legnet.analysis import figures
    from legnet.analysis.channels import (ESTIMATE_LEGS_TOPIC, ESTIMATE_POSE_TOPIC, ChannelStream,
                                          RecordedChannels)
    from legnet.files import AtomicOutputs
    from legnet.records.recording import CYCLES_TOPIC, FRAMES_TOPIC
    from legnet.records.replay import recording_config

    out = args.out or f"{args.figure}.png"
    info = {"file": str(args.file), "figure": args.figure, "out": str(out)}
    from legnet.files import check_plot_path

    check_plot_path(out, "--out")  # before the recording is read (it may be large)
    if args.calibration and args.figure in ("leg-states", "pose"):  # a bad file is an error even when it is not needed
        from legnet.cli.common import load_calibration_file

        load_calibration_file(args.calibration)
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
    link = figures.LinkFigure()
    seen = {FRAMES_TOPIC: 0}
    from legnet.analysis.bodylive import BODY_TOPIC, BodyColumns

    body = BodyColumns()  # the fused body state, where recorded: drawn beside the tripod pose
    # (the figures draw the first SHOW_SECONDS: 900 cycles at 300 Hz, 2700 at 900 Hz; the body state is written a
    # cycle at a time beside the pose)
    BODY_ROWS_DRAWN = 8192

    def also(topic, m):
        if topic == CYCLES_TOPIC:
            link.add(m)
        elif topic == BODY_TOPIC:
            if len(body.cycle) < BODY_ROWS_DRAWN:  # the drawn seconds' only: memory does not grow with the file
                body.add(m)
        elif topic in seen:
            seen[topic] += 1

    data = figures.EstimateFigure()
    if args.figure == "link":  # the cycles only
        rec = read_recording_or_exit(args.file, interactive(args.json), on_message=also)
        recorded = False
    else:
        stream = ChannelStream(data.add, need_truth=False, also=also)
        rec = read_recording_or_exit(args.file, interactive(args.json), on_message=stream)
        stream.close()
        recorded = bool(stream.counts[ESTIMATE_POSE_TOPIC] and stream.counts[ESTIMATE_LEGS_TOPIC])
    cfg = recording_config(rec)
    title = f"{args.file}" + ("" if rec.complete else " (truncated)")
    with AtomicOutputs() as outputs:
        tmp = outputs.path(out, "--out", plot=True)
        if not link.n and (not recorded or args.figure == "link") and not seen[FRAMES_TOPIC]:
            raise ConfigError(f"{args.file}: no records to plot")
        if args.figure in ("leg-states", "pose"):
            est_source = "recorded estimates"
            cal = None
            if not recorded:  # the pose estimator over the records, with the recorded truth joined as it comes
                from legnet.cli.replay import calibration_for

                cal = calibration_for(rec, cfg, args.calibration)[0]
                data = figures.EstimateFigure()
                stream = ChannelStream(data.add, need_truth=False)
                figures.stream_estimated(args.file, cfg, cal, stream.add_estimates, link.n, on_truth=stream)
                stream.close()
                est_source = "estimator run over the records"
            if data.n == 0:
                raise ConfigError(f"{args.file}: no records to plot")
            tru_source = "recorded truth"
            if not data.every_cycle_has_truth:
                # (module docstring) the kinematic robot's own truth, if it is that robot: a pass of its own, so
                # the annotation covers every cycle as the recorded truth's does
                shown, _ = data.drawn()
                empty = RecordedChannels(None, None)
                _, tru_source = figures.truth(rec, cfg, shown, empty, link.first)
                if tru_source is not None:
                    robot = figures.EstimateFigure()

                    def with_robot_truth(est, _tru):
                        robot.add(est, figures.truth(rec, cfg, est, empty, link.first)[0])

                    if recorded:
                        from legnet.records.recording import iter_messages

                        again = ChannelStream(with_robot_truth, need_truth=False)
                        for topic, m in iter_messages(args.file, topics={ESTIMATE_POSE_TOPIC, ESTIMATE_LEGS_TOPIC}):
                            again(topic, m)
                        again.close()
                    else:
                        figures.stream_estimated(args.file, cfg, cal, lambda est: with_robot_truth(est, None), link.n)
                    data = robot
            data.draw(args.figure, tmp, title, tru_source, fused=body if body.cycle else None)
            info.update(estimates=est_source, truth=tru_source)
        else:
            if not link.n:
                from legnet.records.recording import iter_messages
                from legnet.records.replay import records_from_frames

                for r in records_from_frames((m for _, m in iter_messages(args.file, topics={FRAMES_TOPIC})), cfg):
                    link.add_record(r)
            if not link.n:
                raise ConfigError(f"{args.file}: no records to plot")
            figures.link_figure(link, cfg, tmp, title)
    return _plot_done(args, info, out)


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
