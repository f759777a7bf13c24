"""The C master firmware (firmware_sim/avr/main_master_avr.c) on the emulated ATmega1284P in front of six slaves, in
lock-step: flash and RAM (avr-size), how fast the emulation runs (x real time), the host line's load, and the
transmitter key's lead. The slaves are the Python models, or with --avr-slaves six C slave boards (legnet-avr-board
--lockstep): seven emulated MCUs on one time line.

    .venv/bin/python benchmarks/bench_avr_master.py [--cycles 3000] [--avr-slaves]
"""
from __future__ import annotations

import argparse
import random
import sys
import time
from collections import Counter

from firmware_sim.adc import AdcModel, AdcParams
from firmware_sim.slave import SlaveFirmware
from firmware_sim.sources import SineStrain
from legnet.boards import avr
from legnet.boards.avr_master import build_master, run_with_slaves
from protocol.params import ProtocolParams


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000, help="cycles (default 3000 = 10 s)")
    ap.add_argument("--avr-slaves", action="store_true", help="six emulated C slave boards instead of the Python models")
    args = ap.parse_args()
    missing = avr.missing_tools()
    if missing:
        print(f"needs {', '.join(missing)}: {avr.INSTALL_HINT}", file=sys.stderr)
        return 2
    build = build_master()
    size = avr.firmware_size(build.firmware)
    params = ProtocolParams()
    if args.avr_slaves:
        slaves = avr.LockstepHarness(avr.build(), [avr.eeprom_image(i, True, 0) for i in range(6)])
        for i in range(6):
            slaves.strain(i, 0, avr.front_end_uv(240.0 + 96.0 * i))
    else:
        slaves = [SlaveFirmware(i, params, SineStrain(300.0, 2.0 + i, 768.0),
                                AdcModel(AdcParams(noise_ue_rms=0.0), 6, random.Random(i))) for i in range(6)]
    t = time.perf_counter()
    try:
        run = run_with_slaves(slaves, args.cycles, params, build=build)
    finally:
        if args.avr_slaves:
            slaves.close()
    wall = time.perf_counter() - t
    emulated = run.stats["cycles"] / 16e6
    status = Counter(s.name for r in run.records for s in r.status)
    print(f"master firmware: flash {size['flash']} B, RAM {size['ram']} B (ATmega1284P: 128 KB, 16 KB)")
    who = "six C slave boards" if args.avr_slaves else "six Python slave models"
    print(f"{len(run.records)} cycles with {who}, {emulated:.2f} s emulated in {wall:.2f} s wall: "
          f"{emulated / wall:.2f}x real time")
    print(f"samples: {dict(status)}; host line: {run.stats['host_bytes_out'] / emulated:.0f} B/s of 50000, "
          f"bad frames {run.reader.bad_frames}")
    print(f"key lead {run.stats['key_lead_us_min']:.2f} .. {run.stats['key_lead_us_max']:.2f} us, "
          f"unkeyed {run.stats['unkeyed_frames']}, cut {run.stats['key_short_frames']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
