"""The ``sac-fmu`` command line.

Subcommands: ``build`` (every FMU into ``dist/``), ``run SCENARIO`` (a
scenario through the FMUs, results under ``results/``), ``validate FMU``,
``ssp`` (the closed loop as an SSP archive) and, when :mod:`sac_fmu.campaign`
is installed, ``campaign``.

A request the libraries refuse with :class:`fmu_src.validation.UsageError`
(an FMU not built, a value out of range, a folder where a file is expected)
is printed as one line naming the problem and the fix, and the command exits
with status 2; other exceptions are bugs and keep their traceback.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import shutil
import sys
from pathlib import Path
from typing import Callable, Sequence

#: Scenario names accepted by ``sac-fmu run``, mapped to their module in
#: :mod:`scenarios`. Each module has ``run(dist, out, short=False) -> str``.
SCENARIOS: dict[str, str] = {
    "open-loop": "scenarios.open_loop",
    "table2": "scenarios.table2",
    "baselines": "scenarios.baselines",
    "order-tracking": "scenarios.order_tracking",
    "reversal": "scenarios.reversal",
    "forgetting": "scenarios.forgetting",
    "faults": "scenarios.faults",
    "ablation": "scenarios.ablation",
    "disturbance": "scenarios.disturbance",
}

#: Subcommands provided by other modules of this package: module name ->
#: its ``add_parser(subparsers)`` is called when the module exists.
EXTENSIONS: tuple[str, ...] = ("sac_fmu.campaign",)

_DESCRIPTION = """\
Supervisory adaptive vibration controller for CMMs, as FMI 2.0 co-simulation FMUs.

Typical use:
  sac-fmu build                 build every FMU into dist/
  sac-fmu run table2            run the headline scenario, results in results/table2/
  sac-fmu validate dist/SupervisoryAdaptiveController.fmu
  sac-fmu ssp                   the closed loop as an SSP archive (dist/table2.ssp)
"""

_SCENARIO_HELP = {
    "open-loop": "the plant without control: spectra, step responses, J without control",
    "table2": "the headline: Table 2 replica at the three arm presets, Figs. 8 and 9",
    "baselines": "no control, the paper's controller, RLS + minimum variance, fixed LQG",
    "order-tracking": "model order over time and two-step predictions, arm moving in Z",
    "reversal": "repeated direction reversals: detection, covariance reset, J per cycle",
    "forgetting": "J improvement against forgetting factor and travel speed",
    "faults": "stuck sensor, bias step, actuator saturation, arm switch mid-run",
    "ablation": "the paper preset to the defaults, one addition at a time, and leave-one-out",
    "disturbance": "floor vibration and probe touches at rest and in travel: power vs feed-forward",
}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` for options with a real default (not None / flags)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or isinstance(action.default, bool):
            return action.help or ""
        return super()._get_help_string(action)


class _RawHelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the line breaks of the description and epilog."""


def _usage_error() -> type:
    from fmu_src.validation import UsageError

    return UsageError


# ------------------------------------------------------------------ build
def _cmd_build(args: argparse.Namespace) -> int:
    from fmu_src.build import build_all, check_capacity

    if args.n_max is not None:
        check_capacity(args.n_max)  # before any work
    if args.standalone:
        from fmu_src.standalone import build_standalone

        fmu = build_standalone(Path(args.out) / "standalone", n_max=args.n_max)
        print(f"built {fmu} ({fmu.stat().st_size / 1e6:.1f} MB, with its own Python runtime)")
        return 0
    paths = build_all(Path(args.out), n_max=args.n_max)
    for p in paths:
        print(f"built {p}")
    return 0


# ------------------------------------------------------------------ run
def results_folder(results: Path, scenario: str, short: bool) -> Path:
    """Where ``sac-fmu run SCENARIO`` writes: ``results/SCENARIO[-short]/``.

    A ``--short`` run has its own folder, so it never replaces a full run's
    results.
    """
    return Path(results) / (f"{scenario}-short" if short else scenario)


def run_into(out: Path, write: Callable[[Path], str]) -> str:
    """Run ``write(folder)`` into a fresh folder that replaces ``out`` on success.

    The scenario writes into ``out``'s sibling ``.NAME.partial``; only when it
    returns is the old ``out`` removed and the new folder renamed to it. A
    run that fails (or is interrupted) leaves ``out`` as it was and nothing
    else behind.

    Returns
    -------
    str
        What ``write`` returned (the scenario's summary).
    """
    out = Path(out)
    tmp = out.parent / f".{out.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    made_parent = not out.parent.exists()
    try:
        summary = write(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if made_parent:
            try:
                out.parent.rmdir()  # only if still empty
            except OSError:
                pass
        raise
    if out.exists():
        shutil.rmtree(out)
    tmp.mkdir(parents=True, exist_ok=True)  # a scenario that wrote nothing
    tmp.rename(out)
    return summary


def _cmd_run(args: argparse.Namespace) -> int:
    from fmu_src.master import require_dist

    dist = Path(args.dist)
    # before anything is written: every FMU the scenarios use is built
    require_dist(dist)
    module = importlib.import_module(SCENARIOS[args.scenario])
    out = results_folder(Path(args.results), args.scenario, args.short)
    summary = run_into(out, lambda folder: module.run(dist=dist, out=folder, short=args.short))
    if summary:
        print(summary)
    print(f"results written to {out}/")  # last: it must not scroll away
    return 0


# ------------------------------------------------------------------ ssp
def _cmd_ssp(args: argparse.Namespace) -> int:
    from fmu_src.master import CONTROLLER_FMU
    from fmu_src.ssp import check_stop_time, write_closed_loop_ssp
    from fmu_src.validation import require_fmu

    check_stop_time(args.stop_time)
    dist = Path(args.dist)
    controller = require_fmu(dist / CONTROLLER_FMU)
    plant = require_fmu(dist / f"{args.plant}.fmu", prefix="CMMPlant")
    out = write_closed_loop_ssp(Path(args.out), controller, plant, stop_time=args.stop_time)
    print(f"wrote {out}")
    return 0


# ------------------------------------------------------------------ validate
def _cmd_validate(args: argparse.Namespace) -> int:
    from fmu_src.validate import validate_fmu_file

    report = validate_fmu_file(Path(args.fmu))
    print(report.summary())
    return 0 if report.ok else 1


# ------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sac-fmu`` with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="sac-fmu", description=_DESCRIPTION, formatter_class=_RawHelpFormatter,
        epilog="Run `sac-fmu COMMAND --help` for the options of a command.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("build", help="build every FMU into dist/",
                       description="Build the controller FMU and the plant FMUs, offline.",
                       formatter_class=_HelpFormatter)
    p.add_argument("--out", default="dist", help="output folder")
    p.add_argument("--n-max", type=int, default=None, metavar="N",
                   help="capacity of the controller FMU: the highest model order it can "
                        "use, 1 to 24 (default: the controller's default n_max)")
    p.add_argument("--standalone", action="store_true",
                   help="build only the controller FMU, with its own Python runtime "
                        "(libpython, stdlib, numpy, scipy) under resources/, into "
                        "OUT/standalone/: it runs on a Linux x86-64 host without this "
                        "Python (see docs/hosts.md)")
    p.set_defaults(func=_cmd_build)

    scen = "\n".join(f"  {k:<15} {v}" for k, v in _SCENARIO_HELP.items() if k in SCENARIOS)
    scen += "".join(f"\n  {k}" for k in SCENARIOS if k not in _SCENARIO_HELP)
    p = sub.add_parser(
        "run", help="run a scenario with fmpy against the FMUs of dist/",
        description="Run a scenario through the built FMUs: CSV, PNG and summary.md "
                    "under RESULTS/SCENARIO/.",
        epilog="scenarios:\n" + scen + "\n", formatter_class=_RunHelpFormatter)
    p.add_argument("scenario", choices=list(SCENARIOS), metavar="SCENARIO",
                   help="one of: " + ", ".join(SCENARIOS))
    p.add_argument("--dist", default="dist", help="folder of the built FMUs")
    p.add_argument("--results", default="results", help="results folder")
    p.add_argument("--short", action="store_true",
                   help="a quick variant with shorter moves and fewer cases (seconds to a "
                        "minute): a smoke test, its figures are not the documented results; "
                        "written to RESULTS/SCENARIO-short/, so a full run's results stay")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("validate", help="check one FMU: fmpy validation, FMU state, libcosim",
                       description="Check one FMU file: fmpy's validation, co-simulation, "
                                   "state round trips, serialization, rejected bytes, libcosim.",
                       formatter_class=_HelpFormatter)
    p.add_argument("fmu", help="the .fmu file, e.g. dist/SupervisoryAdaptiveController.fmu")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("ssp", help="write the closed loop (controller + plant FMU) as an SSP "
                                   "archive",
                       description="Write the closed loop (controller FMU + one plant FMU) "
                                   "as an SSP archive, e.g. for libcosim.",
                       formatter_class=_HelpFormatter)
    p.add_argument("--dist", default="dist", help="folder of the built FMUs")
    p.add_argument("--plant", default="CMMPlant_mid", help="plant FMU of --dist (file stem)")
    p.add_argument("--out", default="dist/table2.ssp", help="SSP file to write")
    p.add_argument("--stop-time", type=float, default=2.0, help="default stop time (s), > 0")
    p.set_defaults(func=_cmd_ssp)

    for name in EXTENSIONS:
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name).add_parser(sub)
    return parser


class _RunHelpFormatter(_HelpFormatter, _RawHelpFormatter):
    """Defaults shown, and the scenario list of the epilog kept as lines."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sac-fmu`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        Process exit status: 0 on success, 1 when a validation fails, 2 for a
        request that cannot be carried out (message on stderr).
    """
    # One BLAS thread: the matrices here are tiny (at most 33 x 33); on a loaded
    # machine OpenBLAS's worker threads made one 17 x 17 expm take ~8 ms instead of
    # ~25 us and added ~20 us of CPU per closed-loop sample (benchmarks/bench_speed.py);
    # results are bit-identical. Only takes effect before numpy is first imported,
    # and a value the user has set is kept.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except _usage_error() as exc:
        print(f"sac-fmu {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
