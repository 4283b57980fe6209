"""Table 2 experiment in the Python closed loop: defaults, paper preset, ablations, baselines.

Runs :func:`scenarios.closed_loop.run_events` (plant models, no FMUs) at the
three arm presets and prints Markdown tables:

* Table 2 replica per preset and parameter set: J without / with control and
  the improvement per event, peak-to-peak and settling-time improvement, and
  the velocity rise/fall (motion) times with and without control;
* contributions: control only (no shaping, ``shaping_samples = 1``,
  ``smoothing = 1``), shaping only (``enable_control`` off) and both (the
  defaults), also on plants whose arm-mode frequencies are 15% lower or
  higher (the shaping's length is tuned on the nominal plant, the feedback
  adapts);
* ablations: the defaults with each ``supervise_*`` switch off in turn (and
  ``enable_control`` off: the reference rule alone);
* baselines: fixed-order RLS with minimum-variance control (the same law with
  horizon 1 and weight 0, order fixed), with and without one extra sample of
  delay in the plant (servo delay + 2.5 ms).

Usage::

    python benchmarks/experiments_table2.py [--cycles 2] [--seed 0] [--quick] [--robust]

``--cycles 2`` (default): one learning cycle, the second one is measured;
``--cycles 1``: cold start.  ``--robust``: the defaults over seeds 0-3, cold
and warm (worst event of 32 runs per preset).
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from controller import ControllerParameters
from plant_models import PRESETS as ARM
from plant_models import PlantParameters
from scenarios.closed_loop import run_events
from scenarios.metrics import EVENT_NAMES


def table(label: str, results: dict[str, dict]) -> str:
    """Markdown table of one parameter set at every arm preset."""
    lines = [f"### {label}", "",
             "| preset | quantity | " + " | ".join(EVENT_NAMES) + " | mean |",
             "| --- | --- |" + " --- |" * (len(EVENT_NAMES) + 1)]
    for preset, r in results.items():
        m = r["metrics"]

        def row(name, key, fmt, mean=True):
            vals = [m[e][key] for e in EVENT_NAMES]
            cells = " | ".join(fmt(v) for v in vals)
            mcell = fmt(float(np.mean(vals))) if mean else ""
            return f"| {preset} | {name} | {cells} | {mcell} |"

        pct = lambda v: f"{100 * v:.1f}%"  # noqa: E731
        lines += [
            row("J without", "J_without", lambda v: f"{v:.3f}"),
            row("J with", "J_with", lambda v: f"{v:.3f}"),
            row("J improvement", "J_improvement", pct),
            row("peak-to-peak improvement", "p2p_improvement", pct),
            row("settling without (s)", "settling_without", lambda v: f"{v:.3f}"),
            row("settling with (s)", "settling_with", lambda v: f"{v:.3f}"),
            row("settling improvement", "settling_improvement", pct),
            row("motion time without (ms)", "motion_without", lambda v: f"{1e3 * v:.0f}"),
            row("motion time with (ms)", "motion_with", lambda v: f"{1e3 * v:.0f}"),
            row("motion delay (ms)", "motion_delay", lambda v: f"{1e3 * v:.0f}"),
        ]
    return "\n".join(lines)


def summary_row(label: str, results: dict[str, dict]) -> str:
    cells = []
    for preset, r in results.items():
        s = r["summary"]
        m = r["metrics"]
        p2p = min(m[e]["p2p_improvement"] for e in EVENT_NAMES)
        st = min(m[e]["settling_improvement"] for e in EVENT_NAMES)
        cells.append(f"{100 * s['J_improvement_mean']:.1f} / {100 * s['J_improvement_min']:.1f} / "
                     f"{100 * p2p:.0f} / {100 * st:.0f} / {1e3 * s['motion_delay_max']:.0f}")
    return f"| {label} | " + " | ".join(cells) + " |"


def robust_table(params: ControllerParameters, seeds=(0, 1, 2, 3), cycles=(1, 2)) -> str:
    """Worst case over seeds and cold/warm starts of every target quantity, per preset."""
    lines = ["| preset | runs | mean J impr. (worst run) | worst event J impr. | worst p2p impr. | "
             "worst settling impr. | max motion delay (ms) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, e in ARM.items():
        jm, jw, pw, sw, dm = [], [], [], [], []
        for seed in seeds:
            for c in cycles:
                m = run_events(PlantParameters(arm_extension=e), params, seed=seed, cycles=c)["metrics"]
                jm.append(np.mean([m[ev]["J_improvement"] for ev in EVENT_NAMES]))
                jw.append(min(m[ev]["J_improvement"] for ev in EVENT_NAMES))
                pw.append(min(m[ev]["p2p_improvement"] for ev in EVENT_NAMES))
                sw.append(min(m[ev]["settling_improvement"] for ev in EVENT_NAMES))
                dm.append(max(m[ev]["motion_delay"] for ev in EVENT_NAMES))
        lines.append(f"| {name} | {len(jm)} | {100 * min(jm):.1f}% | {100 * min(jw):.1f}% | "
                     f"{100 * min(pw):.1f}% | {100 * min(sw):.1f}% | {1e3 * max(dm):.0f} |")
    return "\n".join(lines)


def run_all(params: ControllerParameters, seed: int, cycles: int,
            plant_changes: dict | None = None) -> dict[str, dict]:
    out = {}
    for name, e in ARM.items():
        pp = PlantParameters(arm_extension=e)
        if plant_changes:
            pp = dataclasses.replace(pp, **plant_changes)
        out[name] = run_events(pp, params, seed=seed, cycles=cycles)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="defaults and paper only")
    ap.add_argument("--robust", action="store_true", help="defaults over seeds 0-3, cold and warm")
    args = ap.parse_args()
    if args.robust:
        print("### defaults, worst case over seeds 0-3, cold and warm starts\n")
        print(robust_table(ControllerParameters.preset("default")))
        return
    t0 = time.time()
    default = ControllerParameters.preset("default")
    paper = ControllerParameters.preset("paper")
    res_d = run_all(default, args.seed, args.cycles)
    res_p = run_all(paper, args.seed, args.cycles)
    print(table(f"defaults (cycles={args.cycles}, seed={args.seed})", res_d))
    print()
    print(table(f"paper preset (cycles={args.cycles}, seed={args.seed})", res_p))
    print()
    if args.quick:
        print(f"({time.time() - t0:.0f} s)")
        return
    head = ("| variant | " + " | ".join(f"{p}: mean / worst J, worst p2p, worst settling impr. %, max delay ms" for p in ARM)
            + " |\n| --- |" + " --- |" * len(ARM))
    rows = [summary_row("defaults (shaping + control)", res_d),
            summary_row("paper preset", res_p)]
    control_only = default.replace(shaping_samples=1, smoothing=1.0)
    shaping_only = default.replace(enable_control=False)
    rows.append(summary_row("control only (shaping_samples=1, smoothing=1)",
                            run_all(control_only, args.seed, args.cycles)))
    rows.append(summary_row("shaping only (enable_control=False)",
                            run_all(shaping_only, args.seed, args.cycles)))
    f0 = PlantParameters().arm_mode_frequencies_extended
    for scale in (0.85, 1.15):
        fr = {"arm_mode_frequencies_extended": tuple(scale * f for f in f0)}
        for label, prm in (("control only", control_only), ("shaping only", shaping_only),
                           ("both (defaults)", default)):
            rows.append(summary_row(f"arm modes x{scale}: {label}",
                                    run_all(prm, args.seed, args.cycles, fr)))
    for switch in ("supervise_order", "supervise_mean",
                   "supervise_identifiability", "supervise_change", "supervise_transient",
                   "direction_memory"):
        rows.append(summary_row(f"defaults, {switch}=False",
                                run_all(default.replace(**{switch: False}), args.seed, args.cycles)))
    # the same ablations where the adaptive correction does all the work (no shaping)
    for switch in ("supervise_order", "supervise_mean", "supervise_identifiability",
                   "supervise_change", "supervise_transient", "direction_memory"):
        rows.append(summary_row(f"control only, {switch}=False",
                                run_all(control_only.replace(**{switch: False}), args.seed,
                                        args.cycles)))
    rows.append(summary_row("control only, estimation_window=0 (always estimating)",
                            run_all(control_only.replace(estimation_window=0), args.seed,
                                    args.cycles)))
    rows.append(summary_row("control only, estimation_window=0, supervise_identifiability=False",
                            run_all(control_only.replace(estimation_window=0,
                                                         supervise_identifiability=False),
                                    args.seed, args.cycles)))
    rows.append(summary_row("control only, increment_model=False",
                            run_all(control_only.replace(increment_model=False), args.seed,
                                    args.cycles)))
    rows.append(summary_row("control only, n_max=n_init=8",
                            run_all(control_only.replace(n_max=8, n_init=8), args.seed,
                                    args.cycles)))
    rows.append(summary_row("defaults, n_max=n_init=8",
                            run_all(default.replace(n_max=8, n_init=8), args.seed, args.cycles)))
    rows.append(summary_row("defaults, F-test order both ways (order_persistence_down=3)",
                            run_all(default.replace(order_persistence_down=3), args.seed,
                                    args.cycles)))
    rows.append(summary_row("defaults, F-test order up from n_init=2",
                            run_all(default.replace(n_init=2), args.seed, args.cycles)))
    rows.append(summary_row("reference rule only: eq. 15 with a_s=0.05, no shaping, no control",
                            run_all(default.replace(shaping_samples=1, smoothing=0.05,
                                                    enable_control=False), args.seed,
                                    args.cycles)))
    k = default.n_max
    mv = default.replace(n_init=k, order_persistence=100000, horizon=1, control_horizon=1,
                         control_weight=0.0, relative_weight=False, smoothing=1.0,
                         shaping_samples=1, estimation_window=0, supervise_transient=False,
                         supervise_change=False, direction_memory=False)
    rows.append(summary_row(f"baseline: RLS order {k} + minimum variance", run_all(mv, args.seed, args.cycles)))
    mv8 = mv.replace(n_max=8, n_init=8)
    rows.append(summary_row("baseline: RLS order 8 + minimum variance",
                            run_all(mv8, args.seed, args.cycles)))
    extra = {"servo_delay": PlantParameters().servo_delay + 0.0025}
    rows.append(summary_row(f"baseline order {k}, plant +1 sample delay",
                            run_all(mv, args.seed, args.cycles, extra)))
    rows.append(summary_row("baseline order 8, plant +1 sample delay",
                            run_all(mv8, args.seed, args.cycles, extra)))
    rows.append(summary_row("defaults, plant +1 sample delay", run_all(default, args.seed, args.cycles, extra)))
    print("### Ablations and baselines\n")
    print(head)
    print("\n".join(rows))
    print(f"\n({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
