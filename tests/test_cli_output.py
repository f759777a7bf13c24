"""Output of the verbs: examples in every --help, one JSON object with --json or a human table, quiet when piped,
conformance clause by clause."""
import json
import shlex
import subprocess
import sys

from legnet.cli.main import build_parser
from legnet.cli.output import render_summary

LEGNET = [sys.executable, "-m", "legnet"]


def _verbs():
    parser = build_parser()
    return next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices


def test_every_verbs_help_has_examples_that_use_its_own_options():
    for verb, p in _verbs().items():
        text = p.format_help()
        assert "examples:" in text, verb
        examples = text.split("examples:", 1)[1]
        options = {s for a in p._actions for s in a.option_strings}
        lines = [ln.split("#")[0] for ln in examples.splitlines() if ln.strip().startswith("legnet ")]
        assert any(shlex.split(ln)[1] == verb for ln in lines), verb
        for ln in lines:
            words = shlex.split(ln.replace("&", ""))
            if words[1] != verb:
                continue
            for w in words[2:]:
                if w.startswith("--"):
                    assert w.split("=")[0] in options, f"legnet {verb} --help: example uses unknown {w}"


def test_every_verb_but_the_terminal_ui_has_json():
    for verb, p in _verbs().items():
        if verb != "monitor":
            assert "--json" in {s for a in p._actions for s in a.option_strings}, verb


def test_role_summary_table_and_json():
    s = {"cycles": 600, "clock": "realtime", "link": {"url": "tcp://127.0.0.1:1", "frames_in": 10},
         "slaves": {"0": {"ok": 590, "missing": 10}, "1": {"ok": 600, "missing": 0}},
         "gaps": [{"from_cycle": 3, "to_cycle": 12, "seconds": 0.033}], "stream_digest": "ab12"}
    text = render_summary(s)
    lines = text.splitlines()
    assert lines[0] == "cycles 600  clock realtime  stream_digest ab12"
    assert "link: url tcp://127.0.0.1:1, frames_in 10" in lines
    i = lines.index("slaves:")
    assert lines[i + 1].split() == ["ok", "missing"] and lines[i + 2].split() == ["0", "590", "10"]
    assert "gaps: 1" in lines and "  from_cycle 3, to_cycle 12, seconds 0.033" in lines
    assert not text.lstrip().startswith("{")


def test_json_is_one_object_and_no_progress_bar_when_piped(recorded_run):
    f, live = recorded_run
    out = subprocess.run(LEGNET + ["replay", str(f), "--fast", "--json", "--no-pose"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""  # no progress bar, no status: piped
    assert out.stdout.count("\n") == 1 and json.loads(out.stdout)["stream_digest"] == live["stream_digest"]
    out = subprocess.run(LEGNET + ["run", "--clock", "virtual", "--duration", "0.5", "--json", "--no-pose"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.count("\n") == 1 and json.loads(out.stdout)["cycles"] == 150


def test_conformance_reports_each_clause_as_it_finishes():
    out = subprocess.run(LEGNET + ["conformance", "virtual://", "-k", "every_sync or truncated_and_corrupted"],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    rows = [ln for ln in lines if ln.startswith("SPEC ")]
    assert len(rows) == 2 and {r.split()[1] for r in rows} == {"7.1", "5.7"}
    assert lines[-1].startswith("2 pass, 0 marginal, 0 fail")
    assert len(set(rows)) == len(rows)  # each clause once, not again at the end
