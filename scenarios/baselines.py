"""Scenario ``baselines``: the adaptive controller against simpler controllers.

The Table 2 experiment (:mod:`scenarios.table2`: same motion program, two
cycles, the last one measured, same plant seed) at the three arm presets,
for each controller:

``no control``
    The plant driven by ``u = u_ref`` (the reference of every improvement).
``paper``
    The controller FMU with the paper's section 3.3 values (preset ``paper``).
``RLS + minimum variance``
    The earlier approach: the controller FMU as fixed-order RLS (order
    ``n_init = n_max`` of the defaults, order changes switched off by
    ``order_persistence`` = ``order_persistence_down`` = 100000) with
    minimum-variance control (``horizon`` 1, ``control_horizon`` 1,
    ``control_weight`` 0, absolute weight), always estimating
    (``estimation_window`` 0), no reference shaping (``shaping_samples`` 1,
    ``smoothing`` 1), no change detection, transient mode or direction
    memory: the law alone on the identified model.
``fixed LQG (mid)``
    :class:`scenarios.lqg.FixedLQG` designed for the mid preset (exact model
    of that preset, tuned by :func:`scenarios.lqg.tune_design` for the best
    J at mid with a motion delay of at most 100 ms), run in the master.
``fixed LQG (mid, slow observer)``
    The same LQ weight with the smallest Kalman input-disturbance level of
    the grid (a slower observer that trusts the design model more): a few
    tenths of a percent worse at mid, but the more robust of the two to a
    changed arm; both are shown, since the mid preset alone cannot choose
    between them.
``fixed LQG (mid, defaults' delay)``
    The slow-observer LQG tuned again with the motion delay bounded by the
    largest motion delay of the defaults at mid (measured in this run), so
    that both spend the same share of the motion budget: the like-for-like
    comparison.
``linear ramp (100 ms)``
    No controller: the plant FMU driven by the reference with every step
    turned into a linear ramp of ``RAMP_SAMPLES`` = 40 samples (100 ms, the
    whole motion budget; :func:`linear_ramp`).  The feedback has to do at
    least as well as this plain feed-forward.
``reference shaping only``
    The controller FMU with the defaults and ``enable_control`` off: the
    defaults' reference rule (ramp shaping + eq. 15) without feedback, to
    show what the adaptive feedback adds.
``defaults``
    The controller FMU with the project defaults.

Written under ``results/baselines/``: ``baselines.csv`` (one row per
controller, preset and event with every metric of
:func:`scenarios.metrics.compare_runs`), ``lqg_tuning.csv`` (the LQG design
grid), ``baselines.png`` (mean J improvement per controller and preset) and
``summary.md``.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from controller.parameters import PRESETS
from scenarios import cosim
from scenarios.closed_loop import standard_cycles
import dataclasses

from scenarios.lqg import TUNE_INPUT_NOISE, FixedLQG, tune_design
from scenarios.metrics import EVENT_NAMES, compare_runs
from scenarios.paper_fidelity import diagnostics, paper_record, reason_lines
from scenarios.table2 import metric_rows, write_metric_csv

__all__ = ["CONTROLLERS", "mv_start_values", "run", "RAMP_SAMPLES", "linear_ramp"]

#: Length (samples) of the best linear ramp of ``u_ref`` within the 100 ms
#: motion budget (the ``linear ramp`` baseline, no feedback): a 100 ms ramp
#: (``benchmarks/feedback_family.py --ramp L`` sweeps it on the plant family).
RAMP_SAMPLES: int = 40


def linear_ramp(u_ref: np.ndarray, samples: int = RAMP_SAMPLES) -> np.ndarray:
    """The reference with every step turned into a linear ramp over ``samples`` samples.

    A causal moving average of ``samples`` samples (the velocity command
    changes at a constant rate: the least rigid-body acceleration energy for
    a given rise time); applied as the plant command with no feedback.

    Parameters
    ----------
    u_ref : ndarray, shape (N,)
        Reference command (V).
    samples : int
        Ramp length (>= 1; 1 = the reference itself).

    Returns
    -------
    ndarray, shape (N,)
        Ramped command (V).
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    u = np.asarray(u_ref, dtype=float)
    c = np.concatenate(([0.0], np.cumsum(u)))
    k = np.arange(1, len(u) + 1)
    lo = np.maximum(k - samples, 0)
    # (moving average) u_r(k) = (1/L) sum_{j=k-L+1}^{k} u_ref(j), u_ref = 0 before the start
    return (c[k] - c[lo]) / samples

#: Controllers compared, in table order.
CONTROLLERS: tuple[str, ...] = ("paper", "RLS + minimum variance", "fixed LQG (mid)",
                                "fixed LQG (mid, slow observer)",
                                "fixed LQG (mid, defaults' delay)", "linear ramp (100 ms)",
                                "reference shaping only", "defaults")
#: The fixed LQG rows.
LQG_ROWS: tuple[str, ...] = ("fixed LQG (mid)", "fixed LQG (mid, slow observer)",
                             "fixed LQG (mid, defaults' delay)")
#: LQ weights tried for the LQG matched to the defaults' motion delay.
MATCHED_WEIGHTS: tuple[float, ...] = (0.05, 0.06, 0.07, 0.08, 0.1, 0.12, 0.15, 0.2, 0.3, 0.5,
                                      1.0, 2.0, 5.0)


def mv_start_values() -> dict[str, object]:
    """Controller FMU parameters of the fixed-order RLS + minimum-variance baseline."""
    from controller import ControllerParameters

    k = ControllerParameters.preset("default").n_max
    return cosim.controller_start_values(
        "default", n_init=k, order_persistence=100000, order_persistence_down=100000,
        horizon=1, control_horizon=1, control_weight=0.0, relative_weight=False,
        smoothing=1.0, shaping_samples=1, estimation_window=0, supervise_transient=False,
        supervise_change=False, direction_memory=False)


def _pct(v: float) -> str:
    if not np.isfinite(v):
        return "n/a"
    if v < -9.99:
        return f"{100 * v:.3g}%"
    return f"{100 * v:.1f}%"


@cosim.run_doc("Run the baselines scenario through the FMUs and write its results.",
               short="Short moves and rests, one cycle and a two-point LQG tuning grid (for "
                     "tests).")
def run(dist: Path = Path("dist"), out: Path = Path("results/baselines"), short: bool = False,
        seed: int = 0, cycles: int = 2, show_progress: bool = True) -> str:
    plt, out, t_start = cosim.start_run(out)
    one, prog, events, cycles = standard_cycles(short, cycles)
    h = prog.sample_period

    grid = ({"input_noise": (1e-2,), "control_weight": (0.05, 0.5)} if short else {})
    design, trials = tune_design(one, arm_preset="mid", seed=seed, **grid)
    slow = dataclasses.replace(design, input_noise=min(TUNE_INPUT_NOISE))
    lqg = {"fixed LQG (mid)": design, "fixed LQG (mid, slow observer)": slow}
    cosim.write_csv(out / "lqg_tuning.csv", {k: [t[k] for t in trials] for k in trials[0]})

    fmu_values = {"paper": cosim.controller_start_values("paper"),
                  "RLS + minimum variance": mv_start_values(),
                  "reference shaping only": cosim.controller_start_values(
                      "default", enable_control=False),
                  "defaults": cosim.controller_start_values("default")}
    metrics: dict[str, dict[str, dict]] = {c: {} for c in CONTROLLERS}
    j_without: dict[str, dict[str, float]] = {}
    saturated: dict[str, dict[str, float]] = {c: {} for c in CONTROLLERS}
    rows = []
    label = "warm" if cycles > 1 else "cold"
    cache: dict[tuple[str, str], dict] = {}

    def controlled(preset: str, ctrl: str) -> dict:
        if ctrl == "linear ramp (100 ms)" and (preset, ctrl) not in cache:
            # no feedback: the plant FMU driven by the reference ramped over 100 ms
            cache[(preset, ctrl)] = dict(cosim.run_uncontrolled(
                dist, preset, linear_ramp(prog.u_ref, RAMP_SAMPLES), h, seed))
        if (preset, ctrl) not in cache:
            spec = FixedLQG(lqg[ctrl]) if ctrl in lqg else fmu_values[ctrl]
            cache[(preset, ctrl)] = cosim.run_controlled(
                dist, preset, prog.u_ref, prog.direction, h, spec, seed=seed,
                record=paper_record(PRESETS["paper"].n_max) if ctrl == "paper" else ("u_c",),
                label=f"baselines {preset:9s} {ctrl[:24]:24s}" if show_progress else None)
        return cache[(preset, ctrl)]

    # the LQG with the defaults' motion delay at the design preset
    w_mid = cosim.run_uncontrolled(dist, "mid", prog.u_ref, h, seed)
    r_mid = controlled("mid", "defaults")
    m_mid = compare_runs(w_mid["y"], r_mid["y"], w_mid["velocity"], r_mid["velocity"], events, h)
    delay_mid = float(np.nanmax([m_mid[e]["motion_delay"] for e in EVENT_NAMES]))
    matched, _ = tune_design(one, arm_preset="mid", seed=seed,
                             max_motion_delay=delay_mid + 1e-9,
                             input_noise=(slow.input_noise,), control_weight=MATCHED_WEIGHTS)
    lqg["fixed LQG (mid, defaults' delay)"] = matched
    for preset in cosim.PLANT_FMUS:
        w = cosim.run_uncontrolled(dist, preset, prog.u_ref, h, seed)
        for ctrl in CONTROLLERS:
            r = controlled(preset, ctrl)
            m = compare_runs(w["y"], r["y"], w["velocity"], r["velocity"], events, h)
            metrics[ctrl][preset] = m
            saturated[ctrl][preset] = float(np.mean(np.abs(r["u"]) >= 10.0 - 1e-12))
            rows += metric_rows(ctrl, preset, label, events, m)
        j_without[preset] = {e: metrics["defaults"][preset][e]["J_without"] for e in EVENT_NAMES}
    write_metric_csv(out / "baselines.csv", rows, first="controller")

    def mean_j(ctrl: str, preset: str) -> float:
        return float(np.mean([metrics[ctrl][preset][e]["J_improvement"] for e in EVENT_NAMES]))

    # figure: mean J improvement per controller and preset (clipped at -100 %)
    fig, ax = plt.subplots(figsize=(12, 4))
    presets = list(cosim.PLANT_FMUS)
    width = 0.8 / len(CONTROLLERS)
    for i, ctrl in enumerate(CONTROLLERS):
        vals = [max(-1.0, mean_j(ctrl, p)) for p in presets]
        ax.bar(np.arange(len(presets)) + (i - (len(CONTROLLERS) - 1) / 2) * width,
               [100 * v for v in vals], width, label=ctrl)
    ax.axhline(80, color="0.5", lw=0.8, ls="--", label="target: 80% mean J improvement")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xticks(np.arange(len(presets)), presets)
    ax.set_ylabel("mean J improvement (%), clipped at -100")
    ax.set_ylim(-105, 100)
    # beside the axes: the bars fill the panel from -100 to 100 %
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    fig.tight_layout()
    fig.savefig(out / "baselines.png", dpi=100)
    plt.close(fig)

    elapsed = time.perf_counter() - t_start
    lines = ["# Baselines: adaptive control against fixed and simpler controllers (FMUs, fmpy)",
             "", f"Motion program: {one.describe()}; {cycles} cycles, the last one measured; "
             f"plant seed {seed}. J improvement = 1 - J_with / J_without per event "
             "(J of eq. 16 over the 256 samples from the event).", "",
             "## J improvement per event and mean", ""]
    hdr = ["controller", "preset"] + list(EVENT_NAMES) + ["mean", "max motion delay (ms)",
                                                         "time saturated"]
    trows = []
    for preset in presets:
        trows.append(["no control", preset] + [f"J = {j_without[preset][e]:.4f}"
                                               for e in EVENT_NAMES] + ["0%", "0", "0%"])
    for ctrl in CONTROLLERS:
        for preset in presets:
            m = metrics[ctrl][preset]
            vals = [m[e]["J_improvement"] for e in EVENT_NAMES]
            delay = float(np.nanmax([m[e]["motion_delay"] for e in EVENT_NAMES]))
            trows.append([ctrl, preset] + [_pct(v) for v in vals]
                         + [_pct(float(np.mean(vals))), f"{1e3 * delay:.1f}",
                            f"{100 * saturated[ctrl][preset]:.1f}%"])
    lines += cosim.md_table(hdr, trows) + [""]
    lines += ["## Mean J improvement (controller x preset)", ""]
    lines += cosim.md_table(["controller"] + presets,
                            [[c] + [_pct(mean_j(c, p)) for p in presets] for c in CONTROLLERS])
    lines += ["", "## What the baselines show", ""]
    other = [p for p in presets if p != design.arm_preset]
    for row in LQG_ROWS:
        for p in presets:
            a, b = mean_j("defaults", p), mean_j(row, p)
            where = "design preset" if p == design.arm_preset else "not its design preset"
            lines.append(f"- {'adaptive AHEAD of' if a > b else 'adaptive BEHIND'} {row} at "
                         f"{p} ({where}): defaults {_pct(a)} vs LQG {_pct(b)}")
    for row in LQG_ROWS:
        ok_lqg = all(mean_j("defaults", p) > mean_j(row, p) for p in other)
        lines.append(f"- Must show (adaptive ahead of the fixed LQG at the presets it was not "
                     f"designed for: {', '.join(other)}), against {row}: "
                     f"{'MET' if ok_lqg else 'NOT MET'}")
    ok_mv = all(mean_j("defaults", p) > mean_j("RLS + minimum variance", p) for p in presets)
    lines.append("- Must show (adaptive ahead of RLS + minimum variance at every preset): "
                 f"{'MET' if ok_mv else 'NOT MET'} ("
                 + ", ".join(f"{p}: {_pct(mean_j('defaults', p))} vs "
                             f"{_pct(mean_j('RLS + minimum variance', p))}" for p in presets)
                 + ")")
    ok_fb = all(mean_j("defaults", p) > mean_j("reference shaping only", p) for p in presets)
    lines.append("- Adaptive feedback adds to the reference shaping at every preset: "
                 f"{'yes' if ok_fb else 'no'} ("
                 + ", ".join(f"{p}: {_pct(mean_j('defaults', p))} vs "
                             f"{_pct(mean_j('reference shaping only', p))}" for p in presets)
                 + ")")
    if "paper" in CONTROLLERS:
        lines += [""] + reason_lines(
            {p: diagnostics(controlled(p, "paper"), PRESETS["paper"]) for p in presets},
            {p: mean_j("paper", p) for p in presets}, presets)
    lines += ["", "## Fixed LQG design", "",
              f"Designed for the {design.arm_preset} preset, direction +X model, with the "
              f"exact delayed ZOH model of plant_models.linear_model; kept: relative LQ weight "
              f"{design.control_weight:g}, Kalman input-disturbance level "
              f"{design.input_noise:g} V (slow observer: {slow.input_noise:g} V; with the "
              f"defaults' motion delay at mid, {1e3 * delay_mid:.1f} ms: weight "
              f"{matched.control_weight:g}), bias random walk {design.bias_noise:g} V/sample "
              "(grid in `lqg_tuning.csv`: best mean J at the design preset with a motion delay "
              "of at most 100 ms, Python plant model, one cycle).", "",
              f"Run time: {elapsed:.1f} s."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
