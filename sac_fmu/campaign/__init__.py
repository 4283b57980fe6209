"""``sac-fmu campaign``: Monte Carlo studies and parameter sweeps on Dask.

A campaign spec (TOML, :mod:`sac_fmu.campaign.spec`) names controller and
plant parameters, their grids or seeded distributions, seeds, the motion
program and cycles.  Every run co-simulates the built FMUs with the project's
master without control, with the feed-forward alone, with control and with
the best linear reference ramp (:mod:`sac_fmu.campaign.runner`); the runs go
to a Dask cluster (:mod:`sac_fmu.campaign.engine`: a LocalCluster by default,
or ``--scheduler tcp://HOST:8786``) and the results to ``results.csv``,
``summary.md`` and plots (:mod:`sac_fmu.campaign.report`).

Usage::

    sac-fmu campaign SPEC.toml [--scheduler ADDRESS] [--workers N] [--out DIR]
                               [--dist DIR] [--only RUN_ID] [--retry-failed]

``docs/campaigns.md`` describes the spec format and the cluster set-up.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence, TextIO

from .spec import SpecError, load_spec

__all__ = ["add_parser", "main", "run_campaign", "prepare", "SpecError", "CampaignResult"]


@dataclass(frozen=True)
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    out : Path
        Results folder.
    total, executed, skipped, failed : int
        Runs of the spec, runs executed now, runs found finished, failed runs.
    elapsed : float
        Wall time of this execution (s).
    startup : float
        Time to start or connect to the cluster and send the FMUs (s; 0 in process).
    rows : list of dict
        The result rows (as in ``results.csv``).
    results : dict
        Each run's recorded result by run id (as in ``runs.jsonl``).
    summary : str
        The text of ``summary.md``.
    """

    out: Path
    total: int
    executed: int
    skipped: int
    failed: int
    elapsed: float
    startup: float
    rows: list
    results: dict
    summary: str


def prepare(spec_path: Path | str, dist: Path | str = "dist"):
    """Read a spec, check it against the FMUs of ``dist`` and expand its runs.

    Returns
    -------
    spec : CampaignSpec
    runs : list of RunSpec
    fmu_files : dict
        ``{"plant": Path, "controller": Path}``.

    Raises
    ------
    SpecError
        Anything wrong in the spec (nothing has run).
    """
    from .spec import expand_runs, read_fmu_variables

    spec = load_spec(spec_path)
    dist = Path(dist)
    files = {"plant": dist / spec.plant_fmu,
             "controller": dist / "SupervisoryAdaptiveController.fmu"}
    plant = read_fmu_variables(files["plant"])
    ctrl = read_fmu_variables(files["controller"])
    capacity = sum(1 for name in ctrl.outputs if name.startswith("a["))
    runs = expand_runs(spec, plant, ctrl, controller_capacity=capacity)
    return spec, runs, files


def run_campaign(spec_path: Path | str, out: Path | str | None = None,
                 dist: Path | str = "dist", scheduler: str | None = None,
                 workers: int | None = None, only: str | None = None,
                 retry_failed: bool = False, stream: TextIO | None = sys.stderr,
                 client=None, plots: bool = True) -> CampaignResult:
    """Run (or resume) a campaign and write its results.

    Parameters
    ----------
    spec_path : Path or str
        The TOML spec.
    out : Path or str, optional
        Results folder (default ``results/campaigns/<name>``; with ``only``,
        ``<that>/only-<RUN_ID>``).
    dist : Path or str
        Folder of the built FMUs.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:8786``).
    workers : int, optional
        Workers of the LocalCluster (default one per core); 0: run in this
        process, in order, without Dask.
    only : str, optional
        Run only the run with this id, in this process, even if recorded.
    retry_failed : bool
        Run again the runs recorded as failed.
    stream : text stream or None
        Where progress lines go.
    client : distributed.Client, optional
        Use this client (tests, notebooks).
    plots : bool
        Write the plots of ``summary.md``.

    Returns
    -------
    CampaignResult

    Raises
    ------
    SpecError
        The spec is refused (before anything runs), or ``only`` names no run.
    """
    from . import engine, report

    if workers is not None and workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    t0 = time.perf_counter()
    spec, runs, files = prepare(spec_path, dist)
    out = Path(out) if out is not None else Path("results") / "campaigns" / spec.name
    if only is not None:
        sel = [r for r in runs if r.id == only]
        if not sel:
            raise SpecError(f"--only {only!r}: no run of {spec_path} has that id "
                            f"(it has {len(runs)} runs, e.g. {runs[0].id!r})")
        out = out / f"only-{only}"
        runs, todo, workers = sel, sel, 0
        store = engine.ResultStore(out / "runs.jsonl")
        store.results.pop(only, None)
    else:
        store = engine.ResultStore(out / "runs.jsonl")
        todo = engine.pending(runs, store, retry_failed)
    out.mkdir(parents=True, exist_ok=True)
    prog = engine.Progress(len(runs), len(runs) - len(todo), f"campaign {spec.name}", stream)
    startup = 0.0
    if todo:
        if workers == 0 and scheduler is None and client is None:
            engine.run_serial(todo, {k: str(v) for k, v in files.items()}, store, prog)
        else:
            info = engine.run_dask(todo, files, store, scheduler=scheduler, workers=workers,
                                   progress=prog, client=client)
            startup = info["startup"]
    rows = report.result_rows(runs, store.results)
    report.write_csv(out / "results.csv", rows)
    report.write_parquet(out / "results.parquet", rows)
    elapsed = time.perf_counter() - t0
    summary = report.write_summary(out, spec.name, str(spec_path), runs, rows, elapsed,
                                   plots=plots, dist=str(dist))
    failed = sum(1 for r in runs if store.results.get(r.id, {}).get("status", "ok") != "ok")
    return CampaignResult(out, len(runs), len(todo), len(runs) - len(todo), failed, elapsed,
                          startup, rows, {r.id: store.results[r.id] for r in runs
                                          if r.id in store.results}, summary)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``campaign`` subcommand to an :mod:`argparse` subparsers object."""
    p = subparsers.add_parser(
        "campaign", help="run a campaign spec (Monte Carlo / sweeps) on Dask",
        description="Run a campaign spec: every run co-simulates the FMUs without control, "
                    "with the feed-forward alone, with control and with the best linear "
                    "ramp; results.csv, summary.md and plots in --out.")
    p.add_argument("spec", help="campaign spec (TOML), e.g. campaigns/smoke.toml")
    p.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler, e.g. tcp://HOST:8786 "
                        "(default: a LocalCluster on this machine)")
    p.add_argument("--workers", type=int, default=None,
                   help="LocalCluster workers (default: one per core); 0 = in this process")
    p.add_argument("--out", default=None, help="results folder (default results/campaigns/NAME)")
    p.add_argument("--dist", default="dist", help="folder of the built FMUs (default dist)")
    p.add_argument("--only", default=None, metavar="RUN_ID",
                   help="run only this run, in this process (reproduces one row set)")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the runs recorded as failed")
    p.set_defaults(func=_cmd_campaign)
    return p


def _cmd_campaign(args: argparse.Namespace) -> int:
    try:
        res = run_campaign(args.spec, args.out, args.dist, args.scheduler, args.workers,
                           args.only, args.retry_failed)
    except SpecError as exc:
        print(f"sac-fmu campaign: {exc}", file=sys.stderr)
        return 2
    print(f"{res.total} runs: {res.executed} run now, {res.skipped} resumed, {res.failed} "
          f"failed; results in {res.out}/ (results.csv, summary.md)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``sac-fmu campaign ...`` as its own command (``python -m sac_fmu.campaign``).

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after ``campaign`` (default ``sys.argv[1:]``).
    """
    # one BLAS thread (tiny matrices; as the sac-fmu command line does)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    parser = argparse.ArgumentParser(prog="sac-fmu")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(["campaign", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
