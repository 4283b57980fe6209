"""Closed-loop speed of two checkouts, side by side in one run (alternating rounds).

Compares this checkout with another one (``--base DIR``, e.g. a worktree of
an earlier commit: ``git worktree add /tmp/base 06ae858``): each side builds
its own FMUs with its own code, then every round times one closed-loop run
per side (``benchmarks/bench_speed.py``'s ``bench_closed_loop`` of that
side: both FMUs under its fmpy master, extended arm, plant seed 1, the
project defaults at ``--n-max``, 5000 samples), in alternating order, each in
a fresh process. Reported: per round and as medians, wall and CPU time
(of the thread that runs both FMUs) per sample, and the ratio of this
checkout to the base. Outputs of the two sides are compared bit for bit
(``u``, ``y``).

Nothing here is a test: the figures depend on the load of the machine
(shared cores); alternating the sides spreads the load over both.

Usage::

    python benchmarks/ab_closed_loop.py --base /tmp/base [--rounds 7] [--n-max 12]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_BUILD = ("import sys; from pathlib import Path; from fmu_src.build import build_all; "
          "build_all(Path(sys.argv[1]), n_max=int(sys.argv[2]))")
_RUN = """
import hashlib, json, sys
from pathlib import Path
sys.path.insert(0, str(Path(sys.argv[1]) / "benchmarks"))
import bench_speed as b
import numpy as np
wall, cpu, other, r = b.bench_closed_loop(Path(sys.argv[2]), int(sys.argv[3]), b.program())
digest = hashlib.sha256(np.asarray(r["u"], float).tobytes()
                        + np.asarray(r["y"], float).tobytes()).hexdigest()
import fmu_src
print(json.dumps({"wall": wall, "cpu": cpu, "digest": digest, "fmu_src": fmu_src.__file__}))
"""


def _env(checkout: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="the other checkout")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--n-max", type=int, default=12)
    args = ap.parse_args(argv)
    sides = {"base": args.base.resolve(), "this": ROOT}
    res: dict[str, list[dict]] = {k: [] for k in sides}
    with tempfile.TemporaryDirectory(prefix="sacfmu_ab_") as td:
        dists = {}
        for name, checkout in sides.items():
            dists[name] = Path(td) / name
            print(f"building the FMUs of {name} ({checkout})", file=sys.stderr)
            subprocess.run([sys.executable, "-c", _BUILD, str(dists[name]), str(args.n_max)],
                           cwd=checkout, env=_env(checkout), check=True)
        for k in range(args.rounds):
            order = list(sides) if k % 2 == 0 else list(sides)[::-1]
            for name in order:
                out = subprocess.run([sys.executable, "-c", _RUN, str(sides[name]),
                                      str(dists[name]), str(args.n_max)], cwd=sides[name],
                                     env=_env(sides[name]), capture_output=True, text=True)
                if out.returncode != 0:
                    raise RuntimeError(f"{name} round {k}: {out.stderr[-2000:]}")
                r = json.loads(out.stdout.strip().splitlines()[-1])
                if not r["fmu_src"].startswith(str(sides[name])):
                    raise RuntimeError(f"{name} imported fmu_src from {r['fmu_src']}")
                res[name].append(r)
                print(f"round {k + 1}/{args.rounds} {name}: wall {r['wall']:.1f} µs/sample, "
                      f"CPU {r['cpu']:.1f} µs/sample", file=sys.stderr)
    med = {name: {m: statistics.median(r[m] for r in rows) for m in ("wall", "cpu")}
           for name, rows in res.items()}
    same = {r["digest"] for rows in res.values() for r in rows}
    print(f"# Closed loop, this checkout vs {args.base} (n_max {args.n_max}, "
          f"{args.rounds} alternating rounds, load {os.getloadavg()[0]:.2f})")
    print()
    print("| round | base wall | this wall | base CPU | this CPU |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for k in range(args.rounds):
        b, t = res["base"][k], res["this"][k]
        print(f"| {k + 1} | {b['wall']:.1f} | {t['wall']:.1f} | {b['cpu']:.1f} | {t['cpu']:.1f} |")
    print()
    for m in ("wall", "cpu"):
        print(f"median {m} µs/sample: base {med['base'][m]:.1f}, this {med['this'][m]:.1f}, "
              f"ratio this/base {med['this'][m] / med['base'][m]:.3f}")
    print(f"outputs u, y bit-identical across sides and rounds: {len(same) == 1}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
