"""Closed-loop speed of two checkouts side by side, in alternating rounds.

Compares this checkout ("after") with another checkout of the repository
("before", e.g. ``git worktree add /tmp/base 06ae858``) on the measurements
of ``benchmarks/bench_speed.py`` that matter for the closed loop:

* **controller step**: ``SupervisoryAdaptiveController.step`` in closed
  loop with the Python plant (``python_closed_loop`` of bench_speed), mean
  and median µs per step;
* **closed loop**: both FMUs under the fmpy master (``bench_closed_loop``
  of bench_speed), wall and thread CPU µs per sample.

Each checkout builds its own FMUs (with its own ``fmu_src.build``) once.
Every round runs one child process per checkout, in alternating order
(before/after, then after/before, ...), so that both see the same machine
load; each child imports only its own checkout's packages (checked) and
reports the median of ``--repeats`` runs.  The ratio after / before is
reported per round and as the median over the rounds.

Usage::

    python benchmarks/speed_before_after.py --before /tmp/base [--rounds 8] [--n-max 8]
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

_CHILD = r"""
import json, sys, time
root, dist, n_max, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sys.path.insert(0, root)
sys.path.insert(0, root + "/benchmarks")
import numpy as np
import bench_speed as b
import controller
assert controller.__file__.startswith(root), (controller.__file__, root)
prog = b.program()
ctrl_mean, ctrl_med, loop, loop_cpu = [], [], [], []
for _ in range(repeats):
    py = b.python_closed_loop(n_max, prog)
    ctrl_mean.append(float(py["dt"].mean()))
    ctrl_med.append(float(np.median(py["dt"])))
    w, c, _, _ = b.bench_closed_loop(b.Path(dist), n_max, prog)
    loop.append(w)
    loop_cpu.append(c)
med = lambda v: float(np.median(v))
print(json.dumps({"ctrl_mean": med(ctrl_mean), "ctrl_median": med(ctrl_med),
                  "loop": med(loop), "loop_cpu": med(loop_cpu)}))
"""

_BUILD = r"""
import sys
root, dist, n_max = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, root)
import fmu_src.build as fb
assert fb.__file__.startswith(root), (fb.__file__, root)
fb.build_all(fb.Path(dist), n_max=n_max)
"""

KEYS = ("ctrl_mean", "ctrl_median", "loop", "loop_cpu")


def _run(code: str, *args: str) -> str:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    out = subprocess.run([sys.executable, "-c", code, *args], check=True, capture_output=True,
                         text=True, env=env, cwd=tempfile.gettempdir())
    return out.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="checkout of the reference commit")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3, help="runs per child (median)")
    ap.add_argument("--n-max", type=int, default=8)
    args = ap.parse_args(argv)
    trees = {"before": args.before.resolve(), "after": ROOT}
    rows: dict[str, list[dict]] = {"before": [], "after": []}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="sac_ab_") as td:
        dists = {}
        for name, tree in trees.items():
            dists[name] = str(Path(td) / name)
            _run(_BUILD, str(tree), dists[name], str(args.n_max))
        for r in range(args.rounds):
            order = ("before", "after") if r % 2 == 0 else ("after", "before")
            for name in order:
                res = json.loads(_run(_CHILD, str(trees[name]), dists[name], str(args.n_max),
                                      str(args.repeats)).strip().splitlines()[-1])
                rows[name].append(res)
            b, a = rows["before"][-1], rows["after"][-1]
            print(f"round {r + 1}: " + "  ".join(
                f"{k} {b[k]:.1f} -> {a[k]:.1f} us ({a[k] / b[k]:.3f})" for k in KEYS), flush=True)
    load1 = os.getloadavg()
    print(f"\nn_max {args.n_max}, {args.rounds} rounds x {args.repeats} runs of 5000 samples, "
          f"load {load0[0]:.1f} -> {load1[0]:.1f}")
    print("| measure | before (us) | after (us) | after / before (median of rounds) |")
    print("| --- | --- | --- | --- |")
    for k in KEYS:
        bv = statistics.median(x[k] for x in rows["before"])
        av = statistics.median(x[k] for x in rows["after"])
        ratio = statistics.median(a[k] / b[k] for a, b in zip(rows["after"], rows["before"]))
        print(f"| {k} | {bv:.1f} | {av:.1f} | {ratio:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
