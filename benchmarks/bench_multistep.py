"""Cost of the multi-sample communication step, and the one-sample fast path against a base commit.

In one run, side by side (rounds alternate the order A/B, B/A):

1. **one-sample steps**, this checkout's controller FMU and the FMU built
   from a base checkout (``--base``, e.g. a worktree of the commit before
   the multi-sample step): ``setReal(y, u_ref)`` + ``setInteger(direction)``
   + ``doStep(h = sample period)`` + ``getReal(u)`` per sample with fmpy's
   ``FMU2Slave``, fed with the closed-loop ``y`` of the Python run, as item
   3 of ``benchmarks/bench_speed.py``;
2. **closed loop** of both FMUs under the fmpy master
   (``bench_speed.bench_closed_loop``: this checkout's master with each
   build's FMUs), wall µs per sample;
3. **steps of m sample periods** (this checkout only; m = 2, 4, 8): the same
   calls with ``doStep(h = m periods)``, µs per step and per sample.

Figures are medians over the rounds of the per-call median (1, 3) or of the
per-sample wall time (2). Nothing here is a test; the load average is
printed beside the figures.

Usage::

    git worktree add /tmp/base-x 06ae858
    python benchmarks/bench_multistep.py --base /tmp/base-x [--rounds 5]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_speed as bs  # noqa: E402
from scenarios import cosim  # noqa: E402

H = bs.H
N_MAX = 8


def build(checkout: Path, out: Path) -> Path:
    """Build every FMU of ``checkout`` (its own sources) into ``out`` in a child process."""
    code = ("import sys; from pathlib import Path; sys.path.insert(0, %r)\n"
            "from fmu_src.build import build_all\nbuild_all(Path(%r), n_max=%d)\n"
            % (str(checkout), str(out), N_MAX))
    env = dict(os.environ, PYTHONPATH=str(checkout))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(checkout), env=env)
    return out


def bench_held(dist: Path, prog, ys: np.ndarray, m: int) -> np.ndarray:
    """Per-call µs of set + doStep(m periods) + get (inputs of every m-th sample)."""
    f, vr, unzip = bs._fmpy_slave(dist / cosim.CONTROLLER_FMU, f"bench_m{m}",
                                  bs.controller_parameters(N_MAX).as_dict())
    vin, vd, vu = [vr["y"], vr["u_ref"]], [vr["direction"]], [vr["u"]]
    u_ref = [float(v) for v in prog.u_ref]
    dirs = [int(d) for d in prog.direction]
    n = len(u_ref) // m
    dt = np.empty(n)
    clock = time.perf_counter_ns
    setReal, setInteger, doStep, getReal = f.setReal, f.setInteger, f.doStep, f.getReal
    h = m * H
    for k in range(n):
        j = k * m
        t0 = clock()
        setReal(vin, [float(ys[j]), u_ref[j]])
        setInteger(vd, [dirs[j]])
        doStep(k * h, h)
        getReal(vu)
        dt[k] = clock() - t0
    bs._close(f, unzip)
    return dt * 1e-3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="checkout of the base commit")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="sacbench_ms_"))
    dists = {"this": build(ROOT, tmp / "this"), "base": build(args.base.resolve(), tmp / "base")}
    prog = bs.program()
    ys = bs.python_closed_loop(N_MAX, prog)["y"]
    one = {k: [] for k in dists}
    loop = {k: [] for k in dists}
    held = {m: [] for m in (2, 4, 8)}
    for r in range(args.rounds):
        order = list(dists) if r % 2 == 0 else list(dists)[::-1]
        for key in order:
            one[key].append(float(np.median(bs.bench_controller_fmu(dists[key], N_MAX, prog, ys))))
            loop[key].append(bs.bench_closed_loop(dists[key], N_MAX, prog)[0])
        for m in held:
            held[m].append(float(np.median(bench_held(dists["this"], prog, ys, m))))
    load1 = os.getloadavg()
    med = lambda v: float(np.median(v))  # noqa: E731
    print(f"n_max {N_MAX}, {len(prog.u_ref)} samples, {args.rounds} rounds, "
          f"load {load0[0]:.2f} -> {load1[0]:.2f}")
    print("| | base | this | this / base |")
    print("| --- | --- | --- | --- |")
    for name, d in (("controller FMU, one-sample doStep (median us per call)", one),
                    ("closed loop, both FMUs (us per sample)", loop)):
        print(f"| {name} | {med(d['base']):.1f} | {med(d['this']):.1f} | "
              f"{med(d['this']) / med(d['base']):.3f} |")
    print("\n| step of m periods | us per step (median) | us per sample |")
    print("| --- | --- | --- |")
    print(f"| m = 1 | {med(one['this']):.1f} | {med(one['this']):.1f} |")
    for m, v in held.items():
        print(f"| m = {m} | {med(v):.1f} | {med(v) / m:.1f} |")


if __name__ == "__main__":
    main()
