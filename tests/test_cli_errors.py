"""Errors a user meets: each is one line on stderr naming the problem, exit status 2, never a traceback, and
nothing already good is lost (outputs are written all or none). In-process through ``legnet.cli.main``."""
import json

import pytest

from legnet.cli import main

CSV_HEADER = "leg,strain_ue,length_m,deflection_rad,force_normal_n,force_shear_n\n"


def fails_cleanly(capsys, *argv, expect: str) -> str:
    """Run the CLI; it must exit 2 with one legnet: line on stderr that contains ``expect``."""
    rc = main(list(argv))
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("legnet: ") and "Traceback" not in err, err
    assert expect in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def files(tmp_path):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello\n")
    (tmp_path / "latin1.toml").write_bytes("[run]\nseed = 1 # caf\xe9\n".encode("latin-1"))
    (tmp_path / "folder").mkdir()
    return tmp_path


@pytest.mark.parametrize("verb", ["inspect", "timing"])
@pytest.mark.parametrize("name, why", [("empty.mcap", "is empty"), ("text.mcap", "MCAP magic")])
def test_empty_or_text_files_are_not_recordings(capsys, files, verb, name, why):
    """Before: timing said PASS with exit 0, inspect said 'truncated' with exit 3."""
    fails_cleanly(capsys, verb, str(files / name), expect=why)


def test_a_recording_without_syncs_has_no_timing_to_check(capsys, files):
    from legnet.records.recording import Recorder

    rec = Recorder(files / "nothing.mcap", config={}, seed=0)
    rec.close()
    fails_cleanly(capsys, "timing", str(files / "nothing.mcap"), expect="no sync frame")


@pytest.mark.parametrize("argv, expect", [
    (["inspect", "{d}"], "is a directory"),
    (["run", "--config", "{d}", "--duration", "1"], "is a directory"),
    (["run", "--clock", "virtual", "--duration", "0.1", "--calibration", "{d}"], "is a directory"),
    (["bench", "--out", "{d}"], "is a directory"),
    (["sysid", "{d}"], "is a directory"),
])
def test_a_directory_where_a_file_belongs(capsys, files, argv, expect):
    fails_cleanly(capsys, *[a.format(d=files / "folder") for a in argv], expect=expect)


def test_a_config_that_is_not_utf8(capsys, files):
    fails_cleanly(capsys, "budget", "--config", str(files / "latin1.toml"), expect="not UTF-8")


@pytest.mark.parametrize("content", [b"\x89MCAP0\r\n\x00\x01\x02binary", b"\xff\xfe\x00leg,strain"])
def test_sysid_on_a_binary_file(capsys, files, content):
    (files / "bench.mcap").write_bytes(content)
    fails_cleanly(capsys, "sysid", str(files / "bench.mcap"), "--no-stance", expect="not a CSV text file")


@pytest.mark.parametrize("mu", ["-1", "0", "nan", "inf"])
def test_sysid_rejects_a_friction_coefficient_that_is_not_positive(capsys, files, mu):
    (files / "bench.csv").write_text(CSV_HEADER + "0,1,0.17,0,1,0\n")
    fails_cleanly(capsys, "sysid", str(files / "bench.csv"), f"--mu={mu}", expect="--mu")


def test_sysid_refuses_to_write_over_its_own_benchtop_file(capsys, files):
    bench = files / "bench.csv"
    bench.write_text(CSV_HEADER + "0,1,0.17,0,1,0\n")
    before = bench.read_bytes()
    fails_cleanly(capsys, "sysid", str(bench), "--no-stance", "--out", str(bench), expect="is the benchtop file itself")
    assert bench.read_bytes() == before


@pytest.mark.parametrize("argv", [
    ["run", "--clock", "virtual", "--duration", "0.1", "--no-pose", "--record", "{m}/run.mcap"],
    ["bench", "--out", "{m}/bench.csv"],
    ["budget", "--plot", "{m}/cycle.png"],
    ["evaluate", "--plot", "{m}/fig.png"],
    ["master", "--link", "tcp://127.0.0.1:9", "--record", "{m}/m.mcap"],
])
def test_outputs_into_a_missing_folder_fail_before_any_work(capsys, files, argv):
    line = fails_cleanly(capsys, *[a.format(m=files / "missing") for a in argv], expect="does not exist")
    assert str(files / "missing") in line
    assert not (files / "missing").exists()


def test_a_plot_format_matplotlib_cannot_write(capsys, files):
    fails_cleanly(capsys, "budget", "--plot", str(files / "cycle.xyz"), expect="cannot draw a .xyz")


def test_sysid_writes_calibration_and_plot_all_or_none(capsys, files, monkeypatch):
    """Before: the calibration file was written, then the plot failed. Now a failed plot keeps the old calibration."""
    assert main(["bench", "--out", str(files / "bench.csv"), "--legs", "0"]) == 0
    cal = files / "calibration.json"
    cal.write_text('{"the": "previous calibration"}')
    import legnet.analysis.plots as plots

    def broken_plot(*args):
        raise OSError(28, "No space left on device", args[2])

    monkeypatch.setattr(plots, "sysid_plot", broken_plot)
    fails_cleanly(capsys, "sysid", str(files / "bench.csv"), "--no-stance", "--out", str(cal), "--plot",
                  str(files / "fig4.png"), expect="No space left on device")
    assert json.loads(cal.read_text()) == {"the": "previous calibration"}
    assert sorted(p.name for p in files.iterdir() if p.name.startswith(".")) == []  # no temporary file left behind
    monkeypatch.undo()
    assert main(["sysid", str(files / "bench.csv"), "--no-stance", "--out", str(cal), "--plot", str(files / "fig4.png")]) == 0
    assert "legs" in json.loads(cal.read_text()) and (files / "fig4.png").read_bytes()[:4] == b"\x89PNG"


def test_csv_strain_paths_resolve_against_the_config_files_folder(files, tmp_path, monkeypatch):
    from legnet.config import load

    conf = files / "conf"
    conf.mkdir()
    (conf / "walk.csv").write_text("t,leg0\n0,100\n1,200\n")
    (conf / "bench.toml").write_text('[slaves.source]\nkind = "csv"\npath = "walk.csv"\ncolumn = "leg0"\ntime_column = "t"\n'
                                     '[slaves.unit.2.source]\nkind = "csv"\npath = "walk.csv"\ncolumn = "leg0"\n'
                                     'rate_hz = 300.0\n')
    monkeypatch.chdir(files / "folder")  # somewhere else: the CSV is not here
    cfg = load(conf / "bench.toml")
    assert cfg.slaves[0].source["path"] == str(conf / "walk.csv") == cfg.slaves[2].source["path"]


@pytest.mark.parametrize("n_slaves", [4, 8])
def test_a_network_of_other_than_six_slaves_runs_and_says_why_the_pose_is_off(capsys, tmp_path, n_slaves):
    """Before: the default `legnet run` (with the live pose) crashed for any n_slaves but 6, though 1..15 are allowed."""
    (tmp_path / "n.toml").write_text(f"[protocol]\nn_slaves = {n_slaves}\n")
    rc = main(["run", "--clock", "virtual", "--duration", "0.5", "--quiet", "--json", "--config", str(tmp_path / "n.toml")])
    out = capsys.readouterr()
    s = json.loads(out.out)
    assert rc == 0 and len(s["slaves"]) == n_slaves and all(c["ok"] == 150 for c in s["slaves"].values())
    assert "n_slaves is " + str(n_slaves) in s["pose"]["off"] and "pose estimator off" in out.err


@pytest.mark.parametrize("verb", ["slaves", "master"])
def test_a_taken_listening_port_fails_at_once_in_one_line(verb):
    """Before: the listener retried its bind with back-off until --duration ended, and the run then said no peer came.
    The subprocess's timeout (far below --duration) is what a retrying listener would run into."""
    import socket
    import subprocess
    import sys

    with socket.create_server(("127.0.0.1", 0)) as taken:
        url = f"tcp-listen://127.0.0.1:{taken.getsockname()[1]}"
        out = subprocess.run([sys.executable, "-m", "legnet", verb, "--link", url, "--duration", "3600"],
                             capture_output=True, text=True, timeout=120)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and lines[0].startswith(f"legnet: {url}: cannot listen there: "), out.stderr


@pytest.mark.parametrize("argv, final", [(["budget", "--plot", "/proc/cycle.png"], "/proc/cycle.png"),
                                         (["codegen", "c", "--out", "/proc"], "/proc"),
                                         (["bench", "--out", "/proc/bench.csv", "--legs", "0"], "/proc/bench.csv")])
def test_an_output_where_no_file_can_be_made_names_the_users_path(capsys, argv, final):
    """/proc takes no new file, even from root (whom os.access lets write anywhere): the one line names the path the
    user gave, never the temporary file beside it."""
    line = fails_cleanly(capsys, *argv, expect=final)
    assert ".partial" not in line and "legnet_protocol." not in line.replace("legnet_protocol.h", ""), line


def test_outputs_follow_the_umask(tmp_path):
    """Outputs get 0666 less the umask, as any file the user makes; a temporary file made by mkstemp would be 0600."""
    import os
    import stat

    from host.forceplate import write_forceplate_csv
    from legnet.analysis.sweep import write_json_atomic

    old = os.umask(0o027)
    try:
        assert main(["codegen", "c", "--out", str(tmp_path)]) == 0
        assert main(["budget", "--plot", str(tmp_path / "cycle.png")]) == 0
        write_json_atomic(tmp_path / "summary.json", {"a": 1})
        write_forceplate_csv(tmp_path / "plate.csv", [0.0, 0.001], [1.0, 2.0], [0.0, 0.0])
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert modes == {"legnet_protocol.h": 0o640, "cycle.png": 0o640, "summary.json": 0o640, "plate.csv": 0o640}


@pytest.mark.parametrize("toml, section", [("run = 3\n", "[run]"), ("slaves = 3\n", "[slaves]"),
                                           ("link = [1, 2]\n", "[link]")])
def test_a_section_given_as_a_value_is_one_line(capsys, tmp_path, toml, section):
    """Before: `run = 3` (a value where the [run] table belongs) was a traceback in every verb that sets an option
    over the file (AttributeError: 'int' object has no attribute 'update'), `slaves = 3` one in all of them."""
    (tmp_path / "c.toml").write_text(toml)
    for argv in (["budget"], ["run", "--clock", "virtual", "--duration", "0.1", "--quiet"]):
        fails_cleanly(capsys, *argv, "--config", str(tmp_path / "c.toml"), expect=f"{section} must be a table")


@pytest.mark.parametrize("argv", [["master", "--link", "tcp://127.0.0.1:1", "--duration", "0.5", "--quiet"],
                                  ["bridge", "tcp://127.0.0.1:1", "tcp://127.0.0.1:1", "--duration", "0.5"]])
def test_a_failed_run_keeps_the_recording_that_was_there(capsys, tmp_path, argv):
    """Before: `--record old.mcap` on a link that never came up truncated old.mcap and left a recording of nothing
    in its place (exit 2 all the same)."""
    old = tmp_path / "old.mcap"
    old.write_bytes(b"the previous recording")
    rc = main([*argv, "--record", str(old)])
    err = capsys.readouterr().err
    assert rc == 2 and err.splitlines()[-1].startswith("legnet: tcp://127.0.0.1:1 never came up"), err
    assert old.read_bytes() == b"the previous recording"
    assert [p.name for p in tmp_path.iterdir()] == ["old.mcap"]  # nothing left beside it


def test_a_run_that_ends_replaces_the_old_recording(capsys, tmp_path):
    old = tmp_path / "old.mcap"
    old.write_bytes(b"the previous recording")
    assert main(["run", "--clock", "virtual", "--duration", "0.1", "--quiet", "--no-pose", "--record", str(old)]) == 0
    assert old.read_bytes()[:5] == b"\x89MCAP" and [p.name for p in tmp_path.iterdir()] == ["old.mcap"]


@pytest.mark.parametrize("path", ["/proc/run.mcap", "/sys/run.mcap"])
def test_a_recording_where_no_file_can_be_made_names_the_option(capsys, path):
    fails_cleanly(capsys, "run", "--clock", "virtual", "--duration", "0.1", "--quiet", "--record", path,
                  expect=f"--record {path}: cannot write there")


@pytest.mark.parametrize("name, content, expect", [
    ("elf.csv", b"\x7fELF\x02\x01\x01\x00\x00\x00" * 50, "a binary file, not a capture"),
    ("elf.vcd", b"\x7fELF\x02\x01\x01\x00\x00\x00" * 50, "a binary file, not a capture"),
    ("inf.csv", b"rxd,txd,key\n1,inf,0\n1,1,0\n", "row 1: not numbers: '1,inf,0'"),
    ("huge.csv", b"Time,rxd,txd,key\n1e400,1,1,0\n", "row 1: not numbers"),
    ("back.csv", b"Time,rxd,txd,key\n1,1,1,0\n0.5,1,1,0\n", "row 2: time '0.5' goes back"),
    ("noend.vcd", b"$timescale 1 us\n", "not a value change dump"),
    ("back.vcd", b"$timescale 1 us $end\n$var wire 1 ! rxd $end\n$enddefinitions $end\n#5\n1!\n#3\n0!\n", "goes back"),
    ("bigtime.vcd", b"$var wire 1 ! rxd $end\n$enddefinitions $end\n#1" + b"9" * 400 + b"\n1!\n", "bad time"),
])
def test_a_capture_that_is_not_one_is_one_line(capsys, tmp_path, name, content, expect):
    """Before: a value of inf or a time of 1e400 (OverflowError), a $timescale without its $end (ValueError) were
    tracebacks; a binary file's bytes were printed to the terminal as 'not numbers'; times going back were analysed."""
    (tmp_path / name).write_bytes(content)
    line = fails_cleanly(capsys, "timing", str(tmp_path / name), "--samplerate", "1e6", expect=expect)
    assert line.isprintable()


@pytest.mark.parametrize("extra, expect", [(["--samplerate", "inf"], "--samplerate inf"),
                                           (["--plot", "{d}/t.png"], "--plot is for a recording")])
def test_capture_options_that_cannot_apply(capsys, tmp_path, extra, expect):
    """Before: --samplerate inf was taken (every sample at time 0), and --plot with a capture was silently ignored."""
    (tmp_path / "c.csv").write_text("rxd,txd,key\n1,1,0\n1,1,0\n")
    fails_cleanly(capsys, "timing", str(tmp_path / "c.csv"), *[a.format(d=tmp_path) for a in extra], expect=expect)
    assert not (tmp_path / "t.png").exists()


@pytest.mark.parametrize("flag, value", [("--drift-ppm", "nan"), ("--jitter-us", "inf"), ("--jitter-us", "-5"),
                                         ("--usb-latency-us", "nan"), ("--margin", "nan"), ("--margin", "-1"),
                                         ("--margin", "1")])
def test_budget_figures_out_of_range(capsys, flag, value):
    """Before: each was taken, and the report computed with it (a nan drift failed the verdict, 'nan ppm'; a margin of
    -1 passed it, 'limits at -100 % margin'; a negative jitter passed the jitter check)."""
    fails_cleanly(capsys, "budget", f"{flag}={value}", expect=f"{flag} {value}")


def test_emulated_boards_options_out_of_range(capsys, tmp_path):
    """Before: --lag-us -5 was handed to legnet-avr-board, whose usage text came back as the one line ('did not
    start: usage: ...'); --vcd naming a directory was 'did not start: no READY'."""
    from legnet.boards.avr import vcd_path
    from legnet.links.url import LinkError

    fails_cleanly(capsys, "slaves", "--avr", "--link", "pty://", "--lag-us=-5", "--duration", "1", expect="--lag-us -5")
    with pytest.raises(LinkError, match="is a directory"):
        vcd_path(str(tmp_path))


@pytest.mark.parametrize("path, expect", [("/bin/ls", "/bin/ls: not a CSV text file (byte"),
                                          ("{d}", "{d}: Is a directory")])
def test_a_csv_strain_source_that_is_not_a_csv_file(capsys, files, path, expect):
    """Before: Python's own words, "'utf-8' codec can't decode byte 0xd0 in position 24: invalid continuation byte"
    and "[Errno 21] Is a directory: '...'"."""
    d = str(files / "folder")
    (files / "src.toml").write_text(f'[slaves.source]\nkind = "csv"\npath = "{path.format(d=d)}"\ncolumn = "a"\n'
                                    'rate_hz = 300.0\n')
    fails_cleanly(capsys, "budget", "--config", str(files / "src.toml"), expect="slaves.source: " + expect.format(d=d))


def test_plot_checks_its_output_and_calibration_before_reading_the_recording(capsys, files):
    """Before: `plot` read the whole recording (seconds for a large one) and only then found that --out's folder was
    missing; a --calibration file that was binary was ignored (exit 0) when the recording had its estimates."""
    (files / "garbage.mcap").write_bytes(b"\x00" * 64)
    fails_cleanly(capsys, "plot", str(files / "garbage.mcap"), "--figure", "link", "--out",
                  str(files / "missing" / "f.png"), expect="does not exist")
    rec = str(files / "r.mcap")
    assert main(["run", "--clock", "virtual", "--duration", "0.2", "--quiet", "--record", rec]) == 0
    capsys.readouterr()
    (files / "cal.json").write_bytes(b"\x7fELF\x02\x01\x01\x00\xff\xfe")
    fails_cleanly(capsys, "plot", rec, "--figure", "pose", "--calibration", str(files / "cal.json"),
                  "--out", str(files / "p.png"), expect="not UTF-8")
    assert not (files / "p.png").exists()


@pytest.mark.parametrize("argv, expect", [
    (["--to", "csv", "--out", "{d}/missing/x.csv"], "does not exist"),
    (["--to", "csv", "--out", "{d}/missing/x", "--channels", "cycles", "frames"], "does not exist"),
    (["--to", "csv", "--out", "{d}/folder"], "is a folder"),
    (["--layout", "{d}/folder"], "is a directory"),
])
def test_export_checks_its_outputs_before_reading_the_recording(capsys, files, argv, expect):
    """Before: the first pass read the whole recording before --out or --layout was looked at (this 'recording' is
    not one: its error came first)."""
    (files / "garbage.mcap").write_bytes(b"\x00" * 64)
    fails_cleanly(capsys, "export", str(files / "garbage.mcap"), *[a.format(d=files) for a in argv], expect=expect)


@pytest.mark.parametrize("sig, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_an_interrupted_replay_prints_what_it_replayed_and_says_so(capsys, files, monkeypatch, sig, status):
    """Before: Ctrl-C (or SIGTERM) part-way printed the partial summary, its digests those of the records replayed so
    far, with exit status 0, as a whole replay. The signal is sent from inside the replay, at its 100th record."""
    import os
    import signal

    from legnet.records import replay as replay_module

    rec = str(files / "r.mcap")
    assert main(["run", "--clock", "virtual", "--duration", "1", "--quiet", "--no-pose", "--record", rec]) == 0
    capsys.readouterr()
    publish = replay_module.RecordPlayer._publish

    def publish_then_signal(self, record):
        publish(self, record)
        if self.cycles == 100:
            os.kill(os.getpid(), getattr(signal, sig))

    monkeypatch.setattr(replay_module.RecordPlayer, "_publish", publish_then_signal)
    assert main(["replay", rec, "--fast", "--no-pose", "--json"]) == status
    summary = json.loads(capsys.readouterr().out)
    assert summary["interrupted"] is True and 100 <= summary["cycles"] < 300
    monkeypatch.undo()
    assert main(["replay", rec, "--fast", "--no-pose", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["interrupted"] is False and summary["cycles"] == 300


@pytest.mark.parametrize("argv, expect", [
    (["master", "--link", "pty://", "--duration", "0.5", "--health-interval=nan"], "--health-interval nan"),
    (["master", "--link", "pty://", "--duration", "0.5", "--health-interval=-1"], "--health-interval -1"),
    (["master", "--link", "pty://", "--duration", "0.5", "--health-interval=inf"], "--health-interval inf"),
    (["conformance", "tcp://127.0.0.1:1", "--timeout=inf"], "--timeout inf"),
])
def test_bench_intervals_out_of_range(capsys, argv, expect):
    """Before: a --health-interval of nan or -1 turned the health reads off without a word, inf kept them from ever
    happening; conformance --timeout inf waited for an absent target for ever."""
    fails_cleanly(capsys, *argv, expect=expect)


def test_a_remote_slave_whose_link_never_came_up_is_an_error(capsys):
    """Before: `run --remote-slave 0=URL` with nothing at URL ran to its end, the slot 100 % missing, exit 0."""
    fails_cleanly(capsys, "run", "--duration", "0.3", "--quiet", "--no-pose", "--remote-slave", "0=tcp://127.0.0.1:1",
                  expect="tcp://127.0.0.1:1 never came up during the run")


@pytest.mark.parametrize("argv, expect", [
    (["evaluate", "--recording", "{f}", "--plot", "{d}/e.png"], "--plot is for a run"),
    (["evaluate", "--recording", "{f}", "--calibration", "{d}/c.json", "--truth", "camera"], "--calibration, --truth are"),
    (["timing", "{f}", "--config", "{d}/c.toml"], "--config are for a logic-analyzer capture"),
])
def test_options_a_recording_cannot_use_are_refused_not_dropped(capsys, files, argv, expect):
    """Before: evaluate --recording took --plot (and wrote none), --calibration, --truth, --config ... and ignored them;
    timing on a recording ignored --config (a capture's protocol), exit 0 all the same."""
    rec = files / "r.mcap"
    rec.write_bytes(b"\x89MCAP0\r\n")  # refused before it is read
    fails_cleanly(capsys, *[a.format(f=rec, d=files) for a in argv], expect=expect)
    assert not (files / "e.png").exists()


def test_codegen_names_the_header_that_is_a_directory(capsys, files):
    """Before: '--out DIR: Is a directory', of the folder it asks for, when the directory was DIR/legnet_protocol.h."""
    (files / "folder" / "legnet_protocol.h").mkdir()
    fails_cleanly(capsys, "codegen", "c", "--out", str(files / "folder"),
                  expect=f"{files / 'folder' / 'legnet_protocol.h'}: Is a directory")
