"""One campaign run: the co-simulations of one configuration and its event rows.

:func:`execute_run` is what a Dask worker (or the campaign's own process)
calls for each run.  It co-simulates, through the FMI API with the project's
master, on the same plant (same parameters, same noise seed, same drift):

``without``
    the plant FMU driven by ``u = u_ref`` (no controller);
``ff``
    the controller FMU with ``enable_control = false``: its feed-forward
    (reference shaping and the reference rule, eq. 15) alone;
``with``
    the controller FMU with the run's parameters;
``ramp``
    the plant FMU driven by a linear ramp of the reference (a moving average
    of ``u_ref`` over ``L`` samples: each step becomes a ramp of ``L h``),
    no feedback; ``L`` is the best of the spec's ``ramp_samples`` (largest
    mean J improvement over the run's events) whose largest motion delay
    stays within the controller's own largest motion delay in the run (the
    same motion budget), at most ``ramp_max_delay`` (0.1 s: the project's
    motion-delay limit; a controller that slows the motion more gives the
    ramp no more); ``L = 1``, no ramp, is always admissible.  The lengths are
    tried in increasing order, up to the first one over the budget.

Every cycle of the motion program is measured on its own (its record cut
out, the events of one program): cycle 1 is the cold start, cycles 2+ warm.
A drifting parameter (``arm_extension``) moves linearly from its start to its
final value over the run, held over blocks of ``drift_step`` seconds (0.1 s:
each new value rediscretises the plant, so it is not changed every sample),
each block at the linear value of its middle.

A run of a ``[disturbance]`` campaign (``config["disturbance"]``) co-simulates
instead ``ff`` and ``with`` under the structural disturbances of the
``disturbance`` scenario (:mod:`scenarios.disturbance`: band-limited floor
vibration of ``floor_rms`` on the plant FMU's ``base_acceleration``, seeded
by the run's noise seed, and one ``touch_force`` probe touch in the middle
of every segment on ``probe_force``) and gives one row per cycle and 1-s
window at rest or at constant speed: ``event`` (the window's label),
``segment`` (``rest`` or ``travel``), ``P_ff`` and ``P_with`` (vibration
power, V^2), ``reduction`` (``1 - P_with / P_ff``), ``bound_ok``
(``P_with <= 1.1 P_ff``, the safety bound per window) and
``limit_samples`` (samples in the window with the correction at its limit);
the J columns are empty.

The function never raises for a failed run: an FMI error, a timeout, a
non-finite output or any other exception is returned as the run's status.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["execute_run", "ramp_reference", "RunTimeout", "METRIC_COLUMNS", "fmu_cache_path"]

#: Columns of a result row after the run's labels (in this order).
METRIC_COLUMNS: tuple[str, ...] = (
    "event", "cycle", "phase", "J_without", "J_ff", "J_with", "J_ramp", "improvement",
    "improvement_vs_ff", "improvement_ramp", "p2p_without", "p2p_with", "p2p_improvement",
    "settling_without", "settling_with", "motion_delay", "motion_delay_ff",
    "motion_delay_ramp", "ramp_samples", "limit_samples", "wall_time", "status")


class RunTimeout(RuntimeError):
    """A run exceeded the campaign's per-run wall-time limit."""


def ramp_reference(u_ref: np.ndarray, samples: int) -> np.ndarray:
    """The reference through a causal moving average of ``samples`` samples.

    A step of ``u_ref`` becomes a linear ramp over ``samples`` samples
    (``samples = 1``: the reference itself).

    Parameters
    ----------
    u_ref : ndarray, shape (n,)
        Reference command (V).
    samples : int
        Ramp length L >= 1 (samples).

    Returns
    -------
    ndarray, shape (n,)
        ``r(k) = mean(u_ref[k-L+1 .. k])`` with ``u_ref`` = its first value before k = 0.
    """
    u = np.asarray(u_ref, dtype=float)
    if samples < 1:
        raise ValueError(f"ramp samples must be >= 1, got {samples}")
    if samples == 1:
        return u.copy()
    pad = np.concatenate([np.full(samples - 1, u[0]), u])
    c = np.cumsum(np.concatenate([[0.0], pad]))
    return (c[samples:] - c[:-samples]) / samples


def fmu_cache_path(digest: str, data: bytes | None = None) -> Path:
    """Local path of an FMU file by its SHA-256, written from ``data`` if missing.

    Workers receive the FMU bytes from the client (scattered once) and keep
    them under ``$TMPDIR/sac-fmu-campaign/<sha256>.fmu`` (written to a
    temporary name and renamed: concurrent workers never see half a file).
    """
    folder = Path(tempfile.gettempdir()) / "sac-fmu-campaign"
    path = folder / f"{digest}.fmu"
    if not path.exists():
        if data is None:
            raise FileNotFoundError(f"FMU {digest} is not in the cache {folder}")
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".part")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    return path


def _master():
    """The project's co-simulation master (:mod:`fmu_src.master`)."""
    from fmu_src import master

    return master


class _Stepper:
    """``on_step`` of the master: drift of tunable parameters and the wall-time limit.

    A drift from ``a`` to ``b`` over ``n`` samples is held over blocks of
    ``every`` samples, each at the linear value of its middle sample
    (the schedule of :func:`plant_models.family.extension_schedule`).
    """

    def __init__(self, drift: Mapping[str, tuple[float, float]], n: int, every: int,
                 deadline: float):
        self.drift = dict(drift)
        self.n = n
        self.every = max(1, every)
        self.deadline = deadline

    def value(self, a: float, b: float, k: int) -> float:
        """The drifting value over the block of sample ``k``."""
        mid = (k // self.every) * self.every + (self.every - 1) / 2.0
        frac = min(max(mid / max(self.n - 1, 1), 0.0), 1.0)
        # between the two ends (both within the variable's range), rounding included
        return min(max(a + (b - a) * frac, min(a, b)), max(a, b))

    def __call__(self, k: int, plant, controller=None) -> None:
        if k % self.every:
            return
        if time.perf_counter() > self.deadline:
            raise RunTimeout(f"run exceeded its time limit at sample {k} of {self.n}")
        if self.drift:
            plant.set({name: self.value(a, b, k) for name, (a, b) in self.drift.items()})


def _check_finite(label: str, result: Mapping[str, np.ndarray]) -> None:
    for name in ("y", "velocity", "u"):
        if name in result and not np.all(np.isfinite(result[name])):
            k = int(np.argmin(np.isfinite(result[name])))
            raise FloatingPointError(f"{label}: non-finite {name} at sample {k}")


def execute_run(config: Mapping[str, Any], fmu_paths: Mapping[str, str | Path],
                run: str = "") -> dict:
    """Co-simulate one run and compute its event rows.

    Parameters
    ----------
    config : mapping
        :attr:`sac_fmu.campaign.spec.RunSpec.config`.
    fmu_paths : mapping
        ``{"plant": path, "controller": path}`` of the FMU files.
    run : str
        The run's id (copied into the result).

    Returns
    -------
    dict
        ``run``, ``status`` (``"ok"`` or the error, one line), ``error``
        (traceback or ""), ``wall_time`` (s), ``cpu_time`` (CPU time of the
        thread that ran it, s), ``ramp_samples`` (the ramp
        chosen) and ``rows``: one dict per cycle and event with the metric
        columns of :data:`METRIC_COLUMNS` (without ``wall_time``/``status``).
    """
    t0 = time.perf_counter()
    c0 = time.thread_time()
    try:
        rows, ramp = _simulate(config, fmu_paths, t0)
        status, error = "ok", ""
    except Exception as exc:  # noqa: BLE001 - every failure is recorded, none is fatal
        rows, ramp = [], None
        msg = " ".join(str(exc).split())
        status = f"{type(exc).__name__}: {msg}"[:300]
        error = traceback.format_exc(limit=6)
    return {"run": run, "status": status, "error": error,
            "wall_time": time.perf_counter() - t0, "cpu_time": time.thread_time() - c0,
            "ramp_samples": ramp, "rows": rows}


def _run_program(config: Mapping[str, Any]) -> tuple[dict, float, Any, Any, int]:
    """What every run needs first: its controller values, the sample period ``h``
    (s), one standard cycle of ``[motion]`` and that cycle repeated ``cycles`` times.

    Returns
    -------
    tuple
        ``(controller values, h, one cycle, program, cycles)``; the programs are
        :class:`scenarios.motion.MotionProgram`.
    """
    from scenarios.closed_loop import repeat_program
    from scenarios.motion import MotionProgram

    m = config["motion"]
    cvals = dict(config["controller"])
    h = float(cvals["sample_period"])
    one = MotionProgram.standard(speed=m["speed"], move=m["move"], rest=m["rest"],
                                 lead=m["lead"], sample_period=h)
    cycles = int(config["cycles"])
    prog, _ = repeat_program(one, cycles)
    return cvals, h, one, prog, cycles


def _simulate_disturbance(config: Mapping[str, Any], fmu_paths: Mapping[str, str | Path],
                          t0: float) -> tuple[list[dict], None]:
    """The ``[disturbance]`` run: ``ff`` and ``with`` under the disturbances, rows per window."""
    from scenarios import disturbance as D

    master = _master()
    dcfg = config["disturbance"]
    cvals, h, one, prog, cycles = _run_program(config)
    n1, n = len(one.u_ref), len(prog.u_ref)
    plant_start = dict(config["plant"])
    seed = int(plant_start.get("seed", 0))
    ab = D.floor_vibration(n, h, seed, rms=float(dcfg["floor_rms"])).tolist()
    pf = np.tile(D.probe_touches(one, float(dcfg["touch_force"])), cycles).tolist()
    drift = {name: (float(plant_start[name]), float(end))
             for name, end in config.get("drift", {}).items()}
    every = int(round(float(config.get("drift_step", 0.1)) / h))
    stepper = _Stepper(drift, n, every, t0 + float(config["timeout"]))
    plant_path = Path(fmu_paths["plant"])
    ctrl_path = Path(fmu_paths["controller"])

    def closed(values: Mapping[str, Any], label: str) -> dict:
        with master.FmuInstance(plant_path, "plant", plant_start) as p, \
                master.FmuInstance(ctrl_path, "sac", values) as c:
            port = p.port(["base_acceleration", "probe_force"])

            def on_step(k: int, plant, controller) -> None:
                stepper(k, plant, controller)
                port.set((ab[k], pf[k]))

            r = master.closed_loop(p, c, prog.u_ref, prog.direction, h, record=("u_c",),
                                  on_step=on_step)
        _check_finite(label, r)
        return r

    ff = closed({**cvals, "enable_control": False}, "feed-forward")
    with_ = closed(cvals, "with control")
    limit = float(cvals["correction_limit"])
    at_limit = np.abs(with_["u_c"]) >= limit * (1.0 - 1e-9)
    rows = []
    for c in range(cycles):
        for label, a, b in D.windows(one):
            a, b = a + c * n1, b + c * n1
            p_ff = float(np.var(ff["y"][a:b]))
            p_with = float(np.var(with_["y"][a:b]))
            rows.append({"event": label, "cycle": c + 1, "phase": "cold" if c == 0 else "warm",
                         "segment": "rest" if label.startswith("rest") else "travel",
                         "P_ff": p_ff, "P_with": p_with,
                         "reduction": 1.0 - p_with / p_ff if p_ff > 0 else float("nan"),
                         "bound_ok": bool(p_with <= 1.1 * p_ff),
                         "limit_samples": int(np.count_nonzero(at_limit[a:b]))})
    return rows, None


def _simulate(config: Mapping[str, Any], fmu_paths: Mapping[str, str | Path],
              t0: float) -> tuple[list[dict], int]:
    if "disturbance" in config:
        return _simulate_disturbance(config, fmu_paths, t0)
    from scenarios.metrics import EVENT_NAMES, J_SAMPLES, compare_runs, improvement

    master = _master()
    cvals, h, one, prog, cycles = _run_program(config)
    n1, n = len(one.u_ref), len(prog.u_ref)
    plant_start = dict(config["plant"])
    drift = {name: (float(plant_start[name]), float(end))
             for name, end in config.get("drift", {}).items()}
    every = int(round(float(config.get("drift_step", 0.1)) / h))
    stepper = _Stepper(drift, n, every, t0 + float(config["timeout"]))
    plant_path = Path(fmu_paths["plant"])
    ctrl_path = Path(fmu_paths["controller"])

    def plant() -> Any:
        return master.FmuInstance(plant_path, "plant", plant_start)

    def open_loop(u: np.ndarray) -> dict:
        with plant() as p:
            r = master.open_loop(p, u, h, on_step=stepper)
        _check_finite("open loop", r)
        return r

    def closed(values: Mapping[str, Any], label: str) -> dict:
        with plant() as p, master.FmuInstance(ctrl_path, "sac", values) as c:
            r = master.closed_loop(p, c, prog.u_ref, prog.direction, h, record=("u_c",),
                                  on_step=stepper)
        _check_finite(label, r)
        return r

    without = open_loop(prog.u_ref)
    ff = closed({**cvals, "enable_control": False}, "feed-forward")
    with_ = closed(cvals, "with control")

    def per_cycle(other: Mapping[str, np.ndarray]) -> list[dict]:
        out = []
        for c in range(cycles):
            sl = slice(c * n1, (c + 1) * n1)
            out.append(compare_runs(without["y"][sl], other["y"][sl], without["velocity"][sl],
                                    other["velocity"][sl], one.events, h))
        return out

    m_with, m_ff = per_cycle(with_), per_cycle(ff)
    delays = [cm[e]["motion_delay"] for cm in m_with for e in EVENT_NAMES]
    budget = max(0.0, float(np.nanmax(delays))) if np.any(np.isfinite(delays)) else 0.0
    # a controller that slows the motion beyond the budget gives the ramp no more
    budget = min(budget, float(config.get("ramp_max_delay", 0.1)))
    best = None
    for L in config["ramp_samples"]:
        r = open_loop(ramp_reference(prog.u_ref, int(L))) if L > 1 else without
        mr = per_cycle(r)
        d = [cm[e]["motion_delay"] for cm in mr for e in EVENT_NAMES]
        worst = float(np.nanmax(d)) if np.any(np.isfinite(d)) else 0.0
        if L > 1 and not worst <= budget + 1e-12:
            break  # a longer ramp delays the motion more
        score = float(np.mean([cm[e]["J_improvement"] for cm in mr for e in EVENT_NAMES]))
        if best is None or score > best[0]:
            best = (score, int(L), mr)
    _, ramp_L, m_ramp = best
    limit = float(cvals["correction_limit"])
    uc = np.abs(with_["u_c"])
    at_limit = uc >= limit * (1.0 - 1e-9)
    rows = []
    for c in range(cycles):
        for e in EVENT_NAMES:
            a, f, r = m_with[c][e], m_ff[c][e], m_ramp[c][e]
            k0 = c * n1 + one.events[e]
            rows.append({
                "event": e, "cycle": c + 1, "phase": "cold" if c == 0 else "warm",
                "J_without": a["J_without"], "J_ff": f["J_with"], "J_with": a["J_with"],
                "J_ramp": r["J_with"], "improvement": a["J_improvement"],
                "improvement_vs_ff": improvement(f["J_with"], a["J_with"]),
                "improvement_ramp": r["J_improvement"],
                "p2p_without": a["p2p_without"], "p2p_with": a["p2p_with"],
                "p2p_improvement": a["p2p_improvement"],
                "settling_without": a["settling_without"], "settling_with": a["settling_with"],
                "motion_delay": a["motion_delay"], "motion_delay_ff": f["motion_delay"],
                "motion_delay_ramp": r["motion_delay"], "ramp_samples": ramp_L,
                "limit_samples": int(np.count_nonzero(at_limit[k0:k0 + J_SAMPLES])),
            })
    if "fault" in config:
        _fault_columns(rows, config, prog, one, with_, plant_start, cvals, stepper, h,
                       plant_path, ctrl_path)
    for row in rows:
        for k, v in row.items():
            if isinstance(v, float) and math.isinf(v):
                row[k] = float("nan")
    return rows, ramp_L


def _fault_columns(rows: list[dict], config: Mapping[str, Any], prog, one, with_: dict,
                   plant_start: dict, cvals: dict, stepper: _Stepper, h: float,
                   plant_path: Path, ctrl_path: Path) -> None:
    """Add the fault columns to ``rows``: the run again with the fault injected.

    The fault (:func:`scenarios.faults.faults_for`, timed on start(+X) of the
    fault cycle) is injected by the master's faulty link
    (:class:`scenarios.faults.FaultyLink`); the reference is the run with
    control (for the arm switch: the same run with the plant at the new arm
    extension).  Columns: ``J_fault``, ``fault_ratio`` (J_fault / J_ref),
    ``fault_window`` (``before``, ``during``: from the fault's start to its
    end + 2 s, ``after``), ``recovered`` (every ``after`` window within 20% of
    the reference and u within its limits: the criterion of
    :mod:`scenarios.faults`).
    """
    from scenarios import faults as F
    from scenarios.metrics import EVENT_NAMES, J_SAMPLES, performance_index
    from scenarios.motion import MotionProgram

    master = _master()
    n1 = len(one.u_ref)
    cycles = len(prog.u_ref) // n1
    named = MotionProgram(u_ref=prog.u_ref, direction=prog.direction, sample_period=h,
                          events={f"c{c + 1} {e}": c * n1 + one.events[e]
                                  for c in range(cycles) for e in EVENT_NAMES})
    spec = config["fault"]
    fault = next(f for f in F.faults_for(named, int(spec["cycle"]) - 1) if f.name == spec["name"])
    with master.FmuInstance(plant_path, "plant", plant_start) as p, \
            master.FmuInstance(ctrl_path, "sac", cvals) as c:
        link = F.FaultyLink(c, h, fault)

        def on_step(k, plant, controller):
            link.on_step(k, plant, controller)
            stepper(k, plant, controller)

        faulty = master.closed_loop(p, link, prog.u_ref, prog.direction, h,
                                   record=("u_controller",), on_step=on_step)
    _check_finite("fault run", faulty)
    ref = with_
    if fault.kind == "arm":
        after_arm = {**plant_start, "arm_extension": fault.value}
        with master.FmuInstance(plant_path, "plant", after_arm) as p, \
                master.FmuInstance(ctrl_path, "sac", cvals) as c:
            ref = master.closed_loop(p, c, prog.u_ref, prog.direction, h, record=(),
                                    on_step=_Stepper({}, len(prog.u_ref), stepper.every,
                                                     stepper.deadline))
        _check_finite("arm reference", ref)
    k_start, k_end = fault.samples(h)
    deadline = k_end + int(round(F.RECOVERY_TIME / h))
    u = faulty["u_controller"]
    u_ok = bool(np.all(u >= float(cvals["u_min"])) and np.all(u <= float(cvals["u_max"])))
    for row in rows:
        k0 = (row["cycle"] - 1) * n1 + one.events[row["event"]]
        jf = performance_index(faulty["y"], k0)
        jr = performance_index(ref["y"], k0)
        row["fault"] = fault.name
        row["J_fault"] = jf
        row["fault_ratio"] = jf / jr if jr > 0 else float("nan")
        row["fault_window"] = ("before" if k0 + J_SAMPLES <= k_start else
                               "after" if k0 >= deadline else "during")
    after = [r["fault_ratio"] for r in rows if r["fault_window"] == "after"]
    recovered = (len(after) >= 2 and u_ok
                 and all(abs(x - 1.0) <= F.TOLERANCE for x in after))
    for row in rows:
        row["recovered"] = recovered
