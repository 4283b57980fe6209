"""Can the controller tell, from what it knows, when its correction hurts under a disturbance?

Issue 18 asks for caution: the law's authority tied to the estimate's
uncertainty, robustness checked over the estimate's spread.  This benchmark
measures whether that could work under the ``disturbance`` scenario's floor
vibration, where the safety supervisor gives no authority today
(``docs/defaults.md``, "Why the authority is not earned under a disturbance").

Each family plant (family seed 0) runs the disturbance program once
(:func:`scenarios.disturbance.program`, one cycle, Python harness) twice:
with the feed-forward alone and with the feedback *unsupervised*
(``safety = false``: authority 1, the law as designed).  For each 1-s window
the realised ratio ``P_fb / P_ff`` of vibration powers is set against four
predictions made at the window's start:

``model``
    the model in use closed with its own law: the energy ratio, loop against
    open, after an impulse at the input (:func:`controller.order.input_energy`);
``spread``
    the same over ``DRAWS`` draws of the estimate from its least-squares
    distribution ``N(theta, sigma^2 S^-1)`` (``S`` the identifier's
    information matrix of that order, ``sigma^2 = (1 - lambda) J_k``): the
    90th percentile of the ratio, the caution a spread-based check would use;
``predictive``
    the model's two-step prediction error energy over the 100 samples before
    the window, relative to the energy of ``y_c`` (the statistic the safety
    supervisor qualifies a model with);
``true plant``
    the law closed around the plant's own linear model at the window's drive
    coupling (:func:`scenarios.lqg.oracle_gains`, which nobody on line
    knows), driven by the floor input: what the law really does, to first
    order.

Printed: the correlation of each prediction (log) with the realised ratio
(log), and for each a selection table: the windows it would allow (the
prediction below a threshold), how many of those the correction made worse
than 1.1x, and their median realised ratio.  Then the model's gain and phase
error at the plant's dominant mode, in the windows the correction hurt and
in the others.

Usage::

    python benchmarks/caution_disturbance.py --plants 0:30 [--workers 2] [--json out.json]

The figures repeat bit for bit with the same ``--workers``: a LocalCluster's
workers run single-threaded BLAS, ``--workers 1`` runs in this process with
the default BLAS threads, and the two differ in the 8th digit.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: Draws of the estimate per window (the spread prediction).
DRAWS = 24
#: Samples before a window over which the two-step prediction error is scored.
PREDICTIVE_SAMPLES = 100


def _frf(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Frequency response ``C (e^{jw} I - A)^-1 B`` at normalised frequencies ``w`` (rad/sample)."""
    n = A.shape[0]
    return np.array([C @ np.linalg.solve(np.exp(1j * x) * np.eye(n) - A, B) for x in w])


def _open_energy(plant: tuple, g: np.ndarray) -> float:
    from scipy.linalg import solve_discrete_lyapunov

    # E = g^T W g,  W = A^T W A + C^T C
    A, _, C = plant
    if np.abs(np.linalg.eigvals(A)).max() >= 1.0:
        return np.inf
    return float(g @ solve_discrete_lyapunov(A.T, np.outer(C, C)) @ g)


class _Snapshots:
    """Controller wrapper: the model in use, its law and the identifier at given samples."""

    def __init__(self, controller: Any, samples: set[int]) -> None:
        self.c = controller
        self.samples = samples
        self.k = 0
        self.out: dict[int, dict[str, Any]] = {}

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        o = self.c.step(y, u_ref, direction)
        if self.k in self.samples and self.c.model.law is not None:
            m, ident = self.c.model, self.c.ident
            k = m.order
            S = ident.information
            self.out[self.k] = {"order": k, "a": m.a[:k].copy(), "b": m.b[:k].copy(),
                                "A": m.kf.A.copy(), "B": m.kf.B.copy(),
                                "Kx": m.law.Kx.copy(), "S": S[:2 * k, :2 * k].copy(),
                                "theta": ident.theta_vector(k), "J": ident.loss(k)}
        self.k += 1
        return o


def floor_plant(pp: Any, label: str, h: float) -> tuple[tuple, np.ndarray]:
    """The plant's own discrete linear model at a window's drive coupling, and where the floor
    input (held over a sample) enters its state.

    Parameters
    ----------
    pp : PlantParameters
    label : str
        The window's label (:func:`scenarios.disturbance.windows`): travel +X, travel -X or rest.
    h : float
        Sample period (s).

    Returns
    -------
    (A, B, C), g
        :func:`scenarios.lqg.oracle_gains`' model (computation delay included), shapes
        (N, N), (N,), (N,); ``g`` shape (N,).
    """
    import scipy.linalg

    from scenarios.lqg import OracleDesign, coupling_model, oracle_gains

    c = 1.0 if label.startswith("travel +X") else (0.0 if label.startswith("travel") else 0.5)
    d = oracle_gains(pp, OracleDesign(), pp.arm_extension, c)
    sys_c, Bd = coupling_model(pp, pp.arm_extension, c)
    n = sys_c.nstates
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = np.asarray(sys_c.A)
    aug[:n, n] = Bd[:, 0]
    g = np.zeros(d["N"])
    g[:n] = scipy.linalg.expm(aug * h)[:n, n]   # the floor input held over a sample
    return (d["A"], d["B"], d["C"]), g


def plant_windows(index: int) -> list[dict[str, Any]]:
    """The windows of one family plant: realised ratio and the four predictions."""
    import scipy.linalg

    from controller import ControllerParameters, SupervisoryAdaptiveController
    from controller.order import input_energy, loop_model
    from plant_models.family import draw_family_plant
    from scenarios import disturbance as D
    from scenarios.closed_loop import run_closed_loop
    p = ControllerParameters(safety=False)
    pp = dataclasses.replace(draw_family_plant(index).plant_parameters(seed=index), seed=index)
    prog = D.program()
    dist = D.disturbances(prog, index)
    wins = D.windows(prog)
    ff = run_closed_loop(pp, SupervisoryAdaptiveController(p.replace(enable_control=False)),
                         prog, record=("u_c",), disturbance=dist)
    snap = _Snapshots(SupervisoryAdaptiveController(p), {a for _, a, _ in wins})
    fb = run_closed_loop(pp, snap, prog, record=("u_c", "y_pred2", "noise_mean"),
                         disturbance=dist)
    p_ff, p_fb = D.window_powers(ff["y"], wins), D.window_powers(fb["y"], wins)
    y, yc = fb["y"], fb["y"] - fb["noise_mean"]
    e2 = np.full(len(y), np.nan)
    e2[2:] = y[2:] - fb["y_pred2"][:-2]
    rng = np.random.default_rng([index, 18])
    h = prog.sample_period
    f = np.linspace(1.0, 150.0, 600)
    w = 2 * np.pi * f * h
    rows = []
    for (label, a, b), x, z in zip(wins, p_ff, p_fb):
        s = snap.out.get(a)
        if s is None:
            continue
        model, Kx = (s["A"], s["B"]), s["Kx"]
        nom = loop_model(s["a"], s["b"], True)
        g_nom = nom[1]
        r_model = input_energy(nom, model, Kx, g_nom) / _open_energy(nom, g_nom)
        # theta ~ N(theta_hat, sigma^2 S^-1), S = L L^T: theta = theta_hat + sigma L^-T z
        sigma = np.sqrt(max((1.0 - p.forgetting) * s["J"], 1e-300))
        L = np.linalg.cholesky(s["S"])
        draws = []
        for _ in range(DRAWS):
            th = s["theta"] + sigma * scipy.linalg.solve_triangular(
                L, rng.standard_normal(len(s["theta"])), lower=True, trans="T")
            pl = loop_model(-th[0::2], th[1::2], True)
            e0 = _open_energy(pl, pl[1])
            draws.append(input_energy(pl, model, Kx, pl[1]) / e0 if np.isfinite(e0) else np.inf)
        seg = slice(max(a - PREDICTIVE_SAMPLES, 2), a)
        pred = float(np.nanmean(e2[seg] ** 2) / np.var(yc[seg]))
        true, g = floor_plant(pp, label, h)
        r_true = input_energy(true, model, Kx, g) / _open_energy(true, g)
        Gt = _frf(*true, w)
        Gm = _frf(*nom, w)
        i = int(np.argmax(np.abs(Gt)))
        rows.append({"plant": index, "window": label, "real": float(z / x),
                     "model": float(r_model), "spread": float(np.percentile(np.minimum(draws, 1e9), 90)),
                     "predictive": pred, "true": float(r_true), "mode_hz": float(f[i]),
                     "gain_ratio": float(abs(Gm[i] / Gt[i])),
                     "phase_deg": float(np.degrees(np.angle(Gm[i] / Gt[i])))})
    return rows


def report(rows: list[dict[str, Any]]) -> str:
    """Markdown tables of the correlations, selections and mode errors."""
    real = np.array([r["real"] for r in rows])
    bad = real > 1.1
    lines = [f"{len(rows)} windows; realised P_fb / P_ff p10 / median / p90 "
             f"{np.percentile(real, 10):.2f} / {np.median(real):.2f} / "
             f"{np.percentile(real, 90):.2f}; {int(bad.sum())} over 1.1x", "",
             "| prediction | corr(log, log real) | threshold | windows allowed | of them over 1.1x "
             "| median real, allowed | over 1.1x not allowed |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    clip = lambda v: np.log(np.clip(v, 1e-6, 1e6))  # noqa: E731
    for key, thresholds in (("model", (0.5, 0.8, 1.0)), ("spread", (0.5, 0.8, 1.0)),
                            ("predictive", (0.2, 0.3, 0.5)), ("true", (0.5, 0.8, 1.0))):
        v = np.array([r[key] for r in rows])
        corr = np.corrcoef(clip(v), clip(real))[0, 1]
        for t in thresholds:
            sel = v < t
            med = f"{np.median(real[sel]):.2f}" if sel.any() else "-"
            lines.append(f"| {key} | {corr:.2f} | < {t} | {int(sel.sum())} | "
                         f"{int((sel & bad).sum())} | {med} | {int((~sel & bad).sum())} |")
    lines += ["", "| windows | dominant mode: median gain ratio model / plant | "
              "median abs phase error (deg) |", "| --- | --- | --- |"]
    for name, sel in (("over 1.1x", bad), ("the others", ~bad)):
        gr = np.array([r["gain_ratio"] for r in rows])[sel]
        ph = np.abs(np.array([r["phase_deg"] for r in rows]))[sel]
        lines.append(f"| {name} ({int(sel.sum())}) | {np.median(gr):.2f} | {np.median(ph):.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="0:30", help="START:STOP of family seed 0")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    s0, s1 = map(int, a.plants.split(":"))
    t0 = time.perf_counter()
    if a.workers <= 1:
        per = [plant_windows(i) for i in range(s0, s1)]
    else:
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            per = client.gather(client.map(plant_windows, range(s0, s1), pure=False))
    rows = [r for p in per for r in p]
    print(f"plants {a.plants}, {time.perf_counter() - t0:.0f} s")
    print(report(rows))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
