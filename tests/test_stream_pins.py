"""Pinned stream digests of seeded virtual runs: an optimisation must never change the stream.

The digest of a seeded `--clock virtual` run changes only when the protocol itself changes (docs/decisions.md#time). These pins were
taken before the performance work started; when the protocol changes, re-pin in the same merge with a commit message
saying which protocol change moved them: `python tests/test_stream_pins.py` prints the current values in the PINS layout.
Each scenario exercises another path of the data path: the clean link, bit errors in Gilbert-Elliott bursts (radio error
streams, corrupt replies, lost syncs, the SEQ flywheel), management transactions (reads, writes, a broadcast, a mode
change, a bad register, a slot moved onto another's: collisions), and faulty slaves (drops, corruption, late replies, a stuck sample, an uncalibrated unit, a
drifting oscillator).
"""
from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys

import pytest

from firmware_sim.slave import SlaveFaults
from legnet.clocks import VirtualClock
from legnet.config import from_dict
from legnet.master import ManagementError
from legnet.network import VirtualNetwork
from protocol.mgmt import BROADCAST, Mode, Reg

N_CYCLES = 900  # 3 s of link time each

SCENARIOS = {
    "ber0": {"run": {"seed": 0}},
    "ber1e-3_bursts": {"run": {"seed": 7}, "link": {"ber": 1e-3, "burst_ber": 0.05, "mean_good_ms": 40.0, "mean_bad_ms": 0.8}},
    "mgmt": {"run": {"seed": 3}, "link": {"ber": 2e-4}},
    "faults": {"run": {"seed": 5}, "link": {"ber": 1e-4},
               "slaves": {"unit": {"0": {"calibrated": False}, "1": {"clock_ppm": 3000.0}, "4": {"clock_ppm": -2500.0}}}},
}


async def _management(net) -> list:
    """A fixed script of transactions, one after the other as a host would issue them; what each returned."""
    m, out = net.master, []
    steps = [
        ("read", 1, Reg.PROTOCOL_VERSION, None), ("write", 2, Reg.ADC_GAIN, 5000), ("read", 2, Reg.ADC_GAIN, None),
        ("write", 4, Reg.MODE, int(Mode.TEST_PATTERN)), ("read", 3, 0x0F, None), ("write", 0, Reg.FIRMWARE_ID, 1),
        ("write", BROADCAST, Reg.CAL_0 + 2, 0x1234), ("read", 5, Reg.CAL_0 + 2, None), ("read", 0, Reg.RX_ERRORS, None),
        ("write", 4, Reg.MODE, int(Mode.RUN)), ("read", 4, Reg.STATUS, None),
        ("write", 1, Reg.SLOT, 2), ("read", 2, Reg.MGMT_ERRORS, None), ("write", 1, Reg.SLOT, 1),  # a collision in slot 2
    ]
    for op, address, register, value in steps:
        try:
            r = await (m.read_register(address, register) if op == "read" else m.write_register(address, register, value))
            out.append(None if r is None else [int(r.status), int(r.value)])
        except ManagementError:
            out.append("failed")
    return out


def run_scenario(name: str) -> dict:
    cfg = from_dict({**SCENARIOS[name], "run": {"clock": "virtual", **SCENARIOS[name]["run"]}})
    clock = VirtualClock()
    net = VirtualNetwork(cfg, clock)
    if name == "faults":
        net.slaves[2].faults = SlaveFaults(drop_p=0.1)
        net.slaves[3].faults = SlaveFaults(corrupt_p=0.1)
        net.slaves[4].faults = SlaveFaults(stuck_sample=True)
        net.slaves[5].faults = SlaveFaults(late_reply_ns=60_000)
    result = {}

    async def body(net):
        if name == "mgmt":
            result["mgmt"] = await _management(net)

    async def main():
        async with asyncio.TaskGroup() as tg:
            tg.create_task(body(net))
            await net.run(N_CYCLES)

    clock.run(main)
    s = net.summary(0.0)
    result.update(digest=s["stream_digest"], radio=s["radio"], undetected=s["undetected_errors"],
                  counters={k: [c[k] for c in net.master.counters] for k in ("ok", "missing", "corrupt", "late")})
    return result


PINS = {
    'ber0': {"digest": "7f957789c4792733d57d38f63749e1f1200ea0445edcbaff0b1331dbc5df2bb5", "radio": {"frames": 6305, "collisions": 0, "bit_errors": 0}, "undetected": 0, "counters": {"ok": [900, 900, 900, 900, 900, 900], "missing": [0, 0, 0, 0, 0, 0], "corrupt": [0, 0, 0, 0, 0, 0], "late": [0, 0, 0, 0, 0, 0]}},
    'ber1e-3_bursts': {"digest": "7d6725ea26a8e6f292c2da1ae39774cdcaede1c601a122b1d7a8b7aad331cb4c", "radio": {"frames": 6202, "collisions": 0, "bit_errors": 558}, "undetected": 4, "counters": {"ok": [873, 873, 857, 864, 863, 871], "missing": [14, 13, 25, 14, 24, 13], "corrupt": [13, 14, 18, 22, 13, 16], "late": [0, 0, 0, 0, 0, 0]}},
    'mgmt': {"mgmt": [[0, 257], [0, 5000], [0, 5000], [0, 2], [1, 0], [2, 19457], None, [0, 0], [0, 0], [0, 1], [0, 1], [0, 2], [0, 0], [0, 1]], "digest": "1682d1b74c2f84d94317f4a5d57ed3b68f814fcf2c0a048f8801c3defc1c11f6", "radio": {"frames": 6382, "collisions": 25, "bit_errors": 58}, "undetected": 1, "counters": {"ok": [892, 870, 874, 893, 897, 897], "missing": [5, 28, 1, 3, 1, 1], "corrupt": [3, 2, 25, 4, 2, 2], "late": [0, 0, 0, 0, 0, 0]}},
    'faults': {"digest": "c5d2ea5cd3f913ac04d3228b2fae8ad70441d6eeeec10f0c196b84a6d83df0bd", "radio": {"frames": 6205, "collisions": 0, "bit_errors": 29}, "undetected": 0, "counters": {"ok": [0, 900, 804, 801, 898, 0], "missing": [1, 0, 95, 1, 1, 2], "corrupt": [0, 0, 1, 98, 1, 1], "late": [0, 0, 0, 0, 0, 897]}},
}

# `legnet run --clock virtual --duration 2 --json --quiet` (the default run: live pose on the virtual calibration)
# re-pinned when the pose became valid only with its stance legs loaded and steady (host/estimator.py load check) and
# the master's lead-in grew to LOCK_SYNCS - 1 = 5 syncs (SPEC 5.9); and when the stance refiner (host/stance.py
# StanceRefiner) moved some support calls at touch-down and lift-off: the chained yaw and position of the last pose
CLI_PIN = {"digest": "12a04b69f534db5ffe4a48ca339af1634026ed9edd29c6e0ec8d8d2e11542a0a", "estimates": 600, "valid": 250, "last_valid": {"cycle": 596, "roll_deg": -0.458345185, "pitch_deg": -0.7042614, "yaw_deg": -0.480666494, "height_mm": 161.978042586, "position_m": [0.654218676, 0.002611813, 0.161978043]}}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_seeded_stream_is_pinned(name):
    got = run_scenario(name)
    assert got == PINS[name], f"stream of scenario {name} changed: {json.dumps(got)}"


def cli_default_run(env: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, "-m", "legnet", "run", "--clock", "virtual", "--duration", "2", "--json", "--quiet"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    last = s["pose"]["last_valid"]
    # pose figures rounded to 1e-9: the batch and streaming estimator paths agree to ~1e-14, not to the last bit
    return {"digest": s["stream_digest"], "estimates": s["pose"]["estimates"], "valid": s["pose"]["valid"],
            "last_valid": {k: (round(v, 9) if isinstance(v, float) else [round(x, 9) for x in v] if isinstance(v, list) else v)
                           for k, v in last.items()}}


def test_default_cli_run_is_pinned(tmp_path):
    """The same output whether the default calibration is built (a cold cache) or read back (a warm one)."""
    env = {**os.environ, "LEGNET_CACHE_DIR": str(tmp_path)}
    for state in ("cold", "warm"):
        got = cli_default_run(env)
        assert got == CLI_PIN, f"default run ({state} calibration cache) changed: {json.dumps(got)}"
        assert len(list(tmp_path.glob("calibration-*.json"))) == 1


if __name__ == "__main__":  # print the current values, to re-pin after a protocol change
    print("PINS = {")
    for n in SCENARIOS:
        print(f"    {n!r}: {json.dumps(run_scenario(n))},")
    print("}")
    print(f"CLI_PIN = {json.dumps(cli_default_run())}")
