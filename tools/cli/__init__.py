"""The ``hrc-auv`` command line: one entry point, a subcommand per tool.

Each tool module named in ``SUBCOMMANDS`` exposes ``register(subparsers)``, which adds its parser and sets
``func`` to a callable ``(args) -> int`` (the exit status). Only the module of the subcommand asked for is
imported (``--help`` lists them all from the table without importing any), so ``hrc-auv --help`` answers at
once and ``hrc-auv run`` does not load the simulator.

Exit status, the same for every subcommand:

- ``0`` (``EXIT_OK``): done, and any check the command makes passed;
- ``1`` (``EXIT_FINDING``): the command ran on good input and its answer is "no": a check failed or
  something is wrong with what it examined (``decode`` found no valid frame, ``replay --check`` moved,
  ``doctor`` has a FAIL row, ``soak`` missed a bound, ``gcs`` got no acknowledgement, ...);
- ``2`` (``EXIT_USAGE``): bad input, nothing done: an argparse error (unknown option, a value of the wrong
  form), or a ``ToolError`` (a value out of range, a missing or unreadable file, a file that does not hold
  what the command needs);
- ``130``: interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
from collections.abc import Sequence

# the one project import: the base of every library's refusal (standard library only, nothing loaded)
from tools.errors import InputError

# subcommand -> (module, one-line help), in the order ``--help`` lists them
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("tools.cli.run", "the companion app: MTi, GPS, autopilot, navigation, mission and ground stations"),
    "sitl": ("tools.cli.sitl", "the vehicle in software (SITL process) with the app flying it"),
    "gcs": ("tools.cli.gcs", "a scriptable ground station: fly a plan, get and set parameters, watch"),
    "simulate": ("tools.cli.simulate", "fly a scenario in-process (plant, sensors, estimators)"),
    "replay": ("tools.cli.replay", "a run's tlog through the vehicle tick: estimates against the log, metrics, plots"),
    "report": ("tools.cli.report", "one run on one page (HTML and Markdown): Table 6, errors, mission, figures"),
    "evaluate": ("tools.cli.evaluate",
                 "a scenario over many seeds: navigation figures per strategy against their goals"),
    "campaign": ("tools.cli.campaign", "a grid of evaluate runs (scenarios x seeds x cells) on Dask distributed"),
    "calibrate": ("tools.cli.calibrate", "EM calibration of the MA-INS's Q and R from a tlog"),
    "s4-gap": ("tools.cli.s4_gap", "S4: where the MA-INS loses to the ideal estimator of the current (ablations)"),
    "em-eval": ("tools.cli.em_eval", "EM-calibrated vs data-sheet Q and R on held-out seeds (RMS position ratio)"),
    "calibrate-heading": ("tools.cli.calibrate_heading",
                          "the AHRS heading deviation curve from a logged circle manoeuvre"),
    "identify-current": ("tools.cli.identify_current", "sea current from a logged circle manoeuvre"),
    "current-sweep": ("tools.cli.current_sweep", "S3 sweep: the current identified from GPS, model residual, INS"),
    "step-response": ("tools.cli.step_response", "heading step and depth hold of the autopilot on the NLDM"),
    "ks2d": ("tools.cli.ks2d", "two-sample 2D Kolmogorov-Smirnov test of two CSV point sets"),
    "import": ("tools.cli.import_run", "sea-trial recordings (MTi Xbus, NMEA, autopilot tlog) to a run folder"),
    "decode": ("tools.cli.decode", "decode a raw Xbus or NMEA capture (binary, text or hex dump)"),
    "bench": ("tools.cli.bench", "benchmarks, each as a ratio against a reference timed in the same run"),
    "demo": ("tools.cli.demo", "a first look: a short mission flown through the whole stack"),
    "soak": ("tools.cli.soak", "a long simulated mission in lockstep (10 h): covariance, memory and latency drift"),
    "check-plan": ("tools.cli.check_plan", "a plan file checked for the turns the vehicle can fly (fillets, legs)"),
    "path-grid": ("tools.cli.path_grid", "path-following goals over plans x currents x directions x seeds, plain LOS "
                  "beside"),
    "doctor": ("tools.cli.doctor", "before a dive: every device and link checked, one table, the fixes named"),
}


EXIT_OK = 0
EXIT_FINDING = 1
EXIT_USAGE = 2


class ToolError(InputError):
    """A refused option, raised by a front-end and worded as one (``--seeds ...``): printed as one clear line,
    exit status 2, nothing half-written. A library raises its own ``InputError`` subclass instead."""


def chosen(argv: Sequence[str], names: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (its first word that is not an option), if it is one of ``names``."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in names else None
    return None


def add_lazy(sub: argparse._SubParsersAction, table: dict[str, tuple[str, str]], argv: Sequence[str]) -> None:
    """Register the subcommand ``argv`` asks for from its module, and the others as bare entries with their
    help line (enough for ``--help`` and for argparse's "invalid choice" message)."""
    pick = chosen(argv, list(table))
    for name, (module, helptext) in table.items():
        if name == pick:
            register = importlib.import_module(module).register
            if len(inspect.signature(register).parameters) > 1:  # a command with subcommands of its own
                register(sub, list(argv)[list(argv).index(name) + 1:])
            else:
                register(sub)
        else:
            sub.add_parser(name, help=helptext, add_help=False)


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hrc-auv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_lazy(sub, SUBCOMMANDS, argv)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        # argparse exits on a usage error (2) or after --help (0): return the status instead, so that
        # main() answers with an exit status on every path (the tests and the console script rely on it)
        return EXIT_OK if e.code is None else e.code if isinstance(e.code, int) else EXIT_USAGE
    if not hasattr(args, "func"):  # a bare entry: the module was not loaded (cannot happen once chosen)
        parser.error(f"{args.command}: not available")
    try:
        return int(args.func(args) or 0)
    except InputError as e:  # a front-end's ToolError or a library's refusal: bad input
        print(f"hrc-auv {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
