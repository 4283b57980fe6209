"""Why a free model order loses, and what the on-line order rule gives (issue 18, order part).

Runs the feedback study of :mod:`benchmarks.feedback_family` (Python harness:
none / feed-forward / feedback / ramp, two motion cycles, cold and warm) for
several order configurations side by side, on the arm presets (seeds 0-11)
or the plant family, and adds order traces per run: mean order in use, the
number of order changes, the share of samples at orders <= 4, the samples in
transient mode, the safety trips.

Usage::

    python benchmarks/order_study.py --plants presets --configs pinned12 free
    python benchmarks/order_study.py --plants 0:40 --configs pinned12 pinned8 online
    python benchmarks/order_study.py --sweep          # extension 0 -> 1 during one run

Configurations (:data:`CONFIGS`) are parameter overrides of the defaults.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import feedback_family as ff  # noqa: E402  (summarize, _indices)

#: Order configurations compared (overrides of the defaults).
CONFIGS: dict[str, dict[str, Any]] = {
    "pinned12": {"n_max": 12, "n_init": 12, "order_persistence_down": 100000,
                 "order_robust": False},
    "pinned8": {"n_max": 8, "n_init": 8, "order_persistence_down": 100000,
                 "order_robust": False},
    "pinned10": {"n_max": 10, "n_init": 10, "order_persistence_down": 100000,
                 "order_robust": False},
    "pinned14": {"n_max": 14, "n_init": 14, "order_persistence_down": 100000,
                 "order_robust": False},
    "pinned16": {"n_max": 16, "n_init": 16, "order_persistence_down": 100000,
                 "order_robust": False},
    # the F-test with N_f in both directions (the paper's rule) from 12
    "free": {"n_max": 12, "n_init": 12, "order_persistence_down": 3, "order_robust": False},
    "free_n2": {"n_max": 12, "n_init": 2, "order_persistence_down": 3, "order_robust": False},
    # the F-test with N_f both ways and the robust boundary
    "robust": {"n_max": 12, "n_init": 12, "order_persistence_down": 3, "order_robust": True},
    "robust_n6": {"n_max": 12, "n_init": 6, "order_persistence_down": 3, "order_robust": True},
    "robust105": {"n_max": 12, "n_init": 12, "order_persistence_down": 3, "order_robust": True,
                  "order_robust_ratio": 1.05},
    "online_r10": {"order_robust_ratio": 1.0},
    "online_r10_d30": {"order_robust_ratio": 1.0, "order_persistence_down": 30},
    "robust13": {"n_max": 12, "n_init": 12, "order_persistence_down": 3, "order_robust": True,
                 "order_robust_ratio": 1.3},
    "robust_n16": {"n_max": 16, "n_init": 12, "order_persistence_down": 3, "order_robust": True},
    # the on-line rule (order_robust, order_robust_ratio 1.0, order_persistence_down 30);
    # the defaults hold the order (order_persistence_down 100000)
    "online": {"order_persistence_down": 30, "order_robust": True},
    # the on-line rule with the excitation gate (order_excitation, on by default)
    "online60": {"order_persistence_down": 60, "order_robust": True},
}


def _plant(item: Any, drift: bool = True) -> tuple[Any, np.ndarray | None]:
    """Plant parameters and extension schedule of ``item`` (``"preset/seed"`` or a family index)."""
    from plant_models import PRESETS, PlantParameters
    from plant_models.family import draw_family_plant, extension_schedule
    from scenarios.motion import MotionProgram

    n = 2 * len(MotionProgram.standard().u_ref)
    if isinstance(item, str):
        name, seed = item.split("/")
        return PlantParameters(arm_extension=PRESETS[name], seed=int(seed)), None
    fam = draw_family_plant(item, 0)
    pp = fam.plant_parameters(seed=item)
    ext = (extension_schedule(fam.parameters["arm_extension"], fam.arm_extension_final, n)
           if drift else None)
    return pp, ext


def _item(item: Any, override_sets: list[dict], drift: bool = True) -> list[dict]:
    """The reference runs (none, feed-forward, ramp) once, the feedback under every
    override set; per-event rows as :func:`feedback_family._runs` plus order traces."""
    import dataclasses

    from controller import ControllerParameters, SupervisoryAdaptiveController
    from scenarios.baselines import RAMP_SAMPLES, linear_ramp
    from scenarios.closed_loop import repeat_program, run_closed_loop, run_open_loop
    from scenarios.metrics import EVENT_NAMES, J_SAMPLES, event_interval, motion_time
    from scenarios.motion import MotionProgram

    pp, ext = _plant(item, drift)
    base = MotionProgram.standard()
    prog, _ = repeat_program(base, 2)
    n1, n, h = len(base.u_ref), len(prog.u_ref), prog.sample_period
    none = run_open_loop(pp, prog, extension=ext)
    ramp = run_open_loop(pp, dataclasses.replace(prog, u_ref=linear_ramp(prog.u_ref, RAMP_SAMPLES)),
                         extension=ext)
    ffr = run_closed_loop(pp, SupervisoryAdaptiveController(
        ControllerParameters(enable_control=False)), prog, record=("u_c",), extension=ext)
    out = []
    for ov in override_sets:
        params = ControllerParameters().replace(**ov)
        c = SupervisoryAdaptiveController(params)
        fb = run_closed_loop(pp, c, prog, record=("u_c", "order", "mode"), extension=ext)
        at_lim = np.abs(fb["u_c"]) >= params.correction_limit * (1 - 1e-12)
        order = fb["order"].astype(int)
        rows = []
        for cyc in (0, 1):
            events = {e: k + cyc * n1 for e, k in base.events.items()}
            for e in EVENT_NAMES:
                k0, k1 = event_interval(events, e, n)
                k1 = min(k1, (cyc + 1) * n1)
                seg = slice(k0, k0 + J_SAMPLES)
                runs = (("none", none), ("ff", ffr), ("fb", fb), ("ramp", ramp))
                mt = {nm: motion_time(r["velocity"], k0, k1, h) for nm, r in runs}
                rows.append({
                    "cycle": "cold" if cyc == 0 else "warm", "event": e,
                    **{f"J_{nm}": float(np.dot(r["y"][seg], r["y"][seg])) for nm, r in runs},
                    **{f"delay_{nm}": float(mt[nm] - mt["none"]) for nm in ("ff", "fb", "ramp")},
                    "sat_fb": int(at_lim[k0:k1].sum()),
                    "order_fb": float(np.mean(order[k0:k1])),
                    "mode1_fb": float(np.mean(fb["mode"][k0:k1]))})
        half = n // 2
        out.append({
            "index": item if isinstance(item, str) else int(item), "events": rows,
            "noise_floor": float(J_SAMPLES * pp.noise_std ** 2),
            "bias_floor": float(J_SAMPLES * (pp.sensor_bias ** 2 + pp.noise_std ** 2)),
            "sat_fraction": float(at_lim.mean()), "order_mean": float(order.mean()),
            "trace": {"changes": int(np.count_nonzero(np.diff(order))),
                      "changes_warm": int(np.count_nonzero(np.diff(order[half:]))),
                      "order_mean": float(order.mean()),
                      "low_share": float(np.mean(order <= 4)),
                      "mode0": float(np.mean(fb["mode"] == 0)),
                      "trips": int(c.safety.trips), "vetoes": int(c.order.vetoes)}})
    return out


def run_configs(items: list, names: list[str], workers: int = 2,
                drift: bool = True) -> dict[str, list[dict]]:
    """Every item under every configuration on a 2-worker LocalCluster."""
    sets = [CONFIGS[n] for n in names]
    if workers <= 1:
        per = [_item(i, sets, drift) for i in items]
    else:
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            per = client.gather(client.map(_item, items, override_sets=sets, drift=drift,
                                           pure=False))
    return {n: [p[c] for p in per] for c, n in enumerate(names)}


def table(results: dict[str, list[dict]]) -> str:
    """Markdown table: quantiles of J improvement, safety counts, order traces."""
    lines = ["| config | cycle | vs none p10 | vs none med | vs ff p10 | vs ff med | "
             "unsafe ff | unsafe none | worst J/J_ff | mean order | changes/run | "
             "share <= 4 | mode 0 | trips/run | vetoes/run |",
             "| --- | --- | " + " | ".join(["---"] * 13) + " |"]
    for name, res in results.items():
        s = ff.summarize(res)
        tr = [r["trace"] for r in res]
        for cyc in ("cold", "warm"):
            c = s[cyc]
            lines.append(
                f"| {name} | {cyc} | {100 * c['vs_none']['p10']:.1f} | "
                f"{100 * c['vs_none']['median']:.1f} | {100 * c['vs_ff']['p10']:.1f} | "
                f"{100 * c['vs_ff']['median']:.1f} | {c['unsafe_vs_ff']} | {c['unsafe_vs_none']} | "
                f"{c['worst_ratio_ff']:.2f} | {np.mean([t['order_mean'] for t in tr]):.2f} | "
                f"{np.mean([t['changes'] for t in tr]):.1f} | "
                f"{np.mean([t['low_share'] for t in tr]):.2f} | "
                f"{np.mean([t['mode0'] for t in tr]):.3f} | "
                f"{np.mean([t['trips'] for t in tr]):.2f} | "
                f"{np.mean([t['vetoes'] for t in tr]):.1f} |")
    return "\n".join(lines)


def preset_table(results: dict[str, list[dict]]) -> str:
    """Mean warm J improvement per preset (vs none) and mean order per preset."""
    lines = ["| config | preset | warm mean J vs none | cold mean J vs none | min event | "
             "mean order | changes/run |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, res in results.items():
        for preset in ("retracted", "mid", "extended"):
            rr = [r for r in res if str(r["index"]).startswith(preset)]
            if not rr:
                continue
            imp = {cyc: [1 - e["J_fb"] / e["J_none"] for r in rr for e in r["events"]
                         if e["cycle"] == cyc] for cyc in ("cold", "warm")}
            lines.append(
                f"| {name} | {preset} | {100 * np.mean(imp['warm']):.1f} | "
                f"{100 * np.mean(imp['cold']):.1f} | "
                f"{100 * min(min(imp['warm']), min(imp['cold'])):.1f} | "
                f"{np.mean([r['trace']['order_mean'] for r in rr]):.2f} | "
                f"{np.mean([r['trace']['changes'] for r in rr]):.1f} |")
    return "\n".join(lines)


def sweep(config: str, seed: int = 0, cycles: int = 6, reverse: bool = False) -> dict:
    """The arm extension swept 0 -> 1 (or 1 -> 0) linearly over one run of ``cycles``
    motion cycles (default plant, noise ``seed``); the order in use per extension bin."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PlantParameters
    from scenarios.closed_loop import repeat_program, run_closed_loop
    from scenarios.motion import MotionProgram

    prog, _ = repeat_program(MotionProgram.standard(), cycles)
    n = len(prog.u_ref)
    from plant_models.family import extension_schedule

    # linear, held over blocks of 40 samples (the plant recomputes its step map on a change)
    ext = extension_schedule(1.0, 0.0, n) if reverse else extension_schedule(0.0, 1.0, n)
    pp = PlantParameters(arm_extension=float(ext[0]), seed=seed)
    c = SupervisoryAdaptiveController(ControllerParameters().replace(**CONFIGS[config]))
    r = run_closed_loop(pp, c, prog, record=("order", "order_test", "estimating", "mode"),
                        extension=ext)
    order = r["order"].astype(int)
    bins = np.minimum((ext * 5).astype(int), 4)
    return {"config": config, "seed": seed, "reverse": reverse,
            "order_by_bin": [float(order[bins == b].mean()) for b in range(5)],
            "test_by_bin": [float(r["order_test"][(bins == b) & (r["estimating"] > 0)].mean())
                            for b in range(5)],
            "changes": int(np.count_nonzero(np.diff(order))), "vetoes": int(c.order.vetoes),
            "corr": float(np.corrcoef(ext, order)[0, 1]) if order.std() > 0 else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="presets",
                    help="as benchmarks/feedback_family.py --plants; several joined by '+'")
    ap.add_argument("--configs", nargs="+", default=["pinned12", "online"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=12, help="presets: noise seeds 0..SEEDS-1")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--sweep", action="store_true",
                    help="extension 0 -> 1 and 1 -> 0 during a run, seeds 0..SEEDS-1")
    a = ap.parse_args(argv)
    if a.sweep:
        print("| config | seed | direction | mean order at extension 0-0.2 / 0.2-0.4 / 0.4-0.6 / "
              "0.6-0.8 / 0.8-1 | F-test indication, same bins | changes | vetoes | corr(ext, order) |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for cfg in a.configs:
            for seed in range(a.seeds):
                for rev in (False, True):
                    r = sweep(cfg, seed, reverse=rev)
                    print(f"| {cfg} | {seed} | {'1 -> 0' if rev else '0 -> 1'} | "
                          + " / ".join(f"{v:.2f}" for v in r["order_by_bin"]) + " | "
                          + " / ".join(f"{v:.2f}" for v in r["test_by_bin"])
                          + f" | {r['changes']} | {r['vetoes']} | {r['corr']:.2f} |", flush=True)
        return 0
    items = [i for spec in a.plants.split("+") for i in ff._indices(spec)
             if not isinstance(i, str) or int(i.split("/")[1]) < a.seeds]
    t0 = time.perf_counter()
    res = run_configs(items, a.configs, a.workers)
    print(f"plants {a.plants} ({len(items)}), {time.perf_counter() - t0:.0f} s")
    print(table(res))
    if any(isinstance(i, str) for i in items):
        print()
        print(preset_table(res))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
