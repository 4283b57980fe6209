"""The ``faults`` scenario over many plant seeds, through the FMUs (issue 8).

:func:`scenarios.faults.run` co-simulates four faults (sensor stuck 0.5 s,
sensor bias step, actuator saturation, arm switch 1 -> 0) and their
fault-free references with fmpy, for one plant noise seed.  One seed says
little about a criterion that compares two noisy runs event by event, so this
script repeats the scenario for seeds ``0 .. n-1`` (each run writes its own
``results/faults_seeds/seed_<s>/``) and tabulates, per fault:

* how many seeds pass issue 8's criterion (every event window starting 2 s or
  more after the fault's end has ``|J/J_ref - 1| <= 0.2``, and ``u`` within
  its limits), and how many pass it read one-sided (``J <= 1.2 J_ref``: a J
  below the fault-free run's is not a failure to recover);
* the median and the worst of ``|J/J_ref - 1|`` from the fault's end + 2 s,
  of the largest ``J/J_ref`` there, and of the recovery time;
* the seeds that fail, with their figures.

Written to ``results/faults_seeds.md``.

Usage::

    python benchmarks/faults_seeds.py [--seeds 12] [--dist dist]
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scenarios import cosim  # noqa: E402
from scenarios import faults as F  # noqa: E402


def sweep(dist: Path, out: Path, seeds: int) -> dict[int, dict]:
    """Run the scenario for seeds ``0 .. seeds-1``; return ``{seed: summary.json}``."""
    docs = {}
    for s in range(seeds):
        t0 = time.perf_counter()
        F.run(dist=dist, out=out / f"seed_{s}", seed=s, show_progress=False)
        docs[s] = json.loads((out / f"seed_{s}" / "summary.json").read_text())
        print(f"seed {s}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return docs


def table(docs: dict[int, dict]) -> str:
    """The Markdown summary of a sweep."""
    names = list(next(iter(docs.values()))["faults"])
    n = len(docs)
    rows, fails = [], []
    for name in names:
        res = {s: d["faults"][name] for s, d in docs.items()}
        dev = [r["worst_abs_deviation_after"] for r in res.values()]
        mx = [r["max_ratio_after"] for r in res.values()]
        rec = [math.inf if r["recovery_time_s"] is None else r["recovery_time_s"]
               for r in res.values()]
        one = sum(r["u_within_limits"] and r["max_ratio_after"] <= 1 + F.TOLERANCE
                  for r in res.values())
        rows.append([name, f"{sum(r['passed'] for r in res.values())}/{n}", f"{one}/{n}",
                     f"{100 * statistics.median(dev):.1f}%", f"{100 * max(dev):.1f}%",
                     f"{statistics.median(mx):.3f}", f"{max(mx):.3f}",
                     f"{statistics.median(rec):.2f}", f"{max(rec):.2f}",
                     "yes" if all(r["u_within_limits"] for r in res.values()) else "**no**"])
        for s, r in res.items():
            if not r["passed"]:
                fails.append([name, str(s), f"{100 * r['worst_abs_deviation_after']:.2f}%",
                              f"{r['max_ratio_after']:.3f}",
                              f"{min(r['ratios'].values()):.3f}"])
    lines = ["# Faults over plant seeds (FMUs, fmpy)", "",
             f"`scenarios.faults.run` for seeds 0-{n - 1} (project defaults, 6 cycles, fault "
             "in cycle 3). Criterion (issue 8): every event window starting 2 s or more after "
             "the fault's end has |J/J_ref - 1| <= 20%, and u within its limits; one-sided: "
             "J <= 1.2 J_ref there.", ""]
    lines += cosim.md_table(
        ["fault", "pass (two-sided)", "pass (one-sided)", "median abs(J/J_ref - 1)",
         "worst abs(J/J_ref - 1)", "median max J/J_ref", "worst max J/J_ref",
         "median recovery (s)", "worst recovery (s)", "u within limits (all seeds)"], rows)
    if fails:
        lines += ["", "Seeds that fail the two-sided criterion:", ""]
        lines += cosim.md_table(["fault", "seed", "worst abs(J/J_ref - 1)", "max J/J_ref",
                                 "smallest J/J_ref (any event)"], fails)
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12, help="number of seeds (0 .. n-1)")
    ap.add_argument("--dist", default=str(ROOT / "dist"))
    ap.add_argument("--out", default=str(ROOT / "results" / "faults_seeds"))
    args = ap.parse_args()
    if args.seeds < 1:
        raise SystemExit(f"--seeds must be >= 1, got {args.seeds}")
    out = Path(args.out)
    t0 = time.perf_counter()
    text = table(sweep(Path(args.dist), out, args.seeds))
    text += f"\nRun time: {time.perf_counter() - t0:.0f} s.\n"
    (out.parent / "faults_seeds.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
