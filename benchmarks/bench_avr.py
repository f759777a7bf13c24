"""The AVR reference firmware on the emulated bench board: flash and RAM (avr-size), worst-case cycles of its
interrupt paths measured in the emulator under a management workload, the transmitter key's lead, and how fast the
lock-step emulation runs. With --realtime, also six boards behind TCP answering `legnet master` in real time: the
input delays the harness saw and the fraction of samples that landed in their slots.

    .venv/bin/python benchmarks/bench_avr.py [--cycles 3000] [--realtime SECONDS]
"""
from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

from legnet.boards import avr
from legnet.conformance.driver import TargetDriver
from protocol.mgmt import BROADCAST, Mode, Op, Reg, Request


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000, help="lock-step cycles of six boards (default 3000 = 10 s)")
    ap.add_argument("--realtime", type=float, default=0.0, metavar="SECONDS", help="also run a real-time master this long")
    args = ap.parse_args()
    missing = avr.missing_tools()
    if missing:
        print(f"needs {', '.join(missing)}: {avr.INSTALL_HINT}", file=sys.stderr)
        return 2
    products = avr.build()
    size = avr.firmware_size(products.firmware)
    print(f"firmware {products.firmware.name}: flash {size['flash']} B of 32768 ({100 * size['flash'] / 32768:.1f} %), "
          f"RAM (data + bss) {size['ram']} B of 2048 ({100 * size['ram'] / 2048:.1f} %)")

    t = TargetDriver("avr://")
    wall = time.perf_counter()
    start_k = t.k
    requests = [Request(1, Op.WRITE, Reg.CAL_0 + 2, 0x1234), Request(2, Op.READ, Reg.SYNCS_MISSED),
                Request(BROADCAST, Op.WRITE, Reg.MODE, Mode.TEST_PATTERN), Request(BROADCAST, Op.WRITE, Reg.MODE, Mode.RUN),
                Request(3, 2, Reg.MODE), Request(4, Op.WRITE, Reg.ADC_GAIN, 8192)]
    i = 0
    offsets = []
    stray = 0
    while t.k - start_k < args.cycles:
        _, rs = t.request(requests[i % len(requests)])  # management on every cycle it can: the receive path's worst case
        rs += t.cycles(5)
        for r in rs:
            offsets += [rep.offset_ns / 1e3 for reps in r.replies.values() for rep in reps]
            stray += len(r.stray)
        i += 1
    n = t.k - start_k
    wall = time.perf_counter() - wall
    t.close()
    boards = t.harness.stats["boards"]
    link_s = n / 300.0
    print(f"lock-step: {n} cycles x 6 boards ({link_s:.1f} s of link time, {i} management transactions) in {wall:.2f} s "
          f"wall: x{link_s / wall:.1f} real time")
    for key, what in (("rx_isr_max_cycles", "USART_RX_vect (management included, preemptible part too)"),
                      ("timer_isr_max_cycles", "TIMER1_COMPA_vect (key-up, spin to the start bit, UDR0)"),
                      ("adc_isr_max_cycles", "ADC_vect")):
        worst = max(b[key] for b in boards)
        print(f"worst {what}: {worst} cycles = {worst / 16:.1f} us at 16 MHz")
    print(f"reply first bits on the silicon model (the USART's bit clock): {len(offsets)} replies, "
          f"{min(offsets):+.2f} .. {max(offsets):+.2f} us from their slots, {sum(abs(o) > 10 for o in offsets)} beyond "
          f"+-10 us, {stray} outside every window")
    print(f"transmitter key lead over the first start bit: {min(b['key_lead_us_min'] for b in boards):.2f} .. "
          f"{max(b['key_lead_us_max'] for b in boards):.2f} us; unkeyed frames {sum(b['unkeyed_frames'] for b in boards)}; "
          f"key dropped inside a frame {sum(b['key_short_frames'] for b in boards)}, after the last stop bit by "
          f"{min(b['key_tail_us_min'] for b in boards):.2f} us or more; longest key-up "
          f"{max(b['key_hold_us_max'] for b in boards):.1f} us")
    print(f"emulator steps per emulated cycle: {sum(b['steps'] for b in boards) / sum(b['cycles'] for b in boards):.4f} "
          "(the cores sleep between interrupts)")

    if args.realtime:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        board = subprocess.Popen([sys.executable, "-m", "legnet", "slaves", "--avr", "--link", f"tcp-listen://127.0.0.1:{port}",
                                  "--duration", str(args.realtime + 20), "--json"], stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        run = subprocess.run([sys.executable, "-m", "legnet", "master", "--link", f"tcp://127.0.0.1:{port}", "--duration",
                              str(args.realtime), "--json", "--quiet"], capture_output=True, text=True)
        board.send_signal(2)
        out, _ = board.communicate(timeout=30)
        m, h = json.loads(run.stdout), json.loads(out)["harness"]
        ok = sum(c["ok"] for c in m["slaves"].values())
        ran = sum(m["cycles"] - c["overrun"] for c in m["slaves"].values())
        print(f"real time {args.realtime:g} s: ok {ok} of {ran} slot-cycles the master ran ({100 * ok / max(ran, 1):.1f} %), "
              f"master overruns {m['overruns']}; harness late inputs {h['late_inputs']} of {h['frames_in']}, "
              f"input delay max {h['input_delay_max_us']} us, histogram {h['input_delay_us_histogram']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
