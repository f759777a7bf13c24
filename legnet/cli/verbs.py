"""Every verb of `legnet`, in the order `legnet --help` lists them: the module of legnet.cli whose ``register(sub)``
adds it, and its line in that list.

The line lives here, not in the verb's module, so that `legnet VERB` builds (and imports) only VERB's own module and
lists every other verb by this line alone (main.py: start-up time). A module's verbs are consecutive here, in the
order its ``register`` adds them; tests/test_cli_startup.py checks that the parser built for one verb lists and parses
exactly as the full one.
"""
from __future__ import annotations

VERBS: dict[str, tuple[str, str]] = {
    "run": ("run", "the whole network: master, six virtual slaves on the virtual robot, virtual radio"),
    "budget": ("records", "timing budget of a protocol configuration: airtime, slack, margins, limits"),
    "inspect": ("records", "what a recording holds: duration, channels, config, integrity"),
    "timing": ("records", "measured link timing of a recording against its budget"),
    "master": ("hil", "the emulated master on a link, against real or emulated slaves"),
    "slaves": ("hil", "a virtual bench board: emulated slaves behind one link"),
    "bridge": ("hil", "join two links, forwarding frames with their timing"),
    "conformance": ("hil", "run the protocol conformance suite against the slaves at a link URL"),
    "bench": ("estimation", "write a virtual benchtop session (seed 4.1) as CSV, for legnet sysid"),
    "sysid": ("estimation", "system identification from benchtop data: Table 1, calibration file, Fig. 4 plot"),
    "evaluate": ("estimation", "estimators against the virtual robot's truth: Table 2, pose errors, stance"),
    "replay": ("replay", "drive the estimators (and Foxglove) from a recording, as live"),
    "export": ("export", "a recording's channels as CSV or Parquet tables"),
    "plot": ("export", "the seed's figures from a recording: leg states (Fig. 5), pose (Fig. 7), timing, link"),
    "slip": ("slip", "SLIP analysis of running (SLIP seed 3.3-3.4): Table 1, kappa and q_r0 per step, Figs. 3-4"),
    "sweep": ("slip", "SimSect-style sweep (SLIP seed 3.5) on Dask: Fig. 5 histogram and surface"),
    "monitor": ("monitor", "terminal UI on a running master (its Foxglove server) or a recording"),
    "codegen": ("firmware", "generate code from the protocol definition"),
    "provision": ("firmware", "a slave unit's EEPROM image (address, network id, calibration) as Intel HEX for avrdude"),
    "flash": ("firmware", "write the slave firmware (and a provisioned identity) through an Arduino's bootloader, verified"),
}

# the modules of legnet.cli with verbs, in the order of their first verb above
VERB_GROUPS: tuple[str, ...] = tuple(dict.fromkeys(module for module, _ in VERBS.values()))


def verb_help(verb: str) -> str:
    """The verb's line in `legnet --help` (its module passes it to ``add_parser``)."""
    return VERBS[verb][1]
