"""Cost of the multi-sample communication step, and the one-sample fast path against a base commit.

In one run, side by side (rounds alternate the order A/B, B/A):

1. **one-sample steps**, this checkout's controller FMU and the FMU built
   from a base checkout (``--base``, e.g. a worktree of the commit before
   the multi-sample step): ``setReal(y, u_ref)`` + ``setInteger(direction)``
   + ``doStep(h = sample period)`` + ``getReal(u)`` per sample with fmpy's
   ``FMU2Slave``, fed with the closed-loop ``y`` of the Python run, as item
   3 of ``benchmarks/bench_speed.py``: median wall time per call and the
   calling thread's CPU time per call (less sensitive to the load);
2. **closed loop** of both FMUs under the fmpy master
   (``bench_speed.bench_closed_loop``: this checkout's master with each
   build's FMUs), wall µs per sample;
3. **steps of m sample periods** (this checkout only; m = 2, 4, 8): the same
   calls with ``doStep(h = m periods)``, µs per step and per sample.

Figures are medians over the rounds (each round's figures are printed as
it ends). Nothing here is a test; the load average is printed beside the
figures.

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


def bench_held(dist: Path, prog, ys: np.ndarray, m: int) -> tuple[np.ndarray, float]:
    """Per-call wall µs of set + doStep(m periods) + get (inputs of every m-th sample),
    and the calling thread's CPU µs per call over the run."""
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
    c0 = time.thread_time()
    for k in range(n):
        j = k * m
        t0 = clock()
        setReal(vin, [float(ys[j]), u_ref[j]])
        setInteger(vd, [dirs[j]])
        doStep(k * h, h)
        getReal(vu)
        dt[k] = clock() - t0
    cpu = (time.thread_time() - c0) / n * 1e6
    bs._close(f, unzip)
    return dt * 1e-3, cpu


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
    # per side: one-sample controller FMU (median wall per call, CPU per call),
    # closed loop (wall and CPU per sample)
    rows = {k: {"one_wall": [], "one_cpu": [], "loop_wall": [], "loop_cpu": []} for k in dists}
    held = {m: {"wall": [], "cpu": []} for m in (2, 4, 8)}
    for r in range(args.rounds):
        order = list(dists) if r % 2 == 0 else list(dists)[::-1]
        for key in order:
            wall, cpu = bench_held(dists[key], prog, ys, 1)
            rows[key]["one_wall"].append(float(np.median(wall)))
            rows[key]["one_cpu"].append(cpu)
            lw, lc, _, _ = bs.bench_closed_loop(dists[key], N_MAX, prog)
            rows[key]["loop_wall"].append(lw)
            rows[key]["loop_cpu"].append(lc)
        for m in held:
            wall, cpu = bench_held(dists["this"], prog, ys, m)
            held[m]["wall"].append(float(np.median(wall)))
            held[m]["cpu"].append(cpu)
        print(f"round {r + 1}: " + "; ".join(
            f"{k} one {rows[k]['one_wall'][-1]:.1f}/{rows[k]['one_cpu'][-1]:.1f}, loop "
            f"{rows[k]['loop_wall'][-1]:.1f}/{rows[k]['loop_cpu'][-1]:.1f}" for k in dists)
            + "  (wall/CPU us)", flush=True)
    load1 = os.getloadavg()
    med = lambda v: float(np.median(v))  # noqa: E731
    print(f"\nn_max {N_MAX}, {len(prog.u_ref)} samples, {args.rounds} rounds, "
          f"load {load0[0]:.2f} -> {load1[0]:.2f}; medians over the rounds")
    print("| | base | this | this / base |")
    print("| --- | --- | --- | --- |")
    for name, key in (("controller FMU, one-sample step: median wall us per call", "one_wall"),
                      ("controller FMU, one-sample step: CPU us per call", "one_cpu"),
                      ("closed loop, both FMUs: wall us per sample", "loop_wall"),
                      ("closed loop, both FMUs: CPU us per sample", "loop_cpu")):
        b, t = med(rows["base"][key]), med(rows["this"][key])
        print(f"| {name} | {b:.1f} | {t:.1f} | {t / b:.3f} |")
    print("\n| step of m periods (this) | median wall us per step | CPU us per step | CPU us per sample |")
    print("| --- | --- | --- | --- |")
    print(f"| m = 1 | {med(rows['this']['one_wall']):.1f} | {med(rows['this']['one_cpu']):.1f} | "
          f"{med(rows['this']['one_cpu']):.1f} |")
    for m, v in held.items():
        print(f"| m = {m} | {med(v['wall']):.1f} | {med(v['cpu']):.1f} | {med(v['cpu']) / m:.1f} |")


if __name__ == "__main__":
    main()
