"""Benchmark: one full ``SupervisoryAdaptiveController.step`` (median µs per step).

Runs the controller in closed loop with the extended-arm plant over the
standard motion program (two cycles) and times every ``step`` call with
``time.perf_counter_ns``; the plant step is not timed.  Reports the median
and the 90th percentile over all steps, and separately over the steps with
estimation running (the law and the Kalman state are rebuilt every sample
there) and frozen.

Usage::

    python benchmarks/bench_controller.py [--n-max 8] [--preset default]

Target (issue 4): median <= 50 µs at n_max = 8.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from controller import ControllerParameters, SupervisoryAdaptiveController
from plant_models import CMMPlant, PlantParameters
from scenarios.closed_loop import repeat_program
from scenarios.motion import MotionProgram


def bench(params: ControllerParameters, cycles: int = 2) -> dict[str, float]:
    """Time every step of a closed-loop run; returns medians / percentiles in µs."""
    prog, _ = repeat_program(MotionProgram.standard(), cycles)
    sac = SupervisoryAdaptiveController(params)
    plant = CMMPlant(PlantParameters(arm_extension=1.0))
    out = plant.outputs()
    n = len(prog.u_ref)
    dt = np.empty(n)
    est = np.empty(n, dtype=bool)
    u_ref = [float(v) for v in prog.u_ref]
    dirs = [int(d) for d in prog.direction]
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        o = sac.step(out.y, u_ref[k], dirs[k])
        dt[k] = (clock() - t0) * 1e-3
        est[k] = o["estimating"]
        out = plant.step(o["u"], 0.0025)
    return {
        "median_us": float(np.median(dt)), "p90_us": float(np.percentile(dt, 90)),
        "median_estimating_us": float(np.median(dt[est])) if est.any() else float("nan"),
        "median_frozen_us": float(np.median(dt[~est])) if (~est).any() else float("nan"),
        "fraction_estimating": float(est.mean()), "steps": n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-max", type=int, default=8)
    ap.add_argument("--preset", default="default")
    args = ap.parse_args()
    n = args.n_max
    p = ControllerParameters.preset(args.preset, n_max=n,
                                    n_init=min(ControllerParameters.preset(args.preset).n_init, n),
                                    order_window=max(120, 2 * n + 1))
    r = bench(p)
    print(f"preset {args.preset}, n_max {n}: median {r['median_us']:.1f} µs/step, "
          f"p90 {r['p90_us']:.1f} µs; estimating {r['median_estimating_us']:.1f} µs "
          f"({r['fraction_estimating']:.0%} of steps), frozen {r['median_frozen_us']:.1f} µs; "
          f"{r['steps']} steps")


if __name__ == "__main__":
    main()
