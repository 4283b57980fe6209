"""Real-time headroom of the co-simulation (issue 7), in one run, side by side.

Measured at ``n_max`` = 4, 8, 12, 16 (controller FMU built at each capacity
with :func:`fmu_src.build.build_all`; controller parameters = the project
defaults with ``n_max = N`` and ``n_init = min(12, N)``), on the motion
program :meth:`scenarios.motion.MotionProgram.standard` run twice (5000
samples at 400 Hz), extended arm (``CMMPlant_extended``), plant seed 1:

1. **identifier update**: :meth:`controller.DDSIdentifier.update` alone, a
   fresh identifier fed with the ``(y, w)`` sequence of every update of the
   controller's identifier in the Python closed loop (recorded there), timed
   per call;
2. **controller step**: :meth:`controller.SupervisoryAdaptiveController.step`
   in closed loop with the Python plant :class:`plant_models.CMMPlant`
   (only the controller step is timed);
3. **controller FMU doStep in fmpy**: ``setReal(y, u_ref)`` +
   ``setInteger(direction)`` + ``doStep`` + ``getReal(u)`` per sample with
   fmpy's ``FMU2Slave`` methods (as ``benchmarks/bench_fmu.py``), fed with
   the closed-loop ``y`` of the Python run (so the FMU takes the same path
   as in the closed loop);
4. **plant FMU doStep in fmpy**: ``setReal(u)`` + ``doStep`` +
   ``getReal(y, velocity, position)``, fed with the closed-loop ``u``;
5. **closed loop**: both FMUs under the fmpy master
   :func:`fmu_src.master.closed_loop` (the contract's Jacobi exchange, its default; recording ``u_s``,
   ``u_c``, ``mode`` as :func:`fmu_src.master.run_controlled` does), the
   whole run timed (wall clock and the CPU time of the calling thread, in
   which both FMUs' Python code runs) and divided by the
   number of samples.

For 1-4 the figure is the median per call over the run; "mean" is the run's
total over its samples (what throughput sees: the estimating samples, where
the model and the law are rebuilt, cost more than the median). Every
measurement is repeated (``--repeats``) and the median over the repeats is
reported. Samples per second = 1 / (µs per sample); multiple of real time =
``2500 µs / (µs per sample)`` (400 Hz).

Also written to ``results/speed.md``:

* the exponent ``p`` of ``cost ∝ n_max^p`` fitted by least squares on
  ``log cost`` against ``log n_max`` (4..16), per column;
* flatness over run length: one simulated hour (1.44 million samples) of
  the Python controller + Python plant at n_max = 8 (moves repeated each
  6 s), wall and CPU time per simulated minute, and every step timed in the
  first and last minute (per-step medians);
* a breakdown of one closed-loop sample through the FMUs (n_max = 8) by FMI
  call, timed per call without a profiler, and a cProfile of the closed loop
  (own time grouped by component: master, FMI adapter, controller, plant,
  numpy / builtins).

Nothing here is a test: timing depends on the machine's load (2 shared
cores); the load average is written beside the figures.

Usage::

    python benchmarks/bench_speed.py [--repeats 3] [--minutes 60] [--out results/speed.md]
    python benchmarks/bench_speed.py --quick        # 1 repeat, n_max 8 only, 2 minutes
"""
from __future__ import annotations

import argparse
import cProfile
import inspect
import math
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller import ControllerParameters, DDSIdentifier, SupervisoryAdaptiveController  # noqa: E402
from plant_models import CMMPlant, PlantParameters  # noqa: E402
from fmu_src import master as cosim  # noqa: E402
from scenarios.closed_loop import repeat_program  # noqa: E402
from scenarios.motion import MotionProgram  # noqa: E402

H = 0.0025
ARM = "extended"
SEED = 1
REAL_TIME_US = H * 1e6
RECORD = ("u_s", "u_c", "mode")
#: Targets of issue 7 at n_max = 8 (µs per sample; closed loop as a multiple of real time).
TARGETS = {"ident": 25.0, "ctrl": 50.0, "cfmu": 60.0, "loop_x": 40.0}


def controller_parameters(n_max: int) -> ControllerParameters:
    """The project defaults at capacity ``n_max`` (``n_init = min(default, n_max)``)."""
    d = ControllerParameters.preset("default")
    return ControllerParameters.preset("default", n_max=n_max, n_init=min(d.n_init, n_max))


def program() -> MotionProgram:
    prog, _ = repeat_program(MotionProgram.standard(), 2)
    return prog


class _RecordingIdent:
    """Proxy of the controller's identifier that records the ``(y, w)`` of each update."""

    def __init__(self, ident: DDSIdentifier, log: list) -> None:
        object.__setattr__(self, "_ident", ident)
        object.__setattr__(self, "_log", log)

    def update(self, y: float, u: float) -> None:
        self._log.append((y, u))
        self._ident.update(y, u)

    def __getattr__(self, name: str):
        return getattr(self._ident, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._ident, name, value)


def python_closed_loop(n_max: int, prog: MotionProgram, record_ident: bool = False) -> dict:
    """Python controller + Python plant; every controller step timed (µs)."""
    sac = SupervisoryAdaptiveController(controller_parameters(n_max))
    log: list = []
    if record_ident:
        sac.ident = _RecordingIdent(sac.ident, log)
    plant = CMMPlant(PlantParameters(arm_extension=1.0, seed=SEED))
    out = plant.outputs()
    n = len(prog.u_ref)
    u_ref = [float(v) for v in prog.u_ref]
    dirs = [int(d) for d in prog.direction]
    ys = np.empty(n)
    us = np.empty(n)
    dt = np.empty(n)
    est = np.empty(n, dtype=bool)
    clock = time.perf_counter_ns
    step = sac.step
    pstep = plant.step
    for k in range(n):
        y = out.y
        t0 = clock()
        o = step(y, u_ref[k], dirs[k])
        dt[k] = clock() - t0
        ys[k] = y
        est[k] = o["estimating"]
        u = o["u"]
        us[k] = u
        out = pstep(u, H)
    return {"dt": dt * 1e-3, "y": ys, "u": us, "ident_log": log, "estimating": est}


def bench_identifier(n_max: int, log: list) -> np.ndarray:
    """Per-call µs of DDSIdentifier.update on the recorded closed-loop sequence."""
    p = controller_parameters(n_max)
    ident = DDSIdentifier(n_max, p.forgetting, p.info_init)
    dt = np.empty(len(log))
    clock = time.perf_counter_ns
    upd = ident.update
    for i, (y, w) in enumerate(log):
        t0 = clock()
        upd(y, w)
        dt[i] = clock() - t0
    return dt * 1e-3


def _fmpy_slave(path: Path, name: str, start: dict):
    """An initialised fmpy FMU2Slave (convenience API), its value references, unzip dir."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    kind = {v.name: v.type for v in md.modelVariables}
    unzip = extract(str(path), unzipdir=tempfile.mkdtemp(prefix="sacbench_"))
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    for k, v in start.items():
        {"Real": lambda: f.setReal([vr[k]], [float(v)]),
         "Integer": lambda: f.setInteger([vr[k]], [int(v)]),
         "Boolean": lambda: f.setBoolean([vr[k]], [bool(v)])}[kind[k]]()
    f.enterInitializationMode()
    f.exitInitializationMode()
    return f, vr, unzip


def _close(f, unzip: str) -> None:
    import shutil

    f.terminate()
    f.freeInstance()
    shutil.rmtree(unzip, ignore_errors=True)


def bench_controller_fmu(dist: Path, n_max: int, prog: MotionProgram, ys: np.ndarray) -> np.ndarray:
    f, vr, unzip = _fmpy_slave(dist / cosim.CONTROLLER_FMU, "bench_ctl",
                               controller_parameters(n_max).as_dict())
    vin, vd, vu = [vr["y"], vr["u_ref"]], [vr["direction"]], [vr["u"]]
    u_ref = [float(v) for v in prog.u_ref]
    dirs = [int(d) for d in prog.direction]
    n = len(u_ref)
    dt = np.empty(n)
    clock = time.perf_counter_ns
    setReal, setInteger, doStep, getReal = f.setReal, f.setInteger, f.doStep, f.getReal
    for k in range(n):
        t0 = clock()
        setReal(vin, [float(ys[k]), u_ref[k]])
        setInteger(vd, [dirs[k]])
        doStep(k * H, H)
        getReal(vu)
        dt[k] = clock() - t0
    _close(f, unzip)
    return dt * 1e-3


def bench_plant_fmu(dist: Path, us: np.ndarray) -> np.ndarray:
    f, vr, unzip = _fmpy_slave(dist / cosim.PLANT_FMUS[ARM], "bench_plant", {"seed": SEED})
    vu, vout = [vr["u"]], [vr["y"], vr["velocity"], vr["position"]]
    n = len(us)
    dt = np.empty(n)
    clock = time.perf_counter_ns
    setReal, doStep, getReal = f.setReal, f.doStep, f.getReal
    for k in range(n):
        t0 = clock()
        setReal(vu, [float(us[k])])
        doStep(k * H, H)
        getReal(vout)
        dt[k] = clock() - t0
    _close(f, unzip)
    return dt * 1e-3


def bench_closed_loop(dist: Path, n_max: int, prog: MotionProgram,
                      profile: cProfile.Profile | None = None) -> tuple[float, float, float, dict]:
    """Wall and CPU µs per sample of one closed-loop run through both FMUs.

    Returns ``(wall, thread_cpu, other_cpu, result)``, the first three in µs
    per sample: ``thread_cpu`` is the calling thread's CPU time
    (``time.thread_time``; the FMUs' Python code runs in it), ``other_cpu``
    that of the process's other threads (OpenBLAS workers that spin after the
    plant's start-up matrix exponentials), ``result`` what
    :func:`fmu_src.master.closed_loop` returned.
    """
    plant = cosim.open_plant(dist, ARM, seed=SEED)
    ctl = cosim.open_controller(dist, controller_parameters(n_max).as_dict())
    try:
        n = len(prog.u_ref)
        w0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
        if profile is not None:
            profile.enable()
        r = cosim.closed_loop(plant, ctl, prog.u_ref, prog.direction, H, record=RECORD)
        if profile is not None:
            profile.disable()
        w1, c1, p1 = time.perf_counter(), time.thread_time(), time.process_time()
    finally:
        ctl.close()
        plant.close()
    return (w1 - w0) / n * 1e6, (c1 - c0) / n * 1e6, ((p1 - p0) - (c1 - c0)) / n * 1e6, r


def closed_loop_breakdown(dist: Path, n_max: int, prog: MotionProgram) -> list:
    """Median and mean µs of each FMI call of the closed-loop sample (same calls as cosim)."""
    plant = cosim.open_plant(dist, ARM, seed=SEED)
    ctl = cosim.open_controller(dist, controller_parameters(n_max).as_dict())
    names = ["plant getReal(y, velocity, position)", "controller setReal(y, u_ref)",
             "controller setInteger(direction)", "controller doStep",
             "controller getReal(u, u_s, u_c)", "controller getInteger(mode)",
             "plant setReal(u)", "plant doStep"]
    try:
        p_out = plant.port(["y", "velocity", "position"])
        p_in = plant.port(["u"])
        c_in = ctl.port(["y", "u_ref"])
        c_dir = ctl.port(["direction"])
        c_real = ctl.port(["u", "u_s", "u_c"])
        c_int = ctl.port(["mode"])
        n = len(prog.u_ref)
        u_ref = [float(v) for v in prog.u_ref]
        dirs = [int(d) for d in prog.direction]
        T = np.empty((n, len(names)))
        c = time.perf_counter_ns
        for k in range(n):
            t0 = c()
            yp = p_out.get()
            t1 = c()
            c_in.set((yp[0], u_ref[k]))
            t2 = c()
            c_dir.set((dirs[k],))
            t3 = c()
            ctl.do_step(H)
            t4 = c()
            u = c_real.get()[0]
            t5 = c()
            c_int.get()
            t6 = c()
            p_in.set((u,))
            t7 = c()
            plant.do_step(H)
            t8 = c()
            T[k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6, t8 - t7)
    finally:
        ctl.close()
        plant.close()
    T *= 1e-3
    return [(nm, float(np.median(T[:, i])), float(T[:, i].mean())) for i, nm in enumerate(names)]


def _component(filename: str, func: str) -> str:
    if filename.endswith("master.py"):
        if func in ("get", "set", "do_step"):
            # the FMU's Python code called from inside is profiled separately:
            # what remains is ctypes, the status forwarder and pythonfmu's C++
            return "FMI call overhead (ctypes + C wrappers; own time of cosim's port calls)"
        return "master loop (fmu_src/master.py closed_loop)"
    if "fmi_base" in filename or filename.endswith("_slave.py") or "slave" in filename.rsplit("/", 1)[-1]:
        return "FMI adapter (fmi_base, *_slave)"
    if "/controller/" in filename:
        return "controller (" + filename.rsplit("/", 1)[-1] + ")"
    if "/plant_models/" in filename:
        return "plant (" + filename.rsplit("/", 1)[-1] + ")"
    if "fmpy" in filename or "ctypes" in filename:
        return "fmpy / ctypes"
    return "numpy / builtins / other"


def profile_table(prof: cProfile.Profile, n: int) -> tuple[list, list]:
    """Own time per component and the top functions, in µs per sample."""
    st = pstats.Stats(prof)
    by_comp: dict[str, float] = {}
    funcs = []
    for (fn, line, name), (cc, nc, tt, ct, callers) in st.stats.items():
        comp = _component(fn, name)
        by_comp[comp] = by_comp.get(comp, 0.0) + tt
        funcs.append((tt, ct, nc, f"{fn.rsplit('/', 1)[-1]}:{line}({name})"))
    total = sum(by_comp.values())
    comps = sorted(((c, t / n * 1e6, t / total) for c, t in by_comp.items()), key=lambda r: -r[1])
    funcs.sort(reverse=True)
    top = [(name, tt / n * 1e6, ct / n * 1e6, nc) for tt, ct, nc, name in funcs[:15]]
    return comps, top


def flatness(minutes: int, n_max: int = 8) -> dict:
    """Python controller + Python plant over ``minutes`` simulated minutes.

    Moves repeated every 6 s (1 s rest, +X 1.5 s, 1 s rest, -X 1.5 s, 1 s
    rest): every minute sees the same motion. Wall and CPU time per minute;
    every step (controller + plant) timed in the first and the last minute.
    """
    cyc = MotionProgram.standard(move=1.5, rest=1.0, lead=1.0)
    u_cyc = [float(v) for v in cyc.u_ref]
    d_cyc = [int(v) for v in cyc.direction]
    per_min = int(round(60.0 / H))
    L = len(u_cyc)
    sac = SupervisoryAdaptiveController(controller_parameters(n_max))
    plant = CMMPlant(PlantParameters(arm_extension=1.0, seed=SEED))
    out = plant.outputs()
    step, pstep = sac.step, plant.step
    wall, cpu = [], []
    first = last = None
    clock = time.perf_counter_ns
    for m in range(minutes):
        timed = m == 0 or m == minutes - 1
        dt = np.empty(per_min) if timed else None
        w0, c0 = time.perf_counter(), time.thread_time()
        k0 = m * per_min
        for j in range(per_min):
            i = (k0 + j) % L
            if timed:
                t0 = clock()
                o = step(out.y, u_cyc[i], d_cyc[i])
                out = pstep(o["u"], H)
                dt[j] = clock() - t0
            else:
                o = step(out.y, u_cyc[i], d_cyc[i])
                out = pstep(o["u"], H)
        wall.append((time.perf_counter() - w0) / per_min * 1e6)
        cpu.append((time.thread_time() - c0) / per_min * 1e6)
        if m == 0:
            first = dt * 1e-3
        if m == minutes - 1:
            last = dt * 1e-3
        if not math.isfinite(o["u"]):
            raise RuntimeError(f"non-finite u in minute {m + 1}")
    return {"wall": wall, "cpu": cpu, "first": first, "last": last, "minutes": minutes,
            "cycle_samples": L}


def plant_startup() -> float:
    """ms of the first 3 steps of a new CMMPlant (step maps built with scipy's expm, cached)."""
    plant = CMMPlant(PlantParameters(arm_extension=1.0, seed=SEED))
    t0 = time.perf_counter()
    for _ in range(3):
        plant.step(0.0, H)
    return (time.perf_counter() - t0) * 1e3


def fit_exponent(ns: list, costs: list) -> float:
    """Least-squares slope of log(cost) on log(n_max)."""
    if len(ns) < 2:
        return float("nan")
    return float(np.polyfit(np.log(ns), np.log(costs), 1)[0])


def _med(runs: list) -> float:
    return float(np.median(runs))


def _rev() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "controller", "plant_models",
                                "fmu_src"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.strip()
        return rev + (" + uncommitted changes in controller/, plant_models/ or fmu_src/" if dirty else "")
    except Exception:  # noqa: BLE001
        return "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n-max", type=int, nargs="+", default=[4, 8, 12, 16])
    ap.add_argument("--minutes", type=int, default=60, help="flatness run length (simulated)")
    ap.add_argument("--quick", action="store_true", help="1 repeat, n_max 8, 2 minutes")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "speed.md")
    args = ap.parse_args()
    if args.quick:
        args.repeats, args.n_max, args.minutes = 1, [8], 2
    prog = program()
    n = len(prog.u_ref)
    load0 = os.getloadavg()
    rows = {}
    extra = {}
    with tempfile.TemporaryDirectory(prefix="sac_speed_") as td:
        from fmu_src.build import build_all

        for N in args.n_max:
            dist = Path(td) / f"n{N}"
            print(f"n_max {N}: building the FMUs", file=sys.stderr)
            build_all(dist, n_max=N)
            r = {k: [] for k in ("ident", "ident_mean", "ctrl", "ctrl_mean", "cfmu", "cfmu_mean",
                                 "pfmu", "pfmu_mean", "loop", "loop_cpu", "ctrl_est",
                                 "ctrl_frozen", "est_frac", "loop_other")}
            for rep in range(args.repeats):
                print(f"n_max {N}: repeat {rep + 1}/{args.repeats}", file=sys.stderr)
                py = python_closed_loop(N, prog, record_ident=True)
                d = bench_identifier(N, py["ident_log"])
                r["ident"].append(np.median(d))
                r["ident_mean"].append(d.mean())
                py = python_closed_loop(N, prog)  # timed without the recording proxy
                r["ctrl"].append(np.median(py["dt"]))
                r["ctrl_mean"].append(py["dt"].mean())
                e = py["estimating"]
                r["ctrl_est"].append(np.median(py["dt"][e]) if e.any() else math.nan)
                r["ctrl_frozen"].append(np.median(py["dt"][~e]) if (~e).any() else math.nan)
                r["est_frac"].append(e.mean())
                d = bench_controller_fmu(dist, N, prog, py["y"])
                r["cfmu"].append(np.median(d))
                r["cfmu_mean"].append(d.mean())
                d = bench_plant_fmu(dist, py["u"])
                r["pfmu"].append(np.median(d))
                r["pfmu_mean"].append(d.mean())
                w, c, other, _ = bench_closed_loop(dist, N, prog)
                r["loop"].append(w)
                r["loop_cpu"].append(c)
                r["loop_other"].append(other)
            rows[N] = {k: _med(v) for k, v in r.items()}
            rows[N]["ident_updates"] = len(py["ident_log"]) or None
            if N == 8 or N == args.n_max[0] and 8 not in args.n_max:
                extra["n"] = N
                extra["breakdown"] = closed_loop_breakdown(dist, N, prog)
                prof = cProfile.Profile()
                w, c, _, _ = bench_closed_loop(dist, N, prog, profile=prof)
                extra["profile_wall"] = w
                extra["profile"] = profile_table(prof, n)
    print(f"flatness: {args.minutes} simulated minutes", file=sys.stderr)
    flat = flatness(args.minutes)
    extra["plant_startup_ms"] = float(np.median([plant_startup() for _ in range(3)]))
    load1 = os.getloadavg()
    write_report(args, rows, extra, flat, n, load0, load1)


def write_report(args, rows: dict, extra: dict, flat: dict, n: int, load0, load1) -> None:
    import numpy
    L = []
    L.append("# Speed: real-time headroom of the co-simulation (issue 7)")
    L.append("")
    L.append(f"Generated by `python benchmarks/bench_speed.py{' --quick' if args.quick else ''}` "
             f"(revision {_rev()}); python {sys.version.split()[0]}, numpy {numpy.__version__}, "
             f"OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}. "
             f"Load average (1 min) of this 2-core shared machine before / after: "
             f"{load0[0]:.2f} / {load1[0]:.2f} (other jobs share the cores: wall-clock figures "
             "rise with the load; the closed loop's CPU time, of the thread that runs both "
             "FMUs, is given too).")
    L.append("")
    L.append(f"Run: motion program `MotionProgram.standard()` x 2 = {n} samples at 400 Hz, "
             f"arm {ARM}, plant seed {SEED}; controller = project defaults with n_max = N, "
             f"n_init = min(12, N); {args.repeats} repeat(s), the median over the repeats is "
             "reported. Per-call columns: median µs per call over the run (mean = run total / "
             "samples in brackets). Closed loop: both FMUs under the fmpy master "
             "`fmu_src.master.closed_loop` (exchange "
             f"{inspect.signature(cosim.closed_loop).parameters['exchange'].default!r}, the "
             "default; recording u_s, u_c, mode), whole run timed.")
    L.append("")
    L.append("| n_max | identifier update µs | controller step µs | controller FMU doStep µs "
             "(fmpy) | plant FMU doStep µs (fmpy) | closed loop µs/sample (wall) | closed loop "
             "µs/sample (CPU) | closed loop samples/s | closed loop x real time |")
    L.append("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for N, r in rows.items():
        L.append(f"| {N} | {r['ident']:.1f} ({r['ident_mean']:.1f}) | {r['ctrl']:.1f} "
                 f"({r['ctrl_mean']:.1f}) | {r['cfmu']:.1f} ({r['cfmu_mean']:.1f}) | "
                 f"{r['pfmu']:.1f} ({r['pfmu_mean']:.1f}) | {r['loop']:.1f} | {r['loop_cpu']:.1f} "
                 f"| {1e6 / r['loop']:.0f} | {REAL_TIME_US / r['loop']:.1f} |")
    L.append("")
    L.append("Samples per second of each component alone (1e6 / median µs) and as a multiple "
             "of real time (2500 µs / median µs):")
    L.append("")
    L.append("| n_max | identifier update | controller step | controller FMU doStep | "
             "plant FMU doStep | closed loop |")
    L.append("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for N, r in rows.items():
        cells = [f"{1e6 / r[k]:.0f}/s = {REAL_TIME_US / r[k]:.0f}x"
                 for k in ("ident", "ctrl", "cfmu", "pfmu", "loop")]
        L.append(f"| {N} | " + " | ".join(cells) + " |")
    L.append("")
    L.append("The controller's path depends on n_max (with n_init = n_max up to 12 the model "
             "in use, the freezing and the transient mode differ), so its cost per run is not a "
             "function of n_max alone: split by samples with estimation running (identifier, "
             "order test, model and law rebuilt every model_interval samples) and frozen:")
    L.append("")
    L.append("| n_max | estimating samples | controller step µs, estimating (median) | "
             "controller step µs, frozen (median) |")
    L.append("| ---: | ---: | ---: | ---: |")
    for N, r in rows.items():
        L.append(f"| {N} | {r['est_frac']:.0%} | {r['ctrl_est']:.1f} | {r['ctrl_frozen']:.1f} |")
    L.append("")
    ns = list(rows)
    if len(ns) >= 2:
        L.append("Fitted exponent p of cost ∝ n_max^p (least squares on logs, n_max = "
                 f"{', '.join(map(str, ns))}):")
        L.append("")
        L.append("| quantity | p (medians) | p (means) |")
        L.append("| --- | ---: | ---: |")
        for key, label in (("ident", "identifier update"), ("ctrl", "controller step"),
                           ("ctrl_est", "controller step, estimating samples"),
                           ("cfmu", "controller FMU doStep"), ("pfmu", "plant FMU doStep")):
            means = [rows[N].get(key + "_mean") for N in ns]
            pm = f"{fit_exponent(ns, means):.2f}" if None not in means else "-"
            L.append(f"| {label} | {fit_exponent(ns, [rows[N][key] for N in ns]):.2f} | {pm} |")
        L.append(f"| closed loop (wall / CPU) | {fit_exponent(ns, [rows[N]['loop'] for N in ns]):.2f}"
                 f" | {fit_exponent(ns, [rows[N]['loop_cpu'] for N in ns]):.2f} |")
        L.append("")
    if 8 in rows:
        r = rows[8]
        x = REAL_TIME_US / r["loop"]
        xc = REAL_TIME_US / r["loop_cpu"]
        L.append("## Targets at n_max = 8")
        L.append("")
        L.append("| target | measured | met |")
        L.append("| --- | --- | --- |")
        L.append(f"| identifier update <= {TARGETS['ident']:.0f} µs | {r['ident']:.1f} µs median "
                 f"({r['ident_mean']:.1f} mean) | {'yes' if r['ident'] <= TARGETS['ident'] else 'no'} |")
        L.append(f"| controller step <= {TARGETS['ctrl']:.0f} µs | {r['ctrl']:.1f} µs median "
                 f"({r['ctrl_mean']:.1f} mean) | {'yes' if r['ctrl'] <= TARGETS['ctrl'] else 'no'} |")
        L.append(f"| controller FMU doStep <= {TARGETS['cfmu']:.0f} µs | {r['cfmu']:.1f} µs median "
                 f"({r['cfmu_mean']:.1f} mean) | {'yes' if r['cfmu'] <= TARGETS['cfmu'] else 'no'} |")
        L.append(f"| closed loop >= {TARGETS['loop_x']:.0f}x real time | {x:.1f}x wall "
                 f"({r['loop']:.1f} µs/sample), {xc:.1f}x CPU ({r['loop_cpu']:.1f} µs/sample) | "
                 f"{'yes' if x >= TARGETS['loop_x'] else 'no'} |")
        L.append("")
    if "plant_startup_ms" in extra:
        ms = extra["plant_startup_ms"]
        L.append(f"Start-up inside every closed-loop run: the first 3 steps of a new plant take "
                 f"{ms:.1f} ms (its exact step maps, 6 `scipy.linalg.expm` of 17 x 17, built once "
                 f"and cached) = {ms * 1e3 / n:.1f} µs per sample of a {n}-sample run "
                 f"(OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}; "
                 "with scipy's threaded OpenBLAS on this loaded machine one such expm took ~8 ms, "
                 "with OPENBLAS_NUM_THREADS=1 ~25 µs).")
        L.append("")
    if 8 in rows:
        L.append(f"CPU time of the process's other threads during a closed-loop run (n_max = 8): "
                 f"{rows[8]['loop_other']:.1f} µs per sample of the {n}-sample run, on the "
                 "other core. These are OpenBLAS worker threads, which spin for about 0.1 s after "
                 "the plant's start-up matrix exponentials. It is a start-up cost, not a per-sample "
                 "one, and it is not in the wall or thread-CPU figures.")
        L.append("")
    if "n" in extra:
        N = extra["n"]
        L.append(f"## Where the time of a closed-loop sample goes (n_max = {N})")
        L.append("")
        L.append("Each FMI call of the master's sample timed alone (no profiler; same calls as "
                 "`cosim.closed_loop`, the recorded outputs u_s, u_c read with u):")
        L.append("")
        L.append("| call | median µs | mean µs |")
        L.append("| --- | ---: | ---: |")
        tot_m = tot_a = 0.0
        for name, med, mean in extra["breakdown"]:
            L.append(f"| {name} | {med:.1f} | {mean:.1f} |")
            tot_m += med
            tot_a += mean
        L.append(f"| sum | {tot_m:.1f} | {tot_a:.1f} |")
        L.append("")
        comps, top = extra["profile"]
        L.append(f"cProfile of one closed-loop run (the FMUs' Python code runs in the master's "
                 f"interpreter and thread, so it is profiled too; profiled run "
                 f"{extra['profile_wall']:.0f} µs/sample, the profiler inflates small calls). "
                 "Own time by component, µs per sample:")
        L.append("")
        L.append("| component | own µs/sample | share |")
        L.append("| --- | ---: | ---: |")
        for c, us, share in comps:
            L.append(f"| {c} | {us:.1f} | {share:.0%} |")
        L.append("")
        L.append("Top functions by own time (µs per sample of the run):")
        L.append("")
        L.append("| function | own µs/sample | cumulative µs/sample | calls |")
        L.append("| --- | ---: | ---: | ---: |")
        for name, tt, ct, nc in top:
            L.append(f"| `{name}` | {tt:.1f} | {ct:.1f} | {nc} |")
        L.append("")
    m = flat["minutes"]
    L.append(f"## Flat per step over run length ({m} simulated minutes, Python controller + "
             "Python plant, n_max = 8)")
    L.append("")
    L.append(f"Moves repeated every {flat['cycle_samples'] * H:.0f} s (same motion every minute); "
             "controller + plant step together. Every step of the first and the last minute "
             "timed; every minute timed as a whole (wall and CPU).")
    L.append("")
    f, l = flat["first"], flat["last"]
    L.append("| | first minute | last minute | last / first |")
    L.append("| --- | ---: | ---: | ---: |")
    L.append(f"| median µs per step | {np.median(f):.1f} | {np.median(l):.1f} | "
             f"{np.median(l) / np.median(f):.3f} |")
    L.append(f"| p90 µs per step | {np.percentile(f, 90):.1f} | {np.percentile(l, 90):.1f} | "
             f"{np.percentile(l, 90) / np.percentile(f, 90):.3f} |")
    L.append(f"| minute CPU µs per step | {flat['cpu'][0]:.1f} | {flat['cpu'][-1]:.1f} | "
             f"{flat['cpu'][-1] / flat['cpu'][0]:.3f} |")
    L.append(f"| minute wall µs per step | {flat['wall'][0]:.1f} | {flat['wall'][-1]:.1f} | "
             f"{flat['wall'][-1] / flat['wall'][0]:.3f} |")
    L.append("")
    if m >= 4:
        mins = np.arange(1, m + 1)
        slope = np.polyfit(mins[1:], np.asarray(flat["cpu"][1:]), 1)[0]
        L.append(f"CPU µs per step per minute, least-squares slope over minutes 2..{m}: "
                 f"{slope:+.4f} µs/minute ({slope * (m - 1):+.2f} µs over the run, on "
                 f"{np.median(flat['cpu']):.1f} µs). CPU µs per step of each minute: "
                 + ", ".join(f"{v:.1f}" for v in flat["cpu"]) + ".")
        L.append("")
    text = "\n".join(L) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
