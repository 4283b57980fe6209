"""Tuning and evaluation study of the feedback on the plant family (Python harness).

Each family plant (:mod:`plant_models.family`, arm extension drifting
linearly over the run) runs the standard motion program twice in a row
(``scenarios.closed_loop``: Python plant + Python controller, the
contract's exchange); the events of the first cycle are the *cold* ones
(the controller meets the first start with no model), those of the second
the *warm* ones.  On the same plant, noise seed and motion program:

``none``
    ``u = u_ref`` (no control).
``ff``
    the controller with ``enable_control = false``: its own feed-forward
    (ramp shaping + eq. 15) alone.
``fb``
    the controller under test (defaults, or the defaults with overrides).
``ramp``
    the best linear ramp of ``u_ref`` (a moving average of ``RAMP_SAMPLES``
    samples, no feedback; :func:`scenarios.baselines.linear_ramp`).

Per event: ``J = sum y^2`` over the 256 samples from the event (eq. 16), the
motion delay against ``none`` and, for ``fb``, the samples with the
correction at its limit and the mean order in use.  The summary gives the
p0 / p5 / p10 / median over events of the J improvements ``1 - J/J_ref``
against ``none``, ``ff`` and ``ramp``, cold and warm, and the safety counts
of the issue: events with ``J_fb > 1.1 J_ff + 256 sigma^2`` and with J
improvement against ``none`` below -2%.

Runs are spread over a ``dask.distributed.LocalCluster(n_workers=2,
threads_per_worker=1)`` (a shared 2-core machine).

Usage::

    python benchmarks/feedback_family.py --plants 0:40 [--set key=value ...] [--json out.json]

Indices 0-199 are the tuning set; 1000-1199 the held-out set (never tuned on).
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

from controller import ControllerParameters, SupervisoryAdaptiveController  # noqa: E402
from plant_models.family import draw_family_plant, extension_schedule  # noqa: E402
from scenarios.baselines import RAMP_SAMPLES, linear_ramp  # noqa: E402
from scenarios.closed_loop import repeat_program, run_closed_loop, run_open_loop  # noqa: E402
from scenarios.metrics import EVENT_NAMES, J_SAMPLES, motion_time, event_interval  # noqa: E402
from scenarios.motion import MotionProgram  # noqa: E402

#: Tuning indices and held-out indices of the family (family seed 0).
TUNING = range(0, 200)
HELD_OUT = range(1000, 1200)


def _parse_value(text: str) -> Any:
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def plant_run(index: int, overrides: dict | None = None, family_seed: int = 0,
              ramp_samples: int = RAMP_SAMPLES, drift: bool = True,
              plant_overrides: dict | None = None) -> dict:
    """All four runs on family plant ``index``; per-event figures (cold and warm).

    Returns
    -------
    dict
        ``{"index", "events": [ {cycle, event, J_none, J_ff, J_fb, J_ramp,
        delay_ff, delay_fb, delay_ramp, sat_fb, order_fb}, ...],
        "noise_floor", "sat_fraction", "order_mean"}``.
    """
    import dataclasses

    fam = draw_family_plant(index, family_seed)
    pp = fam.plant_parameters(seed=index)
    if plant_overrides:
        pp = dataclasses.replace(pp, **plant_overrides)
    n = 2 * len(MotionProgram.standard().u_ref)
    ext = (extension_schedule(fam.parameters["arm_extension"], fam.arm_extension_final, n)
           if drift else None)
    out = _runs(pp, ext, overrides, ramp_samples)
    out.update({"index": int(index),
                "arm_extension": [fam.parameters["arm_extension"], fam.arm_extension_final]})
    return out


def preset_run(preset: str, seed: int, overrides: dict | None = None,
               ramp_samples: int = RAMP_SAMPLES) -> dict:
    """As :func:`plant_run` on an arm preset of the default plant, noise ``seed``, no drift."""
    from plant_models import PRESETS, PlantParameters

    pp = PlantParameters(arm_extension=PRESETS[preset], seed=int(seed))
    out = _runs(pp, None, overrides, ramp_samples)
    out.update({"index": f"{preset}/{seed}", "arm_extension": [PRESETS[preset]] * 2})
    return out


def _runs(pp: Any, ext: np.ndarray | None, overrides: dict | None, ramp_samples: int) -> dict:
    """The four runs (none, ff, fb, ramp) on plant ``pp``; per-event figures."""
    import dataclasses

    base = MotionProgram.standard()
    prog, _ = repeat_program(base, 2)
    n1 = len(base.u_ref)
    n = len(prog.u_ref)
    h = prog.sample_period
    params = ControllerParameters().replace(**(overrides or {}))
    none = run_open_loop(pp, prog, extension=ext)
    ramp_prog = dataclasses.replace(prog, u_ref=linear_ramp(prog.u_ref, ramp_samples))
    ramp = run_open_loop(pp, ramp_prog, extension=ext)
    ff = run_closed_loop(pp, SupervisoryAdaptiveController(params.replace(enable_control=False)),
                         prog, record=("u_c",), extension=ext)
    fb = run_closed_loop(pp, SupervisoryAdaptiveController(params), prog,
                         record=("u_c", "order", "mode"), extension=ext)
    lim = params.correction_limit
    at_lim = np.abs(fb["u_c"]) >= lim * (1 - 1e-12)
    rows = []
    for c in (0, 1):
        events = {e: k + c * n1 for e, k in base.events.items()}
        for e in EVENT_NAMES:
            k0, k1 = event_interval(events, e, n)
            k1 = min(k1, (c + 1) * n1)
            seg = slice(k0, k0 + J_SAMPLES)
            mt = {name: motion_time(r["velocity"], k0, k1, h)
                  for name, r in (("none", none), ("ff", ff), ("fb", fb), ("ramp", ramp))}
            rows.append({
                "cycle": "cold" if c == 0 else "warm", "event": e,
                **{f"J_{name}": float(np.dot(r["y"][seg], r["y"][seg]))
                   for name, r in (("none", none), ("ff", ff), ("fb", fb), ("ramp", ramp))},
                **{f"delay_{name}": float(mt[name] - mt["none"]) for name in ("ff", "fb", "ramp")},
                "sat_fb": int(at_lim[k0:k1].sum()),
                "order_fb": float(np.mean(fb["order"][k0:k1])),
                "mode1_fb": float(np.mean(fb["mode"][k0:k1])),
            })
    return {"events": rows,
            "noise_floor": float(J_SAMPLES * pp.noise_std ** 2),
            # what no controller changes: the sensor bias and the noise in the 256 samples
            "bias_floor": float(J_SAMPLES * (pp.sensor_bias ** 2 + pp.noise_std ** 2)),
            "sat_fraction": float(at_lim.mean()),
            "order_mean": float(np.mean(fb["order"]))}


def _imp(ref: np.ndarray, val: np.ndarray) -> np.ndarray:
    return 1.0 - val / ref


def summarize(results: list[dict]) -> dict:
    """Quantiles and safety counts over every event of ``results``."""
    out: dict[str, Any] = {"plants": len(results)}
    for cyc in ("cold", "warm"):
        rows = [(r, e) for r in results for e in r["events"] if e["cycle"] == cyc]
        a = {k: np.array([e[k] for _, e in rows]) for k in rows[0][1] if k not in ("cycle", "event")}
        floor = np.array([r["noise_floor"] for r, _ in rows])
        s: dict[str, Any] = {}
        for name, ref in (("vs_none", a["J_none"]), ("vs_ff", a["J_ff"]), ("vs_ramp", a["J_ramp"])):
            v = _imp(ref, a["J_fb"])
            s[name] = {q: float(np.percentile(v, p)) for q, p in
                       (("p0", 0), ("p5", 5), ("p10", 10), ("median", 50))}
        for name in ("ff", "ramp"):
            v = _imp(a["J_none"], a[f"J_{name}"])
            s[f"{name}_vs_none"] = {q: float(np.percentile(v, p)) for q, p in
                                    (("p0", 0), ("p5", 5), ("p10", 10), ("median", 50))}
        unsafe_ff = a["J_fb"] > 1.1 * a["J_ff"] + floor
        unsafe_none = _imp(a["J_none"], a["J_fb"]) < -0.02
        bias = np.array([r["bias_floor"] for r, _ in rows])
        v = 1.0 - bias / a["J_ff"]
        s["floor_vs_ff"] = {q: float(np.percentile(v, p)) for q, p in
                            (("p0", 0), ("p5", 5), ("p10", 10), ("median", 50))}
        s["events"] = int(len(rows))
        s["unsafe_vs_ff"] = int(unsafe_ff.sum())
        s["unsafe_vs_none"] = int(unsafe_none.sum())
        s["unsafe_plants"] = sorted({r["index"] for (r, _), bad in
                                     zip(rows, unsafe_ff | unsafe_none) if bad})
        s["worst_ratio_ff"] = float(np.max((a["J_fb"]) / (a["J_ff"] + floor)))
        s["delay_fb_max_ms"] = float(1e3 * np.nanmax(a["delay_fb"]))
        s["delay_ramp_max_ms"] = float(1e3 * np.nanmax(a["delay_ramp"]))
        out[cyc] = s
    out["sat_fraction_max"] = float(max(r["sat_fraction"] for r in results))
    out["sat_fraction_mean"] = float(np.mean([r["sat_fraction"] for r in results]))
    out["order_mean"] = float(np.mean([r["order_mean"] for r in results]))
    return out


def _indices(spec: str) -> list:
    """``0:40`` / ``1,5,7`` / ``presets`` (the three arm presets x seeds 0-11) /
    ``presets:mid`` (one preset x seeds 0-11)."""
    if spec.startswith("presets"):
        names = spec.split(":")[1:] or ["retracted", "mid", "extended"]
        return [f"{p}/{s}" for p in names for s in range(12)]
    out: list = []
    for part in spec.split(","):
        if ":" in part:
            a, b = part.split(":")
            out.extend(range(int(a), int(b)))
        else:
            out.append(int(part))
    return out


def run_many(indices: list[int], overrides: dict, workers: int = 2, **kw: Any) -> list[dict]:
    """:func:`plant_run` for every index on a 2-worker LocalCluster (1 thread each)."""
    return run_sets(indices, [overrides], workers, **kw)[0]


def _one(item: Any, overrides: dict, **kw: Any) -> dict:
    if isinstance(item, str):          # "preset/seed"
        name, seed = item.split("/")
        kw.pop("drift", None)
        return preset_run(name, int(seed), overrides, **kw)
    return plant_run(item, overrides, **kw)


def run_sets(indices: list, override_sets: list[dict], workers: int = 2,
             **kw: Any) -> list[list[dict]]:
    """:func:`plant_run` (or :func:`preset_run` for ``"preset/seed"`` items) for every
    item and every override set, on one LocalCluster (2 workers, 1 thread each)."""
    if workers <= 1:
        return [[_one(i, ov, **kw) for i in indices] for ov in override_sets]
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        futs = [client.map(_one, indices, overrides=ov, pure=False, **kw)
                for ov in override_sets]
        return [client.gather(f) for f in futs]


def format_summary(s: dict) -> str:
    """Markdown table of :func:`summarize`."""
    lines = [f"plants: {s['plants']}, correction at its limit: max {100 * s['sat_fraction_max']:.2f}% "
             f"/ mean {100 * s['sat_fraction_mean']:.3f}% of samples, mean order {s['order_mean']:.2f}",
             "", "| cycle | J improvement | p0 | p5 | p10 | median |", "| --- | --- | --- | --- | --- | --- |"]
    for cyc in ("cold", "warm"):
        c = s[cyc]
        for name in ("vs_none", "vs_ff", "vs_ramp", "ff_vs_none", "ramp_vs_none", "floor_vs_ff"):
            q = c[name]
            lines.append(f"| {cyc} | {name} | " + " | ".join(f"{100 * q[k]:.1f}%" for k in
                                                        ("p0", "p5", "p10", "median")) + " |")
    lines.append("")
    for cyc in ("cold", "warm"):
        c = s[cyc]
        lines.append(f"{cyc}: {c['events']} events, J_fb > 1.1 J_ff + 256 s^2 on {c['unsafe_vs_ff']}, "
                     f"J imp. vs none < -2% on {c['unsafe_vs_none']}, worst J_fb/(J_ff + floor) "
                     f"{c['worst_ratio_ff']:.2f}, plants {c['unsafe_plants'][:20]}; max motion delay "
                     f"fb {c['delay_fb_max_ms']:.1f} ms, ramp {c['delay_ramp_max_ms']:.1f} ms")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="0:40",
                    help="indices, e.g. 0:40 or 1000:1200 or 1,5,7, or 'presets'")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="controller parameter override (repeatable)")
    ap.add_argument("--ramp", type=int, default=RAMP_SAMPLES, help="ramp baseline length (samples)")
    ap.add_argument("--no-drift", action="store_true", help="hold the arm extension")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="write per-plant results and the summary here")
    a = ap.parse_args(argv)
    overrides = {}
    for item in a.set:
        k, v = item.split("=", 1)
        overrides[k] = _parse_value(v)
    ControllerParameters().replace(**overrides)   # validate before spawning workers
    t0 = time.perf_counter()
    res = run_many(_indices(a.plants), overrides, a.workers, ramp_samples=a.ramp,
                   drift=not a.no_drift)
    s = summarize(res)
    print(f"overrides {overrides}, ramp {a.ramp}, {time.perf_counter() - t0:.0f} s")
    print(format_summary(s))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"overrides": overrides, "summary": s, "plants": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
