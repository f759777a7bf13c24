"""The protocol conformance suite: the same tests against the emulated slaves, a `legnet slaves` process or a real bench
board, chosen by ``--legnet-target URL`` (a pytest plugin, entry point ``legnet``). See docs/hil.md."""

# The tester's settings, offered twice: by `legnet conformance` (its flag) and by the pytest plugin (its flag), which
# the verb calls with what it was given. One table, so both take the same settings with the same defaults and help.
TESTER_OPTIONS = (
    ("--timeout", "--legnet-target-timeout",
     {"type": float, "default": 10.0, "metavar": "SECONDS",
      "help": "target timeout: how long the link may take to come up and a slave to answer a sync before the run stops"
              " (default 10)"}),
    ("--network-id", "--legnet-network-id",
     {"type": int, "default": 0, "metavar": "N",
      "help": "the target's network id, 0..4095 (SPEC 4.5: SEQ whitening and the management CRC start from it;"
              " default 0)"}),
    ("--clock-offset-ppm", "--legnet-clock-offset-ppm",
     {"type": float, "default": 0.0, "metavar": "PPM",
      "help": "run the tester's clock this much fast (negative: slow), as a master with an off crystal (SPEC 5.5)"}),
)
