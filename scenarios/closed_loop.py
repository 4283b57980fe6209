"""Python closed loop of the controller and the plant model (no FMI).

The same experiment as the ``table2`` scenario, with the Python classes
instead of the FMUs, for development, tests and parameter studies.

Timing (as in the co-simulation, :mod:`fmu_src.master`): at sample k the
controller gets ``y(k)``, ``u_ref(k)``, ``direction(k)`` and returns
``u(k)``, which the plant applies over ``[t_k, t_k + h)``.  "Without control"
is the plant driven by ``u = u_ref`` directly.

Warm-up cycles
--------------
A motion program can be repeated (``cycles``); the events measured are those
of the *last* cycle, and the uncontrolled run uses the same repeated program
and plant seed, so both see exactly the same motion and noise sequence.
``cycles = 1`` is a cold start: the controller meets the first start(+X)
with no model at all.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from plant_models import CMMPlant, PlantParameters
from scenarios.metrics import EVENT_NAMES, compare_runs
from scenarios.motion import MotionProgram

__all__ = ["repeat_program", "run_open_loop", "run_closed_loop", "run_events"]


def repeat_program(program: MotionProgram, cycles: int) -> tuple[MotionProgram, dict[str, int]]:
    """The program repeated ``cycles`` times, and the events of its last cycle.

    Returns
    -------
    program : MotionProgram
        Concatenated program (its ``events`` are those of the last cycle).
    events : dict of str to int
        Sample index of each event of the last cycle.
    """
    if cycles < 1:
        raise ValueError(f"cycles must be >= 1, got {cycles}")
    n = len(program.u_ref)
    off = (cycles - 1) * n
    events = {k: int(v) + off for k, v in program.events.items()}
    rep = MotionProgram(u_ref=np.tile(program.u_ref, cycles),
                        direction=np.tile(program.direction, cycles),
                        events=events, sample_period=program.sample_period,
                        text=f"{cycles} x ({program.text})")
    return rep, events


def standard_cycles(short: bool, cycles: int) -> tuple[MotionProgram, MotionProgram,
                                                     dict[str, int], int]:
    """The standard motion program repeated: the start of the Table 2-like scenarios.

    Parameters
    ----------
    short : bool
        The short program (:meth:`MotionProgram.standard`), and one cycle.
    cycles : int
        Repetitions (unused with ``short``).

    Returns
    -------
    one : MotionProgram
        One cycle.
    program : MotionProgram
        ``one`` repeated (:func:`repeat_program`).
    events : dict of str to int
        Sample index of each event of the last cycle.
    cycles : int
        The repetitions (1 with ``short``).
    """
    one = MotionProgram.standard(short=short)
    cycles = 1 if short else cycles
    prog, events = repeat_program(one, cycles)
    return one, prog, events, cycles


def _extension_list(extension: np.ndarray | None, n: int) -> list[float] | None:
    if extension is None:
        return None
    ext = np.asarray(extension, dtype=float)
    if ext.shape != (n,):
        raise ValueError(f"extension must have one value per sample, shape ({n},), got {ext.shape}")
    return [float(v) for v in ext]


def _disturbance_lists(disturbance: dict | None, n: int) -> tuple[list | None, list | None]:
    if not disturbance:
        return None, None
    unknown = set(disturbance) - {"base_acceleration", "probe_force"}
    if unknown:
        raise ValueError(f"disturbance keys must be base_acceleration, probe_force, "
                         f"got {sorted(unknown)}")
    out = []
    for name in ("base_acceleration", "probe_force"):
        v = disturbance.get(name)
        if v is None:
            out.append(None)
            continue
        arr = np.asarray(v, dtype=float)
        if arr.shape != (n,):
            raise ValueError(f"{name} must have one value per sample, shape ({n},), "
                             f"got {arr.shape}")
        out.append([float(x) for x in arr])
    return out[0], out[1]


def run_open_loop(plant_params: PlantParameters, program: MotionProgram,
                  extension: np.ndarray | None = None,
                  disturbance: dict | None = None) -> dict[str, np.ndarray]:
    """Plant driven by ``u = u_ref``.

    ``extension`` (optional, shape (N,)): the arm extension over each sample
    interval (the arm moving in Z/Y during the run), set before the step
    whenever it changes.  ``disturbance`` (optional): ``{"base_acceleration":
    (N,) m/s^2, "probe_force": (N,) N}``, held over each sample interval.

    Returns
    -------
    dict of ndarray, shape (N,)
        ``t`` (s), ``u`` (V), ``y`` (V), ``velocity`` (m/s), ``position`` (m).
    """
    plant = CMMPlant(plant_params)
    h = float(program.sample_period)
    u_ref = [float(v) for v in program.u_ref]
    n = len(u_ref)
    y = np.empty(n)
    vel = np.empty(n)
    pos = np.empty(n)
    ext = _extension_list(extension, n)
    ba, pf = _disturbance_lists(disturbance, n)
    out = plant.outputs()
    for k in range(n):
        y[k], vel[k], pos[k] = out
        if ext is not None and ext[k] != plant.arm_extension:
            plant.set_arm_extension(ext[k])
        if ba is None and pf is None:
            out = plant.step(u_ref[k], h)
        else:
            out = plant.step(u_ref[k], h, base_acceleration=0.0 if ba is None else ba[k],
                             probe_force=0.0 if pf is None else pf[k])
    return {"t": np.arange(n) * h, "u": np.asarray(u_ref), "y": y, "velocity": vel, "position": pos}


def run_closed_loop(plant_params: PlantParameters, controller: Any, program: MotionProgram,
                    record: tuple[str, ...] = ("u_s", "u_c", "order", "order_test", "mode",
                                               "estimating", "abrupt_change", "y_pred2",
                                               "noise_mean", "residual", "identifiable"),
                    exchange: str = "jacobi",
                    extension: np.ndarray | None = None,
                    disturbance: dict | None = None) -> dict[str, np.ndarray]:
    """Plant in closed loop with ``controller`` (anything with ``step(y, u_ref, direction)``).

    ``extension`` (optional, shape (N,)): arm extension per sample, and
    ``disturbance`` (optional), as in :func:`run_open_loop`.

    ``exchange="jacobi"`` (default) is the contract's timing: the ``u``
    computed from ``y(t_k)`` is applied over ``[t_k + h, t_k + 2h]`` (one
    sample of computation delay, as libcosim's fixed-step algorithm and the
    fmpy master :func:`fmu_src.master.closed_loop` do); ``"gauss-seidel"``
    applies it at once, over ``[t_k, t_k + h]``.

    Returns
    -------
    dict of ndarray, shape (N,)
        ``t``, ``u_ref``, ``direction``, ``u``, ``y``, ``velocity``,
        ``position`` and the controller outputs named in ``record``.
    """
    plant = CMMPlant(plant_params)
    h = float(program.sample_period)
    u_ref = [float(v) for v in program.u_ref]
    dirs = [int(d) for d in program.direction]
    n = len(u_ref)
    y = np.empty(n)
    vel = np.empty(n)
    pos = np.empty(n)
    u = np.empty(n)
    rec = {name: np.empty(n) for name in record}
    if exchange not in ("jacobi", "gauss-seidel"):
        raise ValueError(f"exchange must be 'jacobi' or 'gauss-seidel', got {exchange!r}")
    jacobi = exchange == "jacobi"
    ext = _extension_list(extension, n)
    ba, pf = _disturbance_lists(disturbance, n)
    out = plant.outputs()
    step = controller.step
    u_prev = 0.0
    for k in range(n):
        if ext is not None and ext[k] != plant.arm_extension:
            plant.set_arm_extension(ext[k])
        yk, vel[k], pos[k] = out
        y[k] = yk
        o = step(yk, u_ref[k], dirs[k])
        uk = o["u"]
        u[k] = uk
        if jacobi:
            uk, u_prev = u_prev, uk
        for name in record:
            rec[name][k] = o[name]
        if ba is None and pf is None:
            out = plant.step(uk, h)
        else:
            out = plant.step(uk, h, base_acceleration=0.0 if ba is None else ba[k],
                             probe_force=0.0 if pf is None else pf[k])
    res = {"t": np.arange(n) * h, "u_ref": np.asarray(u_ref), "direction": np.asarray(dirs),
           "u": u, "y": y, "velocity": vel, "position": pos,
           # the command the plant applied over [t_k, t_k + h]
           "u_applied": np.concatenate([[0.0], u[:-1]]) if jacobi else u}
    res.update(rec)
    return res


def run_events(plant_params: PlantParameters, controller_params: Any = None, seed: int = 0,
               program: MotionProgram | None = None, cycles: int = 2) -> dict[str, Any]:
    """The Table 2 experiment at one plant: with and without control.

    Parameters
    ----------
    plant_params : PlantParameters
        Plant (its ``seed`` is replaced by ``seed``).
    controller_params : ControllerParameters or None
        None runs only the uncontrolled plant.
    seed : int
        Plant noise seed (same seed, same run).
    program : MotionProgram, optional
        One cycle of the motion program; default ``MotionProgram.standard()``.
    cycles : int
        Number of repetitions of the program; the last one is measured
        (see the module docstring).

    Returns
    -------
    dict
        ``without``, ``with`` (run dicts, ``with`` is None without
        controller), ``events`` (last cycle), ``metrics`` (per event, from
        :func:`scenarios.metrics.compare_runs`; None without controller),
        ``summary`` (mean J improvement, worst J improvement, ...).
    """
    import dataclasses

    from controller import SupervisoryAdaptiveController

    plant_params = dataclasses.replace(plant_params, seed=int(seed))
    program = MotionProgram.standard() if program is None else program
    prog, events = repeat_program(program, cycles)
    h = prog.sample_period
    without = run_open_loop(plant_params, prog)
    result: dict[str, Any] = {"without": without, "with": None, "events": events,
                              "metrics": None, "summary": None}
    if controller_params is None:
        return result
    sac = SupervisoryAdaptiveController(controller_params)
    with_ = run_closed_loop(plant_params, sac, prog)
    m = compare_runs(without["y"], with_["y"], without["velocity"], with_["velocity"], events, h)
    jimp = [m[e]["J_improvement"] for e in EVENT_NAMES]
    result.update({
        "with": with_, "metrics": m,
        "summary": {
            "J_improvement_mean": float(np.mean(jimp)),
            "J_improvement_min": float(np.min(jimp)),
            "p2p_improvement_mean": float(np.mean([m[e]["p2p_improvement"] for e in EVENT_NAMES])),
            "settling_improvement_mean": float(np.mean([m[e]["settling_improvement"]
                                                        for e in EVENT_NAMES])),
            "motion_delay_max": float(np.nanmax([m[e]["motion_delay"] for e in EVENT_NAMES])),
            "saturated_fraction": float(np.mean(
                (with_["u"] <= controller_params.u_min) | (with_["u"] >= controller_params.u_max))),
        },
    })
    return result
