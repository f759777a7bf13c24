"""Examples for each verb's --help (the verbs of other modules that carry none of their own; docs/cli.md has more)."""
from __future__ import annotations

import argparse

EXAMPLES = {
    "run": """  legnet run                                          # real time until Ctrl-C, live status, summary table
  legnet run --clock virtual --duration 60 --json     # 18000 cycles as fast as possible, one JSON object
  legnet run --clock virtual --duration 10 --record run.mcap   # record every frame, cycle and estimate (MCAP)
  legnet run --foxglove                               # serve the live stream to Foxglove on ws://127.0.0.1:8765""",
    "budget": """  legnet budget                                       # does the default configuration fit, with what margin
  legnet budget --rate 400 --slaves 6 --plot cycle.png
  legnet budget --config bench.toml --json""",
    "inspect": """  legnet inspect run.mcap                             # channels, duration, integrity of a recording
  legnet inspect run.mcap --json""",
    "timing": """  legnet timing run.mcap                              # measured link timing against the budget
  legnet timing run.mcap --plot timing.png --json
  legnet timing board.vcd --scope board2              # a board's slot timing from a logic-analyzer capture
  legnet timing capture.csv --channels D0,D1,D2 --samplerate 4000000   # a sigrok CSV export: RXD, TXD, key""",
    "master": """  legnet slaves --link tcp-listen://127.0.0.1:5760 &   # a virtual bench board ...
  legnet master --link tcp://127.0.0.1:5760 --duration 10   # ... and the master in front of it
  legnet master --link serial:///dev/ttyUSB0?baud=50000 --record bench.mcap --foxglove""",
    "slaves": """  legnet slaves --link tcp-listen://127.0.0.1:5760      # six emulated slaves behind one TCP port
  legnet slaves --link pty:// --ids 0-2 --fault drop=0.1   # three slaves on a pty, dropping 10 % of replies""",
    "bridge": """  legnet bridge tcp://127.0.0.1:5760 tcp-listen://127.0.0.1:5761 --record bridge.mcap
  legnet bridge serial:///dev/ttyUSB0 tcp-listen://127.0.0.1:5761 --duration 60 --json""",
    "conformance": """  legnet conformance virtual://                       # the suite against the emulated slaves
  legnet conformance tcp://127.0.0.1:5760 --junit report.xml
  legnet conformance serial:///dev/ttyUSB0 -k sync --json
  legnet conformance avr:// --network-id 9 --clock-offset-ppm 3000   # on network 9, the tester's clock 0.3 % fast""",
    "bench": """  legnet bench --out bench.csv                        # virtual benchtop data of the six legs
  legnet bench --out leg0.csv --legs 0 --seed 3""",
    "sysid": """  legnet sysid bench.csv --out calibration.json --plot fig4.png   # Table 1, calibration file, Figure 4
  legnet sysid bench.csv --no-stance --json""",
    "evaluate": """  legnet evaluate                                     # Table 2 and pose errors against the virtual robot
  legnet evaluate --speeds 0.2 --runs 1 --duration 10 --plot fig5-7.png --json""",
    "slip": """  legnet slip forces.csv --mass 7.5 --cycle-time 0.5 --speed 0.6   # the SLIP fit of a force-plate trial
  legnet slip --from-legnet run.mcap --json""",
    "codegen": """  legnet codegen c --out firmware_sim/avr              # legnet_protocol.h for the C slave firmware
  legnet codegen c --out build/ --config bench.toml""",
    "provision": """  legnet provision --address 3 --network-id 9 --calibrated --out unit3.hex   # then legnet flash --port DEV --provision unit3.hex
  legnet provision --address 0 --factory-offset 64 --cal 0=4096 --cal 1=12 --out leg0.hex --json""",
    "flash": """  legnet flash --port /dev/ttyACM0                     # the slave firmware, through the Uno's bootloader
  legnet flash --port /dev/ttyACM0 --provision unit3.hex   # and unit 3's identity (legnet provision)""",
    "sweep": """  legnet sweep --sweep-angle 0.6:1.2:4 --cycle-time 0.4:0.6:3 --workers 2 --results sweep.jsonl
  legnet sweep --world slip --summary sweep.json --plot sweep.png""",
}


def add_examples(subparsers_action) -> None:
    """Give every verb's --help an examples section (verbs that define their own keep it)."""
    for verb, parser in subparsers_action.choices.items():
        if parser.epilog or verb not in EXAMPLES:
            continue
        parser.epilog = "examples:\n" + EXAMPLES[verb]
        parser.formatter_class = argparse.RawDescriptionHelpFormatter
