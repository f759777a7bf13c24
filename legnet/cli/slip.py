"""The SLIP seed's verbs: `legnet slip` (force-plate or LegNet SLIP analysis) and `legnet sweep` (SimSect-style
parameter sweeps on Dask). docs/slip.md is the reference."""
from __future__ import annotations

import json
import math
import sys

from legnet.config import ConfigError


def _positive(name: str, value, required: bool = True):
    if value is None:
        if required:
            raise ConfigError(f"{name} is required")
        return None
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} = {value!r}: must be a positive number")
    return value


def _emit(rep: dict, as_json: bool, render) -> None:
    from legnet.analysis.slip import finite_or_none

    if as_json:
        json.dump(finite_or_none(rep), sys.stdout)
        sys.stdout.write("\n")
    else:
        print(render(rep))


def cmd_slip(args) -> int:
    from host.slip import SlipError

    if (args.file is None) == (args.from_legnet is None):
        raise ConfigError("give a force-plate CSV or --from-legnet RUN.mcap (one of them)")
    try:
        if args.from_legnet is not None:
            return _slip_from_legnet(args)
        return _slip_csv(args)
    except SlipError as exc:
        raise ConfigError(str(exc)) from None


def _slip_csv(args) -> int:
    from host.forceplate import ForcePlateFormatError, read_forceplate_csv
    from legnet.analysis.slip import analyze_forceplate, render, steps_plot

    mass = _positive("--mass", args.mass)
    cycle = _positive("--cycle-time", args.cycle_time)
    speed = args.speed
    if speed is None or not math.isfinite(speed):
        raise ConfigError("--speed is required: the seed matches each stride's mean forward speed to the measured "
                          "average speed (section 3.3)")
    _positive("--neutral-height", args.neutral_height)
    try:
        rec = read_forceplate_csv(args.file)
    except FileNotFoundError:
        raise ConfigError(f"force-plate file {args.file} not found") from None
    except ForcePlateFormatError as exc:
        raise ConfigError(str(exc)) from None
    analysis, rep = analyze_forceplate(rec.t_s, rec.fz_n, rec.fy_n, rec.rate_hz, mass, cycle, speed,
                                       args.neutral_height, require_running=not args.no_spectrum_check)
    rep["inputs"]["file"] = str(args.file)
    _emit(rep, args.json, render)
    if args.plot and analysis.steps:
        try:
            steps_plot(analysis, args.plot, title=f"{args.file}: m = {mass} kg, t_c = {cycle} s")
        except OSError as exc:
            raise ConfigError(f"--plot {args.plot}: {exc.strerror or exc}") from None
    if not analysis.spectrum.running and not args.no_spectrum_check:
        print(f"legnet: {args.file}: {analysis.spectrum.reason}", file=sys.stderr)
        return 1
    if not analysis.steps:
        print(f"legnet: {args.file}: no step could be fitted", file=sys.stderr)
        return 1
    return 0


def _slip_from_legnet(args) -> int:
    from legnet.analysis.slip_legnet import compare_from_recording, render_comparison
    from legnet.cli.common import load_calibration_file, read_recording_or_exit

    rec = read_recording_or_exit(args.from_legnet)
    cal = load_calibration_file(args.calibration) if args.calibration else None
    rep, analysis = compare_from_recording(rec, cal, mass_kg=args.mass, cycle_time_s=args.cycle_time)
    rep["inputs"]["recording"] = str(args.from_legnet)
    _emit(rep, args.json, render_comparison)
    if args.plot and analysis is not None and analysis.steps:
        from legnet.analysis.slip import steps_plot

        steps_plot(analysis, args.plot, title=f"{args.from_legnet}: SLIP from LegNet's estimates")
    return 0 if rep["legnet"]["steps"] else 1


def register(sub) -> None:
    s = sub.add_parser("slip", help="SLIP analysis of running (SLIP seed 3.3-3.4): Table 1, kappa and q_r0 per step, "
                                    "Figs. 3-4")
    s.add_argument("file", nargs="?", metavar="FORCES.csv", help="force-plate CSV: t_s,fz_N,fy_N (docs/slip.md)")
    s.add_argument("--mass", type=float, metavar="KG", help="robot mass (required for a CSV)")
    s.add_argument("--cycle-time", type=float, metavar="S", help="stride period t_c (required for a CSV)")
    s.add_argument("--speed", type=float, metavar="M/S", help="average forward speed over the plate (integration "
                                                              "constant, seed 3.3; required for a CSV)")
    s.add_argument("--neutral-height", type=float, default=0.164, metavar="M",
                   help="COM height at each stride's start (seed: 0.164 m)")
    s.add_argument("--no-spectrum-check", action="store_true",
                   help="fit even if the power-spectrum criterion says the trial is not running")
    s.add_argument("--from-legnet", metavar="RUN.mcap",
                   help="fit the SLIP from LegNet's estimated leg lengths and tripod pose in a recording, and compare "
                        "with the force-plate fit of the same run when the recording has the world's contact forces")
    s.add_argument("--calibration", metavar="FILE", help="with --from-legnet: calibration file (default: the "
                                                         "virtual benchtop of the recording's configuration)")
    s.add_argument("--plot", metavar="FILE.png", help="seed Figs. 3-4: the worst and the best step against the SLIP")
    s.add_argument("--json", action="store_true", help="one JSON object: table1, steps (kappa_N_per_m, q_r0_m, ...)")
    s.set_defaults(func=cmd_slip)
