"""Bit-identity digest of a fixed set of closed-loop runs.

Runs a fixed set of closed-loop experiments and prints one SHA-256 per
recorded array (the controller's outputs and the plant's signals) of every
run, a digest per harness and a total digest.  Two commits whose digests are
equal produce bit-for-bit the same closed loops: this is how a refactoring
proves that it changes no behaviour.

Harnesses
---------
``python``
    The Python harness :func:`scenarios.closed_loop.run_closed_loop`
    (:class:`controller.SupervisoryAdaptiveController` against
    :class:`plant_models.CMMPlant`), always run.
``fmu``
    With ``--fmu DIST``: the same runs through the built FMUs of ``DIST``
    (controller FMU against ``CMMPlant.fmu``) with the fmpy master
    ``closed_loop``, plus an arm switch (the tunable ``arm_extension`` set
    mid-run), which the Python harness cannot do.

Runs (plant seed 0, the standard motion program of
:meth:`scenarios.motion.MotionProgram.standard`, the contract's exchange):

* the three arm presets x cold (1 cycle) / warm (2 cycles) x the controller
  presets ``default`` and ``paper``;
* repeated direction reversals (mid, default);
* faults at full extension, 3 cycles, the fault at start(+X) of cycle 3 (as
  the ``faults`` scenario): a stuck sensor for 0.5 s, a 50 mV sensor-bias
  step, 1 s of actuator clipping at 0.9 V (and, FMU only, the arm switch);
* a state round trip half-way (Python: ``get_state`` into a fresh
  controller; FMU: serialize, deserialize and set the FMU state);
* two switch variants at mid (plain-``u`` model with an exponentially
  weighted mean and estimation always on; order and transient supervision,
  direction memory off, single-move law).

The digested arrays are a fixed list (:data:`CONTROLLER_OUTPUTS`, the
outputs at the time this script was written, and :data:`PLANT_SIGNALS`);
outputs added later are listed but not digested, so the digest stays
comparable across commits that add outputs.  Each array is hashed as
little-endian float64 (integers and booleans exactly converted); the
arrays ``a``, ``b``, ``loss`` as ``(samples, n_max)``.  Identical
canonical forms make the hashes of the two harnesses comparable too: the
script reports how many arrays agree between them.

Usage::

    python benchmarks/closed_loop_digest.py [--fmu DIST] [--check REF] [--out FILE]

``--check REF`` compares with a saved output (e.g.
``benchmarks/closed_loop_digest_06ae858.txt``) and exits 1 naming every
array that differs.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller import ControllerParameters, SupervisoryAdaptiveController  # noqa: E402
from plant_models import PlantParameters  # noqa: E402
from plant_models.parameters import PRESETS as ARM_PRESETS  # noqa: E402
from scenarios.closed_loop import repeat_program, run_closed_loop  # noqa: E402
from scenarios.motion import MotionProgram  # noqa: E402
from scenarios.reversal import reversal_program  # noqa: E402

#: Controller outputs digested (the step's dict keys / FMU output names).
CONTROLLER_OUTPUTS: tuple[str, ...] = (
    "u", "u_s", "u_c", "order", "order_test", "a", "b", "loss", "residual",
    "y_pred2", "noise_mean", "identifiable", "estimating", "abrupt_change",
    "variance_ratio", "cusum_high", "cusum_low", "mode",
)
#: Controller outputs that are arrays of length n_max.
ARRAY_OUTPUTS: tuple[str, ...] = ("a", "b", "loss")
#: Plant-side signals digested: measured y, velocity, position, and the
#: command the plant applied over each interval.
PLANT_SIGNALS: tuple[str, ...] = ("y", "velocity", "position", "u_applied")
SEED = 0


@dataclasses.dataclass(frozen=True)
class Fault:
    """A fault injected between plant and controller (as the ``faults`` scenario).

    ``kind``: ``"stuck"`` (y fed frozen over [k0, k1)), ``"bias"`` (``value``
    V added to y from k0 on), ``"saturation"`` (the applied command clipped
    to +-``value`` V over [k0, k1)), ``"arm"`` (plant ``arm_extension`` set to
    ``value`` at k0; FMU harness only).
    """

    kind: str
    k0: int
    k1: int
    value: float


class _Injector:
    """Sample counter and fault logic shared by both harnesses."""

    def __init__(self, fault: Fault | None) -> None:
        self.f = fault
        self.k = 0
        self.last_y = 0.0
        self.held = 0.0

    def y_fed(self, y: float) -> float:
        f, k = self.f, self.k
        if f is not None:
            if f.kind == "stuck":
                if k == f.k0:
                    self.held = self.last_y
                if f.k0 <= k < f.k1:
                    y = self.held
            elif f.kind == "bias" and k >= f.k0:
                y = y + f.value
        self.last_y = y
        return y

    def u_applied(self, u: float) -> float:
        f, k = self.f, self.k
        self.k += 1
        if f is not None and f.kind == "saturation" and f.k0 <= k < f.k1:
            return min(max(u, -f.value), f.value)
        return u


@dataclasses.dataclass(frozen=True)
class Run:
    """One closed-loop run of the fixed set."""

    name: str
    arm: float
    preset: str
    overrides: tuple[tuple[str, Any], ...]
    program: MotionProgram
    fault: Fault | None = None
    round_trip: int | None = None      # sample at which the state is round-tripped

    @property
    def params(self) -> ControllerParameters:
        return ControllerParameters.preset(self.preset, **dict(self.overrides))


def runs(include_arm: bool) -> list[Run]:
    """The fixed set of runs (``include_arm``: the FMU-only arm switch)."""
    one = MotionProgram.standard()
    out: list[Run] = []
    for preset in ("default", "paper"):
        for arm_name, arm in ARM_PRESETS.items():
            for cycles, tag in ((1, "cold"), (2, "warm")):
                prog, _ = repeat_program(one, cycles)
                out.append(Run(f"{arm_name}-{tag}-{preset}", arm, preset, (), prog))
    out.append(Run("reversal-mid-default", ARM_PRESETS["mid"], "default", (),
                   reversal_program(cycles=3)))
    three, _ = repeat_program(one, 3)
    n = len(one.u_ref)
    ks = 2 * n + one.events["start(+X)"]          # start(+X) of cycle 3
    h = one.sample_period
    k_off = int(round(0.05 / h))
    faults = [("stuck", Fault("stuck", ks + k_off, ks + k_off + int(round(0.5 / h)), 0.0)),
              ("bias", Fault("bias", ks + k_off, ks + k_off, 0.05)),
              ("saturation", Fault("saturation", ks, ks + int(round(1.0 / h)), 0.9))]
    if include_arm:
        faults.append(("arm", Fault("arm", ks - int(round(0.5 / h)), 0, 0.0)))
    for tag, fault in faults:
        out.append(Run(f"fault-{tag}-extended-default", ARM_PRESETS["extended"], "default", (),
                       three, fault=fault))
    two, _ = repeat_program(one, 2)
    out.append(Run("roundtrip-mid-warm-default", ARM_PRESETS["mid"], "default", (), two,
                   round_trip=len(two.u_ref) // 2 + 37))
    out.append(Run("variant-plain-u-mid-warm", ARM_PRESETS["mid"], "default",
                   (("increment_model", False), ("noise_mean_forgetting", 0.995),
                    ("estimation_window", 0)), two))
    out.append(Run("variant-unsupervised-mid-warm", ARM_PRESETS["mid"], "default",
                   (("supervise_order", False), ("supervise_transient", False),
                    ("direction_memory", False), ("control_horizon", 1)), two))
    return out


def _digest(values: np.ndarray) -> str:
    arr = np.ascontiguousarray(np.asarray(values, dtype="<f8"))
    return hashlib.sha256(arr.tobytes()).hexdigest()


# ------------------------------------------------------------------ Python harness
class _PythonLink:
    """The Python controller behind the fault injector, recording every output."""

    def __init__(self, params: ControllerParameters, run: Run) -> None:
        self.ctl = SupervisoryAdaptiveController(params)
        self.inj = _Injector(run.fault)
        self.round_trip = run.round_trip
        self.rows: list[dict[str, Any]] = []
        self.extra: set[str] = set()

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        if self.inj.k == self.round_trip:
            state = self.ctl.get_state()
            fresh = SupervisoryAdaptiveController()
            fresh.set_state(state)
            self.ctl = fresh
        o = self.ctl.step(self.inj.y_fed(y), u_ref, direction)
        self.rows.append({k: (np.array(o[k]) if k in ARRAY_OUTPUTS else o[k])
                          for k in CONTROLLER_OUTPUTS})
        self.extra.update(set(o) - set(CONTROLLER_OUTPUTS))
        return {"u": self.inj.u_applied(float(o["u"]))}


def python_run(run: Run) -> tuple[dict[str, np.ndarray], set[str]]:
    """Arrays of one run in the Python harness (and the undigested output names)."""
    if run.fault is not None and run.fault.kind == "arm":
        raise ValueError("the arm switch runs only in the FMU harness")
    link = _PythonLink(run.params, run)
    res = run_closed_loop(PlantParameters(arm_extension=run.arm, seed=SEED), link,
                          run.program, record=())
    arrays = {name: np.asarray(res[name]) for name in PLANT_SIGNALS}
    for name in CONTROLLER_OUTPUTS:
        arrays[name] = np.array([row[name] for row in link.rows], dtype=float)
    return arrays, link.extra


# ------------------------------------------------------------------ FMU harness
def _fmu_output_names(n_max: int) -> list[str]:
    names: list[str] = []
    for name in CONTROLLER_OUTPUTS:
        if name == "a":
            names += [f"a[{i}]" for i in range(1, n_max + 1)]
        elif name == "b":
            names += [f"b[{i}]" for i in range(n_max)]
        elif name == "loss":
            names += [f"loss[{i}]" for i in range(1, n_max + 1)]
        else:
            names.append(name)
    return names


class _FmuLink:
    """The controller FMU behind the fault injector (for runs with a fault or round trip)."""

    def __init__(self, ctl: Any, h: float, run: Run, names: list[str]) -> None:
        self.ctl = ctl
        self.h = h
        self.inj = _Injector(run.fault)
        self.run = run
        self.names = names
        self._in_real = ctl.port(["y", "u_ref"])
        self._in_int = ctl.port(["direction"])
        groups: dict[str, list[str]] = {}
        for name in names:
            groups.setdefault(ctl._kind(name), []).append(name)
        self._ports = [(ns, ctl.port(ns)) for ns in groups.values()]

    def on_step(self, k: int, plant: Any, controller: object) -> None:
        f = self.run.fault
        if f is not None and f.kind == "arm" and k == f.k0:
            plant.set({"arm_extension": f.value})
        if k == self.run.round_trip:
            fmu = self.ctl.fmu
            st = fmu.getFMUstate()
            data = fmu.serializeFMUstate(st)
            fmu.freeFMUstate(st)
            st2 = fmu.deSerializeFMUstate(data)
            fmu.setFMUstate(st2)
            fmu.freeFMUstate(st2)

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        self._in_real.set((self.inj.y_fed(y), u_ref))
        self._in_int.set((int(direction),))
        self.ctl.do_step(self.h)
        out: dict[str, Any] = {}
        for ns, port in self._ports:
            out.update(zip(ns, port.get()))
        out["u_fmu"] = float(out["u"])                    # the controller's own command
        out["u"] = self.inj.u_applied(out["u_fmu"])       # what the plant gets
        return out


def fmu_run(run: Run, dist: Path) -> tuple[dict[str, np.ndarray], set[str]]:
    """Arrays of one run through the FMUs of ``dist`` (and the undigested output names)."""
    try:
        from fmu_src import master as cosim          # the one master, once it exists
    except ImportError:
        from scenarios import cosim
    params = run.params
    h = run.program.sample_period
    names = _fmu_output_names(params.n_max)
    values = cosim.controller_start_values(run.preset, **dict(run.overrides))
    with cosim.open_plant(dist, "tunable", SEED, arm_extension=run.arm) as plant, \
            cosim.open_controller(dist, values, name="digest") as ctl:
        declared = {v.name for v in ctl.md.modelVariables if v.causality == "output"}
        extra = {n for n in declared if n.split("[")[0] not in CONTROLLER_OUTPUTS}
        rec = tuple(n for n in names if n != "u")
        if run.fault is None and run.round_trip is None:
            # the master's own fast path; its "u" is the controller's u of each step
            res = cosim.closed_loop(plant, ctl, run.program.u_ref, run.program.direction, h,
                                    record=rec)
            u_ctl = np.asarray(res["u"])
        else:
            link = _FmuLink(ctl, h, run, names)
            res = cosim.closed_loop(plant, link, run.program.u_ref, run.program.direction, h,
                                    record=rec + ("u_fmu",), on_step=link.on_step)
            u_ctl = np.asarray(res["u_fmu"])
    arrays = {name: np.asarray(res[name]) for name in PLANT_SIGNALS}
    for name in CONTROLLER_OUTPUTS:
        if name in ARRAY_OUTPUTS:
            arrays[name] = np.column_stack([res[n] for n in names if n.startswith(name + "[")])
        elif name == "u":
            arrays[name] = u_ctl
        else:
            arrays[name] = np.asarray(res[name])
    return arrays, extra


# ------------------------------------------------------------------ main
def digest_harness(harness: str, run_fn: Callable[[Run], tuple[dict[str, np.ndarray], set[str]]],
                   the_runs: list[Run], lines: list[str],
                   hashes: dict[tuple[str, str], str]) -> str:
    total = hashlib.sha256()
    extra_all: set[str] = set()
    for run in the_runs:
        arrays, extra = run_fn(run)
        extra_all |= extra
        for name in PLANT_SIGNALS + CONTROLLER_OUTPUTS:
            d = _digest(arrays[name])
            hashes[(run.name, name)] = d
            total.update(f"{run.name} {name} {d}\n".encode())
            lines.append(f"{harness} {run.name} {name} {d}")
    t = total.hexdigest()
    lines.append(f"{harness} TOTAL {t}")
    if extra_all:
        lines.append(f"# {harness}: outputs not digested: {' '.join(sorted(extra_all))}")
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fmu", type=Path, metavar="DIST",
                    help="also run through the FMUs built in DIST")
    ap.add_argument("--check", type=Path, metavar="REF",
                    help="compare with a saved output; exit 1 if any array differs")
    ap.add_argument("--out", type=Path, metavar="FILE", help="also write the output to FILE")
    args = ap.parse_args(argv)

    lines: list[str] = []
    totals: list[str] = []
    py_hashes: dict[tuple[str, str], str] = {}
    totals.append(digest_harness("python", python_run, runs(include_arm=False), lines,
                                 py_hashes))
    if args.fmu is not None:
        fmu_hashes: dict[tuple[str, str], str] = {}
        totals.append(digest_harness("fmu", lambda r: fmu_run(r, args.fmu),
                                     runs(include_arm=True), lines, fmu_hashes))
        common = sorted(set(py_hashes) & set(fmu_hashes))
        same = sum(py_hashes[k] == fmu_hashes[k] for k in common)
        lines.append(f"# python vs fmu: {same} of {len(common)} arrays bit-identical")
    lines.append(f"TOTAL {hashlib.sha256(' '.join(totals).encode()).hexdigest()}")
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out is not None:
        args.out.write_text(text)
    if args.check is not None:
        ref = {}
        for line in args.check.read_text().splitlines():
            parts = line.split()
            if len(parts) == 4 and not line.startswith("#"):
                ref[tuple(parts[:3])] = parts[3]
        mine = {tuple(line.split()[:3]): line.split()[3] for line in lines
                if not line.startswith("#") and len(line.split()) == 4}
        checked = [k for k in mine if k in ref]
        bad = [k for k in checked if mine[k] != ref[k]]
        print(f"# check against {args.check}: {len(checked) - len(bad)} of {len(checked)} "
              f"digests equal")
        for k in bad:
            print(f"# DIFFERS: {' '.join(k)}")
        if bad or not checked:
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
