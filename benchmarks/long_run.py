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
from pathlib import Path
from typing import Any

import numpy as np

from controller import ControllerParameters
from plant_models import CMMPlant, PlantParameters
from sac_fmu.testing.long_run import long_run, program_minute, revision, state_size, verdicts  # noqa: F401

__all__ = ["long_run", "long_run_fmu", "write_report", "program_minute"]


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
    rev = revision()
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
            "revision": rev}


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
        f"- revision: {r.get('revision') or revision()}",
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
