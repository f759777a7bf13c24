"""`legnet monitor [URL | FILE.mcap]`: a terminal UI (textual) on a running master or a recording.

It shows per-slave link quality, cycle timing against the budget, strain sparklines, leg states, pose and stance,
and management traffic, from a ``MonitorState`` (legnet/records/monitor.py) fed by the master's Foxglove server or by
a recording played at its pace. Keys: ``q`` quits, ``p`` pauses the display.
"""
from __future__ import annotations

import argparse
import sys

from legnet.cli.verbs import verb_help
from legnet.config import ConfigError

EXAMPLES = """examples:
  legnet run --foxglove &                 # a run serving its stream on ws://127.0.0.1:8765 ...
  legnet monitor                          # ... and the monitor on it (default ws://127.0.0.1:8765)
  legnet master --link tcp://127.0.0.1:5760 --foxglove 127.0.0.1:8766 & legnet monitor ws://127.0.0.1:8766
  legnet monitor run.mcap --speed 4       # a recording, four times its pace
"""


def build_app(source, title: str, n_slots: int = 6, slack_us: float | None = None):
    """The textual App over an async iterator factory ``source()`` of (topic, message) pairs."""
    from textual.app import App, ComposeResult
    from textual.containers import Horizontal, Vertical
    from textual.widgets import DataTable, Footer, Label, Sparkline, Static

    from legnet.records.monitor import MonitorState

    class Board(Vertical):
        """Every panel; it owns the refresh timer (a timer of the App itself can fire during teardown)."""

        def __init__(self, state: MonitorState, **kw):
            super().__init__(**kw)
            self.state = state
            self.paused = False

        def compose(self) -> ComposeResult:
            yield Static(id="headline")
            table = DataTable(id="slaves", cursor_type="none", zebra_stripes=True)
            for label, key in (("slot", "slot"), ("ok %", "ok"), ("missing", "missing"), ("corrupt", "corrupt"),
                               ("late", "late"), ("other", "other"), ("leg", "leg")):
                table.add_column(label, key=key)
            for i in range(self.state.n_slots):
                table.add_row(str(i), "", "", "", "", "", "", key=str(i))
            yield table
            with Horizontal(id="middle"):
                yield Static(id="timing", classes="panel")
                yield Static(id="pose", classes="panel")
            yield Label("strain (last 90 cycles)", id="strain_title")
            for i in range(self.state.n_slots):
                with Horizontal(classes="strain_row"):
                    yield Label(f"leg {i}", classes="strain_label")
                    yield Sparkline([0.0], id=f"spark{i}", summary_function=max)
            yield Static(id="mgmt", classes="panel")

        def on_mount(self) -> None:
            self.set_interval(0.1, self.refresh_view)

        def refresh_view(self) -> None:
            if self.paused:
                return
            s = self.state
            t = "-" if s.sample_time_ns is None else f"{s.sample_time_ns / 1e9:.2f} s"
            self.query_one("#headline", Static).update(
                f"[b]{title}[/b]  cycle {s.cycle if s.cycle is not None else '-'}  link time {t}  messages {s.messages}")
            table = self.query_one("#slaves", DataTable)
            for i, q in enumerate(s.slot_quality()):
                other = sum(v for k, v in q.items() if k not in ("ok_pct", "missing", "corrupt", "late"))
                leg = s.leg_states[i] if s.leg_valid[i] or s.leg_states[i] != "unknown" else "-"
                for key, v in (("ok", f"{q['ok_pct']:.1f}"), ("missing", q.get("missing", 0)),
                               ("corrupt", q.get("corrupt", 0)), ("late", q.get("late", 0)), ("other", other),
                               ("leg", leg)):
                    table.update_cell(str(i), key, str(v))
            tm = s.timing()
            budget = "budget unknown" if tm["slack_us"] is None else (
                f"slack {tm['slack_us']:.0f} us, max uses {tm['max_pct_of_slack']:.1f} %")
            self.query_one("#timing", Static).update(
                f"[b]cycle timing[/b] (last {len(s.lateness_us)} cycles)\nlateness p99 {tm['p99_us']:.1f} us, "
                f"max {tm['max_us']:.1f} us\n{budget}\noverruns {tm['overruns']}")
            p = s.pose
            if p is None:
                pose = "[b]pose[/b]\nno estimates in this stream"
            else:
                v = s.last_valid_pose
                pose = (f"[b]pose[/b] support {p['support']}, stride {p['stride']}\n" + (
                    f"roll {v['roll_deg']:+.2f} pitch {v['pitch_deg']:+.2f} yaw {v['yaw_deg']:+.1f} deg\n"
                    f"height {v['height_mm']:.1f} mm, x {v['x_m']:.3f} y {v['y_m']:.3f} m"
                    + ("" if p["valid"] else " (last valid)") if v else "no valid pose yet"))
            self.query_one("#pose", Static).update(pose)
            for i, d in enumerate(s.strain):
                self.query_one(f"#spark{i}", Sparkline).data = list(d) or [0.0]
            self.query_one("#strain_title", Label).update(f"strain ({s.strain_unit}, last {len(s.strain[0])} cycles)")
            last = "; ".join(f"{m['op']} {m['address']}:{m['register']} {m['result']}" for m in s.mgmt_last)
            self.query_one("#mgmt", Static).update(
                f"[b]management[/b] ok {s.mgmt.get('ok', 0)}, failed {s.mgmt.get('failed', 0)}, "
                f"broadcast {s.mgmt.get('broadcast', 0)}" + (f"\nlast: {last}" if last else ""))

    class MonitorApp(App):
        CSS = """
        #slaves { height: auto; max-height: 9; }
        #middle { height: auto; }
        .panel { width: 1fr; border: round $accent; padding: 0 1; height: auto; }
        .strain_row { height: 1; }
        .strain_label { width: 8; }
        Sparkline { width: 1fr; }
        """
        BINDINGS = [("q", "quit", "quit"), ("p", "pause", "pause")]

        def __init__(self):
            super().__init__()
            self.state = MonitorState(n_slots, slack_us)
            self.finished = False
            self.error: str | None = None
            self.never_up = False  # the stream failed before its first message: cmd_monitor says so in one line

        def compose(self) -> ComposeResult:
            yield Board(self.state, id="board")
            yield Footer()

        def on_mount(self) -> None:
            self.title = f"legnet monitor: {title}"
            self.run_worker(self._feed(), exclusive=True)

        async def _feed(self) -> None:
            got = False
            try:
                async for topic, msg in source():
                    got = True
                    self.state.feed(topic, msg)
            except Exception as exc:  # a lost connection: say so on screen and keep what was shown
                self.error = f"{type(exc).__name__}: {exc}"
                if not got:  # nothing was ever shown (no server there): the UI ends, the error is one line
                    self.never_up = True
                    self.finished = True
                    self.exit()
                    return
                self.notify(f"stream ended: {self.error}", severity="error", timeout=30)
            self.finished = True

        def action_pause(self) -> None:
            board = self.query_one(Board)
            board.paused = not board.paused

    return MonitorApp()


def cmd_monitor(args) -> int:
    target = args.target
    if "://" in target and not target.startswith(("ws://", "wss://")):
        raise ConfigError(f"{target}: a monitor reads ws://HOST:PORT (a --foxglove server) or a recording FILE.mcap")
    try:
        import textual  # noqa: F401
    except ImportError:
        raise ConfigError("the monitor needs textual: pip install 'legnet[monitor]'") from None
    if not sys.stdout.isatty():
        raise ConfigError("legnet monitor is a terminal UI: run it on a terminal (for a summary use legnet inspect)")
    target = args.target
    if args.speed is not None and not args.speed > 0:
        raise ConfigError(f"--speed {args.speed}: must be above 0")
    if target.startswith(("ws://", "wss://")):
        try:
            import websockets  # noqa: F401
        except ImportError:
            raise ConfigError("the monitor needs websockets for a live stream: pip install 'legnet[monitor]'") from None
        from legnet.records.monitor import foxglove_messages

        app = build_app(lambda: foxglove_messages(target), target)
    else:
        from legnet.cli.common import read_recording_or_exit
        from legnet.records.monitor import recording_messages, recording_timeline
        from legnet.records.replay import recording_config
        from protocol.schedule import CycleSchedule

        rec = read_recording_or_exit(target, progress=True)
        cfg = recording_config(rec)
        timeline = recording_timeline(rec)
        speed = None if args.fast else (args.speed or 1.0)
        app = build_app(lambda: recording_messages(timeline, speed), target, cfg.protocol.n_slaves,
                        CycleSchedule(cfg.protocol).slack_ns / 1e3)
    app.run()
    if app.never_up:
        raise ConfigError(f"{target}: the stream never came up ({app.error})")
    return 0


def register(sub) -> None:
    p = sub.add_parser("monitor", help=verb_help("monitor"),
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", nargs="?", default="ws://127.0.0.1:8765", metavar="URL | FILE.mcap",
                   help="ws://HOST:PORT of a `--foxglove` server (default ws://127.0.0.1:8765) or a recording")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, metavar="X", help="a recording at X times its pace (default 1)")
    pace.add_argument("--fast", action="store_true", help="a recording as fast as possible")
    p.set_defaults(func=cmd_monitor)
