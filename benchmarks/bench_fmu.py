"""Median µs per controller ``doStep`` in fmpy and in libcosim (n_max = 8 build).

fmpy: ``setReal(y, u_ref)`` + ``setInteger(direction)`` + ``doStep`` +
``getReal(u)`` per sample, timed one sample at a time (median over the run).
Python alone: ``SupervisoryAdaptiveController.step`` on the same inputs (the
wrapper + adapter overhead is the difference). libcosim: one
``execution.step()`` of the controller alone with ``y``, ``u_ref`` and
``direction`` set by an override manipulator and ``u`` read from a
last-value observer (which reads every variable of the FMU after each step),
or from a time-series observer of ``u`` alone (timed per step).

Usage::

    python benchmarks/bench_fmu.py [--dist DIST] [--steps 3000]

Builds the FMUs into a temporary folder when ``--dist`` is not given.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

MI = "SupervisoryAdaptiveController"
H = 0.0025


def _inputs(n: int) -> tuple:
    k = np.arange(n)
    u_ref = np.where((k // 400) % 4 == 1, 1.0, np.where((k // 400) % 4 == 3, -1.0, 0.0))
    y = 0.05 * np.sin(0.31 * k) + 0.01 * np.random.default_rng(0).standard_normal(n)
    return y, u_ref, np.sign(u_ref).astype(int)


def bench_python(n: int, params: dict) -> np.ndarray:
    from controller import SupervisoryAdaptiveController

    c = SupervisoryAdaptiveController(**params)
    y, u_ref, d = _inputs(n)
    dt = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        c.step(float(y[k]), float(u_ref[k]), int(d[k]))
        dt[k] = time.perf_counter() - t0
    return dt * 1e6


def bench_fmpy(path: Path, n: int) -> tuple:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    params = {}
    for v in md.modelVariables:
        if v.causality == "parameter":
            params[v.name] = (float(v.start) if v.type == "Real" else int(v.start)
                              if v.type == "Integer" else v.start in (True, "true"))
    f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=MI,
                  instanceName="bench")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    y, u_ref, d = _inputs(n)
    vin, vd, vu = [vr["y"], vr["u_ref"]], [vr["direction"]], [vr["u"]]
    dt = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        f.setReal(vin, [float(y[k]), float(u_ref[k])])
        f.setInteger(vd, [int(d[k])])
        f.doStep(k * H, H)
        f.getReal(vu)
        dt[k] = time.perf_counter() - t0
    f.terminate()
    f.freeInstance()
    return dt * 1e6, params


def bench_libcosim(path: Path, n: int, observe_all: bool = True) -> np.ndarray:
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ex = CosimExecution.from_step_size(step_size=int(round(H * 1e9)))
    s = ex.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="ctl"))
    manip = CosimManipulator.create_override()
    ex.add_manipulator(manipulator=manip)
    if observe_all:
        # the last-value observer reads every variable of the FMU after each step
        obs = CosimObserver.create_last_value()
    else:
        from libcosimpy.CosimEnums import CosimVariableType

        obs = CosimObserver.create_time_series()
    ex.add_observer(observer=obs)
    if not observe_all:
        obs.start_time_series(s, vr["u"], CosimVariableType.REAL)
    y, u_ref, d = _inputs(n)
    dt = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        manip.slave_real_values(s, [vr["y"], vr["u_ref"]], [float(y[k]), float(u_ref[k])])
        manip.slave_integer_values(s, [vr["direction"]], [int(d[k])])
        if not ex.step():
            raise RuntimeError(f"libcosim step {k} failed")
        if observe_all:
            obs.last_real_values(s, [vr["u"]])
        else:
            obs.time_series_real_samples(s, vr["u"], k + 1, 1)
        dt[k] = time.perf_counter() - t0
    ex.stop()
    return dt * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", type=Path, default=None)
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as td:
        dist = args.dist
        if dist is None:
            from fmu_src.build import build_all

            dist = Path(td)
            build_all(dist, n_max=8)
        path = dist / f"{MI}.fmu"
        fm, params = bench_fmpy(path, args.steps)
        py = bench_python(args.steps, params)
        lc = bench_libcosim(path, args.steps)
        lcu = bench_libcosim(path, args.steps, observe_all=False)
    print(f"controller FMU, n_max = {params['n_max']}, {args.steps} samples, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'':28s} {'median':>8s} {'p10':>8s} {'p90':>8s}  (µs per sample)")
    for name, dt in (("Python controller.step", py), ("fmpy set+doStep+get u", fm),
                     ("libcosim, all observed", lc), ("libcosim, only u observed", lcu)):
        print(f"{name:28s} {np.median(dt):8.1f} {np.percentile(dt, 10):8.1f} "
              f"{np.percentile(dt, 90):8.1f}")
    print(f"fmpy overhead over Python (median difference): {np.median(fm) - np.median(py):.1f} µs")


if __name__ == "__main__":
    main()
