"""Check an FMU: fmpy validation, co-simulation, FMU state, libcosim.

:func:`validate_fmu_file` runs, for one ``.fmu`` file:

1. ``fmpy.validation.validate_fmu`` (modelDescription problems);
2. a short co-simulation in fmpy (``FMU2Slave``; deterministic inputs);
3. ``getFMUstate`` / ``setFMUstate`` round trip, twice: the run continues
   bit-identically both times;
4. ``serializeFMUstate`` (twice: same bytes) and ``deSerializeFMUstate`` into a
   fresh instance: it continues bit-identically;
5. the serialized state written to a file and restored in a new process: it
   continues bit-identically;
6. corrupted, foreign and garbage bytes: rejected with a non-OK status
   (at ``deSerializeFMUstate``/``setFMUstate`` when the FMU has the status
   forwarder, otherwise by refusing the next ``doStep``), an error log line,
   the state unchanged, the process alive;
7. two instances stepped alternately in one process: each equals the run of a
   single instance;
8. for an FMU that cannot handle variable step sizes: a step of 1.5 times
   the default step (not a whole multiple of it) is refused with a non-OK
   status and a log line naming both step sizes;
9. the same run in libcosim (libcosimpy, fixed step in integer ns), with the
   outputs compared with fmpy's.

Steps 2-9 run in a child process, so that a crash of the FMU is reported as a
failed check instead of killing the caller.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

#: Number of communication steps of each validation segment.
N_STEPS = 100


@dataclass
class Check:
    """One check of a validation: its name, outcome and details."""

    name: str
    ok: bool
    detail: str = ""


@dataclass
class ValidationReport:
    """Outcome of :func:`validate_fmu_file`.

    Attributes
    ----------
    path : pathlib.Path
    checks : list of Check
    timings : dict
        Measured figures (e.g. ``us_per_step_fmpy``), for information.
    """

    path: Path
    checks: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """All checks passed (and there was at least one)."""
        return bool(self.checks) and all(c.ok for c in self.checks)

    def summary(self) -> str:
        """Human-readable text: one line per check, then the timings."""
        lines = [f"{self.path.name}: {'OK' if self.ok else 'FAILED'}"]
        for c in self.checks:
            lines.append(f"  [{'ok' if c.ok else 'FAIL'}] {c.name}" + (f": {c.detail}" if c.detail else ""))
        for k, v in self.timings.items():
            lines.append(f"  {k} = {v:.1f}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------- helpers
def input_signals(model_description: Any, n: int) -> dict:
    """Deterministic test inputs for every input variable, ``n`` samples each.

    Real inputs: sines of different frequencies (amplitude 1, or clipped to
    the range); Integer inputs: blocks of +1, 0, -1, 0 (clipped to the range);
    Boolean inputs: alternating blocks.

    Returns
    -------
    dict
        name -> list of n values (Python floats, ints or bools).
    """
    out = {}
    k = np.arange(n)
    for j, v in enumerate(x for x in model_description.modelVariables if x.causality == "input"):
        if v.type == "Real":
            s = np.sin(0.05 * (j + 1) * k + 0.3 * j)
            lo = -math.inf if v.min is None else float(v.min)
            hi = math.inf if v.max is None else float(v.max)
            out[v.name] = [float(x) for x in np.clip(s, lo, hi)]
        elif v.type == "Integer":
            pattern = [1, 0, -1, 0]
            vals = [pattern[(i // 40) % 4] for i in range(n)]
            lo = -(2 ** 31) if v.min is None else int(v.min)
            hi = 2 ** 31 - 1 if v.max is None else int(v.max)
            out[v.name] = [min(max(x, lo), hi) for x in vals]
        elif v.type == "Boolean":
            out[v.name] = [bool((i // 30) % 2) for i in range(n)]
    return out


def _bits(rows: Sequence[Sequence[float]]) -> np.ndarray:
    return np.asarray(rows, dtype=np.float64).view(np.uint64)


class _Logs:
    """Collects FMU log messages of an fmpy instance."""

    def __init__(self) -> None:
        self.messages: list = []


def instantiate_logged(md: Any, unzipdir: str, name: str,
                       log: Callable[[str, int, str], None]) -> Any:
    """An fmpy ``FMU2Slave`` instantiated with a logger, after ``setupExperiment(0)``.

    Parameters
    ----------
    md : fmpy ModelDescription
        The FMU's model description.
    unzipdir : str
        Folder of the extracted FMU.
    name : str
        Instance name.
    log : callable
        ``log(instance_name, status, message)`` for every FMU log message.
        fmpy's native logger proxy keeps one Python logger per process: the
        latest instance's ``log`` receives the messages of every instance,
        so filter by ``instance_name`` when several are alive.

    Returns
    -------
    fmpy.fmi2.FMU2Slave
        In the instantiated state (initialization mode not yet entered).
    """
    from ctypes import byref

    from fmpy import fmi2 as f2
    from fmpy.fmi2 import FMU2Slave

    cb = f2.fmi2CallbackFunctions()

    def logger(env, instance, status, category, message):
        log(instance.decode("utf-8", "replace") if instance else "", int(status),
            message.decode("utf-8", "replace") if message else "")

    cb.logger = f2.fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = f2.fmi2CallbackAllocateMemoryTYPE(f2.calloc)
    cb.freeMemory = f2.fmi2CallbackFreeMemoryTYPE(f2.free)
    try:
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(byref(cb))
    except Exception:  # noqa: BLE001 - messages then arrive unformatted
        pass
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu._sac_callbacks = cb  # keep the ctypes callbacks alive
    fmu.instantiate(callbacks=cb, loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    return fmu


def _fmpy_instance(path: Path, unzipdir: str, md: Any, name: str, logs: _Logs):
    fmu = instantiate_logged(md, unzipdir, name,
                             lambda inst, status, msg: logs.messages.append((status, msg)))
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


class _Runner:
    """Drives one fmpy instance with the test inputs."""

    def __init__(self, md: Any, inputs: dict, h: float) -> None:
        self.md = md
        self.h = h
        self.inputs = inputs
        self.vars = {v.name: v for v in md.modelVariables}
        self.outs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.out_vr = [v.valueReference for v in self.outs]

    def set_inputs(self, fmu: Any, k: int) -> None:
        for name, vals in self.inputs.items():
            v = self.vars[name]
            if v.type == "Real":
                fmu.setReal([v.valueReference], [vals[k]])
            elif v.type == "Integer":
                fmu.setInteger([v.valueReference], [vals[k]])
            else:
                fmu.setBoolean([v.valueReference], [vals[k]])

    def run(self, fmu: Any, k0: int, n: int) -> list:
        rows = []
        for k in range(k0, k0 + n):
            self.set_inputs(fmu, k)
            fmu.doStep(k * self.h, self.h)
            rows.append(fmu.getReal(self.out_vr))
        return rows


def _worker(path: Path) -> dict:
    """Checks 2-6 (run in a child process); returns checks and timings."""
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException

    from fmu_src import state_codec

    checks: list = []
    timings: dict = {}
    md = read_model_description(str(path))
    h = float(md.defaultExperiment.stepSize) if md.defaultExperiment and \
        md.defaultExperiment.stepSize else 0.0025
    n = N_STEPS
    inputs = input_signals(md, 3 * n + 2)
    run = _Runner(md, inputs, h)
    unzipdir = extract(str(path))
    logs = _Logs()

    # 2. co-simulation in fmpy
    fmu = _fmpy_instance(path, unzipdir, md, "validate_a", logs)
    t0 = time.perf_counter()
    first = run.run(fmu, 0, n)
    timings["us_per_step_fmpy"] = (time.perf_counter() - t0) / n * 1e6
    finite = bool(np.all(np.isfinite(np.asarray(first, dtype=float))))
    checks.append(dict(name=f"co-simulation in fmpy ({n} steps of {h!r} s)", ok=finite,
                       detail="" if finite else "non-finite outputs"))

    # 3. get/set state round trip, twice
    state = fmu.getFMUstate()
    seg_a = run.run(fmu, n, n)
    fmu.setFMUstate(state)
    seg_b = run.run(fmu, n, n)
    fmu.setFMUstate(state)
    seg_b2 = run.run(fmu, n, n)
    same = bool(np.array_equal(_bits(seg_a), _bits(seg_b))
                and np.array_equal(_bits(seg_a), _bits(seg_b2)))
    checks.append(dict(name="getFMUstate/setFMUstate: set twice, continues bit-identically", ok=same,
                       detail="" if same else "outputs differ after setFMUstate"))

    # 4. serialize / deserialize into a fresh instance
    raw1 = bytes(fmu.serializeFMUstate(state))
    raw2 = bytes(fmu.serializeFMUstate(state))
    fresh = _fmpy_instance(path, unzipdir, md, "validate_b", logs)
    st2 = fresh.deSerializeFMUstate(raw1)
    fresh.setFMUstate(st2)
    seg_c = run.run(fresh, n, n)
    same = raw1 == raw2 and bool(np.array_equal(_bits(seg_a), _bits(seg_c)))
    checks.append(dict(
        name="serializeFMUstate/deSerializeFMUstate into a fresh instance: continues "
             "bit-identically", ok=same,
        detail=f"{len(raw1)} bytes" if same else
        ("serialization not deterministic" if raw1 != raw2 else "outputs differ")))
    fresh.freeFMUstate(st2)
    fresh.terminate()
    fresh.freeInstance()

    # 5. serialized to a file, restored in a new process
    import tempfile

    with tempfile.TemporaryDirectory(prefix="sacfmu_validate_") as td:
        blob_file = Path(td) / "state.bin"
        blob_file.write_bytes(raw1)
        r = subprocess.run([sys.executable, "-m", "fmu_src.validate", "--restore", str(path),
                            str(blob_file), str(n)], capture_output=True, text=True, timeout=300)
    try:
        hexrows = json.loads(r.stdout.strip().splitlines()[-1])
        rows = np.array([[int(x, 16) for x in row] for row in hexrows], dtype=np.uint64)
        same = r.returncode == 0 and bool(np.array_equal(rows, _bits(seg_a)))
        detail = "" if same else "outputs differ in the new process"
    except (IndexError, ValueError) as exc:
        same, detail = False, f"restore process failed ({r.returncode}): {r.stderr.strip()[-400:]}"
    checks.append(dict(name="serialized state restored from a file in a new process: continues "
                            "bit-identically", ok=same, detail=detail))

    # 6. corrupted and foreign bytes
    bad = bytearray(raw1)
    bad[len(bad) // 2] ^= 0x10
    mid = md.coSimulation.modelIdentifier
    foreign = state_codec.encode_state({"x": 1.0}, mid + "_other", "0" * 20)
    outcomes = []
    for label, blob in (("corrupted", bytes(bad)), ("foreign", foreign), ("garbage", b"\x00" * 7),
                        ("truncated", raw1[:-1])):
        fmu.setFMUstate(state)
        nlog = len(logs.messages)
        at = ""
        try:
            s = fmu.deSerializeFMUstate(blob)
        except FMICallException as exc:
            s, at = None, f"deSerializeFMUstate status {exc.status}"
        if s is not None:
            try:
                fmu.setFMUstate(s)
            except FMICallException as exc:
                at = f"setFMUstate status {exc.status}"
            fmu.freeFMUstate(s)
        if not at:
            # no status forwarder: the error is latched, the next doStep refused
            run.set_inputs(fmu, n)
            try:
                fmu.doStep(n * h, h)
            except FMICallException as exc:
                at = f"next doStep refused, status {exc.status}"
        logged = any(st >= 3 for st, _ in logs.messages[nlog:])
        seg = run.run(fmu, n, n)  # the state must be the one set before the bad bytes
        unchanged = bool(np.array_equal(_bits(seg), _bits(seg_a)))
        outcomes.append((label, f"{at or 'NOT rejected'}, logged={logged}, "
                                f"unchanged={unchanged}", bool(at) and logged and unchanged))
    ok = all(o[2] for o in outcomes)
    checks.append(dict(name="corrupted/foreign bytes rejected, state unchanged, process alive",
                       ok=ok, detail="; ".join(f"{a}: {b}" for a, b, _ in outcomes)))
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()

    # 7. two instances, stepped alternately
    f1 = _fmpy_instance(path, unzipdir, md, "validate_c", logs)
    f2 = _fmpy_instance(path, unzipdir, md, "validate_d", logs)
    r1, r2 = [], []
    for k in range(n):
        r1 += run.run(f1, k, 1)
        r2 += run.run(f2, k, 1)
    same = bool(np.array_equal(_bits(r1), _bits(first)) and np.array_equal(_bits(r2), _bits(first)))
    checks.append(dict(name="two instances in one process do not disturb each other", ok=same,
                       detail="" if same else "alternately stepped instances differ from one alone"))

    # 8. a step other than the default step, for a fixed-step FMU
    if md.coSimulation.canHandleVariableCommunicationStepSize is False or \
            str(md.coSimulation.canHandleVariableCommunicationStepSize).lower() == "false":
        nlog = len(logs.messages)
        try:
            f1.doStep(n * h, 1.5 * h)
            refused = False
        except FMICallException:
            refused = True
        named = any(repr(h) in m and repr(1.5 * h) in m for _, m in logs.messages[nlog:])
        checks.append(dict(name="communication step not a multiple of the sample period refused",
                           ok=refused and named,
                           detail=f"refused={refused}, log names both steps={named}"))
    for f in (f1, f2):
        f.terminate()
        f.freeInstance()

    # 6. libcosim
    try:
        lib_rows, us = run_libcosim(path, md, inputs, h, n)
        timings["us_per_step_libcosim"] = us
        same = bool(np.array_equal(_bits(first), _bits(lib_rows)))
        detail = "outputs bit-identical to fmpy" if same else \
            f"max |diff| = {np.max(np.abs(np.asarray(first) - np.asarray(lib_rows))):.3g}"
        checks.append(dict(name="libcosim run (fixed step) equals fmpy", ok=same, detail=detail))
    except Exception as exc:  # noqa: BLE001
        checks.append(dict(name="libcosim run (fixed step) equals fmpy", ok=False,
                           detail=f"{type(exc).__name__}: {exc}"))
    return {"checks": checks, "timings": timings}


def run_libcosim(path: Path, md: Any, inputs: dict, h: float, n: int) -> tuple:
    """Run ``n`` fixed steps of ``h`` in libcosim with the given inputs.

    Returns
    -------
    rows : list of list of float
        Real outputs (model-description order) after each step.
    us_per_step : float
        Wall time per step (µs).
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    step_ns = int(round(h * 1e9))
    execution = CosimExecution.from_step_size(step_size=step_ns)
    slave = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="plant"))
    manip = CosimManipulator.create_override()
    execution.add_manipulator(manipulator=manip)
    obs = CosimObserver.create_last_value()
    execution.add_observer(observer=obs)
    variables = {v.name: v for v in md.modelVariables}
    out_vr = [v.valueReference for v in md.modelVariables
              if v.causality == "output" and v.type == "Real"]
    rows = []
    t0 = time.perf_counter()
    for k in range(n):
        for name, vals in inputs.items():
            v = variables[name]
            if v.type == "Real":
                manip.slave_real_values(slave, [v.valueReference], [vals[k]])
            elif v.type == "Integer":
                manip.slave_integer_values(slave, [v.valueReference], [vals[k]])
            else:
                manip.slave_boolean_values(slave, [v.valueReference], [vals[k]])
        if not execution.step():
            raise RuntimeError(f"libcosim step {k} failed")
        rows.append(list(obs.last_real_values(slave, out_vr)))
    us = (time.perf_counter() - t0) / n * 1e6
    execution.stop()
    return rows, us


def validate_fmu_file(path: Path) -> ValidationReport:
    """Validate one FMU file (see the module docstring for the checks).

    Parameters
    ----------
    path : pathlib.Path
        The ``.fmu`` file.

    Returns
    -------
    ValidationReport
        ``.ok`` and ``.summary()``.
    """
    from fmpy.validation import validate_fmu

    path = Path(path)
    report = ValidationReport(path=path)
    if not path.is_file():
        report.checks.append(Check("FMU file exists", False, f"no such file {path}"))
        return report
    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # noqa: BLE001
        problems = [f"{type(exc).__name__}: {exc}"]
    report.checks.append(Check("fmpy.validation.validate_fmu", not problems,
                               "no problems" if not problems else "; ".join(map(str, problems))))
    if problems:
        return report
    r = subprocess.run([sys.executable, "-m", "fmu_src.validate", "--worker", str(path)],
                       capture_output=True, text=True, timeout=600)
    try:
        result = json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        report.checks.append(Check(
            "co-simulation checks (child process)", False,
            f"child process ended with status {r.returncode}: {r.stderr.strip()[-800:]}"))
        return report
    for c in result["checks"]:
        report.checks.append(Check(**c))
    report.timings.update(result["timings"])
    if r.returncode != 0:
        report.checks.append(Check("child process exit", False, f"status {r.returncode}"))
    return report


def _restore_worker(path: Path, blob_file: Path, n: int) -> list:
    """Deserialize a state from a file into a fresh instance; run ``n`` steps from sample ``n``.

    Returns the Real outputs as hex strings of their bit patterns.
    """
    from fmpy import extract, read_model_description

    md = read_model_description(str(path))
    h = float(md.defaultExperiment.stepSize) if md.defaultExperiment and \
        md.defaultExperiment.stepSize else 0.0025
    inputs = input_signals(md, 3 * n + 2)
    run = _Runner(md, inputs, h)
    fmu = _fmpy_instance(path, extract(str(path)), md, "validate_restore", _Logs())
    st = fmu.deSerializeFMUstate(Path(blob_file).read_bytes())
    fmu.setFMUstate(st)
    rows = run.run(fmu, n, n)
    fmu.freeFMUstate(st)
    fmu.terminate()
    fmu.freeInstance()
    return [[format(int(x), "x") for x in row] for row in _bits(rows)]


if __name__ == "__main__":  # worker entry point
    if len(sys.argv) == 5 and sys.argv[1] == "--restore":
        out = _restore_worker(Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4]))
        sys.stdout.flush()
        print(json.dumps(out))
        sys.exit(0)
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        out = _worker(Path(sys.argv[2]))
        sys.stdout.flush()
        print(json.dumps(out))
        sys.exit(0)
    report = validate_fmu_file(Path(sys.argv[1]))
    print(report.summary())
    sys.exit(0 if report.ok else 1)
