"""Which identification gives a model that rejects floor vibration?  (the choice behind controller/rest.py)

Each family plant (family seed 0, noise seed = index) runs the disturbance
program once (:func:`scenarios.disturbance.program`, Python harness) with the
feed-forward alone, so the data are open loop.  At the start of each 1-s
window, five models are fitted to the data so far:

``controller``
    the controller's own model in use (equation-error least squares on the
    estimation windows, per direction);
``batch equation error``
    the same ARX(12, 11) fit on ``du`` in batch over every estimation sample
    (forgetting 0.998 per sample);
``instrumental variables``
    that fit with the input lags ``du(t-1..t-24)`` as instruments;
``AR(12), then B``
    ``A`` from an AR(12) fit (with a constant) over the samples at constant
    command, then ``B`` (12 taps) by least squares of ``A(q) y`` on ``du`` over
    the estimation samples with that ``A`` fixed;
``AR(24), then B``
    the same with 24 coefficients each.

Each model's law (the controller's :class:`controller.predictive.PredictiveLaw`
with the defaults, authority 0.5) is closed around the plant's own linear
model at the window's drive coupling (:func:`scenarios.lqg.oracle_gains`),
driven by the floor input: the energy ratio, loop over open
(:func:`controller.order.input_energy`), is the law's first-order effect on
the window (it correlated 0.75 with the realised effect in
``benchmarks/caution_disturbance.py``).  Printed per model: the median ratio,
the windows above 1.1, and the median gain ratio and absolute phase error of
the model against the plant at the plant's dominant mode.

Usage::

    python benchmarks/rest_identification.py --plants 0:20
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

#: Forgetting of the batch fits, per sample (the controller's default).
LAM = 0.998
#: Authority on each model's law.
ALPHA = 0.5
MODELS = ("controller", "batch equation error", "instrumental variables",
          "AR(12), then B", "AR(24), then B")


def _rows(y: np.ndarray, w: np.ndarray, idx: np.ndarray, n: int):
    """Weighted rows ``[y(t-1), du(t-1), ..., y(t-n), du(t-n)]``, instruments ``du(t-1..t-2n)``
    and targets ``y(t)`` over the samples ``idx``."""
    idx = idx[idx >= 2 * n]
    Phi = np.empty((len(idx), 2 * n))
    Z = np.empty((len(idx), 2 * n))
    for i in range(n):
        Phi[:, 2 * i] = y[idx - 1 - i]
        Phi[:, 2 * i + 1] = w[idx - 1 - i]
    for i in range(2 * n):
        Z[:, i] = w[idx - 1 - i]
    sw = np.sqrt(LAM ** np.arange(len(idx) - 1, -1, -1.0))
    return Phi * sw[:, None], Z * sw[:, None], y[idx] * sw


def _equation_error(y, w, idx, n):
    Phi, _, t = _rows(y, w, idx, n)
    th = np.linalg.lstsq(Phi, t, rcond=None)[0]
    return -th[0::2], th[1::2]


def _instrumental(y, w, idx, n):
    Phi, Z, t = _rows(y, w, idx, n)
    th = np.linalg.lstsq(Z.T @ Phi, Z.T @ t, rcond=None)[0]
    return -th[0::2], th[1::2]


def _ar_then_b(y, w, est, rest, n):
    r = rest[rest >= n]
    X = np.c_[np.stack([y[r - 1 - i] for i in range(n)], 1), np.ones(len(r))]
    a = -np.linalg.lstsq(X, y[r], rcond=None)[0][:n]
    e = est[est >= n]
    lhs = y[e] + sum(a[i] * y[e - 1 - i] for i in range(n))
    b = np.linalg.lstsq(np.stack([w[e - 1 - i] for i in range(n)], 1), lhs, rcond=None)[0]
    return a, b


def plant_windows(index: int) -> list[dict[str, Any]]:
    """Per window of one family plant: each model's first-order ratio, gain and phase at the mode."""
    from caution_disturbance import _frf, _open_energy, _Snapshots, floor_plant

    from controller import ControllerParameters, SupervisoryAdaptiveController
    from controller.order import input_energy, loop_model
    from controller.predictive import PredictiveLaw
    from plant_models.family import draw_family_plant
    from scenarios import disturbance as D
    from scenarios.closed_loop import run_closed_loop

    p = ControllerParameters()
    pp = dataclasses.replace(draw_family_plant(index).plant_parameters(seed=index), seed=index)
    prog = D.program()
    dist = D.disturbances(prog, index)
    wins = D.windows(prog)
    snap = _Snapshots(SupervisoryAdaptiveController(p.replace(enable_control=False)),
                      {a for _, a, _ in wins})
    r = run_closed_loop(pp, snap, prog, record=("estimating", "noise_mean"), disturbance=dist)
    yc = r["y"] - r["noise_mean"]
    w = np.r_[0.0, np.diff(r["u"])]
    est = r["estimating"] > 0.5
    const = np.r_[False, np.abs(np.diff(r["u"])) < 1e-12]
    h = prog.sample_period
    f = np.linspace(1.0, 150.0, 1200)
    om = 2 * np.pi * f * h
    out = []
    for label, a0, _ in wins:
        true, g = floor_plant(pp, label, h)
        e0 = _open_energy(true, g)
        Gt = _frf(*true, om)
        im = int(np.argmax(np.abs(Gt)))
        idx = np.arange(a0)
        ei, ri = idx[est[:a0]], idx[const[:a0]]
        s = snap.out.get(a0)
        fits = {"controller": (s["a"], s["b"]) if s is not None else None,
                "batch equation error": _equation_error(yc, w, ei, 12),
                "instrumental variables": _instrumental(yc, w, ei, 12),
                "AR(12), then B": _ar_then_b(yc, w, ei, ri, 12),
                "AR(24), then B": _ar_then_b(yc, w, ei, ri, 24)}
        row: dict[str, Any] = {"plant": index, "window": label}
        for name, fit in fits.items():
            if fit is None:
                continue
            A, B, C = loop_model(fit[0], fit[1], True)
            try:
                law = PredictiveLaw(A, B, C, p.horizon, p.control_weight, p.control_horizon,
                                    p.relative_weight)
                ratio = input_energy(true, (A, B), ALPHA * law.Kx, g) / e0
            except ValueError:
                ratio = np.inf
            Gm = _frf(A, B, C, om)
            row[name] = (ratio, abs(Gm[im] / Gt[im]), float(np.degrees(np.angle(Gm[im] / Gt[im]))))
        out.append(row)
    return out


def report(rows: list[dict[str, Any]]) -> str:
    lines = [f"{len(rows)} windows; each model's law at authority {ALPHA} closed around the "
             "plant's own linear model (first-order effect on the window's power)", "",
             "| model | windows | median ratio | windows above 1.1 | unstable | gain at the mode "
             "(median) | abs phase error (median) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name in MODELS:
        v = np.array([r[name] for r in rows if name in r], dtype=float)
        lines.append(f"| {name} | {len(v)} | {np.median(v[:, 0]):.2f} | {int(np.sum(v[:, 0] > 1.1))} | "
                     f"{int(np.sum(~np.isfinite(v[:, 0])))} | {np.nanmedian(v[:, 1]):.2f} | "
                     f"{np.nanmedian(np.abs(v[:, 2])):.0f} deg |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="0:20", help="family plant indices, start:stop")
    args = ap.parse_args(argv)
    a, b = (int(x) for x in args.plants.split(":"))
    t0 = time.perf_counter()
    rows = [row for i in range(a, b) for row in plant_windows(i)]
    print(report(rows))
    print(f"\n{b - a} plants, {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
