"""The long-run check of the Python closed loop: finite, positive definite, flat, steady.

One run of :func:`long_run` is ``minutes`` simulated minutes at 400 Hz of the
Python controller (:class:`controller.SupervisoryAdaptiveController`) in
closed loop with the Python plant (:class:`plant_models.CMMPlant`) over
repeated +X / -X moves (:func:`program_minute`), with an uncontrolled plant
of the same seed beside it; :func:`verdicts` turns its figures into
pass/fail with the figure behind each. ``benchmarks/long_run.py`` runs the
hour (and the FMU variant) and writes the report; ``tests/test_long_run.py``
runs two minutes. The checks are described in ``benchmarks/long_run.py``.
"""
from __future__ import annotations

import gc
import math
import resource
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

from controller import ControllerParameters, SupervisoryAdaptiveController
from plant_models import CMMPlant, PlantParameters
from scenarios.motion import MotionProgram

__all__ = ["SAMPLES_PER_MINUTE", "program_minute", "state_size", "long_run", "verdicts",
           "revision"]

#: Samples per simulated minute at the default 400 Hz.
SAMPLES_PER_MINUTE = 24000


def program_minute(sample_period: float = 0.0025) -> MotionProgram:
    """One simulated minute of motion: 10 cycles of 1 s rest, +X 1.5 s, 1 s rest, -X 1.5 s, 1 s rest."""
    one = MotionProgram.standard(speed=1.0, move=1.5, rest=1.0, lead=1.0,
                                 sample_period=sample_period)
    n_cycle = len(one.u_ref)
    n_min = int(round(60.0 / sample_period))
    if n_min % n_cycle:
        raise ValueError(f"a cycle of {n_cycle} samples does not divide a minute of {n_min}")
    reps = n_min // n_cycle
    return MotionProgram(u_ref=np.tile(one.u_ref, reps), direction=np.tile(one.direction, reps),
                         events={}, sample_period=sample_period,
                         text=f"{reps} x ({one.text})")


def _info_checks(sac: SupervisoryAdaptiveController, s0: float) -> tuple[bool, float, float]:
    """Independent PD checks of the identifier's information matrix.

    Returns
    -------
    cholesky_ok : bool
        ``numpy.linalg.cholesky(S)`` succeeded.
    min_eig_ratio : float
        Smallest eigenvalue of ``S`` divided by ``1 / info_init`` (>= 1 expected).
    min_pivot_ratio : float
        Smallest Cholesky pivot of ``S_zz`` divided by ``1 / info_init``.
    """
    S = sac.ident.information
    try:
        np.linalg.cholesky(S)
        chol = True
    except np.linalg.LinAlgError:
        chol = False
    eig = float(np.linalg.eigvalsh(S)[0])
    return chol, eig / s0, sac.ident.min_pivot() / s0


def state_size(state: Any) -> int:
    """Number of scalars and array elements in a nested state (its structural size)."""
    if isinstance(state, dict):
        return sum(state_size(v) for v in state.values())
    if isinstance(state, (list, tuple)):
        return sum(state_size(v) for v in state)
    if isinstance(state, np.ndarray):
        return int(state.size)
    return 1


def long_run(minutes: int = 60, seed: int = 0, arm_extension: float = 1.0,
             check_every: int = 100, trace_memory: bool = False,
             params: ControllerParameters | None = None,
             progress: bool = True) -> dict[str, Any]:
    """Run the closed loop for ``minutes`` simulated minutes with the checks above.

    Parameters
    ----------
    minutes : int
        Simulated minutes (24000 samples each at 400 Hz).
    seed : int
        Plant noise seed (the uncontrolled reference uses the same).
    arm_extension : float
        Plant arm extension in [0, 1].
    check_every : int
        Samples between the information-matrix and estimate checks.
    trace_memory : bool
        Also measure the Python heap with ``tracemalloc`` (slow).
    params : ControllerParameters, optional
        Controller parameters (default: the project defaults).
    progress : bool
        Print one line per simulated minute.

    Returns
    -------
    dict
        ``J`` / ``J_uncontrolled`` (per minute, V^2, shape (minutes,)),
        ``blocks`` (``sys.getallocatedblocks``), ``gc_objects``,
        ``heap_bytes`` (tracemalloc, 0 if off), ``maxrss_kib``,
        ``state_size`` (scalars + array elements), ``state_bytes`` (per minute),
        ``nonfinite`` (count of samples with a non-finite output or estimate),
        ``pd_failures`` (samples with ``positive_definite`` False),
        ``chol_failures``, ``min_eig_ratio``, ``min_pivot_ratio`` (worst over
        the checks), ``checks`` (number of S checks), ``u_min``/``u_max``
        (extreme commands, V), ``seconds`` (wall time), ``samples``.
    """
    from fmu_src.state_codec import encode_state

    params = ControllerParameters() if params is None else params
    h = params.sample_period
    prog = program_minute(h)
    n_min = len(prog.u_ref)
    u_ref = [float(v) for v in prog.u_ref]
    dirs = [int(d) for d in prog.direction]
    pp = PlantParameters(arm_extension=arm_extension, seed=seed)
    sac = SupervisoryAdaptiveController(params)
    plant = CMMPlant(pp)
    ref = CMMPlant(pp)
    s0 = 1.0 / params.info_init
    J = np.zeros(minutes)
    J0 = np.zeros(minutes)
    heap = np.zeros(minutes)
    rss = np.zeros(minutes)
    state_bytes = np.zeros(minutes, dtype=int)
    sizes = np.zeros(minutes, dtype=int)
    blocks = np.zeros(minutes, dtype=int)
    gc_objects = np.zeros(minutes, dtype=int)
    nonfinite = pd_fail = chol_fail = checks = 0
    min_eig = min_piv = math.inf
    u_lo, u_hi = math.inf, -math.inf
    if trace_memory:
        tracemalloc.start(1)
    isfinite = math.isfinite
    ident = sac.ident
    rev = revision()   # of the code that runs (taken at the start)
    t_start = time.perf_counter()
    out = plant.outputs()
    out0 = ref.outputs()
    u_prev = 0.0
    for m in range(minutes):
        jm = 0.0
        jm0 = 0.0
        for k in range(n_min):
            y = out.y
            jm += y * y
            jm0 += out0.y * out0.y
            o = sac.step(y, u_ref[k], dirs[k])
            u = o["u"]
            if not (isfinite(u) and isfinite(o["y_pred2"]) and isfinite(o["residual"])):
                nonfinite += 1
            if u < u_lo:
                u_lo = u
            if u > u_hi:
                u_hi = u
            if not ident.positive_definite:
                pd_fail += 1
            if k % check_every == 0:
                if not (np.isfinite(ident.theta_all()).all() and np.isfinite(o["a"]).all()
                        and np.isfinite(o["b"]).all() and np.isfinite(o["loss"]).all()):
                    nonfinite += 1
                chol, eig, piv = _info_checks(sac, s0)
                checks += 1
                chol_fail += not chol
                min_eig = min(min_eig, eig)
                min_piv = min(min_piv, piv)
            # the contract's exchange: u computed from y(t_k) is applied over the
            # next interval (one sample of computation delay, as the FMU master)
            applied, u_prev = u_prev, u
            out = plant.step(applied, h)
            out0 = ref.step(u_ref[k], h)
        J[m] = jm
        J0[m] = jm0
        if trace_memory:
            heap[m] = tracemalloc.get_traced_memory()[0]
        rss[m] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        st = sac.get_state()
        state_bytes[m] = len(encode_state(st, "SupervisoryAdaptiveController", "x"))
        sizes[m] = state_size(st)
        del st
        gc.collect()
        blocks[m] = sys.getallocatedblocks()
        gc_objects[m] = len(gc.get_objects())
        if progress:
            print(f"minute {m + 1:3d}: J {jm:.6g} V^2 (uncontrolled {jm0:.6g}), blocks "
                  f"{blocks[m]}, gc objects {gc_objects[m]}, heap {heap[m] / 1e6:.3f} MB, "
                  f"maxrss {rss[m] / 1024:.1f} MiB, state {sizes[m]} values / "
                  f"{state_bytes[m]} B, {time.perf_counter() - t_start:.0f} s", flush=True)
    seconds = time.perf_counter() - t_start
    if trace_memory:
        tracemalloc.stop()
    return {"J": J, "J_uncontrolled": J0, "heap_bytes": heap, "maxrss_kib": rss,
            "state_bytes": state_bytes, "state_size": sizes, "blocks": blocks,
            "gc_objects": gc_objects, "nonfinite": nonfinite, "pd_failures": pd_fail,
            "chol_failures": chol_fail, "min_eig_ratio": min_eig, "min_pivot_ratio": min_piv,
            "checks": checks, "u_min": u_lo, "u_max": u_hi, "seconds": seconds,
            "samples": minutes * n_min, "minutes": minutes, "seed": seed,
            "arm_extension": arm_extension, "params": params, "trace_memory": trace_memory,
            "program": prog.text, "revision": rev}


def verdicts(r: dict[str, Any], j_tol: float = 0.10, heap_tol_bytes: float = 256e3,
             block_tol: int = 1000) -> dict[str, tuple[bool, str]]:
    """Pass/fail of each criterion with the figure behind it.

    Memory is "flat" when from minute 2 (after the first models are built)
    to the last minute the allocated blocks grow by less than ``block_tol``,
    the garbage-collected objects by less than ``block_tol``, and (with
    tracemalloc) the heap by less than ``heap_tol_bytes``, and the state does
    not grow: its largest structural size (and serialized size, within 64
    bytes) over the second half of the run is at most the largest over the
    first half.  (The state's structure varies a little in time: the
    estimator snapshots kept while estimation is frozen come and go.)
    """
    J = r["J"]
    out: dict[str, tuple[bool, str]] = {}
    out["finite"] = (r["nonfinite"] == 0, f"{r['nonfinite']} non-finite samples/checks")
    pd_ok = r["pd_failures"] == 0 and r["chol_failures"] == 0 and r["min_eig_ratio"] >= 1 - 1e-9
    where = (f"{r['checks']} per-minute checks of the serialized FMU state"
             if r.get("fmu") else f"{r['samples']} samples")
    out["positive definite"] = (pd_ok, (
        f"positive_definite False on {r['pd_failures']} of {where}; "
        f"cholesky(S) failed {r['chol_failures']} of {r['checks']} checks; "
        f"min eig(S) = {r['min_eig_ratio']:.6g} / info_init"
        + ("" if math.isnan(r["min_pivot_ratio"])
           else f", min pivot = {r['min_pivot_ratio']:.6g} / info_init")))
    if r["minutes"] >= 2:
        i0 = 1
        heap_growth = r["heap_bytes"][-1] - r["heap_bytes"][i0]
        half = max(1, r["minutes"] // 2)
        st_growth = int(r["state_bytes"][half:].max() - r["state_bytes"][:half].max())
        size_growth = int(r["state_size"][half:].max() - r["state_size"][:half].max())
        blk = int(r["blocks"][-1] - r["blocks"][i0])
        obj = int(r["gc_objects"][-1] - r["gc_objects"][i0])
        rss_growth = (r["maxrss_kib"][-1] - r["maxrss_kib"][i0]) / 1024
        mem_ok = ((not r["trace_memory"] or heap_growth < heap_tol_bytes) and size_growth <= 0
                  and st_growth < 64 and blk < block_tol and obj < block_tol)
        out["memory flat"] = (mem_ok, (
            f"minute 2 -> {r['minutes']}: allocated blocks {blk:+d}, gc objects {obj:+d} "
            f"(tolerance {block_tol}); maxrss {rss_growth:+.2f} MiB; largest state, second "
            f"half minus first half: {size_growth:+d} values, {st_growth:+d} B serialized "
            f"(range {int(r['state_size'].min())}-{int(r['state_size'].max())} values)"
            + (f"; tracemalloc heap {heap_growth / 1e3:+.1f} kB" if r["trace_memory"] else "")))
    rel = abs(J[-1] - J[0]) / J[0]
    out["J last vs first minute"] = (rel <= j_tol, (
        f"J first {J[0]:.6g}, last {J[-1]:.6g} V^2: {100 * rel:.2f}% (tolerance {100 * j_tol:.0f}%)"))
    if len(J) >= 3:
        rel2 = abs(J[-1] - J[1]) / J[1]
        out["J last vs second minute"] = (rel2 <= j_tol, (
            f"J second {J[1]:.6g}, last {J[-1]:.6g} V^2: {100 * rel2:.2f}% "
            "(the first minute holds the cold start)"))
    return out


def revision() -> str:
    """``git describe``-like revision of the checkout (``+dirty`` if controller/ or plant_models/ differ)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "controller",
                                "plant_models"], cwd=root, capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + (" + uncommitted changes in controller/ or plant_models/" if dirty else "")
