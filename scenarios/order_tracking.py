"""Scenario ``order-tracking``: the on-line order and the two-step prediction (Figs. 5-7).

Two cases, each co-simulated with the controller FMU (defaults and the
``paper`` preset) over the Table 2 motion program repeated twice:

``extended``
    The arm fully extended (``CMMPlant_extended.fmu``), as the paper's
    Figs. 5-7 at position (0, 0, Z_max).
``z-move``
    ``CMMPlant.fmu`` with its tunable ``arm_extension`` moved during X
    travel: ramped 1 -> 0 over each +X move and 0 -> 1 over each -X move
    (set by the master between communication steps), so the arm modes sweep (in 32 steps per move)
    while the controller tracks them.

Recorded: ``order`` (accepted order in use), ``order_test`` (order the
F-tests indicate), the two two-step-ahead predictions of y made at ``t_k``,
i.e. of ``y(t_{k+2})``: ``y_pred2_arx`` (from the ARX model in use run on the
measured past, the paper's Fig. 6) and ``y_pred2`` (from the Kalman state,
Fig. 7), ``mode``, ``estimating``.  Each prediction is plotted and scored
against the measurement two samples later, ``e(k) = y(k+2) - yhat(k)``, over
the samples where the controller is estimating (NRMSE = rms error / rms of
y); as a reference, the same score of the trivial prediction ``y(k)``.

The paper's Discussion 3 (section 3.3) says the receding window length and
the F-test confidence shape the on-line order.  A grid of the ``paper``
preset over ``order_window`` in :data:`DISCUSSION3_WINDOWS` and
``order_confidence`` in :data:`DISCUSSION3_CONFIDENCES` measures it: mean
order in use, order changes, the order while the arm is extended or
retracted during the moves of the ``z-move`` case, the NRMSE of
``y_pred2_arx``.

Written under ``results/order-tracking/``: ``timeseries_<case>.csv``,
``fig5_order.png`` (order in use and order_test), ``fig6_prediction.png``
(y_pred2_arx and y_pred2 against y, time-aligned), ``discussion3.csv``,
``summary.md``.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from scenarios import cosim
from scenarios.closed_loop import standard_cycles
from scenarios.metrics import EVENT_NAMES, compare_runs

__all__ = ["CASES", "DISCUSSION3_WINDOWS", "DISCUSSION3_CONFIDENCES", "arm_profile",
           "prediction_scores", "order_stats", "run"]

CASES: tuple[str, ...] = ("extended", "z-move")
PARAMETER_SETS: tuple[str, ...] = ("default", "paper")
RECORD: tuple[str, ...] = ("order", "order_test", "y_pred2", "y_pred2_arx", "mode",
                           "estimating", "u_c")
#: Receding window lengths N of the Discussion 3 grid (samples; the paper's 120 in the middle).
DISCUSSION3_WINDOWS: tuple[int, ...] = (60, 120, 240)
#: F-test confidence levels of the Discussion 3 grid (the paper's 0.99 in the middle).
DISCUSSION3_CONFIDENCES: tuple[float, ...] = (0.95, 0.99, 0.999)


def arm_profile(direction: np.ndarray, levels: int = 32) -> np.ndarray:
    """Arm extension of the ``z-move`` case at each sample.

    Ramped 1 -> 0 over every +X move and 0 -> 1 over every -X move, held at
    rest; starts at 1 (fully extended).  The ramp is a staircase of
    ``levels`` equal steps (the plant rebuilds its discrete model at each
    new extension: a new value every sample would cost a matrix exponential
    per sample).

    Parameters
    ----------
    direction : ndarray of int, shape (n,)
        Direction signal of the motion program.
    levels : int
        Number of steps of each ramp (>= 1).

    Returns
    -------
    ndarray, shape (n,)
        ``arm_extension`` in [0, 1].
    """
    if int(levels) < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")
    d = np.asarray(direction, dtype=int)
    e = np.empty(len(d))
    level = 1.0
    k = 0
    while k < len(d):
        j = k
        while j < len(d) and d[j] == d[k]:
            j += 1
        n = j - k
        if d[k] == 0:
            e[k:j] = level
        else:
            target = 0.0 if d[k] > 0 else 1.0
            frac = np.ceil(np.arange(1, n + 1) * levels / n) / levels
            e[k:j] = level + (target - level) * frac
            level = target
        k = j
    return e


def prediction_scores(y: np.ndarray, y_pred2: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Scores of the two-step prediction ``y_pred2(k)`` of ``y(k+2)``.

    Parameters
    ----------
    y, y_pred2 : ndarray, shape (n,)
        Measurement and prediction made at each sample (V).
    mask : ndarray of bool, shape (n,)
        Samples ``k`` scored (``k + 2 < n`` is enforced).

    Returns
    -------
    dict
        ``rms_error`` (V) of ``y(k+2) - y_pred2(k)``, ``rms_trivial`` (V) of
        ``y(k+2) - y(k)``, ``rms_signal`` (V) of ``y(k+2)`` minus its mean,
        ``nrmse`` = rms_error / rms_signal, ``samples``.
    """
    y = np.asarray(y, float)
    p = np.asarray(y_pred2, float)
    m = np.asarray(mask, bool).copy()
    m[len(y) - 2:] = False
    k = np.nonzero(m)[0]
    if len(k) == 0:
        return {"rms_error": float("nan"), "rms_trivial": float("nan"),
                "rms_signal": float("nan"), "nrmse": float("nan"), "samples": 0}
    target = y[k + 2]
    err = target - p[k]
    triv = target - y[k]
    sig = target - target.mean()
    rms = lambda v: float(np.sqrt(np.mean(v * v)))  # noqa: E731
    return {"rms_error": rms(err), "rms_trivial": rms(triv), "rms_signal": rms(sig),
            "nrmse": rms(err) / rms(sig) if rms(sig) > 0 else float("nan"),
            "samples": int(len(k))}


def order_stats(order: np.ndarray, direction: np.ndarray, arm: np.ndarray,
                h: float) -> dict[str, float]:
    """Order-tracking figures of one run.

    Parameters
    ----------
    order : ndarray of int, shape (n,)
        Accepted order in use at each sample.
    direction : ndarray of int, shape (n,)
        Direction of travel (0 at rest).
    arm : ndarray, shape (n,)
        Arm extension at each sample.
    h : float
        Sample period (s).

    Returns
    -------
    dict
        ``mean_order``, ``changes`` (number of changes of the order in use),
        ``changes_per_s``, ``mean_order_extended`` / ``mean_order_retracted``
        (over the moving samples with the arm above / below 0.5; NaN if none).
    """
    o = np.asarray(order, float)
    d = np.asarray(direction) != 0
    a = np.asarray(arm, float)
    ch = int(np.count_nonzero(np.diff(o)))
    ext, ret = d & (a > 0.5), d & (a < 0.5)
    return {"mean_order": float(o.mean()), "changes": ch, "changes_per_s": ch / (len(o) * h),
            "mean_order_extended": float(o[ext].mean()) if ext.any() else float("nan"),
            "mean_order_retracted": float(o[ret].mean()) if ret.any() else float("nan")}


@cosim.run_doc("Run the order-tracking scenario through the FMUs and write its results.",
               short="Short moves and rests, one cycle, 8 arm steps per move (for tests).",
               cycles=("int", "Repetitions of the motion program."))
def run(dist: Path = Path("dist"), out: Path = Path("results/order-tracking"),
        short: bool = False, seed: int = 0, cycles: int = 2, show_progress: bool = True) -> str:
    plt, out, t_start = cosim.start_run(out)
    one, prog, events, cycles = standard_cycles(short, cycles)
    h = prog.sample_period
    # a short run uses fewer arm steps (each new extension costs the plant a model rebuild)
    arm = arm_profile(prog.direction, levels=8 if short else 32)

    def mover(k: int, plant, *_):
        # arm_extension is tunable: set between communication steps
        if k == 0 or arm[k] != arm[k - 1]:
            plant.set({"arm_extension": float(arm[k])})

    runs: dict[str, dict[str, dict]] = {}
    for case in CASES:
        preset = "extended" if case == "extended" else "tunable"
        extra = {} if case == "extended" else {"arm_extension": float(arm[0])}
        on_step = None if case == "extended" else mover
        runs[case] = {"without": cosim.run_uncontrolled(
            dist, preset, prog.u_ref, h, seed, on_step=on_step, **extra)}
        for pset in PARAMETER_SETS:
            runs[case][pset] = cosim.run_controlled(
                dist, preset, prog.u_ref, prog.direction, h, cosim.controller_start_values(pset),
                seed=seed, record=RECORD, on_step=on_step, plant_parameters=extra,
                label=f"order-tracking {case:8s} {pset:7s}" if show_progress else None)

    scores: dict[tuple[str, str], dict[str, float]] = {}
    scores_arx: dict[tuple[str, str], dict[str, float]] = {}
    jimp: dict[tuple[str, str], dict] = {}
    for case, r in runs.items():
        cols = {"t_s": r["without"]["t"], "u_ref_V": prog.u_ref, "direction": prog.direction,
                "arm_extension": arm if case == "z-move" else np.ones(len(arm)),
                "y_without_V": r["without"]["y"]}
        for pset in PARAMETER_SETS:
            c = r[pset]
            for name in ("y", "u"):
                cols[f"{name}_{pset}_V"] = c[name]
            cols[f"y_pred2_{pset}_V"] = c["y_pred2"]
            cols[f"y_pred2_arx_{pset}_V"] = c["y_pred2_arx"]
            for name in ("order", "order_test", "mode", "estimating"):
                cols[f"{name}_{pset}"] = c[name].astype(int)
            scores[(case, pset)] = prediction_scores(c["y"], c["y_pred2"], c["estimating"] > 0.5)
            scores_arx[(case, pset)] = prediction_scores(c["y"], c["y_pred2_arx"],
                                                         c["estimating"] > 0.5)
            jimp[(case, pset)] = compare_runs(r["without"]["y"], c["y"], r["without"]["velocity"],
                                              c["velocity"], events, h)
        cosim.write_csv(out / f"timeseries_{case}.csv", cols)

    t = np.arange(len(prog.u_ref)) * h
    fig, axes = plt.subplots(len(CASES), len(PARAMETER_SETS), figsize=(15, 6), sharex=True,
                             squeeze=False)
    for i, case in enumerate(CASES):
        for j, pset in enumerate(PARAMETER_SETS):
            ax = axes[i, j]
            c = runs[case][pset]
            ax.step(t, c["order_test"], where="post", lw=0.6, color="0.6", label="order_test (F-test)")
            ax.step(t, c["order"], where="post", lw=1.4, color="C0", label="order in use")
            for k, e in enumerate(EVENT_NAMES):
                ax.axvline(events[e] * h, color="0.85", lw=0.8, zorder=0,
                           label="move events" if k == 0 else None)
            ax.set_title(f"Fig. 5: {case}, {pset}")
            ax.set_ylabel("order")
            handles, labels = ax.get_legend_handles_labels()
            if case == "z-move":
                ax2 = ax.twinx()
                ax2.plot(t, arm, color="C2", lw=0.8, label="arm_extension (right axis)")
                ax2.set_ylabel("arm_extension", color="C2")
                h2, l2 = ax2.get_legend_handles_labels()
                handles, labels = handles + h2, labels + l2
            if j == len(PARAMETER_SETS) - 1:
                # beside the right-hand panel of each row (past its right axis), off the data
                ax.legend(handles, labels, fontsize=7, loc="upper left",
                          bbox_to_anchor=(1.09 if case == "z-move" else 1.02, 1.0), frameon=False)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "fig5_order.png", dpi=100)
    plt.close(fig)

    # Figs. 6/7: prediction against measurement after the last start(+X), time-aligned
    k0 = events["start(+X)"]
    sl = slice(k0, min(k0 + 240, len(t) - 2))
    fig, axes = plt.subplots(len(CASES), len(PARAMETER_SETS), figsize=(13, 6), squeeze=False)
    for i, case in enumerate(CASES):
        for j, pset in enumerate(PARAMETER_SETS):
            ax = axes[i, j]
            c = runs[case][pset]
            ax.plot(t[sl], c["y"][sl], color="k", lw=0.9, label="y measured")
            # a prediction made at t_k is the prediction of y(t_k + 2h): plot it there
            s, sa = scores[(case, pset)], scores_arx[(case, pset)]
            ax.plot(t[sl] + 2 * h, c["y_pred2_arx"][sl], color="C0", lw=0.9, ls="--",
                    label=f"y_pred2_arx, ARX (Fig. 6), NRMSE {sa['nrmse']:.2f}")
            ax.plot(t[sl] + 2 * h, c["y_pred2"][sl], color="C3", lw=0.9, ls=":",
                    label=f"y_pred2, Kalman (Fig. 7), NRMSE {s['nrmse']:.2f}")
            ax.legend(fontsize=6)
            ax.set_title(f"Figs. 6/7: {case}, {pset} (at t + 2h)")
            ax.set_ylabel("y (V)")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "fig6_prediction.png", dpi=100)
    plt.close(fig)

    # Discussion 3: the paper preset over window length x confidence
    d3_rows: list[list] = []
    d3_cols: dict[str, list] = {k: [] for k in (
        "case", "order_window", "order_confidence", "mean_order", "changes", "changes_per_s",
        "mean_order_extended", "mean_order_retracted", "nrmse_arx", "J_improvement_mean")}
    for case in (CASES[:1] if short else CASES):
        preset = "extended" if case == "extended" else "tunable"
        extra = {} if case == "extended" else {"arm_extension": float(arm[0])}
        on_step = None if case == "extended" else mover
        arm_case = arm if case == "z-move" else np.ones(len(arm))
        for n_win in DISCUSSION3_WINDOWS:
            for conf in DISCUSSION3_CONFIDENCES:
                c = cosim.run_controlled(
                    dist, preset, prog.u_ref, prog.direction, h,
                    cosim.controller_start_values("paper", order_window=n_win,
                                                  order_confidence=conf),
                    seed=seed, record=RECORD, on_step=on_step, plant_parameters=extra,
                    label=f"discussion-3 {case:8s} N {n_win:3d} conf {conf}"
                    if show_progress else None)
                st = order_stats(c["order"], prog.direction, arm_case, h)
                sa = prediction_scores(c["y"], c["y_pred2_arx"], c["estimating"] > 0.5)
                m = compare_runs(runs[case]["without"]["y"], c["y"],
                                 runs[case]["without"]["velocity"], c["velocity"], events, h)
                jm = float(np.mean([m[e]["J_improvement"] for e in EVENT_NAMES]))
                vals = [case, n_win, conf, st["mean_order"], st["changes"], st["changes_per_s"],
                        st["mean_order_extended"], st["mean_order_retracted"], sa["nrmse"], jm]
                for k, v in zip(d3_cols, vals):
                    d3_cols[k].append(v)
                d3_rows.append([case, n_win, conf, f"{st['mean_order']:.2f}", st["changes"],
                                f"{st['changes_per_s']:.2f}", f"{st['mean_order_extended']:.2f}",
                                f"{st['mean_order_retracted']:.2f}", f"{sa['nrmse']:.3f}",
                                f"{100 * jm:.1f}%"])
    cosim.write_csv(out / "discussion3.csv", d3_cols)

    elapsed = time.perf_counter() - t_start
    lines = ["# Order tracking and two-step prediction (paper Figs. 5-7; FMUs, fmpy)", "",
             f"Motion program: {one.describe()}; {cycles} cycles; plant seed {seed}. "
             "Case `extended`: `CMMPlant_extended.fmu`. Case `z-move`: `CMMPlant.fmu` with "
             "`arm_extension` ramped 1 -> 0 over each +X move and 0 -> 1 over each -X move.", "",
             "## Model order", ""]
    orows = []
    for case in CASES:
        for pset in PARAMETER_SETS:
            c = runs[case][pset]
            o = c["order"].astype(int)
            ot = c["order_test"].astype(int)
            vals, counts = np.unique(ot, return_counts=True)
            orows.append([case, pset, f"{o.min()}-{o.max()}", int(np.count_nonzero(np.diff(o))),
                          ", ".join(f"{v}: {100 * n / len(ot):.0f}%" for v, n in zip(vals, counts)),
                          f"{100 * np.mean(c['estimating'] > 0.5):.0f}%"])
    lines += cosim.md_table(["case", "parameters", "order in use", "order changes",
                             "order_test (share of samples)", "estimating"], orows)
    lines += ["", "## Two-step predictions of y(k+2), scored while estimating", "",
              "`y_pred2` from the Kalman state (Fig. 7), `y_pred2_arx` from the ARX model in use "
              "on the measured past (Fig. 6).", ""]
    prow = []
    for (case, pset), s in scores.items():
        sa = scores_arx[(case, pset)]
        prow.append([case, pset, s["samples"], f"{s['rms_signal']:.4g}", f"{s['rms_error']:.4g}",
                     f"{s['nrmse']:.3f}", f"{sa['rms_error']:.4g}", f"{sa['nrmse']:.3f}",
                     f"{s['rms_trivial']:.4g}"])
    lines += cosim.md_table(["case", "parameters", "samples", "rms of y (V)",
                             "y_pred2 rms error (V)", "y_pred2 NRMSE",
                             "y_pred2_arx rms error (V)", "y_pred2_arx NRMSE",
                             "rms error of y(k) as prediction (V)"], prow)
    lines += ["", "## J improvement per event (last cycle)", ""]
    jrow = []
    for (case, pset), m in jimp.items():
        v = [m[e]["J_improvement"] for e in EVENT_NAMES]
        jrow.append([case, pset] + [f"{100 * x:.1f}%" for x in v] + [f"{100 * np.mean(v):.1f}%"])
    lines += cosim.md_table(["case", "parameters"] + list(EVENT_NAMES) + ["mean"], jrow)
    lines += ["", "## Discussion 3: order tracking against window length and confidence", "",
              "The `paper` preset with `order_window` N and `order_confidence` varied, "
              + ("case `extended` only (short run). " if short else "cases `extended` and "
                 "`z-move`. ")
              + "Mean order in use, order changes, the mean order while moving with the arm "
              "extended (> 0.5) / retracted (< 0.5), NRMSE of y_pred2_arx while estimating, "
              "mean J improvement.", ""]
    lines += cosim.md_table(["case", "N", "confidence", "mean order", "order changes",
                             "changes per s", "order moving, arm > 0.5", "order moving, arm < 0.5",
                             "y_pred2_arx NRMSE", "mean J improvement"], d3_rows)
    lines += ["", f"Run time: {elapsed:.1f} s."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
