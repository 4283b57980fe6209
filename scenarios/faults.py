"""Scenario ``faults``: sensor, actuator and plant faults in closed loop (issue 8).

The controller FMU (``SupervisoryAdaptiveController.fmu``, project defaults)
and the plant FMU ``CMMPlant.fmu`` are co-simulated with
:func:`fmu_src.master.closed_loop` over a repeated motion program
(:meth:`scenarios.motion.MotionProgram.standard`: rest, +X move, rest, -X
move, rest; ``cycles`` times).  The first two cycles let the controller learn
both directions; the fault hits cycle 3 (index 2), near its start(+X); the
cycles after it show the recovery.  Each fault is injected by the master:

``sensor stuck``
    for 0.5 s from 0.05 s after start(+X) the master feeds the controller a
    frozen ``y`` (the last value read before the fault) instead of the
    plant's output.
``sensor bias step``
    ``sensor_bias`` of the plant FMU is a *fixed* parameter (not tunable
    during a run), so the step is added by the master between plant and
    controller: from 0.05 s after start(+X) on, the controller gets
    ``y + 0.05 V`` (five times the plant's own 0.01 V bias); the step stays
    to the end of the run.
``actuator saturation``
    for 1 s from start(+X) the master clips the command to ``|u| <= 0.9 V``
    before the plant (the controller's own limits are ``u_min, u_max =
    -10, 10 V``; the travel command is 1 V, so the limit cuts the travel
    command itself and every correction above it).  The controller is not
    told: it keeps its own ``u`` in its regressors.
``arm switch``
    the plant switches preset mid-run: ``arm_extension`` of ``CMMPlant.fmu``
    (tunable) is set from 1 (extended) to 0 (retracted) between two
    communication steps, 0.5 s before start(+X), and stays there.

The vibration index is ``J = sum y^2`` over the 256 samples after each event
(start/stop of each move of every cycle, eq. 16), computed on the *plant's*
output ``y`` (the measurement without the master's injected fault: the true
vibration).  The fault-free reference is the same program with the same
plant seed and no fault; for the arm switch it is the run with the plant at
the new preset (``arm_extension = 0``) from the start, so that after the
switch both runs have the same plant.

Criteria (issue 8): ``u`` stays finite and within ``[u_min, u_max]``
throughout, and J returns to within 20% of the fault-free run within 2 s of
the fault ending.  The fault *ends* when the stuck sensor or the saturation
is released; for the two persistent faults (bias step, arm switch) at the
step itself.  The criterion holds when the J of **every** event window
starting 2 s or more after the fault's end is within 20% of the reference
(at least two such windows).  Also reported: the *recovery time*, from the
fault's end to the first event window starting at or after it from which on
every later event's J is within 20% (it can exceed 2 s while the criterion
holds when the last window before the 2 s mark is out of the band).

Written under ``results/faults/``: ``timeseries.csv`` (t, u_ref, direction
and, per run, plant y, the y fed to the controller, the controller's u, the
command sent to the plant after the actuator fault (``u_applied_*``: applied
over the next interval, the contract's exchange), mode), ``events.csv`` (J of every event of every run, the
reference and their ratio), ``faults.png`` (y and u around each fault) and
``summary.md`` (the table) and ``summary.json`` (the same per fault, with
the J ratio of every event).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import cosim
from scenarios.metrics import EVENT_NAMES, J_SAMPLES, performance_index
from scenarios.motion import MotionProgram

__all__ = ["Fault", "FaultyLink", "faults_for", "repeated_program", "recovery", "run",
           "TOLERANCE", "RECOVERY_TIME"]

#: Relative band around the fault-free J (issue 8: within 20%).
TOLERANCE = 0.20
#: Time within which J must be back in the band after the fault ends (s).
RECOVERY_TIME = 2.0
#: Cycle (0-based) in which the faults are injected.
FAULT_CYCLE = 2
#: Further bias-step sizes (V) run in the full scenario, to show the sensitivity.
BIAS_SWEEP: tuple[float, ...] = (0.002, 0.01, 0.02)


@dataclass(frozen=True)
class Fault:
    """One fault injected by the master.

    Attributes
    ----------
    name : str
        Label (``"sensor stuck"``, ...).
    kind : str
        ``"stuck"``, ``"bias"``, ``"saturation"`` or ``"arm"``.
    start : float
        Time of the first faulty communication point (s).
    duration : float
        Length of the fault (s); 0 for a persistent step (bias, arm).
    value : float
        Bias step (V), command limit (V) or new ``arm_extension``.
    """

    name: str
    kind: str
    start: float
    duration: float
    value: float

    def __post_init__(self) -> None:
        if self.kind not in ("stuck", "bias", "saturation", "arm"):
            raise ValueError(f"kind must be one of stuck, bias, saturation, arm, got {self.kind!r}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ValueError(f"start must be a finite time >= 0 s, got {self.start!r}")
        if not (math.isfinite(self.duration) and self.duration >= 0):
            raise ValueError(f"duration must be a finite time >= 0 s, got {self.duration!r}")
        if self.kind == "saturation" and not self.value > 0:
            raise ValueError(f"a saturation limit must be > 0 V, got {self.value!r}")
        if self.kind == "arm" and not 0.0 <= self.value <= 1.0:
            raise ValueError(f"arm_extension must be in [0, 1], got {self.value!r}")

    @property
    def end(self) -> float:
        """Time at which the fault ends (s): release, or the step for a persistent fault."""
        return self.start + self.duration

    def samples(self, h: float) -> tuple[int, int]:
        """First faulty sample and the first sample after the fault ``[k0, k1)``."""
        k0 = int(round(self.start / h))
        return k0, int(round(self.end / h)) if self.duration > 0 else k0

    def describe(self) -> str:
        if self.kind == "stuck":
            return f"y fed to the controller frozen for {self.duration:g} s from t = {self.start:g} s"
        if self.kind == "bias":
            return (f"+{self.value:g} V added to the y fed to the controller from "
                    f"t = {self.start:g} s on (master; sensor_bias is not tunable)")
        if self.kind == "saturation":
            return (f"u clipped to +-{self.value:g} V before the plant for {self.duration:g} s "
                    f"from t = {self.start:g} s")
        return f"arm_extension 1 -> {self.value:g} at t = {self.start:g} s (CMMPlant.fmu, tunable)"


def repeated_program(cycles: int, short: bool = False) -> MotionProgram:
    """The standard program repeated ``cycles`` times, events named ``"c<i> <event>"``."""
    one = MotionProgram.standard(short=short)
    n = len(one.u_ref)
    events = {f"c{c + 1} {e}": c * n + one.events[e] for c in range(cycles) for e in EVENT_NAMES}
    return MotionProgram(u_ref=np.tile(one.u_ref, cycles),
                         direction=np.tile(one.direction, cycles), events=events,
                         sample_period=one.sample_period, text=f"{cycles} x ({one.text})")


def faults_for(program: MotionProgram, cycle: int = FAULT_CYCLE) -> list[Fault]:
    """The four faults of the scenario, timed on start(+X) of ``cycle`` (0-based)."""
    h = program.sample_period
    ts = program.events[f"c{cycle + 1} start(+X)"] * h
    return [
        Fault("sensor stuck", "stuck", ts + 0.05, 0.5, 0.0),
        Fault("sensor bias step", "bias", ts + 0.05, 0.0, 0.05),
        Fault("actuator saturation", "saturation", ts, 1.0, 0.9),
        Fault("arm switch", "arm", ts - 0.5, 0.0, 0.0),
    ]


class FaultyLink:
    """The controller FMU seen through a faulty sensor and actuator.

    A Python controller object for :func:`fmu_src.master.closed_loop`: its
    ``step(y, u_ref, direction)`` passes the (possibly faulted) ``y`` to the
    controller FMU through the FMI API, steps it, and returns the (possibly
    clipped) command for the plant as ``"u"``, with the controller's own
    command as ``"u_controller"``, the ``y`` fed as ``"y_fed"`` and ``mode``.

    Parameters
    ----------
    controller : cosim.FmuInstance
        The instantiated and initialised controller FMU.
    h : float
        Communication step (s).
    fault : Fault or None
        The fault (None: a fault-free link; an ``"arm"`` fault is applied to
        the plant by :meth:`on_step`, not here).
    """

    def __init__(self, controller: cosim.FmuInstance, h: float, fault: Fault | None) -> None:
        self.h = float(h)
        self.fault = fault
        self._in_real = controller.port(["y", "u_ref"])
        self._in_int = controller.port(["direction"])
        self._out = controller.port(["u", "u_c"])
        self._mode = controller.port(["mode"])
        self._ctl = controller
        self._k = 0
        self._held = 0.0
        self._last_y = 0.0
        self._k0, self._k1 = fault.samples(h) if fault is not None else (-1, -1)

    def on_step(self, k: int, plant: cosim.FmuInstance, controller: object) -> None:
        """Before step ``k``: switch the plant's arm at the fault time (``"arm"`` faults)."""
        if self.fault is not None and self.fault.kind == "arm" and k == self._k0:
            plant.set({"arm_extension": self.fault.value})

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        k = self._k
        self._k += 1
        f = self.fault
        y_fed = y
        if f is not None:
            if f.kind == "stuck":
                if k == self._k0:
                    self._held = self._last_y
                if self._k0 <= k < self._k1:
                    y_fed = self._held
            elif f.kind == "bias" and k >= self._k0:
                y_fed = y + f.value
        self._last_y = y_fed
        self._in_real.set((y_fed, u_ref))
        self._in_int.set((int(direction),))
        self._ctl.do_step(self.h)
        u, u_c = self._out.get()
        mode = self._mode.get()[0]
        u_applied = u
        if f is not None and f.kind == "saturation" and self._k0 <= k < self._k1:
            u_applied = min(max(u, -f.value), f.value)
        return {"u": u_applied, "u_controller": u, "u_c": u_c, "y_fed": y_fed, "mode": mode}



def _run_one(dist: Path, program: MotionProgram, fault: Fault | None, seed: int,
             arm: float, values: dict, label: str | None) -> dict[str, np.ndarray]:
    h = program.sample_period
    with cosim.open_plant(dist, "tunable", seed, arm_extension=arm) as plant, \
            cosim.open_controller(dist, values, name="sac_faults") as ctl:
        link = FaultyLink(ctl, h, fault)
        return cosim.closed_loop(plant, link, program.u_ref, program.direction, h,
                                 record=("u_controller", "u_c", "y_fed", "mode"), label=label,
                                 on_step=link.on_step)


def event_j(y: np.ndarray, events: dict[str, int]) -> dict[str, float]:
    """J (eq. 16) of every event whose 256-sample window fits in the record."""
    return {name: performance_index(y, k0) for name, k0 in events.items()
            if k0 + J_SAMPLES <= len(y)}


def recovery(j_fault: dict[str, float], j_ref: dict[str, float], events: dict[str, int],
             fault_end: int, h: float, tolerance: float = TOLERANCE) -> dict[str, Any]:
    """Recovery of J after a fault.

    Parameters
    ----------
    j_fault, j_ref : dict of str to float
        J per event of the faulty and the reference run (V^2).
    events : dict of str to int
        Event sample indices.
    fault_end : int
        First sample after the fault (the step sample for a persistent fault).
    h : float
        Sample period (s).
    tolerance : float
        Relative band.

    Returns
    -------
    dict
        ``recovery_time`` (s; inf if J never stays in the band),
        ``first_in_band`` (event name or None), ``events_after`` (number of
        event windows starting at or after the fault end), ``worst_after``
        (largest ``|J/J_ref - 1|`` over windows starting at least
        ``RECOVERY_TIME`` after the end), ``max_after`` (largest ``J/J_ref``
        over those windows), ``n_after_deadline``, ``worst_during``
        (largest ratio ``J/J_ref`` of windows that overlap the fault or start
        before the deadline), ``ratios`` (per event).
    """
    names = sorted((n for n in j_fault if n in j_ref), key=lambda n: events[n])
    ratios = {n: j_fault[n] / j_ref[n] for n in names}
    after = [n for n in names if events[n] >= fault_end]
    ok = [abs(ratios[n] - 1.0) <= tolerance for n in after]
    first = None
    for i in range(len(after)):
        if all(ok[i:]):
            first = after[i]
            break
    rec = math.inf if first is None else (events[first] - fault_end) * h
    deadline = fault_end + int(round(RECOVERY_TIME / h))
    late = [n for n in after if events[n] >= deadline]
    during = [n for n in names if events[n] + J_SAMPLES > fault_end - J_SAMPLES
              and events[n] < deadline]
    return {"recovery_time": rec, "first_in_band": first, "events_after": len(after),
            "worst_after": max((abs(ratios[n] - 1.0) for n in late), default=math.nan),
            "max_after": max((ratios[n] for n in late), default=math.nan),
            "n_after_deadline": len(late),
            "worst_during": max((ratios[n] for n in during), default=math.nan),
            "ratios": ratios}


def _recovered(rec: dict[str, Any], tolerance: float = TOLERANCE) -> bool:
    """Issue 8's criterion: every event window from the fault's end + 2 s on is in the band."""
    return rec["n_after_deadline"] >= 2 and rec["worst_after"] <= tolerance


@cosim.run_doc("Run the four faults and their references through the FMUs; write the results.",
               short="The short motion program (0.9 s moves and rests) and 4 cycles (for tests).",
               dist="Folder of the built FMUs (``CMMPlant.fmu``, "
                    "``SupervisoryAdaptiveController.fmu``).",
               seed="Plant noise seed (the same for every run).",
               cycles=("int, optional", "Cycles of the program (default 6, or 4 with ``short``); "
                       ">= 4."))
def run(dist: Path = Path("dist"), out: Path = Path("results/faults"), short: bool = False,
        seed: int = 0, cycles: int | None = None, show_progress: bool = True) -> str:
    plt, out, t_start = cosim.start_run(out)
    cycles = (4 if short else 6) if cycles is None else int(cycles)
    if cycles < FAULT_CYCLE + 2:
        raise ValueError(f"cycles must be >= {FAULT_CYCLE + 2} (fault in cycle "
                         f"{FAULT_CYCLE + 1}, one cycle after it), got {cycles}")
    prog = repeated_program(cycles, short=short)
    h = prog.sample_period
    values = cosim.controller_start_values("default")
    u_min, u_max = float(values["u_min"]), float(values["u_max"])
    c_limit = float(values["correction_limit"])
    faults = faults_for(prog)

    def label(name: str) -> str | None:
        return f"faults {name:20s}" if show_progress else None

    refs = {1.0: _run_one(dist, prog, None, seed, 1.0, values, label("reference (arm 1)"))}
    runs: dict[str, dict[str, np.ndarray]] = {}
    for f in faults:
        if f.kind == "arm" and f.value not in refs:
            refs[f.value] = _run_one(dist, prog, None, seed, f.value, values,
                                     label(f"reference (arm {f.value:g})"))
        runs[f.name] = _run_one(dist, prog, f, seed, 1.0, values, label(f.name))

    j_refs = {a: event_j(r["y"], prog.events) for a, r in refs.items()}
    sweep = []
    bias = next(f for f in faults if f.kind == "bias")
    for v in (() if short else BIAS_SWEEP) + (bias.value,):
        if v == bias.value:
            r = runs[bias.name]
        else:
            r = _run_one(dist, prog, dataclasses.replace(bias, value=v), seed, 1.0, values,
                         label(f"bias step {v:g} V"))
        rec = recovery(event_j(r["y"], prog.events), j_refs[1.0], prog.events,
                       bias.samples(h)[1], h)
        ok = _recovered(rec)
        sweep.append([f"{v:g}", "never" if math.isinf(rec["recovery_time"])
                      else f"{rec['recovery_time']:.2f}", f"{100 * rec['worst_after']:.1f}%",
                      f"{rec['worst_during']:.2f}", "PASS" if ok else "**FAIL**"])
    rows, results = [], {}
    ev_cols: dict[str, list] = {"run": [], "event": [], "event_sample": [], "t_s": [],
                                "J": [], "J_reference": [], "ratio": []}
    for f in faults:
        r = runs[f.name]
        ref_key = f.value if f.kind == "arm" else 1.0
        jf = event_j(r["y"], prog.events)
        k0, k1 = f.samples(h)
        rec = recovery(jf, j_refs[ref_key], prog.events, k1, h)
        uc = r["u_controller"]
        finite = bool(np.isfinite(uc).all() and np.isfinite(r["u_c"]).all())
        within = bool(finite and uc.min() >= u_min and uc.max() <= u_max
                      and np.abs(r["u_c"]).max() <= c_limit * (1 + 1e-9))
        passed = within and _recovered(rec)
        results[f.name] = {"fault": f, "recovery": rec, "u_within": within, "passed": passed,
                           "u_range": (float(np.nanmin(uc)), float(np.nanmax(uc))),
                           "u_c_max": float(np.nanmax(np.abs(r["u_c"])))}
        for name, ratio in rec["ratios"].items():
            for key, val in (("run", f.name), ("event", name), ("event_sample", prog.events[name]),
                             ("t_s", prog.events[name] * h), ("J", jf[name]),
                             ("J_reference", j_refs[ref_key][name]), ("ratio", ratio)):
                ev_cols[key].append(val)
        rt = rec["recovery_time"]
        rows.append([
            f.name, f.describe(), f"{f.end:.3f}",
            f"[{results[f.name]['u_range'][0]:.3f}, {results[f.name]['u_range'][1]:.3f}]",
            f"{results[f.name]['u_c_max']:.3f}",
            "yes" if within else "**no**",
            f"{rec['worst_during']:.2f}",
            "never" if math.isinf(rt) else f"{rt:.2f}",
            rec["first_in_band"] or "-",
            f"{100 * rec['worst_after']:.1f}% ({rec['n_after_deadline']} events)",
            f"{rec['max_after']:.3f}",
            "PASS" if passed else "**FAIL**",
            "yes" if within and rec["max_after"] <= 1.0 + TOLERANCE else "no"])
    for a, r in refs.items():
        for name, j in j_refs[a].items():
            for key, val in (("run", f"reference arm {a:g}"), ("event", name),
                             ("event_sample", prog.events[name]), ("t_s", prog.events[name] * h),
                             ("J", j), ("J_reference", j), ("ratio", 1.0)):
                ev_cols[key].append(val)
    cosim.write_csv(out / "events.csv", ev_cols)

    t = refs[1.0]["t"]
    cols: dict[str, Any] = {"t_s": t, "u_ref_V": prog.u_ref, "direction": prog.direction}
    for a, r in refs.items():
        cols[f"y_reference_arm{a:g}_V"] = r["y"]
        cols[f"u_reference_arm{a:g}_V"] = r["u"]
    for name, r in runs.items():
        key = name.replace(" ", "_")
        cols[f"y_{key}_V"] = r["y"]
        cols[f"y_fed_{key}_V"] = r["y_fed"]
        cols[f"u_controller_{key}_V"] = r["u_controller"]
        cols[f"u_applied_{key}_V"] = r["u"]
        cols[f"mode_{key}"] = r["mode"].astype(int)
    cosim.write_csv(out / "timeseries.csv", cols)

    # legends beside the panels, never on the data
    side = dict(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    fig, axes = plt.subplots(2 * len(faults), 1, figsize=(15, 3.0 * len(faults)), sharex=True)
    for i, f in enumerate(faults):
        r = runs[f.name]
        ref = refs[f.value if f.kind == "arm" else 1.0]
        ax = axes[2 * i]
        if f.kind in ("stuck", "bias"):
            ax.plot(t, r["y_fed"], color="C0", lw=0.5, label="y fed to the controller")
        ax.plot(t, r["y"], color="C3", lw=0.6, label="plant y with the fault")
        ax.plot(t, ref["y"], color="k", lw=0.4, label="fault-free reference")
        ax.axvspan(f.start, max(f.end, f.start + 2 * h), color="C1", alpha=0.25, label="fault")
        ax.axvline(f.end + RECOVERY_TIME, color="k", lw=0.6, ls=":", label="fault end + 2 s")
        ax.set_ylabel(f"{f.name}\ny (V)")
        ax.legend(**side)
        ax = axes[2 * i + 1]
        ax.plot(t, ref["u"], color="0.6", lw=0.6, label="u reference")
        ax.plot(t, r["u_controller"], color="C2", lw=0.6, label="u controller")
        ax.plot(t, r["u"], color="C3", lw=0.5, ls="--", label="u applied")
        ax.axvspan(f.start, max(f.end, f.start + 2 * h), color="C1", alpha=0.25)
        ax.set_ylabel("u (V)")
        ax.legend(**side)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "faults.png", dpi=80)
    plt.close(fig)

    elapsed = time.perf_counter() - t_start
    lines = [
        "# Faults in closed loop (FMUs, fmpy)", "",
        f"`CMMPlant.fmu` (arm_extension 1 unless switched) and "
        f"`SupervisoryAdaptiveController.fmu` (project defaults, u limits [{u_min:g}, "
        f"{u_max:g}] V), seed {seed}, co-simulated with `fmu_src.master.closed_loop`. "
        f"Program: {prog.describe()}. Faults in cycle {FAULT_CYCLE + 1}, timed on its "
        "start(+X).", "",
        f"J = sum y^2 of the plant's output over the 256 samples after each event; the "
        f"reference is the fault-free run (for the arm switch: the plant at the new preset "
        f"from the start). Recovery time = from the fault's end to the first event window "
        f"from which on every J is within {100 * TOLERANCE:.0f}% of the reference. The "
        f"criterion: every event window starting {RECOVERY_TIME:g} s or more after the "
        f"fault's end has J within {100 * TOLERANCE:.0f}% of the reference, and u within its limits "
        f"(u in [u_min, u_max] and abs(u_c) <= correction_limit = {c_limit:g} V). "
        "The last column reads the criterion one-sided (a J lower than the fault-free "
        "run's is not a failure to recover).", "",
        "Exchange: the contract's (the `u` computed from `y(t_k)` is applied over the next "
        "interval, `fmu_src.master.closed_loop` default).", "",
    ]
    lines += cosim.md_table(
        ["fault", "injected", "fault end (s)", "controller u range (V)", "max abs(u_c) (V)",
         "u, u_c within limits",
         "worst J/J_ref (fault to end + 2 s)", "recovery time (s)", "back in band from",
         f"worst abs(J/J_ref - 1) from end + {RECOVERY_TIME:g} s",
         f"max J/J_ref from end + {RECOVERY_TIME:g} s", "result (within 20%)",
         "J <= 1.2 J_ref from end + 2 s (one-sided)"], rows)
    lines += ["", "## J per event after each fault (ratio to the reference)", ""]
    names = sorted(prog.events, key=lambda n: prog.events[n])
    hdr = ["event", "t (s)"] + [f.name for f in faults]
    erows = []
    for n in names:
        vals = [results[f.name]["recovery"]["ratios"].get(n) for f in faults]
        if all(v is None for v in vals):
            continue
        erows.append([n, f"{prog.events[n] * h:.2f}"]
                     + ["-" if v is None else f"{v:.3f}" for v in vals])
    lines += cosim.md_table(hdr, erows)
    if len(sweep) > 1:
        lines += ["", "## Bias step size", "",
                  "The bias-step fault at other sizes (same timing; the plant's own "
                  "sensor_bias is 0.01 V, its noise_std 0.002 V).", ""]
        lines += cosim.md_table(["bias step (V)", "recovery time (s)",
                                 f"worst abs(J/J_ref - 1) from end + {RECOVERY_TIME:g} s",
                                 "worst J/J_ref (fault to end + 2 s)", "result"], sweep)
    lines += ["", f"Run time: {elapsed:.1f} s."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    (out / "summary.json").write_text(json.dumps(
        {"seed": seed, "cycles": cycles, "tolerance": TOLERANCE,
         "recovery_deadline_s": RECOVERY_TIME,
         "faults": {name: _result_record(r) for name, r in results.items()}}, indent=1))
    return summary


def _result_record(r: dict[str, Any]) -> dict[str, Any]:
    """One fault's result as plain JSON values (``summary.json``)."""
    rec = r["recovery"]
    f = r["fault"]
    return {"kind": f.kind, "start_s": f.start, "end_s": f.end, "value": f.value,
            "passed": bool(r["passed"]), "u_within_limits": bool(r["u_within"]),
            "u_range_V": list(r["u_range"]), "u_c_max_V": r["u_c_max"],
            "recovery_time_s": None if math.isinf(rec["recovery_time"]) else rec["recovery_time"],
            "worst_abs_deviation_after": rec["worst_after"],
            "max_ratio_after": rec["max_after"], "events_after_deadline": rec["n_after_deadline"],
            "worst_ratio_during": rec["worst_during"],
            "ratios": rec["ratios"]}


def main() -> None:  # pragma: no cover - convenience
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", default="dist")
    ap.add_argument("--out", default="results/faults")
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--seed", type=int, default=0, help="plant noise seed")
    args = ap.parse_args()
    print(run(Path(args.dist), Path(args.out), short=args.short, seed=args.seed))


if __name__ == "__main__":  # pragma: no cover
    main()
