"""The ``sac-fmu`` command line: ``build``, ``run SCENARIO``, ``validate FMU``."""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import Sequence

#: Scenario names accepted by ``sac-fmu run``, mapped to their module in
#: :mod:`scenarios`. Each module has a ``run(...)`` function.
SCENARIOS = {
    "open-loop": "scenarios.open_loop",
    "table2": "scenarios.table2",
    "baselines": "scenarios.baselines",
    "order-tracking": "scenarios.order_tracking",
    "reversal": "scenarios.reversal",
    "forgetting": "scenarios.forgetting",
    "faults": "scenarios.faults",
    "ablation": "scenarios.ablation",
}


def _cmd_build(args: argparse.Namespace) -> int:
    from fmu_src.build import build_all

    paths = build_all(Path(args.out), n_max=args.n_max)
    for p in paths:
        print(f"built {p}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    if args.scenario not in SCENARIOS:
        print(
            f"unknown scenario {args.scenario!r}; expected one of: "
            + ", ".join(sorted(SCENARIOS)),
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(SCENARIOS[args.scenario])
    out = Path(args.results) / args.scenario
    summary = module.run(dist=Path(args.dist), out=out, short=args.short)
    print(f"results written to {out}/")
    if summary:
        print(summary)
    return 0


def _cmd_ssp(args: argparse.Namespace) -> int:
    from fmu_src.ssp import write_closed_loop_ssp

    dist = Path(args.dist)
    out = write_closed_loop_ssp(Path(args.out), dist / "SupervisoryAdaptiveController.fmu",
                                dist / f"{args.plant}.fmu", stop_time=args.stop_time)
    print(f"wrote {out}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from fmu_src.validate import validate_fmu_file

    report = validate_fmu_file(Path(args.fmu))
    print(report.summary())
    return 0 if report.ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sac-fmu`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` by default.

    Returns
    -------
    int
        Process exit status (0 on success).
    """
    parser = argparse.ArgumentParser(prog="sac-fmu", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p_build = sub.add_parser("build", help="build every FMU into dist/")
    p_build.add_argument("--out", default="dist", help="output folder (default: dist)")
    p_build.add_argument(
        "--n-max", type=int, default=None,
        help="capacity of the controller FMU: highest model order "
             "(default: the controller's default n_max)",
    )
    p_build.set_defaults(func=_cmd_build)

    p_run = sub.add_parser("run", help="run a scenario, results under results/SCENARIO/")
    p_run.add_argument("scenario", help="one of: " + ", ".join(sorted(SCENARIOS)))
    p_run.add_argument("--dist", default="dist", help="folder of the built FMUs")
    p_run.add_argument("--results", default="results", help="results folder")
    p_run.add_argument("--short", action="store_true", help="a short variant (for tests)")
    p_run.set_defaults(func=_cmd_run)

    p_ssp = sub.add_parser("ssp", help="write the closed loop (controller + plant FMU) as an "
                                       "SSP archive")
    p_ssp.add_argument("--dist", default="dist", help="folder of the built FMUs")
    p_ssp.add_argument("--plant", default="CMMPlant_mid", help="plant FMU (file stem)")
    p_ssp.add_argument("--out", default="dist/table2.ssp", help="SSP file to write")
    p_ssp.add_argument("--stop-time", type=float, default=2.0, help="default stop time (s)")
    p_ssp.set_defaults(func=_cmd_ssp)

    p_val = sub.add_parser("validate", help="check an FMU (fmpy validation, state, libcosim)")
    p_val.add_argument("fmu", help="path to the .fmu file")
    p_val.set_defaults(func=_cmd_validate)

    args = parser.parse_args(argv)
    # One BLAS thread: the matrices here are tiny (at most 33 x 33); on a loaded
    # machine OpenBLAS's worker threads made one 17 x 17 expm take ~8 ms instead of
    # ~25 us and added ~20 us of CPU per closed-loop sample (benchmarks/bench_speed.py);
    # results are bit-identical. Only takes effect before numpy is first imported,
    # and a value the user has set is kept.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
