"""`legnet budget`: the protocol's timing budget, from its own definitions."""
import json
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from protocol.budget import analyse, max_rate_hz, max_slaves, min_baud
from protocol.coding import undetected_symbol_error_probability
from protocol.params import ProtocolParams
from protocol.schedule import CycleSchedule

SPEC = (Path(__file__).parent.parent / "protocol" / "SPEC.md").read_text()


def test_default_budget_closes_with_a_quarter_free_and_matches_spec_table():
    b = analyse(ProtocolParams())
    assert b["verdict"] == "pass" and b["bottleneck"] is None
    assert b["slack_fraction"] >= 0.25
    table = re.search(r"5\.8 The budget of one cycle.*?\n\n(\|.*?)\n\n", SPEC, re.S).group(1)
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]] for r in table.splitlines()[2:]}
    sync = b["frames"][0]
    assert rows["sync frame (PRE SYNC SEQ MGMT)"][:3] == [str(sync["chars"]), str(sync["bits_on_air"]), str(sync["end_ns"] // 1000)]
    assert rows["turnaround"][2] == str(int(sync["guard_after_ns"] / 1000))
    slot = b["frames"][1]
    assert rows["slot 0..5: reply + guard, each"][2] == f"{(slot['end_ns'] - slot['start_ns']) // 1000} + {slot['guard_after_ns'] // 1000}"
    assert rows["**used**"][1:3] == [f"{b['used_bit_times']:g}", f"{b['used_ns'] // 1000}"]
    assert rows["**slack**"][2] == f"{b['slack_ns'] / 1000:.1f}"
    assert f"**{100 * b['slack_fraction']:.1f} % of the cycle**" in rows["**slack**"][3]
    # bit breakdown adds up, and matches SPEC's prose
    total = {k: sum(f[k] for f in b["frames"]) for k in ("preamble_bits", "framing_bits", "coding_bits", "control_bits", "payload_bits", "bits_on_air")}
    assert total == {"preamble_bits": 10, "framing_bits": 20, "coding_bits": 18, "control_bits": 8, "payload_bits": 54, "bits_on_air": 110}
    assert "Payload efficiency (sample bits over bits on air) is 32.7 %" in SPEC
    assert b["payload_efficiency"] == pytest.approx(36 / 110)


def test_per_slave_ages_and_margins():
    b = analyse(ProtocolParams(), drift_ppm=1000)
    ages = [s["sample_age_ns"] for s in b["per_slave"]]
    assert ages == sorted(ages) and ages[0] == 660_000 and ages[-1] == 1_810_000
    # drift eats the margin, more for the later slots
    margins = [s["margin_ns"] for s in b["per_slave"]]
    assert margins == sorted(margins, reverse=True) and margins[0] < 10_000
    assert b["record_age_ns"] == 2_055_000


def test_verdict_names_the_bottleneck():
    fast = analyse(ProtocolParams(cycle_hz=400))
    assert fast["verdict"] == "fail" and "sample replies" in fast["bottleneck"]
    drift = analyse(ProtocolParams(), drift_ppm=20_000)
    assert drift["verdict"] == "fail" and "guard" in drift["bottleneck"]
    jitter = analyse(ProtocolParams(), timer_jitter_us=2000)
    assert jitter["verdict"] == "fail" and "jitter" in jitter["bottleneck"]
    assert analyse(ProtocolParams(), required_margin=0.3)["verdict"] == "fail"


def test_limits_are_the_edges_where_the_verdict_flips():
    p = ProtocolParams()
    rate = max_rate_hz(p, 0.25)
    s = CycleSchedule(p)
    assert rate == pytest.approx(0.75e9 / s.used_ns)
    assert CycleSchedule(replace(p, cycle_hz=rate * 0.999)).slack_ns >= 0.25 * 1e9 / (rate * 0.999) - 1
    n = max_slaves(p, 0.25)
    assert n == 6
    assert CycleSchedule(replace(p, n_slaves=n + 1)).slack_ns < 0.25 * s.period_ns
    baud = min_baud(p, 0.25)
    ok, bad = CycleSchedule(replace(p, baud=baud)), CycleSchedule(replace(p, baud=baud - 1))
    assert ok.slack_ns >= 0.25 * ok.period_ns and bad.slack_ns < 0.25 * bad.period_ns


def test_alternatives_show_why_the_design_is_what_it_is():
    """background.md#radio: per-slave polling, Manchester and per-frame preambles do not close at 300 Hz with six slaves."""
    alts = {a["scheme"]: a for a in analyse(ProtocolParams())["alternatives"]}
    assert alts["this protocol"]["closes"]
    for scheme in ("per-slave polling", "Manchester coding", "preamble on every frame"):
        assert not alts[scheme]["closes"], scheme
        assert alts[scheme]["max_rate_hz"] < 300


def test_undetected_figures_are_the_spec_formula():
    b = analyse(ProtocolParams(), ber=1e-4)
    p = undetected_symbol_error_probability(1e-4)["to_data"]
    assert b["p_undetected_per_sample"] == pytest.approx(p)
    assert b["undetected_per_hour"] == pytest.approx(p * 1800 * 3600)


def test_budget_cli_json_and_flags(tmp_path):
    out = subprocess.run([sys.executable, "-m", "legnet", "budget", "--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    b = json.loads(out.stdout)
    assert b["verdict"] == "pass" and b["params"]["cycle_hz"] == 300.0 and b["slack_fraction"] >= 0.25
    png = tmp_path / "cycle.png"
    out = subprocess.run([sys.executable, "-m", "legnet", "budget", "--rate", "400", "--slaves", "5", "--baud", "60000",
                          "--bits", "6", "--plot", str(png)], capture_output=True, text=True, timeout=60)
    assert "5 slaves, 400 Hz, 60000 baud" in out.stdout
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    out = subprocess.run([sys.executable, "-m", "legnet", "budget", "--rate", "400"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "FAIL" in out.stdout
    out = subprocess.run([sys.executable, "-m", "legnet", "budget", "--slaves", "40"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "protocol.n_slaves" in out.stderr


def test_the_key_up_must_fit_the_guard_and_the_turnaround():
    """SPEC 5.3 (1.1): a slave keys up 12 us before its slot, inside the guard after the previous reply (both jittered)
    and, for slot 0, inside the turnaround."""
    def check(**kw):
        b = analyse(ProtocolParams(**kw))
        return next(c["ok"] for c in b["checks"] if c["check"] == "slave key-up fits the guard"), b

    assert check()[0]
    assert check(slot_guard_us=22.0)[0]  # 12 + 2 x 5 = 22: just fits
    ok, b = check(slot_guard_us=21.0, reply_jitter_us=5.0)
    assert not ok and b["verdict"] == "fail" and "key-up" in b["bottleneck"]
    assert not check(turnaround_us=11.0)[0]
