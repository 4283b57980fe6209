"""The co-simulation master of sac-fmu: fmpy, with the libcosim path beside it.

Every co-simulation of the project's FMUs runs here: the scenarios, ``sac-fmu
validate``, the tests and the benchmarks.

fmpy (:class:`fmpy.fmi2.FMU2Slave`, wrapped by :class:`FmuInstance`):

- :func:`closed_loop`: controller + plant over a motion program. At each
  communication point ``t_k`` the master reads the plant's ``y(t_k)``, sets
  the controller's inputs ``y``, ``u_ref``, ``direction``, calls
  ``doStep(t_k, h)`` on it and reads its ``u``. With the default exchange
  ``"jacobi"`` (the interface's timing, and libcosim's fixed-step algorithm:
  every FMU steps with the outputs of the previous step; the Python harness
  :mod:`scenarios.closed_loop` does the same) the plant applies that ``u``
  over ``[t_k + h, t_k + 2h]``: one sample of computation delay.
  ``"gauss-seidel"`` applies it at once, over ``[t_k, t_k + h]``. The
  controller is the FMU or any Python object with ``step(y, u_ref,
  direction) -> mapping`` (e.g. the fixed LQG baseline): one loop for both.
- :func:`drive` / :func:`open_loop`: one FMU driven by given input sequences
  (the plant without control; the checks of :mod:`fmu_src.validate`).

libcosim (libcosimpy, fixed step in integer nanoseconds):
:func:`libcosim_closed_loop` runs an SSP archive of the same closed loop,
:func:`run_libcosim` one FMU with given inputs.

Start values and files: :data:`CONTROLLER_FMU`, :data:`PLANT_FMUS`,
:func:`controller_start_values`, :func:`open_plant`, :func:`open_controller`,
:func:`controller_capacity`, :func:`require_dist`.

The per-step calls go straight to the FMI functions with preallocated ctypes
buffers (:class:`_Port`): fmpy's convenience ``getReal``/``setReal`` allocate
two ctypes arrays per call, which would dominate a 2.5 ms-sample closed loop.
Per sample the FMU closed loop makes one FMI call per port and nothing else:
the command ``u`` is read in the same ``getReal`` as the recorded Real
outputs, ``direction`` is set only when it changes (without ``on_step``), the
calls keep the GIL (:meth:`FmuInstance.held_gil_function`), the motion
program is indexed as Python lists and the recordings are collected in lists
and copied into the result arrays at the end (``benchmarks/bench_speed.py``).
"""
from __future__ import annotations

import ctypes
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

from fmu_src.validation import MissingFmuError, UsageError, check_choice, require_fmu

__all__ = ["FmuInstance", "CosimError", "progress", "closed_loop", "open_loop", "drive",
           "PLANT_FMUS", "CONTROLLER_FMU", "controller_start_values", "open_plant",
           "open_controller", "controller_capacity", "require_dist", "run_uncontrolled",
           "run_controlled", "libcosim_closed_loop", "run_libcosim", "instantiate_logged"]

#: Plant FMU file of each arm preset.
PLANT_FMUS: dict[str, str] = {
    "retracted": "CMMPlant_retracted.fmu",
    "mid": "CMMPlant_mid.fmu",
    "extended": "CMMPlant_extended.fmu",
}
#: The plant FMU with a tunable ``arm_extension``.
TUNABLE_PLANT_FMU = "CMMPlant.fmu"
#: Controller FMU file.
CONTROLLER_FMU = "SupervisoryAdaptiveController.fmu"


class CosimError(RuntimeError):
    """An FMI call returned an error status during a co-simulation."""


# ---------------------------------------------------------------- fmpy instance
#: Every logger callback handed to fmpy in this process (kept alive, see below).
_LOGGERS: list = []


def _logging_callbacks(log: Callable[[str, int, str], None]) -> Any:
    """fmpy callbacks that hand every FMU log message to ``log(instance, status, message)``."""
    from ctypes import byref

    from fmpy import fmi2 as f2

    cb = f2.fmi2CallbackFunctions()

    def logger(env, instance, status, category, message):
        log(instance.decode("utf-8", "replace") if instance else "", int(status),
            message.decode("utf-8", "replace") if message else "")

    fn = f2.fmi2CallbackLoggerTYPE(logger)
    cb.logger = fn
    # fmpy's native logger proxy keeps the latest logger in a process-wide
    # variable and calls it for every instance: a logger must outlive its
    # instance, or the next message of another instance calls freed memory
    _LOGGERS.append(fn)
    cb.allocateMemory = f2.fmi2CallbackAllocateMemoryTYPE(f2.calloc)
    cb.freeMemory = f2.fmi2CallbackFreeMemoryTYPE(f2.free)
    try:
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(byref(cb))
    except Exception:  # noqa: BLE001 - messages then arrive unformatted
        pass
    return cb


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
    cb = _logging_callbacks(log)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu._sac_callbacks = cb  # keep the ctypes callbacks alive
    fmu.instantiate(callbacks=cb, loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    return fmu


class _Port:
    """Preallocated ctypes buffers for one group of variables of one type."""

    def __init__(self, inst: "FmuInstance", kind: str, vrs: Sequence[int]):
        n = len(vrs)
        ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[kind]
        self.n = n
        self.vr = (fmi2ValueReference * n)(*vrs)
        self.val = (ctype * n)()
        self.get_fn = inst.held_gil_function(f"fmi2Get{kind}")
        self.set_fn = inst.held_gil_function(f"fmi2Set{kind}")
        self.comp = inst.fmu.component

    def get(self) -> list:
        status = self.get_fn(self.comp, self.vr, self.n, self.val)
        if status > 1:
            raise CosimError(f"fmi2Get returned status {status}")
        return self.val[:]

    def set(self, values: Sequence) -> None:
        self.val[:] = values  # one slice assignment (len(values) == n)
        status = self.set_fn(self.comp, self.vr, self.n, self.val)
        if status > 1:
            raise CosimError(f"fmi2Set returned status {status}")


class FmuInstance:
    """One instantiated and initialised co-simulation FMU, by variable names.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    name : str
        Instance name.
    parameters : mapping of str to float, int or bool, optional
        Start values set before initialisation.
    logging : bool
        Turn FMU logging on (messages printed by fmpy's default logger).
    start_time : float
        ``setupExperiment`` start time (s).
    log : callable, optional
        ``log(instance_name, status, message)`` receives the FMU's log
        messages instead (logging on; see :func:`instantiate_logged`).
    unzipdir : str, optional
        An already extracted copy of the FMU to use (kept at :meth:`close`);
        default: a private extraction, removed at :meth:`close`.

    Attributes
    ----------
    fmu : fmpy.fmi2.FMU2Slave
        The fmpy instance (e.g. for the FMU-state functions).
    md : fmpy ModelDescription
    time : float
        Communication point of the next :meth:`do_step` (s).
    """

    def __init__(self, path: Path, name: str, parameters: Mapping[str, object] | None = None,
                 logging: bool = False, start_time: float = 0.0,
                 log: Callable[[str, int, str], None] | None = None,
                 unzipdir: str | None = None):
        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self._own_unzipdir = unzipdir is None
        self.unzipdir = (extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="sacfmu_"))
                         if unzipdir is None else unzipdir)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.unzipdir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        if log is None:
            self.fmu.instantiate(loggingOn=logging)
        else:
            cb = _logging_callbacks(log)
            self.fmu._sac_callbacks = cb  # keep the ctypes callbacks alive
            self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=start_time)
        self.set(parameters or {})
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        # the same loaded binary as a PyDLL: its calls keep the GIL (held_gil_function)
        self._held_dll = ctypes.PyDLL(self.fmu.dll._name)
        self._do_step = self.held_gil_function("fmi2DoStep")
        self.time = start_time

    def held_gil_function(self, name: str):
        """FMI function ``name`` of this FMU, called with the GIL held.

        fmpy loads the binary as a :class:`ctypes.CDLL`, whose calls release
        the GIL; a pythonfmu FMU then takes it back at once to run its Python
        code. The master is single-threaded, so the per-step calls keep it
        (through a :class:`ctypes.PyDLL` handle of the same loaded library,
        with fmpy's argument and result types): about 0.15 µs less per call.
        """
        ref = self.fmu._functions[name]
        f = getattr(self._held_dll, name)
        f.argtypes, f.restype = ref.argtypes, ref.restype
        return f

    def _kind(self, name: str) -> str:
        try:
            return self.vars[name].type
        except KeyError:
            raise KeyError(f"{self.path.name} has no variable {name!r}") from None

    def set(self, values: Mapping[str, object]) -> None:
        """Set variables by name (any causality the FMU accepts now)."""
        for name, value in values.items():
            kind = self._kind(name)
            vr = [self.vars[name].valueReference]
            if kind == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif kind == "Integer":
                self.fmu.setInteger(vr, [int(value)])
            elif kind == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            else:
                raise TypeError(f"variable {name!r} has unsupported type {kind}")

    def get(self, name: str):
        """Read one variable by name."""
        kind = self._kind(name)
        vr = [self.vars[name].valueReference]
        return {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                "Boolean": self.fmu.getBoolean}[kind](vr)[0]

    def port(self, names: Sequence[str]) -> _Port:
        """Fast accessor for a group of variables of one type."""
        kinds = {self._kind(n) for n in names}
        if len(kinds) != 1:
            raise TypeError(f"a port needs variables of one type, got {sorted(kinds)}")
        return _Port(self, kinds.pop(), [self.vars[n].valueReference for n in names])

    def ports(self, names: Sequence[str]) -> list[tuple[list[str], _Port]]:
        """One :class:`_Port` per variable type among ``names`` (first-seen order)."""
        groups: dict[str, list[str]] = {}
        for name in dict.fromkeys(names):
            groups.setdefault(self._kind(name), []).append(name)
        return [(group, self.port(group)) for group in groups.values()]

    def do_step(self, h: float) -> None:
        """``doStep(time, h)``, then ``time += h``.

        Raises
        ------
        CosimError
            The FMU returned an error status.
        """
        status = self._do_step(self.fmu.component, self.time, h, 1)
        if status > 1:
            raise CosimError(f"{self.path.name}: doStep at t={self.time!r} returned status {status}")
        self.time += h

    def close(self) -> None:
        """Terminate and free the instance (and its private extraction)."""
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            if self._own_unzipdir:
                shutil.rmtree(self.unzipdir, ignore_errors=True)

    def __enter__(self) -> "FmuInstance":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(iterable: Iterable, total: int, label: str, enabled: bool = True,
             stream=sys.stderr, width: int = 30, every: float = 10.0) -> Iterable:
    """A dependency-free text progress report: items done, elapsed and remaining time.

    On a terminal a bar is redrawn in place (about every 2%); into a file or
    pipe (CI logs) one line is written at the start, at every tenth of the
    items and at least every ``every`` seconds, e.g.
    ``forgetting: 6/18 (33%), 41 s elapsed, about 82 s left``.
    """
    if not enabled or total <= 0:
        yield from iterable
        return
    clock = time.perf_counter
    t0 = clock()

    def status(done: int) -> str:
        el = clock() - t0
        left = f", about {el * (total - done) / done:.0f} s left" if 0 < done < total else ""
        return f"{done}/{total} ({100 * done / total:.0f}%), {el:.0f} s elapsed{left}"

    tty = bool(getattr(stream, "isatty", lambda: False)())
    if not tty:
        stream.write(f"{label}: {total} to do\n")
        stream.flush()
        marks = {max(1, (total * q) // 10) for q in range(1, 11)}
        last = t0
        for i, item in enumerate(iterable):
            yield item
            now = clock()
            if i + 1 in marks or now - last >= every:
                last = now
                stream.write(f"{label}: {status(i + 1)}\n")
                stream.flush()
        return
    step = max(1, total // 50)
    for i, item in enumerate(iterable):
        yield item
        if (i + 1) % step == 0 or i == total - 1:
            done = (i + 1) / total
            bar = "#" * int(width * done)
            stream.write(f"\r{label} [{bar:<{width}}] {status(i + 1)}   ")
            stream.flush()
    stream.write("\n")
    stream.flush()


# ---------------------------------------------------------------- one FMU, given inputs
def drive(inst: FmuInstance, inputs: Mapping[str, Sequence], outputs: Sequence[str],
          h: float, k0: int = 0, n: int | None = None,
          on_step: Callable[[int, FmuInstance], None] | None = None,
          before: bool = False) -> np.ndarray:
    """Step one FMU with given input sequences and record its outputs.

    Each step ``k``: ``on_step(k, inst)``, set the inputs' ``values[k]``,
    ``doStep(inst.time, h)``; the outputs are read after the step, or with
    ``before`` after ``on_step`` and before the inputs are set (the samples
    at ``t_k``).

    Parameters
    ----------
    inst : FmuInstance
        Stepped from ``inst.time`` (updated).
    inputs : mapping of str to sequence
        Input name -> values by sample index.
    outputs : sequence of str
        Variables to record (any types; returned as float).
    h : float
        Communication step (s).
    k0, n : int
        Steps ``k0 .. k0 + n - 1`` (``n`` default: to the end of the inputs).
    on_step : callable, optional
        ``on_step(k, inst)`` before step ``k`` (``inst.time`` is current).
    before : bool
        Record before each step instead of after it.

    Returns
    -------
    ndarray, shape (n, len(outputs))
        Row ``k - k0``: the outputs of step ``k``, in the order given.
    """
    if n is None:
        n = min((len(v) for v in inputs.values()), default=0) - k0
    in_ports = [(port.set, [list(inputs[x]) for x in names])
                for names, port in inst.ports(list(inputs))]
    out_ports = inst.ports(outputs)
    flat = [x for names, _ in out_ports for x in names]
    gets = [port.get for _, port in out_ports]
    rows = []
    for k in range(k0, k0 + n):
        if on_step is not None:
            on_step(k, inst)
        if before:
            row: list = []
            for get in gets:
                row += get()
            rows.append(row)
        for set_, seqs in in_ports:
            set_([s[k] for s in seqs])
        inst.do_step(h)
        if not before:
            row = []
            for get in gets:
                row += get()
            rows.append(row)
    table = np.array(rows, dtype=float).reshape(n, len(flat))
    return table[:, [flat.index(x) for x in outputs]]


def open_loop(plant: FmuInstance, u: np.ndarray, h: float,
              on_step: Callable[[int, FmuInstance], None] | None = None) -> dict:
    """Drive a plant FMU with a command sequence.

    Parameters
    ----------
    plant : FmuInstance
        Plant FMU (inputs ``u``; outputs ``y``, ``velocity``, ``position``).
    u : ndarray, shape (n,)
        Command held over each interval ``[k h, (k+1) h]`` (V).
    h : float
        Communication step (s).
    on_step : callable, optional
        Called as ``on_step(k, plant)`` before step ``k`` (e.g. to move the arm).

    Returns
    -------
    dict
        ``t``, ``u``, ``y``, ``velocity``, ``position``: arrays of shape (n,);
        outputs sampled at ``t_k``, before the step that applies ``u[k]``.
    """
    n = len(u)
    rec = drive(plant, {"u": np.asarray(u, float).tolist()}, ["y", "velocity", "position"], h,
                0, n, on_step=on_step, before=True)
    return {"t": np.arange(n) * h, "u": np.asarray(u, float), "y": rec[:, 0],
            "velocity": rec[:, 1], "position": rec[:, 2]}


# ---------------------------------------------------------------- closed loop
class _FmuController:
    """The controller FMU as one call per sample (the fast path of :func:`closed_loop`)."""

    def __init__(self, ctrl: FmuInstance, record: Sequence[str], h: float,
                 always_set_direction: bool):
        self.ctrl = ctrl
        c_set_real = ctrl.port(["y", "u_ref"]).set
        c_set_int = ctrl.port(["direction"]).set
        # u is read together with the recorded Real outputs: one getReal per sample
        groups = ctrl.ports(["u", *record])
        if groups[0][0][0] != "u":
            raise TypeError(f"{ctrl.path.name}: output u must be a Real")
        self._groups = groups
        c_get_real = groups[0][1].get
        other_gets = [port.get for _, port in groups[1:]]
        self.u0 = c_get_real()[0]  # the controller's initial u
        self.rec_real: list = []  # per sample [u, recorded Reals...]
        self.rec_other: list = [[] for _ in other_gets]  # per port, per sample its values
        rec_real, rec_other = self.rec_real, self.rec_other
        # doStep inline (the raw FMI function, the time kept locally)
        c_ds, c_comp = ctrl._do_step, ctrl.fmu.component
        name = ctrl.path.name
        tc = ctrl.time
        d_set = None  # direction last set on the controller

        def step(y: float, u_ref: float, d: int) -> float:
            nonlocal tc, d_set
            c_set_real((y, u_ref))
            if d != d_set or always_set_direction:
                # an FMU input keeps its value until it is set again: the
                # direction changes a few times per motion program, set it then
                c_set_int((d,))
                d_set = d
            st = c_ds(c_comp, tc, h, 1)
            if st > 1:
                raise CosimError(f"{name}: doStep at t={tc!r} returned status {st}")
            tc += h
            vals = c_get_real()
            rec_real.append(vals)
            for rows, get in zip(rec_other, other_gets):
                rows.append(get())
            return vals[0]

        def sync() -> None:
            ctrl.time = tc

        self.step, self.sync = step, sync

    def recorded(self, n: int) -> dict:
        out = {}
        for (names, _), rows in zip(self._groups, [self.rec_real, *self.rec_other]):
            vals = np.array(rows, dtype=float).reshape(n, len(names))
            for j, name in enumerate(names):
                out[name] = vals[:, j]
        out.pop("u")
        return out


class _PythonController:
    """A Python controller object (``step(y, u_ref, direction) -> mapping``) in :func:`closed_loop`."""

    def __init__(self, ctrl: Any, record: Sequence[str]):
        names = list(dict.fromkeys(record))
        self._names = names
        rows: list = []
        self._rows = rows
        c_step = ctrl.step
        self.u0 = 0.0

        def step(y: float, u_ref: float, d: int) -> float:
            o = c_step(y, u_ref, d)
            rows.append([o[x] for x in names])
            return float(o["u"])

        self.step = step

    def sync(self) -> None:
        pass

    def recorded(self, n: int) -> dict:
        vals = np.array(self._rows, dtype=float).reshape(n, len(self._names))
        return {name: vals[:, j] for j, name in enumerate(self._names)}


def closed_loop(plant: FmuInstance, controller, u_ref: np.ndarray,
                direction: np.ndarray, h: float, record: Sequence[str] = ("u_s", "u_c"),
                label: str | None = None,
                on_step: Callable[[int, FmuInstance, object], None] | None = None,
                exchange: str = "jacobi") -> dict:
    """Co-simulate a controller and a plant FMU over a motion program.

    Parameters
    ----------
    plant : FmuInstance
        Plant FMU.
    controller : FmuInstance or object
        ``SupervisoryAdaptiveController`` FMU, or a Python controller with
        ``step(y, u_ref, direction) -> mapping`` holding ``"u"`` and every
        recorded name (same exchange order and timing as the FMU; its
        initial ``u`` is 0).
    u_ref : ndarray, shape (n,)
        Reference command of the motion program at each ``t_k`` (V).
    direction : ndarray of int, shape (n,)
        Direction of travel from the motion program (+1, -1, 0).
    h : float
        Communication step = the controller's ``sample_period`` (s).
    record : sequence of str
        Extra outputs of the controller (any type) to record each step.
    label : str, optional
        Show a progress bar with this label.
    on_step : callable, optional
        ``on_step(k, plant, controller)`` before step ``k`` (e.g. to change
        the plant's ``arm_extension``).
    exchange : {"gauss-seidel", "jacobi"}
        ``"gauss-seidel"``: the ``u`` computed by the controller's step ``k``
        from ``y(t_k)`` is applied by the plant over ``[t_k, t_{k+1}]`` (the
        order of the Python harness :mod:`scenarios.closed_loop`).
        ``"jacobi"``: libcosim's fixed-step algorithm, both FMUs step with the
        outputs of the previous step: the plant applies over
        ``[t_k, t_{k+1}]`` the ``u`` of the controller's step ``k - 1`` (the
        controller's initial ``u`` at ``k = 0``), one more sample of delay.

    Returns
    -------
    dict
        ``t``, ``u_ref``, ``direction``, ``y``, ``velocity``, ``position``,
        ``u``, ``u_applied`` and each recorded name: arrays of shape (n,).
        ``y``, ``velocity``, ``position`` are sampled at ``t_k`` (before step
        ``k``), ``u[k]`` is the command the controller's step ``k``
        computed, ``u_applied[k]`` the command the plant applied over step
        ``k``; recorded controller outputs are those of the controller's
        step ``k``.
    """
    check_choice("exchange", exchange, ("gauss-seidel", "jacobi"))
    jacobi = exchange == "jacobi"
    n = len(u_ref)
    u_ref = np.asarray(u_ref, dtype=float)
    direction = np.asarray(direction, dtype=int)
    if isinstance(controller, FmuInstance):
        ctrl = _FmuController(controller, record, h, always_set_direction=on_step is not None)
    else:
        ctrl = _PythonController(controller, record)
    c_step, c_sync = ctrl.step, ctrl.sync
    p_get = plant.port(["y", "velocity", "position"]).get
    p_set = plant.port(["u"]).set
    # plain Python numbers per sample (numpy scalars cost more to index and convert)
    u_ref_l = u_ref.tolist()
    dir_l = direction.tolist()
    rows_p: list = []
    rows_u: list = []
    rows_ua: list = []
    u_prev = ctrl.u0
    # the plant's doStep inline (the raw FMI function, the time kept locally)
    p_ds, p_comp, tp = plant._do_step, plant.fmu.component, plant.time
    p_name = plant.path.name
    try:
        for k in progress(range(n), n, label, enabled=label is not None):
            if on_step is not None:
                plant.time = tp
                c_sync()
                on_step(k, plant, controller)
            yp = p_get()
            rows_p.append(yp)
            u = c_step(yp[0], u_ref_l[k], dir_l[k])
            rows_u.append(u)
            if jacobi:
                u, u_prev = u_prev, u
            rows_ua.append(u)
            p_set((u,))
            st = p_ds(p_comp, tp, h, 1)
            if st > 1:
                raise CosimError(f"{p_name}: doStep at t={tp!r} returned status {st}")
            tp += h
    finally:
        plant.time = tp
        c_sync()
    rec_p = np.empty((n, 3))
    if rows_p:
        rec_p[:] = rows_p
    result = {"t": np.arange(n) * h, "u_ref": u_ref, "direction": direction, "y": rec_p[:, 0],
              "velocity": rec_p[:, 1], "position": rec_p[:, 2],
              "u": np.asarray(rows_u, dtype=float),
              # the command the plant applied over [t_k, t_k + h]
              "u_applied": np.asarray(rows_ua, dtype=float)}
    result.update(ctrl.recorded(n))
    return result


# ---------------------------------------------------------------- files and start values
def require_dist(dist: Path) -> Path:
    """``dist`` if it holds every FMU the project builds.

    Raises
    ------
    fmu_src.validation.MissingFmuError
        The folder is missing, holds no FMU, or lacks some (named), with the
        command that builds them.
    """
    dist = Path(dist)
    build = "sac-fmu build" + ("" if dist == Path("dist") else f" --out {dist}")
    found = sorted(p.name for p in dist.glob("*.fmu")) if dist.is_dir() else []
    if not found:
        raise MissingFmuError(f"no FMUs in {dist}/: run `{build}` first")
    missing = [f for f in (CONTROLLER_FMU, TUNABLE_PLANT_FMU, *PLANT_FMUS.values())
               if f not in found]
    if missing:
        raise MissingFmuError(f"{dist}/ lacks {', '.join(missing)}: run `{build}` (it builds "
                              "every FMU)")
    return dist


def controller_start_values(preset: str = "default", **overrides: object) -> dict[str, object]:
    """FMU start values of a controller parameter preset.

    Parameters
    ----------
    preset : str
        A key of :data:`controller.PRESETS` (``"default"``, ``"paper"``).
    **overrides
        Parameter values replacing the preset's (validated by
        :class:`controller.ControllerParameters`).

    Returns
    -------
    dict of str to float, int or bool
        Every parameter of the preset, by FMU variable name.
    """
    from controller import ControllerParameters

    return ControllerParameters.preset(preset, **overrides).as_dict()


def open_plant(dist: Path, preset: str, seed: int = 0, **parameters: object) -> FmuInstance:
    """Instantiate a plant FMU of ``dist``.

    Parameters
    ----------
    dist : Path
        Folder of the built FMUs.
    preset : str
        ``"retracted"``, ``"mid"``, ``"extended"`` (preset FMUs) or
        ``"tunable"`` (``CMMPlant.fmu``, set ``arm_extension`` in
        ``parameters``).
    seed : int
        Plant noise seed.
    **parameters
        Further plant start values.

    Raises
    ------
    ValueError
        Unknown ``preset``.
    fmu_src.validation.MissingFmuError
        The plant FMU is not built.
    """
    check_choice("preset", preset, [*PLANT_FMUS, "tunable"])
    fname = TUNABLE_PLANT_FMU if preset == "tunable" else PLANT_FMUS[preset]
    path = require_fmu(Path(dist) / fname, prefix="CMMPlant")
    return FmuInstance(path, f"plant_{preset}", {"seed": int(seed), **parameters})


def open_controller(dist: Path, values: Mapping[str, object], name: str = "sac") -> FmuInstance:
    """Instantiate the controller FMU of ``dist`` with the given parameter values.

    Raises
    ------
    fmu_src.validation.MissingFmuError
        The controller FMU is not built (a :class:`FileNotFoundError`).
    KeyError
        A parameter in ``values`` is not a variable of the FMU.
    fmu_src.validation.UsageError
        ``values["n_max"]`` exceeds the FMU's build capacity (a
        :class:`ValueError`).
    """
    path = require_fmu(Path(dist) / CONTROLLER_FMU)
    declared = {v.name for v in read_model_description(str(path)).modelVariables}
    missing = sorted(set(values) - declared)
    if missing:
        raise KeyError(f"{path.name} has no parameter(s) {missing}")
    cap = controller_capacity(dist)
    need = int(values.get("n_max", 0))
    if need > cap:
        raise UsageError(f"n_max = {need} exceeds the capacity {cap} of {path}: rebuild the "
                         f"FMUs with `sac-fmu build --n-max {need}`")
    return FmuInstance(path, name, values)


def controller_capacity(dist: Path) -> int:
    """Build capacity of the controller FMU of ``dist`` (number of ``a[i]`` outputs)."""
    md = read_model_description(str(require_fmu(Path(dist) / CONTROLLER_FMU)))
    return sum(1 for v in md.modelVariables if v.name.startswith("a["))


def run_uncontrolled(dist: Path, preset: str, u_ref: np.ndarray, h: float, seed: int = 0,
                     on_step: Callable[[int, FmuInstance], None] | None = None,
                     **plant_parameters: object) -> dict:
    """The plant FMU of ``preset`` driven by ``u = u_ref`` ("without control").

    Returns
    -------
    dict
        As :func:`open_loop`.
    """
    with open_plant(dist, preset, seed, **plant_parameters) as plant:
        return open_loop(plant, np.asarray(u_ref, float), h, on_step=on_step)


def run_controlled(dist: Path, preset: str, u_ref: np.ndarray, direction: np.ndarray, h: float,
                   controller: Mapping[str, object] | object, seed: int = 0,
                   record: Sequence[str] = ("u_s", "u_c", "mode"), label: str | None = None,
                   on_step: Callable[[int, FmuInstance, object], None] | None = None,
                   plant_parameters: Mapping[str, object] | None = None,
                   exchange: str = "jacobi") -> dict:
    """Plant FMU of ``preset`` in closed loop.

    Parameters
    ----------
    controller : mapping or object
        A mapping: parameter values of the controller FMU of ``dist``
        (e.g. :func:`controller_start_values`); otherwise a Python controller
        object (see :func:`closed_loop`).
    exchange : str
        Exchange order (see :func:`closed_loop`).

    Returns
    -------
    dict
        As :func:`closed_loop`.
    """
    with open_plant(dist, preset, seed, **dict(plant_parameters or {})) as plant:
        if isinstance(controller, Mapping):
            with open_controller(dist, controller) as ctrl:
                return closed_loop(plant, ctrl, u_ref, direction, h, record=record, label=label,
                                   on_step=on_step, exchange=exchange)
        return closed_loop(plant, controller, u_ref, direction, h, record=record, label=label,
                           on_step=on_step, exchange=exchange)


# ---------------------------------------------------------------- libcosim
def _libcosim_quiet() -> None:
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)


def run_libcosim(path: Path, md: Any, inputs: Mapping[str, Sequence], h: float,
                 n: int) -> tuple:
    """Run ``n`` fixed steps of ``h`` of one FMU in libcosim with the given inputs.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    md : fmpy ModelDescription
        Its model description.
    inputs : mapping of str to sequence
        Input name -> value of each step (set by an override manipulator).
    h : float
        Step (s), rounded to integer nanoseconds.
    n : int
        Number of steps.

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

    _libcosim_quiet()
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
    setters = {"Real": manip.slave_real_values, "Integer": manip.slave_integer_values,
               "Boolean": manip.slave_boolean_values}
    feeds = [(setters[variables[name].type], variables[name].valueReference, vals)
             for name, vals in inputs.items()]
    rows = []
    t0 = time.perf_counter()
    for k in range(n):
        for set_, vr, vals in feeds:
            set_(slave, [vr], [vals[k]])
        if not execution.step():
            raise CosimError(f"libcosim step {k} failed")
        rows.append(list(obs.last_real_values(slave, out_vr)))
    us = (time.perf_counter() - t0) / n * 1e6
    execution.stop()
    return rows, us


def libcosim_closed_loop(ssp: Path, controller_fmu: Path, plant_fmu: Path, u_ref: np.ndarray,
                         direction: np.ndarray, h: float, record: Sequence[str] = ("u_c",),
                         controller_name: str = "controller", plant_name: str = "plant",
                         label: str | None = None) -> dict:
    """Run a closed-loop SSP archive (controller + plant) under libcosim.

    libcosim's fixed-step algorithm steps both FMUs with the outputs of the
    previous step (the ``"jacobi"`` exchange of :func:`closed_loop`); the
    motion program is fed to the controller's ``u_ref`` and ``direction`` by
    an override manipulator before each step.

    Parameters
    ----------
    ssp : Path
        SSP archive (e.g. from :func:`fmu_src.ssp.write_closed_loop_ssp`).
    controller_fmu, plant_fmu : Path
        The FMUs in the archive (read for their value references only).
    u_ref, direction : ndarray, shape (n,)
        Motion program.
    h : float
        Step size (s).
    record : sequence of str
        Controller outputs to record after each step.
    controller_name, plant_name : str
        Component names in the SSD.
    label : str, optional
        Show a progress bar with this label.

    Returns
    -------
    dict
        As :func:`closed_loop` with ``exchange="jacobi"``: ``y``,
        ``velocity``, ``position`` at ``t_k`` (``nan`` at ``k = 0``: libcosim
        is observed after each step), ``u`` applied over step ``k``
        (``nan`` at ``k = 0``), and the recorded controller outputs of step
        ``k``.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    _libcosim_quiet()
    cv = {v.name: v for v in read_model_description(str(controller_fmu)).modelVariables}
    pv = {v.name: v for v in read_model_description(str(plant_fmu)).modelVariables}
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp), step_size=int(round(h * 1e9)))
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    cs, ps = idx[controller_name], idx[plant_name]
    manip = CosimManipulator.create_override()
    ex.add_manipulator(manipulator=manip)
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    n = len(u_ref)
    p_vrs = [pv[name].valueReference for name in ("y", "velocity", "position")]
    rec_p = np.full((n, 3), np.nan)
    u_out = np.empty(n)
    getters = {"Real": obs.last_real_values, "Integer": obs.last_integer_values,
               "Boolean": obs.last_boolean_values}
    groups: dict[str, list[str]] = {}
    for name in record:
        groups.setdefault(cv[name].type, []).append(name)
    rec_c = {name: np.empty(n) for name in record}
    vr_uref, vr_dir, vr_u = (cv[x].valueReference for x in ("u_ref", "direction", "u"))
    for k in progress(range(n), n, label or "", enabled=label is not None):
        manip.slave_real_values(cs, [vr_uref], [float(u_ref[k])])
        manip.slave_integer_values(cs, [vr_dir], [int(direction[k])])
        if not ex.step():
            raise CosimError(f"libcosim step {k} failed")
        if k + 1 < n:
            rec_p[k + 1] = obs.last_real_values(ps, p_vrs)
        u_out[k] = obs.last_real_values(cs, [vr_u])[0]
        for kind, names in groups.items():
            vals = getters[kind](cs, [cv[x].valueReference for x in names])
            for name, v in zip(names, vals):
                rec_c[name][k] = v
    ex.stop()
    u = np.concatenate([[np.nan], u_out[:-1]])
    result = {"t": np.arange(n) * h, "u_ref": np.asarray(u_ref, float),
              "direction": np.asarray(direction, int), "y": rec_p[:, 0],
              "velocity": rec_p[:, 1], "position": rec_p[:, 2], "u": u}
    result.update(rec_c)
    return result
