"""The paper's Fig. 5 claim at the extended arm: does the on-line order settle, is the
two-step prediction adequate? (issue 15)

For the ``paper`` preset and the defaults, on the extended arm preset (noise
seeds given), the standard motion program repeated ``--cycles`` times in closed
loop (Python harness, the contract's exchange), measured over the second half
of the run:

* order changes, the range and the mode (most frequent value) of the order in use;
* the NRMSE of ``y_pred2_arx`` (the ARX model in use run on the measured past,
  Fig. 6) against ``y(k+2)`` while estimating, beside two references that do not
  use the controller: the trivial prediction ``y(k)`` and the two-step
  prediction of a batch least-squares ARX(k, k-1) of the modal order k fitted on
  the same samples (what a model of that order can do on these data).

Usage::

    python benchmarks/fig5_extended.py [--seeds 0 1 2 3] [--cycles 3]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller import ControllerParameters, SupervisoryAdaptiveController  # noqa: E402
from plant_models import PRESETS, PlantParameters  # noqa: E402
from scenarios.closed_loop import repeat_program, run_closed_loop  # noqa: E402
from scenarios.motion import MotionProgram  # noqa: E402


def batch_two_step_nrmse(y: np.ndarray, u: np.ndarray, k: int, mask: np.ndarray) -> float:
    """NRMSE of the two-step prediction of a batch LS ARX(k, k-1) on ``u`` fitted on ``mask``.

    ``y(t) = -sum a_i y(t-i) + sum b_i u(t-1-i)``; the prediction of ``y(t+2)`` at t
    runs the recursion once with the measured past and ``u(t+1)`` as applied.
    """
    n = len(y)
    t = np.arange(k + 1, n)
    X = np.column_stack([-y[t - i] for i in range(1, k + 1)] + [u[t - 1 - i] for i in range(k)])
    sel = mask[t]
    theta, *_ = np.linalg.lstsq(X[sel], y[t][sel], rcond=None)
    a, b = theta[:k], theta[k:]
    y2 = np.full(n, np.nan)
    for s in range(k, n - 2):
        yp, up = y[s:s - k:-1] if s - k >= 0 else y[s::-1], u[s:s - k:-1] if s - k >= 0 else u[s::-1]
        if len(yp) < k:
            continue
        # yhat(s+1|s), then yhat(s+2|s) with it in place of y(s+1)
        y1 = -a @ yp + b @ up
        yp2 = np.concatenate(([y1], yp[:-1]))
        up2 = np.concatenate(([u[s + 1]], up[:-1]))
        y2[s + 2] = -a @ yp2 + b @ up2
    m = mask & np.isfinite(y2)
    return float(np.sqrt(np.mean((y[m] - y2[m]) ** 2) / np.mean(y[m] ** 2)))


def measure(preset: str, seed: int, cycles: int) -> dict:
    prog, _ = repeat_program(MotionProgram.standard(), cycles)
    pp = PlantParameters(arm_extension=PRESETS["extended"], seed=seed)
    c = SupervisoryAdaptiveController(ControllerParameters.preset(preset))
    r = run_closed_loop(pp, c, prog, record=("order", "y_pred2_arx", "estimating", "mode",
                                             "noise_mean"))
    n = len(r["y"])
    half = np.arange(n) >= n // 2
    order = r["order"].astype(int)
    est = r["estimating"] > 0
    y, u = r["y"], r["u_applied"]
    # e(k) = y(k+2) - yhat(k+2|k) while estimating, second half
    m = np.zeros(n, bool)
    m[:-2] = (est & half)[:-2]
    e = y[2:] - r["y_pred2_arx"][:-2]
    rms_y = np.sqrt(np.mean((y[2:][m[:-2]] - r["noise_mean"][:-2][m[:-2]]) ** 2))
    nrmse = float(np.sqrt(np.mean(e[m[:-2]] ** 2)) / rms_y)
    trivial = float(np.sqrt(np.mean((y[2:] - y[:-2])[m[:-2]] ** 2)) / rms_y)
    vals, counts = np.unique(order[half], return_counts=True)
    mode_k = int(vals[np.argmax(counts)])
    yc = y - r["noise_mean"]
    mask2 = np.zeros(n, bool)
    mask2[2:] = m[:-2]
    batch = batch_two_step_nrmse(yc, u, mode_k, mask2)
    return {"preset": preset, "seed": seed, "changes_2nd_half": int(np.count_nonzero(np.diff(order[half]))),
            "order_min": int(order[half].min()), "order_max": int(order[half].max()),
            "order_mode": mode_k, "order_mean": float(order[half].mean()),
            "nrmse_arx": nrmse, "nrmse_trivial": trivial, "nrmse_batch": batch,
            "estimating_share": float(est[half].mean())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--cycles", type=int, default=3)
    ap.add_argument("--presets", nargs="+", default=["paper", "default"])
    a = ap.parse_args(argv)
    print("| preset | seed | changes (2nd half) | order range | mode | mean | NRMSE y_pred2_arx | "
          "trivial y(k) | batch ARX(mode) | estimating |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for preset in a.presets:
        for seed in a.seeds:
            m = measure(preset, seed, a.cycles)
            print(f"| {preset} | {seed} | {m['changes_2nd_half']} | {m['order_min']}-{m['order_max']} | "
                  f"{m['order_mode']} | {m['order_mean']:.2f} | {m['nrmse_arx']:.3f} | "
                  f"{m['nrmse_trivial']:.3f} | {m['nrmse_batch']:.3f} | {m['estimating_share']:.2f} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
