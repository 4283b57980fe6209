"""The ablation on the plant family with the campaign runner: one command, one table.

The configurations are those of scenario ``ablation`` (:data:`scenarios.ablation.STEPS`:
the paper preset to the defaults one addition at a time, then leave one out), as the
``[variants]`` of one campaign spec (:func:`scenarios.ablation.family_spec`; its
40-plant instance is ``campaigns/ablation_family.toml``)::

    python -m sac_fmu.campaign.ablation family [--plants 40] [--workers 2] [--only NAME ...]
    python -m sac_fmu.campaign.ablation spec [--plants 40]    # print the spec

``family`` writes ``results/ablation-family/``: the spec, the campaign's folder
(``campaign/``, resumable) and ``summary.md``, the p10 and median of J improvement
against no control and against the feed-forward alone per configuration, cold and
warm, with the commit the figures are for.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path
from typing import Sequence

from scenarios.ablation import STEPS, family_aliases, family_spec, family_variants

__all__ = ["checkout_id", "family_summary", "run_family", "main"]


def checkout_id(root: Path) -> str:
    """``git describe``-like id of the checkout: the commit hash, ``-dirty`` if modified."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, check=True,
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, check=True, capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return rev + ("-dirty" if dirty.strip() else "")


def family_summary(rows: Sequence[dict], plants: int, commit: str, elapsed: float | None = None
                   ) -> str:
    """Markdown: the family ablation's p10 and median per step, from campaign rows.

    Parameters
    ----------
    rows : sequence of dict
        Rows of the family campaign (:func:`family_spec`), any status.
    plants : int
        Plants of the campaign.
    commit : str
        The commit the figures are for.
    elapsed : float, optional
        Wall time of the campaign (s).
    """
    from sac_fmu.campaign.report import variant_markdown

    ok = [r for r in rows if r["status"] == "ok"]
    failed = len({r["run"] for r in rows if r["status"] != "ok"})
    names = [n for n, _, _ in family_variants()]
    n_steps = len(STEPS)
    lines = ["# Ablation on the plant family (FMUs, `sac-fmu campaign`)", "",
             f"Commit {commit}. Family seed 0, plants 0-{plants - 1}; Table 2 motion program, "
             "cycle 1 cold, cycle 2 warm; plant noise seed 0. J improvement per event (eq. 16, "
             "256 samples) against no control and against the same controller FMU with "
             "`enable_control` = false (its feed-forward alone, vs ff): p10 and median over "
             f"the events of each configuration ({len(ok)} event rows, {failed} failed runs).",
             ""]
    if elapsed is not None:
        lines[-2] += f" Campaign wall time {elapsed:.0f} s."
    done = {r["variant"] for r in ok}
    missing = [n for n in names if n not in done]
    lines += ["## From the paper preset to the defaults (cumulative)", "",
              *variant_markdown(ok, [n for n in names[:n_steps] if n in done]), "",
              "## Leave one out: the defaults without one addition", "",
              *variant_markdown(ok, [n for n in names[n_steps:] if n in done]), ""]
    if missing:
        lines += ["Not run yet (the same command without `--only` runs them, resuming the "
                  "others): " + ", ".join(f"`{n}`" for n in missing) + ".", ""]
    lines += [f"`{a}` is the same configuration as `{b}` (not run twice)."
              for a, b in family_aliases().items()]
    return "\n".join(lines) + "\n"


def run_family(dist: Path = Path("dist"), out: Path = Path("results/ablation-family"),
               plants: int = 40, workers: int | None = 2, scheduler: str | None = None,
               stream=sys.stderr, only: Sequence[str] | None = None) -> str:
    """Run the family ablation through the FMUs (campaign runner) and write its table.

    Writes ``out/ablation_family.toml`` (:func:`family_spec`), the campaign
    under ``out/campaign/`` (resumed if present) and ``out/summary.md``
    (:func:`family_summary`).

    Parameters
    ----------
    dist : Path
        Folder of the built FMUs.
    out : Path
        Output folder.
    plants : int
        Plants of the family (seed 0, indices 0 .. plants - 1).
    workers : int or None
        LocalCluster workers (0: in this process; None: one per core).
    scheduler : str, optional
        Address of a running Dask scheduler instead of a LocalCluster.
    stream : text stream or None
        Progress lines.
    only : sequence of str, optional
        Run only these configurations (:func:`family_spec`); the summary has
        every configuration found in the campaign folder.

    Returns
    -------
    str
        The Markdown summary.
    """
    from sac_fmu.campaign import prepare, run_campaign
    from sac_fmu.campaign.engine import ResultStore
    from sac_fmu.campaign.report import result_rows

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec = out / "ablation_family.toml"
    spec.write_text(family_spec(plants))
    run_spec = spec
    if only is not None:
        run_spec = out / "ablation_family_only.toml"
        run_spec.write_text(family_spec(plants, only=only))
    res = run_campaign(run_spec, out / "campaign", dist, scheduler=scheduler, workers=workers,
                       stream=stream)
    _, runs, _ = prepare(spec, dist)
    rows = result_rows(runs, ResultStore(out / "campaign" / "runs.jsonl").results)
    summary = family_summary(rows, plants, checkout_id(Path(__file__).resolve().parents[2]),
                             res.elapsed)
    (out / "summary.md").write_text(summary)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sac_fmu.campaign.ablation {family, spec}``: the ablation on the plant family."""
    ap = argparse.ArgumentParser(prog="python -m sac_fmu.campaign.ablation",
                                 description="The ablation on the plant family (campaign runner).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("family", help="run the family ablation and write its table")
    f.add_argument("--plants", type=int, default=40)
    f.add_argument("--workers", type=int, default=2, help="LocalCluster workers (0: in process)")
    f.add_argument("--scheduler", default=None, help="a running Dask scheduler, tcp://HOST:PORT")
    f.add_argument("--dist", default="dist")
    f.add_argument("--out", default="results/ablation-family")
    f.add_argument("--only", action="append", default=None, metavar="NAME",
                   help="run only this configuration (repeatable; e.g. 'paper')")
    s = sub.add_parser("spec", help="print the family ablation's campaign spec")
    s.add_argument("--plants", type=int, default=40)
    args = ap.parse_args(argv)
    if args.plants < 1:
        ap.error(f"--plants must be >= 1, got {args.plants}")
    if args.cmd == "spec":
        sys.stdout.write(family_spec(args.plants))
        return 0
    if args.workers < 0:
        ap.error(f"--workers must be >= 0, got {args.workers}")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        summary = run_family(Path(args.dist), Path(args.out), args.plants, args.workers,
                             args.scheduler, only=args.only)
    except ValueError as exc:
        print(f"python -m sac_fmu.campaign.ablation: {exc}", file=sys.stderr)
        return 2
    print(summary)
    print(f"results written to {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
