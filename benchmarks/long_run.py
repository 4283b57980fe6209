"""Long run: one simulated hour at 400 Hz (1.44 million samples) of repeated moves.

The Python controller (:class:`controller.SupervisoryAdaptiveController`,
default parameters) runs in closed loop with the Python plant
(:class:`plant_models.CMMPlant`, extended arm), with the contract's exchange
(the ``u`` computed from ``y(t_k)`` is applied over the next interval, as in
:func:`fmu_src.master.closed_loop`), over a motion program of
+X / -X moves repeated without end (6 s per cycle, 10 cycles per simulated
minute, so every minute sees exactly the same motion).  An uncontrolled plant
with the same seed (``u = u_ref``) runs alongside as the reference.

Checked, and written to ``results/long_run.md``:

* **finite**: ``u`` and every output each sample; the identifier's estimates
  of all orders (:meth:`controller.DDSIdentifier.theta_all`) every
  ``check_every`` samples;
* **positive definite**: :attr:`DDSIdentifier.positive_definite` after every
  sample, and every ``check_every`` samples two independent checks of the
  information matrix ``S``: ``numpy.linalg.cholesky`` succeeds and its
  smallest eigenvalue is at least the prior ``1 / info_init`` (stabilised
  forgetting guarantees ``S >= S0 = I / info_init``), and the smallest
  Cholesky pivot of the identifier is at least ``1 / info_init`` too;
* **memory**: once per simulated minute, the number of memory blocks held
  by Python's object allocator (``sys.getallocatedblocks``: every leaked
  Python object or numpy array header shows there), the number of objects
  tracked by the garbage collector, the resident-set peak
  (``resource.getrusage``) and the size of the controller's state (number of
  scalars and array elements in :meth:`get_state`, and bytes once serialized
  with :func:`fmu_src.state_codec.encode_state`; the byte count may move by a
  few bytes as counters gain digits).  ``--tracemalloc`` adds the heap in use
  from ``tracemalloc`` (about 10x slower).  Flat means no growth from minute
  2 to the end beyond a small tolerance;
* **J per minute** = ``sum y^2`` over the minute (V^2); the last minute must
  equal the first within 10%.  The first minute contains the cold start (the
  controller meets its first moves with no model), so the second minute's J
  is reported too.

Usage::

    python benchmarks/long_run.py [--minutes 60] [--seed 0] [--arm 1.0]
                                  [--check-every 100] [--out results/long_run.md]
    python benchmarks/long_run.py --fmu dist --minutes 10 [--out results/long_run_fmu.md]

``--fmu DIST`` runs the same program with the FMUs of ``DIST``
(``CMMPlant.fmu`` and ``SupervisoryAdaptiveController.fmu``, fmpy master of
:mod:`fmu_src.master`); the identifier is then checked once per simulated
minute from the serialized FMU state (decoded with
:mod:`fmu_src.state_codec`): its information matrix ``S`` and, as above,
finiteness, J per minute and memory.

Run time: about 25 s per simulated 10 min on this machine (the plant and
the controller are cheap while estimation is frozen); with ``--tracemalloc``
about 3.5 min per simulated 10 min.
"""
from __future__ import annotations

import argparse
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

__all__ = ["long_run", "write_report", "program_minute"]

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
    revision = _revision()   # of the code that runs (taken at the start)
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
            "program": prog.text, "revision": revision}


def _fmu_ident(raw: bytes) -> dict[str, Any]:
    """The identifier state inside a serialized controller FMU state."""
    import struct

    from fmu_src.state_codec import MAGIC, decode_state

    pos = len(MAGIC) + 2
    fields = []
    for _ in range(2):
        (n,) = struct.unpack_from(">H", raw, pos)
        fields.append(raw[pos + 2:pos + 2 + n].decode())
        pos += 2 + n
    return decode_state(raw, fields[0], fields[1])["model"]["ident"]


def long_run_fmu(dist: Path, minutes: int = 10, seed: int = 0, arm_extension: float = 1.0,
                 progress: bool = True) -> dict[str, Any]:
    """The long run through the FMUs (see the module docstring); same keys as :func:`long_run`."""
    from fmu_src import master as cosim

    params = ControllerParameters()
    h = params.sample_period
    prog = program_minute(h)
    n_min = len(prog.u_ref)
    J = np.zeros(minutes)
    J0 = np.zeros(minutes)
    ref = CMMPlant(PlantParameters(arm_extension=arm_extension, seed=seed))  # u = u_ref
    out0 = ref.outputs()
    rss = np.zeros(minutes)
    blocks = np.zeros(minutes, dtype=int)
    gc_objects = np.zeros(minutes, dtype=int)
    state_bytes = np.zeros(minutes, dtype=int)
    sizes = np.zeros(minutes, dtype=int)
    nonfinite = chol_fail = pd_fail = checks = 0
    min_eig = math.inf
    u_lo, u_hi = math.inf, -math.inf
    s0 = 1.0 / params.info_init
    revision = _revision()
    t_start = time.perf_counter()
    with cosim.open_plant(dist, "tunable", seed, arm_extension=arm_extension) as plant, \
            cosim.open_controller(dist, cosim.controller_start_values("default")) as ctl:
        for m in range(minutes):
            r = cosim.closed_loop(plant, ctl, prog.u_ref, prog.direction, h,
                                  record=("u_c", "y_pred2", "residual"))
            J[m] = float(np.dot(r["y"], r["y"]))
            for v in prog.u_ref:
                J0[m] += out0.y * out0.y
                out0 = ref.step(float(v), h)
            for key in ("u", "u_c", "y_pred2", "residual", "y"):
                nonfinite += int(np.count_nonzero(~np.isfinite(r[key])))
            u_lo, u_hi = min(u_lo, float(r["u"].min())), max(u_hi, float(r["u"].max()))
            st = ctl.fmu.getFMUstate()
            raw = bytes(ctl.fmu.serializeFMUstate(st))
            ctl.fmu.freeFMUstate(st)
            ident = _fmu_ident(raw)
            S = np.tril(np.asarray(ident["S"]))
            S = S + np.tril(S, -1).T
            checks += 1
            pd_fail += not bool(ident["positive_definite"])
            try:
                np.linalg.cholesky(S)
            except np.linalg.LinAlgError:
                chol_fail += 1
            min_eig = min(min_eig, float(np.linalg.eigvalsh(S)[0]) / s0)
            nonfinite += int(np.count_nonzero(~np.isfinite(S)))
            state_bytes[m] = len(raw)
            sizes[m] = state_size(ident)
            gc.collect()
            blocks[m] = sys.getallocatedblocks()
            gc_objects[m] = len(gc.get_objects())
            rss[m] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            if progress:
                print(f"minute {m + 1:3d}: J {J[m]:.6g} V^2, blocks {blocks[m]}, maxrss "
                      f"{rss[m] / 1024:.1f} MiB, state {len(raw)} B, "
                      f"{time.perf_counter() - t_start:.0f} s", flush=True)
    return {"J": J, "J_uncontrolled": J0, "heap_bytes": np.zeros(minutes),
            "maxrss_kib": rss, "state_bytes": state_bytes, "state_size": sizes,
            "blocks": blocks, "gc_objects": gc_objects, "nonfinite": nonfinite,
            "pd_failures": pd_fail, "chol_failures": chol_fail, "min_eig_ratio": min_eig,
            "min_pivot_ratio": math.nan, "checks": checks, "u_min": u_lo, "u_max": u_hi,
            "seconds": time.perf_counter() - t_start, "samples": minutes * n_min,
            "minutes": minutes, "seed": seed, "arm_extension": arm_extension, "params": params,
            "trace_memory": False, "program": prog.text, "fmu": str(dist),
            "revision": revision}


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


def _revision() -> str:
    """``git describe``-like revision of the checkout (``+dirty`` if controller/ or plant_models/ differ)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "controller",
                                "plant_models"], cwd=root, capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + (" + uncommitted changes in controller/ or plant_models/" if dirty else "")


def write_report(r: dict[str, Any], path: Path) -> str:
    """Write the Markdown report; returns its text."""
    v = verdicts(r)
    J, J0 = r["J"], r["J_uncontrolled"]
    fmu = r.get("fmu")
    lines = [
        "# Long run: controller + plant, " + (f"FMUs of {fmu} (fmpy)" if fmu else "Python")
        + ", closed loop",
        "",
        f"- {r['minutes']} simulated minutes at 400 Hz = {r['samples']} samples, "
        f"wall time {r['seconds']:.1f} s ({1e6 * r['seconds'] / r['samples']:.1f} us per sample "
        "for controller + plant + reference plant + checks"
        + (", tracemalloc on" if r["trace_memory"] else "") + ")",
        f"- generated by `python benchmarks/long_run.py --minutes {r['minutes']}"
        + (" --tracemalloc" if r["trace_memory"] else "")
        + (f" --fmu {fmu} --out {path}" if fmu else "") + "`",
        f"- revision: {r.get('revision') or _revision()}",
        f"- motion each minute: {r['program']}",
        f"- plant: CMMPlant, arm_extension {r['arm_extension']}, seed {r['seed']}; "
        "controller: project defaults (`ControllerParameters()`)",
        f"- u range over the run: [{r['u_min']:.4g}, {r['u_max']:.4g}] V "
        f"(limits [{r['params'].u_min}, {r['params'].u_max}])",
        "",
        "| criterion | result | figures |",
        "| --- | --- | --- |",
    ]
    for name, (ok, text) in v.items():
        lines.append(f"| {name} | {'PASS' if ok else 'FAIL'} | {text} |")
    lines += ["", "## Per minute", "",
              "| minute | J (V^2) | J uncontrolled (V^2) | J / uncontrolled | allocated blocks | "
              "gc objects | maxrss (MiB) | state (values / B) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    m = r["minutes"]
    show = sorted(set(list(range(min(m, 5))) + list(range(4, m, 5)) + [m - 1]))
    for i in show:
        lines.append(f"| {i + 1} | {J[i]:.6g} | {J0[i]:.6g} | {J[i] / J0[i]:.4f} | "
                     f"{r['blocks'][i]} | {r['gc_objects'][i]} | {r['maxrss_kib'][i] / 1024:.1f} | "
                     f"{r['state_size'][i]} / {r['state_bytes'][i]} |")
    text = "\n".join(lines) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--arm", type=float, default=1.0, help="plant arm_extension")
    ap.add_argument("--check-every", type=int, default=100)
    ap.add_argument("--tracemalloc", action="store_true", help="also trace the heap (slow)")
    ap.add_argument("--fmu", default=None, metavar="DIST",
                    help="run the FMUs of DIST instead of the Python classes")
    ap.add_argument("--out", default=None,
                    help="report (default results/long_run.md, with --fmu results/long_run_fmu.md)")
    args = ap.parse_args()
    if args.fmu:
        r = long_run_fmu(Path(args.fmu), args.minutes, args.seed, args.arm)
    else:
        r = long_run(args.minutes, args.seed, args.arm, args.check_every,
                     trace_memory=args.tracemalloc)
    if args.out is None:
        args.out = "results/long_run_fmu.md" if args.fmu else "results/long_run.md"
    print(write_report(r, Path(args.out)))


if __name__ == "__main__":
    main()
