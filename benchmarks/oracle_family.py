"""The headroom: an LQG that knows the plant, on the family draws of the feedback studies.

For each family plant, :class:`scenarios.lqg.PlantOracle`: an LQG designed
with python-control on the plant's own true linear model (exact servo
delay, anti-aliasing filter, every mode, the one-sample computation delay of
the interface's exchange), re-designed whenever the arm extension or the
drive coupling changes, riding on the controller's own feed-forward
(``u = u_ff + u_c``).  Its only free parameter, the relative LQ weight
``control_weight``, is swept on the tuning plants (family seed 0, indices
0-199) and the weight kept is then measured on the held-out plants
(1000-1199).  Same draws, noise seeds and programs as

``motion`` (:mod:`benchmarks.feedback_family`)
    the standard motion program twice (cold, warm), arm extension drifting;
    J over the 256 samples from each event for ``none`` (no control),
    ``ff`` (the controller's feed-forward alone, :class:`scenarios.lqg.FeedForward`
    in the same closed loop), ``ramp`` (the 100 ms linear ramp, open loop)
    and ``oracle``; improvements ``1 - J_oracle / J_ref``.
``disturbance`` (:mod:`benchmarks.disturbance_family`)
    the ``disturbance`` scenario's program, floor vibration and probe
    touches (:mod:`scenarios.disturbance`), extension held; vibration power
    in each 1-s window at rest and at constant speed, reduction
    ``1 - P_oracle / P_ff``.

Per plant it also gives the physics: first arm mode and servo frequency,
the loop delay, and the damping the LQ regulator gives the dominant mode
(closed-loop poles of ``A - B K`` at the plant's start extension at rest: by
the separation principle the LQG's poles are these and the estimator's).

Usage::

    python benchmarks/oracle_family.py --plants 0:40 --weights 0.01,0.1,1 [--json out.json]
    python benchmarks/oracle_family.py --plants 1000:1200 --weights 0.1

Runs spread over a ``dask.distributed.LocalCluster`` of 2 workers (1 thread
each); ``--workers 1`` runs in this process.
"""
from __future__ import annotations

import os

# one BLAS thread per process: the designs are small matrices, and threads only contend
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from plant_models.family import draw_family_plant, extension_schedule  # noqa: E402
from scenarios import disturbance as dist  # noqa: E402
from scenarios.baselines import RAMP_SAMPLES, linear_ramp  # noqa: E402
from scenarios.closed_loop import repeat_program, run_closed_loop, run_open_loop  # noqa: E402
from scenarios.lqg import (FeedForward, OracleDesign, PlantOracle, coupling_model,  # noqa: E402
                           oracle_gains)
from scenarios.metrics import EVENT_NAMES, J_SAMPLES, event_interval, motion_time  # noqa: E402
from scenarios.motion import MotionProgram  # noqa: E402


def physics(pp: Any, design: OracleDesign) -> dict:
    """Mode, servo, delay and the LQ regulator's damping of the first arm mode at rest.

    Returns
    -------
    dict
        ``f_mode`` (Hz) and ``zeta_mode`` of the first arm mode at the start
        extension, ``f_servo`` (Hz), ``delay_ms`` (servo delay + the
        computation delay + half a sample of hold + the filter's group delay
        at d.c.), ``zeta_closed`` and ``f_closed``: damping and frequency (Hz)
        of the pole of ``A - B K_d`` nearest the mode's (s-plane).
    """
    from plant_models.cmm_plant import filter_sections

    e = pp.arm_extension
    h = design.sample_period
    g = oracle_gains(pp, design, e, 0.5)
    poles = np.linalg.eigvals(g["A"] - np.outer(g["B"], g["Kd"]))
    poles = poles[np.abs(poles) > 1e-9]
    s = np.log(poles.astype(complex)) / h
    f1 = float(pp.arm_mode_frequencies(e)[0])
    z1 = float(pp.arm_mode_damping[0])
    w1 = 2 * math.pi * f1
    s_open = complex(-z1 * w1, w1 * math.sqrt(1 - z1 * z1))
    p = s[np.argmin(np.abs(s - s_open))]
    wf = 2 * math.pi * pp.filter_cutoff
    # group delay at d.c. of s^2 + a1 s + a2 sections (unit d.c. gain): sum a1 / (a2 w_f)
    gd = sum(a1 / a2 for a1, a2 in filter_sections(pp.filter_order, pp.filter_type)) / wf
    out = {"f_mode": f1, "zeta_mode": z1, "f_servo": float(pp.servo_frequency),
           "delay_ms": 1e3 * (pp.servo_delay + (design.computation_delay + 0.5) * h + gd),
           "zeta_closed": float(-p.real / abs(p)), "f_closed": float(abs(p) / (2 * math.pi))}
    out.update({f"floor_{k}": v for k, v in floor_transfer(pp, design).items()})
    return out


def floor_transfer(pp: Any, design: OracleDesign, f: np.ndarray | None = None) -> dict:
    """The oracle's steady closed loop at rest against the floor vibration, analytically.

    The linear closed loop (plant with delays, the oracle's filtered-form
    Kalman filter and ``u_c = -K_d x``; bias and noise left out) from the
    held base acceleration to ``y``, against the plant alone, at
    ``z = exp(j 2 pi f h)``; weighted by the floor vibration's band-pass
    (:func:`scenarios.disturbance.floor_vibration`'s filter), it gives the
    power reduction a long window at rest would show (an independent check
    of the simulated windows) and where in frequency it comes from.

    Returns
    -------
    dict
        ``reduction`` (1 - P_cl / P_ol), ``gain_at_mode`` (|H_cl / H_ol| at
        the first arm mode), ``peak_amplification`` (max |H_cl / H_ol|) and
        the frequency where it is (``f_peak``, Hz), ``mode_share`` (share of
        the open-loop power within +-20% of the first arm mode's frequency),
        ``rigid_share`` (share below 0.6 f_mode, where the probe follows the
        base).
    """
    import scipy.linalg
    import scipy.signal

    h = design.sample_period
    e = pp.arm_extension
    g = oracle_gains(pp, design, e, 0.5)
    A, B, C, N = g["A"], g["B"], g["C"], g["N"]
    sys_c, Bd = coupling_model(pp, e, 0.5)
    n = sys_c.nstates
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = np.asarray(sys_c.A)
    aug[:n, n] = Bd[:, 0]
    gb = np.zeros(N)
    gb[:n] = scipy.linalg.expm(aug * h)[:n, n]
    Aa, Ba, Ca, M = g["Aa"], g["Ba"], g["Ca"], g["M"]
    Kx = np.concatenate([g["Kd"], [0.0]])
    # x_f = (I - M Ca) x_p + M C X ; u = -Kx x_f
    F1 = np.eye(N + 1) - np.outer(M, Ca)
    F2 = np.outer(M, C)
    Acl = np.block([[A - np.outer(B, Kx @ F2), -np.outer(B, Kx @ F1)],
                    [Aa @ F2 - np.outer(Ba, Kx @ F2), Aa @ F1 - np.outer(Ba, Kx @ F1)]])
    Bcl = np.concatenate([gb, np.zeros(N + 1)])
    Ccl = np.concatenate([C, np.zeros(N + 1)])
    f = np.linspace(0.5, 199.5, 800) if f is None else f
    z = np.exp(2j * np.pi * f * h)
    H_ol = np.array([C @ np.linalg.solve(zz * np.eye(N) - A, gb) for zz in z])
    H_cl = np.array([Ccl @ np.linalg.solve(zz * np.eye(2 * N + 1) - Acl, Bcl) for zz in z])
    sos = scipy.signal.butter(4, dist.FLOOR_BAND, btype="bandpass", fs=1.0 / h, output="sos")
    _, W = scipy.signal.sosfreqz(sos, worN=f, fs=1.0 / h)
    w2 = np.abs(W) ** 2
    p_ol = np.abs(H_ol) ** 2 * w2
    p_cl = np.abs(H_cl) ** 2 * w2
    ratio = np.abs(H_cl / H_ol)
    f1 = float(pp.arm_mode_frequencies(e)[0])
    near = np.abs(f / f1 - 1) <= 0.2
    band = (f >= dist.FLOOR_BAND[0]) & (f <= dist.FLOOR_BAND[1])
    k = int(np.argmax(np.where(band, ratio, 0)))
    return {"reduction": float(1 - p_cl.sum() / p_ol.sum()),
            "gain_at_mode": float(np.interp(f1, f, ratio)),
            "peak_amplification": float(ratio[k]), "f_peak": float(f[k]),
            "mode_share": float(p_ol[near].sum() / p_ol.sum()),
            "rigid_share": float(p_ol[f < 0.6 * f1].sum() / p_ol.sum())}


def motion(index: int, designs: list[OracleDesign], family_seed: int = 0) -> dict:
    """Motion runs on family plant ``index`` (as ``feedback_family.plant_run``)."""
    fam = draw_family_plant(index, family_seed)
    pp = fam.plant_parameters(seed=index)
    base = MotionProgram.standard()
    prog, _ = repeat_program(base, 2)
    n1, n, h = len(base.u_ref), len(prog.u_ref), prog.sample_period
    ext = extension_schedule(fam.parameters["arm_extension"], fam.arm_extension_final, n)
    runs = {"none": run_open_loop(pp, prog, extension=ext),
            "ramp": run_open_loop(pp, dataclasses.replace(
                prog, u_ref=linear_ramp(prog.u_ref, RAMP_SAMPLES)), extension=ext),
            "ff": run_closed_loop(pp, FeedForward(), prog, record=(), extension=ext)}
    for j, d in enumerate(designs):
        runs[f"or{j}"] = run_closed_loop(pp, PlantOracle(pp, d, ext), prog, record=("u_c",),
                                         extension=ext)
    rows = []
    for c in (0, 1):
        events = {e: k + c * n1 for e, k in base.events.items()}
        for e in EVENT_NAMES:
            k0, k1 = event_interval(events, e, n)
            k1 = min(k1, (c + 1) * n1)
            seg = slice(k0, k0 + J_SAMPLES)
            mt = {name: motion_time(r["velocity"], k0, k1, h) for name, r in runs.items()}
            rows.append({"cycle": "cold" if c == 0 else "warm", "event": e,
                         **{f"J_{name}": float(np.dot(r["y"][seg], r["y"][seg]))
                            for name, r in runs.items()},
                         **{f"delay_{name}": float(mt[name] - mt["none"]) for name in runs
                            if name != "none"}})
    return {"index": int(index), "events": rows,
            "noise_floor": float(J_SAMPLES * pp.noise_std ** 2),
            "uc_rms": [float(np.sqrt(np.mean(runs[f"or{j}"]["u_c"] ** 2)))
                       for j in range(len(designs))]}


def disturbance(index: int, designs: list[OracleDesign], short: bool = False,
                family_seed: int = 0) -> dict:
    """Disturbance runs on family plant ``index`` (as ``disturbance_family.one``)."""
    pp = dataclasses.replace(draw_family_plant(index, family_seed).plant_parameters(seed=index),
                             seed=index)
    prog = dist.program(short=short)
    n = len(prog.u_ref)
    d = {"base_acceleration": dist.floor_vibration(n, prog.sample_period, index),
         "probe_force": dist.probe_touches(prog)}
    wins = dist.windows(prog)
    ff = run_closed_loop(pp, FeedForward(), prog, record=(), disturbance=d)
    p_ff = dist.window_powers(ff["y"], wins)
    out = {"index": int(index), "windows": [w[0] for w in wins], "P_ff": p_ff.tolist(),
           "P_or": [], "physics": [physics(pp, des) for des in designs]}
    for des in designs:
        r = run_closed_loop(pp, PlantOracle(pp, des), prog, record=(), disturbance=d)
        out["P_or"].append(dist.window_powers(r["y"], wins).tolist())
    return out


def one(index: int, designs: list[OracleDesign], short: bool = False) -> dict:
    """Both studies on one plant."""
    return {"index": index, "motion": motion(index, designs),
            "disturbance": disturbance(index, designs, short)}


def _q(v: np.ndarray, ps: tuple = (0, 10, 50)) -> list[float]:
    return [float(np.percentile(v, p)) for p in ps]


def summarize(res: list[dict], weights: list[float]) -> dict:
    """p0 / p10 / median of every figure, per weight."""
    for r in res:
        pp = draw_family_plant(r["index"]).plant_parameters(seed=r["index"])
        r["bias_floor"] = float(J_SAMPLES * (pp.sensor_bias ** 2 + pp.noise_std ** 2))
    out: dict[str, Any] = {"plants": len(res), "weights": weights, "per_weight": []}
    for j, w in enumerate(weights):
        s: dict[str, Any] = {"control_weight": w}
        for cyc in ("cold", "warm"):
            ev = [e for r in res for e in r["motion"]["events"] if e["cycle"] == cyc]
            a = {k: np.array([e[k] for e in ev]) for k in ev[0] if k not in ("cycle", "event")}
            Jo = a[f"J_or{j}"]
            # what no controller removes from J: the sensor bias and the noise, 256 (b^2 + s^2)
            floor = np.array([r["bias_floor"] for r in res for e in r["motion"]["events"]
                              if e["cycle"] == cyc])
            s[cyc] = {"vs_none": _q(1 - Jo / a["J_none"]), "vs_ff": _q(1 - Jo / a["J_ff"]),
                      "floor_vs_ff": _q(1 - floor / a["J_ff"]),
                      "vs_ramp": _q(1 - Jo / a["J_ramp"]),
                      "ff_vs_none": _q(1 - a["J_ff"] / a["J_none"]),
                      "ramp_vs_none": _q(1 - a["J_ramp"] / a["J_none"]),
                      "delay_max_ms": float(1e3 * np.nanmax(a[f"delay_or{j}"])),
                      "delay_over_100ms": int(np.sum(a[f"delay_or{j}"] > 0.1 + 1e-9)),
                      "events": len(ev)}
        P_ff = np.concatenate([r["disturbance"]["P_ff"] for r in res])
        P_or = np.concatenate([r["disturbance"]["P_or"][j] for r in res])
        labels = [lab for r in res for lab in r["disturbance"]["windows"]]
        rest = np.array([lab.startswith("rest") for lab in labels])
        red = 1 - P_or / P_ff
        s["disturbance"] = {"all": _q(red), "rest": _q(red[rest]), "travel": _q(red[~rest]),
                            "per_plant_median": _q(np.array(
                                [np.median(1 - np.array(r["disturbance"]["P_or"][j])
                                           / np.array(r["disturbance"]["P_ff"])) for r in res])),
                            "windows": int(red.size),
                            "over_1.1": int(np.sum(P_or > 1.1 * P_ff))}
        ph = [dict(r["disturbance"]["physics"][j]) for r in res]
        for p in ph:
            if "floor_gain_at_mode" in p:
                # a mode's resonant peak scales as 1 / zeta: the damping that would give the
                # closed loop's peak
                p["zeta_equivalent"] = p["zeta_mode"] / p["floor_gain_at_mode"]
                p["f_peak_ratio"] = p["floor_f_peak"] / p["f_mode"]
        s["physics"] = {k: _q(np.array([p[k] for p in ph])) for k in ph[0]}
        s["uc_rms_V"] = _q(np.array([r["motion"]["uc_rms"][j] for r in res]))
        out["per_weight"].append(s)
    return out


def format_summary(s: dict) -> str:
    """Markdown tables of :func:`summarize`."""
    pct = lambda v: " / ".join(f"{100 * x:.1f}%" for x in v)  # noqa: E731
    lines = [f"{s['plants']} plants", "",
             "| weight r/v | cycle | vs none | vs ff | vs ramp | ff vs none | ramp vs none | "
             "1 - 256 (b^2 + s^2) / J_ff | max delay | delay > 100 ms |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for w in s["per_weight"]:
        for cyc in ("cold", "warm"):
            c = w[cyc]
            lines.append(f"| {w['control_weight']} | {cyc} | {pct(c['vs_none'])} | "
                         f"{pct(c['vs_ff'])} | {pct(c['vs_ramp'])} | {pct(c['ff_vs_none'])} | "
                         f"{pct(c['ramp_vs_none'])} | {pct(c['floor_vs_ff'])} | "
                         f"{c['delay_max_ms']:.1f} ms | "
                         f"{c['delay_over_100ms']} of {c['events']} |")
    lines += ["", "(p0 / p10 / median of J improvements over events)", "",
              "| weight r/v | power reduction vs ff: all windows | at rest | at speed | "
              "per-plant median | windows > 1.1 P_ff | zeta of mode 1, open loop (p10 / median) |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for w in s["per_weight"]:
        d, ph = w["disturbance"], w["physics"]
        lines.append(f"| {w['control_weight']} | {pct(d['all'])} | {pct(d['rest'])} | "
                     f"{pct(d['travel'])} | {pct(d['per_plant_median'])} | "
                     f"{d['over_1.1']} of {d['windows']} | "
                     f"{ph['zeta_mode'][1]:.3f} / {ph['zeta_mode'][2]:.3f} |")
    lines += ["", "(p0 / p10 / median of the power reduction over windows)", ""]
    if "floor_reduction" in s["per_weight"][0]["physics"]:
        lines += ["| weight r/v | analytic reduction at rest (p0/p10/median) | |H_cl/H_ol| at "
                  "mode 1 (median) | equivalent damping of mode 1 (p10/median) | peak "
                  "amplification (median, at f/f_mode) | share of P_ff within +-20% of mode 1 "
                  "(p10/median) |", "| --- | --- | --- | --- | --- | --- |"]
        for w in s["per_weight"]:
            ph = w["physics"]
            lines.append(f"| {w['control_weight']} | {pct(ph['floor_reduction'])} | "
                         f"{ph['floor_gain_at_mode'][2]:.3f} | {ph['zeta_equivalent'][1]:.3f} / "
                         f"{ph['zeta_equivalent'][2]:.3f} | {ph['floor_peak_amplification'][2]:.2f}"
                         f" ({ph['f_peak_ratio'][2]:.2f}) | {pct(ph['floor_mode_share'][1:])} |")
        lines.append("")
    ph = s["per_weight"][0]["physics"]
    lines += [
              f"first arm mode p0/p10/median {ph['f_mode'][0]:.1f} / {ph['f_mode'][1]:.1f} / "
              f"{ph['f_mode'][2]:.1f} Hz; servo {ph['f_servo'][0]:.1f} / {ph['f_servo'][1]:.1f} / "
              f"{ph['f_servo'][2]:.1f} Hz; loop delay {ph['delay_ms'][0]:.1f} / "
              f"{ph['delay_ms'][1]:.1f} / {ph['delay_ms'][2]:.1f} ms"]
    return "\n".join(lines)


def _indices(spec: str) -> list[int]:
    out: list[int] = []
    for part in spec.split(","):
        if ":" in part:
            a, b = part.split(":")
            out.extend(range(int(a), int(b)))
        else:
            out.append(int(part))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="0:40", help="indices, e.g. 0:40, 1000:1200, 1,5,7")
    ap.add_argument("--weights", default="0.01,0.1,1", help="relative LQ weights (comma list)")
    ap.add_argument("--vweights", default="0", help="relative velocity weights (comma list)")
    ap.add_argument("--pairs", default="", help="further weight/vweight pairs, e.g. 0.1/0,1/0")
    ap.add_argument("--input-noise", type=float, default=OracleDesign.input_noise)
    ap.add_argument("--short", action="store_true", help="the disturbance program's short variant")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--from-json", type=Path, help="summarise a saved --json file, run nothing")
    a = ap.parse_args(argv)
    if a.from_json:
        saved = json.loads(a.from_json.read_text())
        print(format_summary(summarize(saved["plants"], saved["summary"]["weights"])))
        return 0
    pairs = [(float(w), float(v)) for v in a.vweights.split(",") for w in a.weights.split(",")]
    pairs += [tuple(float(x) for x in p.split("/")) for p in a.pairs.split(",") if p]
    designs = [OracleDesign(control_weight=w, velocity_weight=v, input_noise=a.input_noise)
               for w, v in pairs]
    weights = [f"{w:g}/{v:g}" for w, v in pairs]
    idx = _indices(a.plants)
    t0 = time.perf_counter()
    if a.workers <= 1:
        res = [one(i, designs, a.short) for i in idx]
    else:
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=min(a.workers, 2), threads_per_worker=1,
                          dashboard_address=None) as cl, Client(cl) as client:
            res = client.gather(client.map(one, idx, designs=designs, short=a.short, pure=False))
    s = summarize(res, weights)
    print(f"plants {a.plants}, input_noise {a.input_noise}, {time.perf_counter() - t0:.0f} s")
    print(format_summary(s))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"summary": s, "plants": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
