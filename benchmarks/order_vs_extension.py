"""Accepted model order against the arm extension (issue 3, last item).

Run: ``python benchmarks/order_vs_extension.py [--seeds 1 2 3 4]
[--no-controller] [--no-counterfactuals] [--filters 2:butterworth 4:butterworth ...]
[--only-filters]``.  Prints Markdown tables.

Input: the motion program's moves as the controller sees them, ``u`` = 1 V for
1 s, 0 for 1 s, 6 cycles (``tests/test_order.MOVES``), on ``CMMPlant`` with
its default noise (2 mV white, added per sample after the filter) and no
sensor bias, at arm extensions 0 (retracted), 0.5 and 1 (extended).

1. On-line order, paper settings (``DDSIdentifier`` lambda 0.99 on ``u``,
   ``OrderSelector`` N 120, confidence 0.99, N_f 3, n_init 2), n_max 8 and
   16, after the first move: the mean accepted order over all samples (the
   former test's metric), in the transients (0-0.4 s after each step), over
   0.3-0.4 s after each step (the order window then holds the transient
   only), in the quiet segments (0.4-1 s after a step), the F-test indication
   in the transients, and the batch least-squares F-test (same search from
   order 1, same confidence) on each 120-sample window after a step;
   1b: the mean accepted order in 0.1 s bins after a step.
2. The controller's own pipeline: ``SupervisoryAdaptiveController`` with the
   ``paper`` preset (increment model on ``du``, estimation window 300
   samples, identifiability check), ``enable_control = False`` (open loop,
   ``u = u_s``), n_max 8 and 16: accepted order and F-test indication while
   estimating, and in the transients while estimating.
3. The order in the plant (seed-free references of ``tests/test_order.py``):
   visible poles of the step ring-down, balanced-truncation order within the
   noise, and the smallest ARX(k, k-1) whose batch one-step prediction of a
   noise-free move (120 samples after the step) is within the noise.
4. Counterfactuals (seed 1, n_max 8; the plant parameters *changed* only to
   locate the cause): integer servo delays, 10x less and 10x more noise.

5. The anti-aliasing filter (plant parameters ``filter_order``,
   ``filter_type``): the gain of each filter at the arm modes and their alias
   frequencies, and the on-line order of table 1 (n_max 8) for each filter.

Table 0 checks that the measurement noise is white at the sample rate.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import plant_models  # noqa: E402
from controller.parameters import ControllerParameters  # noqa: E402
from controller.sac import SupervisoryAdaptiveController  # noqa: E402
from scipy import stats  # noqa: E402
from sac_fmu.testing.arx import N_WINDOW, run_orders  # noqa: E402
from sac_fmu.testing.plant_order import (  # noqa: E402
    H,
    MOVE,
    MOVES,
    TRANSIENT,
    arx_losses,
    balanced_truncation_order,
    detection_level,
    plant_params,
    transient_mask,
    visible_order,
)

EXTENSIONS = (0.0, 0.5, 1.0)


def online_orders(y: np.ndarray, n_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Accepted order and F-test indication per sample (paper settings)."""
    from controller.identification import DDSIdentifier
    from controller.order import OrderSelector

    ident = DDSIdentifier(n_max=n_max, forgetting=0.99, info_init=1e6)
    sel = OrderSelector(n_max=n_max, order_window=N_WINDOW, n_init=2)
    acc = np.empty(len(y), dtype=int)
    test = np.empty(len(y), dtype=int)
    for t in range(len(y)):
        ident.update(y[t], MOVES[t])
        acc[t] = sel.update(ident.loss_increments)
        test[t] = sel.order_test
    return acc, test


def batch_f_order(rss: np.ndarray, m: int, confidence: float = 0.99) -> int:
    """The on-line search (k -> k+1 or k+2 while significant) on batch RSS, from order 1."""
    k, n = 1, len(rss)
    while True:
        for j in (k + 1, k + 2):
            if j <= n:
                F = ((rss[k - 1] - rss[j - 1]) / (2 * (j - k))) / (rss[j - 1] / (m - 2 * j))
                if F > stats.f.ppf(confidence, 2 * (j - k), m - 2 * j):
                    k = j
                    break
        else:
            return k


def table_online(seeds: list[int]) -> str:
    T = len(MOVES)
    t = np.arange(T)
    after = t >= 2 * MOVE
    tr = transient_mask(T)
    late = after & (t % MOVE >= N_WINDOW) & (t % MOVE < TRANSIENT)
    quiet = after & (t % MOVE >= TRANSIENT)
    steps = np.arange(2 * MOVE, T, MOVE)
    lines = [
        "## 1. On-line order (paper settings), u = 1 V / 0 V moves of 1 s, noise 2 mV",
        "",
        "Means after the first move. tr = 0-0.4 s after each step, 0.3-0.4 s = the order "
        "window holds the transient only, quiet = 0.4-1 s after a step; batch F = the same "
        "F-test search on batch least squares over each 120-sample window after a step "
        "(mean of the 10 windows).",
        "",
        "| n_max | seed | extension | all (old metric) | tr | 0.3-0.4 s | quiet | F-test indication, tr | batch F, 120 after step |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for n_max in (8, 16):
        for seed in seeds:
            for e in EXTENSIONS:
                y = plant_models.simulate(plant_params(e, seed), MOVES, H)["y"]
                acc, test = online_orders(y, n_max)
                bf = [batch_f_order(arx_losses(y, MOVES, s + np.arange(N_WINDOW), n_max), N_WINDOW)
                      for s in steps]
                lines.append(
                    f"| {n_max} | {seed} | {e} | {acc[after].mean():.2f} | {acc[tr].mean():.2f} | "
                    f"{acc[late].mean():.2f} | {acc[quiet].mean():.2f} | {test[tr].mean():.2f} | "
                    f"{np.mean(bf):.1f} |"
                )
    return "\n".join(lines + [""])


def table_profile(seeds: list[int]) -> str:
    """Mean accepted order (over the seeds) in 0.1 s bins after each step, after the first move."""
    T = len(MOVES)
    t = np.arange(T)
    phase, after = t % MOVE, t >= 2 * MOVE
    bins = range(0, MOVE, 40)
    lines = [
        "## 1b. Accepted order against the time after a step (mean over the seeds, paper settings)",
        "",
        "| n_max | extension | " + " | ".join(f"{b * H:.1f}-{(b + 40) * H:.1f} s" for b in bins) + " |",
        "| ---: | ---: | " + " | ".join("---:" for _ in bins) + " |",
    ]
    for n_max in (8, 16):
        for e in EXTENSIONS:
            rows = []
            for seed in seeds:
                y = plant_models.simulate(plant_params(e, seed), MOVES, H)["y"]
                acc, _ = online_orders(y, n_max)
                rows.append([acc[after & (phase >= b) & (phase < b + 40)].mean() for b in bins])
            lines.append(f"| {n_max} | {e} | " + " | ".join(f"{v:.2f}" for v in np.mean(rows, axis=0)) + " |")
    return "\n".join(lines + [""])


def table_controller(seeds: list[int]) -> str:
    T = len(MOVES)
    after = np.arange(T) >= 2 * MOVE
    tr = transient_mask(T)
    direction = (MOVES > 0).astype(int)
    lines = [
        "## 2. Controller pipeline (paper preset, open loop: enable_control = False)",
        "",
        "Increment model (du), estimation window 300 samples after each move event, "
        "identifiability check; means after the first move over the samples where the "
        "controller estimates (est), and over those in the transients (tr & est).",
        "",
        "| n_max | seed | extension | share estimating | order, est | F-test indication, est | order, tr & est | F-test indication, tr & est |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for n_max in (8, 16):
        par = ControllerParameters.preset("paper", enable_control=False, n_max=n_max)
        for seed in seeds:
            for e in EXTENSIONS:
                ctrl = SupervisoryAdaptiveController(par)
                plant = plant_models.CMMPlant(plant_params(e, seed))
                y = plant.outputs().y
                order = np.empty(T, dtype=int)
                test = np.empty(T, dtype=int)
                est = np.empty(T, dtype=bool)
                for k in range(T):
                    out = ctrl.step(y, float(MOVES[k]), int(direction[k]))
                    order[k], test[k], est[k] = out["order"], out["order_test"], out["estimating"]
                    y = plant.step(float(out["u"]), H).y
                w, wt = after & est, tr & est
                lines.append(
                    f"| {n_max} | {seed} | {e} | {w.sum() / after.sum():.2f} | {order[w].mean():.2f} | "
                    f"{test[w].mean():.2f} | {order[wt].mean():.2f} | {test[wt].mean():.2f} |"
                )
    return "\n".join(lines + [""])


def table_plant() -> str:
    lines = [
        "## 3. Order in the plant (noise 2 mV; level = 2 F_0.99(2, 104) = "
        f"{detection_level():.1f} noise variances over a 120-sample window)",
        "",
        "visible poles: modes of the exact sampled plant whose step ring-down is above the level; "
        "balanced truncation: smallest order whose step-response error is below it after both "
        "steps; ARX(k, k-1) one step ahead: smallest k whose batch RSS on the noise-free "
        "120 samples after a step is below it (max of an up- and a down-step).",
        "",
        "| extension | arm modes [Hz] | visible poles | balanced truncation | ARX one step ahead | ARX RSS / sigma^2, k = 1..12 (up-step) |",
        "| ---: | --- | ---: | ---: | ---: | --- |",
    ]
    for e in EXTENSIONS:
        p = plant_params(e)
        y = plant_models.simulate(plant_params(e, noise_std=0.0), MOVES[: 4 * MOVE], H)["y"]
        level = detection_level() * p.noise_std**2
        ks, first = [], None
        for s in (2 * MOVE, 3 * MOVE):
            rss = arx_losses(y, MOVES[: 4 * MOVE], s + np.arange(N_WINDOW), 16)
            ks.append(1 + int(np.argmax(rss < level)))
            first = rss if first is None else first
        freqs = ", ".join(f"{f:.1f}" for f in p.arm_mode_frequencies())
        rel = " ".join(f"{r / p.noise_std**2:.1f}" for r in first[:12])
        lines.append(f"| {e} | {freqs} | {visible_order(p)} | {balanced_truncation_order(p)} | "
                     f"{max(ks)} | {rel} |")
    return "\n".join(lines + [""])


def table_counterfactuals() -> str:
    T = len(MOVES)
    tr = transient_mask(T)
    t = np.arange(T)
    quiet = (t >= 2 * MOVE) & (t % MOVE >= TRANSIENT)
    lines = [
        "## 4. Counterfactuals (seed 1, n_max 8; plant parameters changed to locate the cause)",
        "",
        "| change | retracted tr | extended tr | retracted quiet | extended quiet |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for label, kw in (("none (3 ms delay, 2 mV)", {}), ("delay 2.5 ms (1 sample)", {"servo_delay": 0.0025}),
                      ("delay 5 ms (2 samples)", {"servo_delay": 0.005}), ("delay 0", {"servo_delay": 0.0}),
                      ("noise 0.2 mV", {"noise_std": 0.0002}), ("noise 20 mV", {"noise_std": 0.02})):
        r = {}
        for e in (0.0, 1.0):
            y = plant_models.simulate(plant_params(e, 1, **kw), MOVES, H)["y"]
            r[e] = run_orders(y, MOVES, n_init=2)
        lines.append(f"| {label} | {r[0.0][tr].mean():.2f} | {r[1.0][tr].mean():.2f} | "
                     f"{r[0.0][quiet].mean():.2f} | {r[1.0][quiet].mean():.2f} |")
    return "\n".join(lines + [""])


def table_noise() -> str:
    """Whiteness of the measurement noise: the plant at rest (u = 0, bias 0) gives y = noise."""
    from scipy import signal

    y = plant_models.simulate(plant_params(1.0, 1), np.zeros(20000), H)["y"]
    n = len(y)
    r = np.array([np.corrcoef(y[:-k], y[k:])[0, 1] for k in range(1, 21)])
    q = n * (n + 2) * np.sum(r**2 / (n - np.arange(1, 21)))
    f, P = signal.welch(y, fs=1.0 / H, nperseg=512)
    return "\n".join([
        "## 0. Measurement noise (plant at rest, 20000 samples)",
        "",
        f"std {y.std() * 1e3:.3f} mV; autocorrelation lags 1-5: "
        + " ".join(f"{v:+.4f}" for v in r[:5])
        + f"; Ljung-Box Q(20) = {q:.1f}, p = {stats.chi2.sf(q, 20):.2f}; Welch PSD mean "
        f"0-50 Hz / 150-200 Hz = {P[f < 50].mean() / P[f > 150].mean():.3f} (white: 1; "
        "the noise is added per sample after the 50 Hz filter)",
        "",
    ])


def filter_gain_db(order: int, kind: str, f: float, cutoff: float = 50.0) -> float:
    """Gain [dB] of the plant's anti-aliasing filter at ``f`` [Hz] (its own model)."""
    import math

    p = plant_models.PlantParameters(filter_order=order, filter_type=kind, filter_cutoff=cutoff,
                                     arm_mode_participation=(0.0,) * 4,
                                     drive_mode_participation=0.0)
    sys_ = plant_models.linear_model(p, disturbances=True)
    g = abs(sys_.frequency_response([2 * math.pi * f]).frdata[0, 1, 0])
    return 20 * math.log10(g * plant_models.STANDARD_GRAVITY / p.accelerometer_sensitivity)


def table_filters(seeds: list[int], filters: list[tuple[int, str]]) -> str:
    """Filter gain at the arm modes, and the on-line order (paper settings, n_max 8) per filter."""
    fs = 1.0 / H
    lines = [
        "## 5. Anti-aliasing filter: gain at the arm modes, on-line order (paper settings, n_max 8)",
        "",
        "Gain in dB at each arm mode (alias frequency in the 0-200 Hz band in brackets when "
        "the mode is above the Nyquist frequency 200 Hz).",
        "",
        "| filter | extension | arm modes: gain dB |",
        "| --- | ---: | --- |",
    ]
    for order, kind in filters:
        for e in EXTENSIONS:
            cells = []
            for f in plant_params(e).arm_mode_frequencies():
                alias = abs(f - fs * round(f / fs))
                extra = f" [{alias:.0f} Hz]" if f > fs / 2 else ""
                cells.append(f"{f:.1f} Hz: {filter_gain_db(order, kind, f):.1f}{extra}")
            lines.append(f"| {order} {kind} | {e} | " + ", ".join(cells) + " |")
    T = len(MOVES)
    t = np.arange(T)
    after = t >= 2 * MOVE
    tr = transient_mask(T)
    quiet = after & (t % MOVE >= TRANSIENT)
    lines += [
        "",
        "Mean accepted order after the first move: tr = 0-0.4 s after each step, quiet = "
        "0.4-1 s after a step; per seed, then the range over the seeds.",
        "",
        "| filter | extension | " + " | ".join(f"tr, seed {s}" for s in seeds)
        + " | tr range | all range | quiet range |",
        "| --- | ---: | " + " | ".join("---:" for _ in seeds) + " | --- | --- | --- |",
    ]
    for order, kind in filters:
        for e in EXTENSIONS:
            trs, alls, qs = [], [], []
            for seed in seeds:
                p = plant_params(e, seed, filter_order=order, filter_type=kind)
                y = plant_models.simulate(p, MOVES, H)["y"]
                acc, _ = online_orders(y, 8)
                trs.append(acc[tr].mean())
                alls.append(acc[after].mean())
                qs.append(acc[quiet].mean())
            lines.append(
                f"| {order} {kind} | {e} | " + " | ".join(f"{v:.2f}" for v in trs)
                + f" | {min(trs):.2f}-{max(trs):.2f} | {min(alls):.2f}-{max(alls):.2f} | "
                f"{min(qs):.2f}-{max(qs):.2f} |")
    return "\n".join(lines + [""])


def _filter(text: str) -> tuple[int, str]:
    order, _, kind = text.partition(":")
    return int(order), kind or "butterworth"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--no-controller", action="store_true", help="skip table 2")
    ap.add_argument("--no-counterfactuals", action="store_true", help="skip table 4")
    ap.add_argument("--filters", type=_filter, nargs="+",
                    default=[(2, "butterworth"), (4, "butterworth"), (6, "butterworth"),
                             (4, "bessel")],
                    help="filters of table 5 as ORDER:TYPE (default: 2, 4, 6 Butterworth, 4 Bessel)")
    ap.add_argument("--only-filters", action="store_true", help="table 5 only")
    args = ap.parse_args()
    if args.only_filters:
        t0 = time.perf_counter()
        print(table_filters(args.seeds, args.filters))
        print(f"({time.perf_counter() - t0:.0f} s)")
        return
    t0 = time.perf_counter()
    parts = [f"# Accepted order against the arm extension ({len(MOVES)} samples, {H * 1e3:g} ms)", ""]
    parts.append(table_noise())
    parts.append(table_plant())
    parts.append(table_online(args.seeds))
    parts.append(table_profile(args.seeds))
    if not args.no_controller:
        parts.append(table_controller(args.seeds))
    if not args.no_counterfactuals:
        parts.append(table_counterfactuals())
    parts.append(table_filters(args.seeds, args.filters))
    parts.append(f"({time.perf_counter() - t0:.0f} s)")
    print("\n".join(parts))


if __name__ == "__main__":
    main()
