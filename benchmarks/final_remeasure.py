"""The final re-measures of issue 18 on the checked-out code, with their run times.

1. **Faults** (``campaigns/faults_seeds.toml``: the four faults of scenario
   ``faults`` x plant seeds 0-11, extended arm, 6 cycles, the fault in
   cycle 3) through the FMUs with the campaign runner: the faults must still
   recover within 20% (every event window from the fault's end + 2 s on
   within 20% of the fault-free run, u within its limits).  The campaign's
   ``summary.md`` has the table ("Faults"); printed here with the wall time.
2. **Closed-loop speed** side by side against a reference checkout
   (``benchmarks/speed_before_after.py --before DIR``: both checkouts build
   their FMUs, then alternating child processes time the controller step in
   the Python loop and the closed loop of the two FMUs; the ratio after /
   before per round and its median).

Each part writes into ``--out`` (``faults_seeds/``: the campaign folder,
resumable; ``speed.txt``) and ``remeasure.md`` gets the figures, the
commit, the load and the wall time of each part.

Usage::

    python benchmarks/final_remeasure.py --before /path/to/checkout-of-f4abb12 [--workers 2]
    python benchmarks/final_remeasure.py --before DIR --only speed --rounds 4
    python benchmarks/final_remeasure.py --only faults --seeds 0,1,2     # a subset of the seeds
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sac_fmu.campaign.ablation import checkout_id  # noqa: E402
SPEC = ROOT / "campaigns" / "faults_seeds.toml"


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def faults(out: Path, dist: Path, workers: int, seeds: list[int] | None) -> tuple[str, float]:
    """Run the faults campaign; its Faults table (Markdown) and the wall time (s)."""
    from sac_fmu.campaign import run_campaign

    spec = SPEC
    if seeds is not None:
        text = SPEC.read_text()
        text, n = re.subn(r"^seeds = \[.*\]$", f"seeds = {sorted(set(seeds))}", text, flags=re.M)
        if n != 1:
            raise SystemExit(f"{SPEC}: no 'seeds = [...]' line to replace")
        spec = out / "faults_seeds_subset.toml"
        out.mkdir(parents=True, exist_ok=True)
        spec.write_text(text)
    t0 = time.perf_counter()
    res = run_campaign(spec, out / "faults_seeds", dist, workers=workers, plots=False)
    wall = time.perf_counter() - t0
    table = res.summary[res.summary.index("## Faults"):].split("\n## ")[0].strip()
    head = (f"{res.total} runs ({res.executed} run now, {res.skipped} resumed, {res.failed} "
            f"failed), {workers} workers, {wall:.0f} s wall time")
    return head + "\n\n" + table, wall


def speed(out: Path, before: Path, rounds: int, repeats: int) -> tuple[str, float]:
    """speed_before_after.py against ``before``; its table and the wall time (s)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "speed_before_after.py"),
                        "--before", str(before), "--rounds", str(rounds), "--repeats",
                        str(repeats)], check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "speed.txt").write_text(r.stdout)
    table = r.stdout[r.stdout.index("\nn_max"):].strip()
    return f"against {before} ({rounds} rounds x {repeats} runs), {wall:.0f} s wall time\n\n" \
        + table, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="checkout of the reference commit (f4abb12)")
    ap.add_argument("--only", choices=("faults", "speed"), default=None)
    ap.add_argument("--workers", type=int, default=2, help="campaign workers (0: in process)")
    ap.add_argument("--seeds", default=None, help="a subset of the faults' seeds, e.g. 0,1,2")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--dist", type=Path, default=ROOT / "dist")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "remeasure")
    args = ap.parse_args(argv)
    if args.only != "faults" and args.before is None:
        ap.error("--before DIR is needed for the speed comparison (or --only faults)")
    if args.workers < 0 or args.rounds < 1 or args.repeats < 1:
        ap.error("--workers must be >= 0, --rounds and --repeats >= 1")
    seeds = None
    if args.seeds is not None:
        try:
            seeds = [int(x) for x in args.seeds.split(",")]
        except ValueError:
            ap.error(f"--seeds must be integers separated by commas, got {args.seeds!r}")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    lines = [f"# Final re-measures (commit {checkout_id(ROOT)})", ""]
    if args.only in (None, "faults"):
        load = _load()
        text, _ = faults(args.out, args.dist, args.workers, seeds)
        lines += ["## Faults (campaigns/faults_seeds.toml)", "", f"Load before: {load}.", "",
                  text, ""]
        print("\n".join(lines[-5:]), flush=True)
    if args.only in (None, "speed"):
        load = _load()
        text, _ = speed(args.out, args.before, args.rounds, args.repeats)
        lines += ["## Closed-loop speed (benchmarks/speed_before_after.py)", "",
                  f"Load before: {load}.", "", text, ""]
        print("\n".join(lines[-5:]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "remeasure.md").write_text("\n".join(lines) + "\n")
    print(f"written to {args.out / 'remeasure.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
