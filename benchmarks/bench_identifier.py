"""Benchmark and long-run checks of the on-line DDS identifier and the order selector.

Run: ``python benchmarks/bench_identifier.py [--quick]``.
Writes ``results/bench_identifier.md`` and prints it.  Sections:

1. Per-sample cost of what the controller needs every sample (update, all
   losses and loss increments, the highest-order residual, the smallest pivot
   and the estimate of the order in use) at n_max = 4, 8, 12, 16, against a
   bank of independent numpy RLS estimators (one per order, same outputs), run
   side by side in the same process: medians of timeit repeats, ratio, and the
   growth exponent fitted on log(time) = c + p log(n_max).
2. Positive definiteness over 10^6 updates without excitation (zero input and
   output; constant input and output), with the stabilised forgetting, and
   what pure forgetting would do.
3. Order recovery on simulated ARX data (true orders 2, 4, 6; switch 2 -> 4):
   detection delays and wrong-order rates over seeds.
4. Noise-mean supervision on a drifting bias: eq. (11) versus the
   exponentially weighted mean.
5. On-plant order check (``plant_models``): accepted order, arm retracted /
   mid / extended.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.identification import DDSIdentifier  # noqa: E402
from controller.monitors import CumulativeMean, ExponentialMean  # noqa: E402
from controller.order import OrderSelector  # noqa: E402


# ----------------------------------------------------------------------------- 1. timing
class RLSBank:
    """Independent exponentially weighted RLS estimators, one per order k = 1..n (numpy).

    Per sample it delivers what :class:`DDSIdentifier` delivers: the estimates,
    the a-priori residuals, the losses ``J_k = lambda J_k + lambda e^2 / (lambda + z^T P z)``
    and their increments, and the smallest diagonal of the information (``1/max diag P``).
    """

    def __init__(self, n: int, lam: float, info_init: float) -> None:
        self.n, self.lam = n, lam
        self.P = [np.eye(2 * k) * info_init for k in range(1, n + 1)]
        self.th = [np.zeros(2 * k) for k in range(1, n + 1)]
        self.J = np.zeros(n)
        self.incr = np.zeros(n)
        self.e = np.zeros(n)
        self.z = np.zeros(2 * n)

    def update(self, y: float, u: float) -> None:
        lam, z = self.lam, self.z
        for k in range(self.n):
            zk = z[: 2 * (k + 1)]
            P, th = self.P[k], self.th[k]
            Pz = P @ zk
            den = lam + zk @ Pz
            e = y - th @ zk
            K = Pz / den
            th += K * e
            P -= np.outer(K, Pz)
            P /= lam
            self.e[k] = e
            self.incr[k] = lam * e * e / den
        self.J = lam * self.J + self.incr
        z[2:] = z[:-2].copy()
        z[0], z[1] = y, u

    def min_info(self) -> float:
        return 1.0 / float(np.max(np.diag(self.P[-1])))


def bench_timing(quick: bool) -> tuple[str, dict]:
    rng = np.random.default_rng(0)
    ns = (4, 8, 12, 16)
    number, repeat = (500, 7) if quick else (2000, 15)
    ys = rng.standard_normal(200_000).tolist()
    us = rng.standard_normal(200_000).tolist()
    steps = {}
    for n in ns:
        k_use = min(4, n)
        dds = DDSIdentifier(n_max=n, forgetting=0.99, info_init=1e6)
        bank = RLSBank(n, 0.99, 1e6)
        it = {"i": 0}

        def step_dds(dds=dds, it=it, k_use=k_use) -> None:
            i = it["i"] = (it["i"] + 1) % 200_000
            dds.update(ys[i], us[i])
            dds.losses
            dds.loss_increments
            dds.residual
            dds.min_pivot()
            dds.theta(k_use)

        def step_bank(bank=bank, it=it, k_use=k_use) -> None:
            i = it["i"] = (it["i"] + 1) % 200_000
            bank.update(ys[i], us[i])
            bank.J
            bank.incr
            bank.e[-1]
            bank.min_info()
            bank.th[k_use - 1]

        def step_update_only(dds=dds, it=it) -> None:
            i = it["i"] = (it["i"] + 1) % 200_000
            dds.update(ys[i], us[i])

        for f in (step_dds, step_bank, step_update_only):
            for _ in range(200):
                f()
        steps[n] = (step_dds, step_bank, step_update_only)
    # interleave repeats, estimators and sizes so that all see the same machine load
    times = {n: ([], [], []) for n in ns}
    for _ in range(repeat):
        for n in ns:
            for f, store in zip(steps[n], times[n]):
                store.append(timeit.timeit(f, number=number) / number * 1e6)
    res = {}
    for n in ns:
        t_dds, t_bank, t_upd = times[n]
        res[n] = (
            statistics.median(t_dds),
            statistics.median(t_bank),
            statistics.median(t_upd),
            min(t_dds),
            min(t_bank),
        )
    x = np.log(np.array(ns, dtype=float))
    p_dds = np.polyfit(x, np.log([res[n][0] for n in ns]), 1)[0]
    p_bank = np.polyfit(x, np.log([res[n][1] for n in ns]), 1)[0]
    p_dds_min = np.polyfit(x, np.log([res[n][3] for n in ns]), 1)[0]
    p_bank_min = np.polyfit(x, np.log([res[n][4] for n in ns]), 1)[0]
    lines = [
        "## 1. Per-sample cost (µs, median of %d timeit repeats of %d samples)" % (repeat, number),
        "",
        "Pipeline = `update` + all losses + loss increments + `residual` + smallest pivot + "
        "`theta(k)` of the order in use (k = min(4, n_max)). RLS bank = one numpy RLS per order "
        "delivering the same quantities. Both run interleaved in the same process.",
        "",
        "| n_max | DDS pipeline | DDS update only | RLS bank | bank / DDS | best repeat: DDS / bank |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for n in ns:
        d, b, u, dmin, bmin = res[n]
        lines.append(f"| {n} | {d:.1f} | {u:.1f} | {b:.1f} | {b / d:.1f} | {dmin:.1f} / {bmin:.1f} |")
    lines += [
        "",
        f"Fitted growth exponent p (time ∝ n_max^p, n_max = 4..16) on the medians: DDS pipeline "
        f"{p_dds:.2f}, RLS bank {p_bank:.2f}; on the best repeats: DDS {p_dds_min:.2f}, "
        f"RLS bank {p_bank_min:.2f}. The DDS cost is dominated by the ~15 numpy/LAPACK call "
        "overheads, not by the O(n^3) flops, up to n_max = 16.",
        "",
    ]
    return "\n".join(lines), {"res": res, "p_dds": p_dds, "p_bank": p_bank}


# --------------------------------------------------------------- 2. positive definiteness
def bench_long_run(quick: bool) -> str:
    n_upd = 100_000 if quick else 1_000_000
    rows = []
    for lam in (0.99, 1.0):
        for kind in ("zero", "constant"):
            if lam == 1.0 and kind == "zero":
                continue  # without forgetting nothing decays: trivially the prior
            ident = DDSIdentifier(n_max=8, forgetting=lam, info_init=1e6)
            rng = np.random.default_rng(1)
            for _ in range(500):
                ident.update(rng.standard_normal(), rng.standard_normal())
            min_piv = math.inf
            all_pd = True
            t0 = time.perf_counter()
            yv, uv = (0.0, 0.0) if kind == "zero" else (0.5, 1.0)
            for i in range(n_upd):
                ident.update(yv, uv)
                if i % 1000 == 999:
                    all_pd &= ident.positive_definite
                    min_piv = min(min_piv, ident.min_pivot())
            dt = time.perf_counter() - t0
            all_pd &= ident.positive_definite
            min_piv = min(min_piv, ident.min_pivot())
            eig = float(np.linalg.eigvalsh(ident.information).min())
            rows.append(
                f"| {lam} | {kind} (y, u) = {(yv, uv)} | {n_upd:.0e} | {all_pd} | {min_piv:.3e} | "
                f"{eig:.3e} | {dt / n_upd * 1e6:.1f} |"
            )
    # what pure forgetting does: S = lambda^t S(0) with phi = 0
    lam = 0.99
    t_under = math.log(np.finfo(float).tiny) / math.log(lam)
    lines = [
        "## 2. Positive definiteness without excitation (n_max = 8, info_init = 1e6)",
        "",
        "Remedy: stabilised forgetting `S = λS + (1-λ)S0 + φφᵀ` (S ≥ S0 = I/info_init for ever; "
        "exact ridge term in the batch equality). 500 informative samples first, then "
        f"{n_upd:.0e} updates without excitation; pivot and PD checked every 1000 updates.",
        "",
        "| λ | data | updates | PD throughout | min pivot | min eig(S) at end | µs/update |",
        "| --- | --- | ---: | --- | ---: | ---: | ---: |",
        *rows,
        "",
        f"Prior floor 1/info_init = 1.000e-06. With pure forgetting (`S = λS + φφᵀ`, φ = 0) the "
        f"information is λ^t S: at λ = 0.99 it falls below the smallest normal double after "
        f"{t_under:.0f} samples ({t_under * 0.0025:.0f} s at 400 Hz) and S is then singular.",
        "",
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------ 3. order recovery
# the ARX test systems and their simulator, shared with the order tests
from sac_fmu.testing.arx import B_OF, simulate_switching_arx  # noqa: E402,F401
from sac_fmu.testing.arx import arx_poly as _poly  # noqa: E402,F401


def run_orders(y, u, N=120, n_max=8):
    ident = DDSIdentifier(n_max=n_max, forgetting=0.99, info_init=1e6)
    sel = OrderSelector(n_max=n_max, n_init=2, order_window=N)
    acc = np.empty(len(y), dtype=int)
    for t in range(len(y)):
        ident.update(y[t], u[t])
        acc[t] = sel.update(ident.loss_increments)
    return acc


def bench_orders(quick: bool) -> str:
    N = 120
    seeds = range(3) if quick else range(10)
    lines = [
        "## 3. Order recovery on simulated ARX data",
        "",
        "Parameters: n_max 8, n_init 2, forgetting 0.99, order_window N = 120, confidence 0.99, "
        "persistence 3; white input (σ = 1), equation noise σ = 0.1, pole pairs at radius 0.9.",
        f"Seeds: {len(seeds)} per case. Detection delay: first sample (after the start, or "
        "after the switch) with accepted order ≥ the true order; settling delay: first sample "
        "after which the accepted order stays equal to the true one for N samples; wrong-order "
        "rate: fraction of samples with a wrong accepted order from 2N after the start (or 4N "
        "after the switch) to the end.",
        "",
        "| case | samples | detection delay median [min, max] | settling delay median [min, max] | wrong-order rate mean (max) |",
        "| --- | ---: | --- | --- | --- |",
    ]

    def settle(acc, true, start):
        ok = acc[start:] == true
        run = 0
        for i, v in enumerate(ok):
            run = run + 1 if v else 0
            if run >= N:
                return i - N + 1
        return math.nan

    def fmt(v):
        v = np.asarray(v, dtype=float)
        if np.all(np.isnan(v)):
            return "never"
        return f"{np.nanmedian(v):.0f} [{np.nanmin(v):.0f}, {np.nanmax(v):.0f}]" + (
            f" ({int(np.isnan(v).sum())} never)" if np.isnan(v).any() else ""
        )

    T = 2500
    for true in (2, 4, 6):
        det, sett, wr = [], [], []
        for s in seeds:
            y, u = simulate_switching_arx([(_poly(true), B_OF[true])], [], T, seed=100 + s)
            acc = run_orders(y, u, N)
            hit = np.flatnonzero(acc >= true)
            det.append(hit[0] if hit.size else math.nan)
            sett.append(settle(acc, true, 0))
            wr.append(np.mean(acc[2 * N :] != true))
        lines.append(
            f"| ARX({true},{true - 1}) | {T} | {fmt(det)} | {fmt(sett)} | {np.mean(wr):.3f} ({np.max(wr):.3f}) |"
        )
    T, sw = 3500, 1500
    det, sett, wr, wr_before = [], [], [], []
    for s in seeds:
        y, u = simulate_switching_arx([(_poly(2), B_OF[2]), (_poly(4), B_OF[4])], [sw], T, seed=200 + s)
        acc = run_orders(y, u, N)
        hit = np.flatnonzero(acc[sw:] >= 4)
        det.append(hit[0] if hit.size else math.nan)
        sett.append(settle(acc, 4, sw))
        wr.append(np.mean(acc[sw + 4 * N :] != 4))
        wr_before.append(np.mean(acc[2 * N : sw] != 2))
    lines.append(
        f"| switch 2 → 4 at {sw} | {T} | {fmt(det)} | {fmt(sett)} | {np.mean(wr):.3f} ({np.max(wr):.3f}); "
        f"before the switch {np.mean(wr_before):.3f} |"
    )
    lines.append("")
    return "\n".join(lines)


# --------------------------------------------------------------------- 4. noise mean
def bench_mean() -> str:
    rng = np.random.default_rng(2)
    T = 8000
    lines = [
        "## 4. Noise-mean supervision on a drifting bias",
        "",
        "y = bias + white noise (σ = 0.01 V), 8000 samples (20 s at 400 Hz); RMS error of the "
        "mean estimate over the second half.",
        "",
        "| bias | eq. (11) cumulative | EW a = 0.995 | EW a = 0.999 |",
        "| --- | ---: | ---: | ---: |",
    ]
    cases = {
        "constant 10 mV": np.full(T, 0.01),
        "ramp 0 → 0.5 V": np.linspace(0.0, 0.5, T),
        "step 0 → 0.1 V at 10 s": np.where(np.arange(T) < T // 2, 0.0, 0.1),
    }
    for name, bias in cases.items():
        y = bias + 0.01 * rng.standard_normal(T)
        errs = []
        for est in (CumulativeMean(), ExponentialMean(0.995), ExponentialMean(0.999)):
            e = np.array([est.update(v) for v in y]) - bias
            errs.append(np.sqrt(np.mean(e[T // 2 :] ** 2)))
        lines.append(f"| {name} | {errs[0]:.4f} | {errs[1]:.4f} | {errs[2]:.4f} |")
    lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------------ 5. plant
def bench_plant() -> str:
    try:
        from plant_models import PlantParameters, simulate
    except ImportError as exc:  # pragma: no cover
        return f"## 5. On-plant order check\n\nplant_models not importable: {exc}\n"
    T = 3000
    rng = np.random.default_rng(0)
    inputs = {
        "+X move 1 V + PRBS 0.2 V": 1.0 + 0.2 * np.sign(rng.standard_normal(T // 4)).repeat(4),
        "steps 1 V / rest, 1 s each": np.tile(np.r_[np.ones(400), np.zeros(400)], T // 800 + 1)[:T],
    }
    lines = [
        "## 5. On-plant order check (plant_models.CMMPlant, seed 1, sensor_bias 0)",
        "",
        "Accepted order after 1000 samples (2.5 s): mean and histogram over orders 1..8.",
        "",
        "| input | noise_std [V] | arm_extension | mean order | histogram 1..8 |",
        "| --- | ---: | ---: | ---: | --- |",
    ]
    for name, u in inputs.items():
        for ns in (0.002, 0.01):
            for e in (0.0, 0.5, 1.0):
                p = PlantParameters(arm_extension=e, seed=1, sensor_bias=0.0, noise_std=ns)
                y = simulate(p, u, 0.0025)["y"]
                acc = run_orders(y, u)[1000:]
                hist = np.bincount(acc, minlength=9)[1:]
                lines.append(f"| {name} | {ns} | {e} | {acc.mean():.2f} | {' '.join(map(str, hist))} |")
    lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, 1e5 instead of 1e6 updates")
    args = ap.parse_args()
    import os

    head = [
        "# DDS identifier benchmark",
        "",
        f"numpy {np.__version__}, OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}, "
        f"python {sys.version.split()[0]}; {'quick run' if args.quick else 'full run'}.",
        "",
    ]
    load0 = os.getloadavg()
    t_md, _ = bench_timing(args.quick)
    load1 = os.getloadavg()
    t_md += (
        f"Load average (1 min) of this 2-core machine before / after the timing: "
        f"{load0[0]:.2f} / {load1[0]:.2f} (other jobs share the cores; medians rise with load).\n"
    )
    sections = [t_md, bench_long_run(args.quick), bench_orders(args.quick), bench_mean(), bench_plant()]
    text = "\n".join(head + sections)
    out = ROOT / "results" / "bench_identifier.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
