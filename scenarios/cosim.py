"""A small fixed-step fmpy master for the scenarios.

It co-simulates the FMUs of ``dist/`` through the FMI 2.0 API (fmpy's
:class:`fmpy.fmi2.FMU2Slave`): at each communication point ``t_k`` the master
reads the plant's ``y(t_k)``, sets the controller's inputs ``y``, ``u_ref``,
``direction``, calls ``doStep(t_k, h)`` on the controller and reads its
``u``.  With the default exchange (``"jacobi"``: the contract's timing, and
libcosim's fixed-step algorithm, every FMU steps with the outputs of the
previous step; the Python harness :mod:`scenarios.closed_loop` does the
same) the plant applies that ``u`` over the following interval
``[t_k + h, t_k + 2h]``: one sample of computation delay. ``"gauss-seidel"``
applies it at once, over ``[t_k, t_k + h]`` (no computation delay).  :func:`libcosim_closed_loop` runs
an SSP archive of the same closed loop under libcosim.

Besides FMUs, :func:`closed_loop` accepts a Python controller object with
``step(y, u_ref, direction) -> mapping`` (the fixed LQG baseline of
:mod:`scenarios.lqg` runs in the master that way); the committed scenarios
always run the adaptive controller as the FMU of ``dist/``.

The helpers at the end (:func:`controller_start_values`, :func:`open_plant`,
:func:`open_controller`, :func:`run_uncontrolled`, :func:`run_controlled`,
:func:`write_csv`, :func:`md_table`) are shared by the scenarios.

The per-step calls go straight to the FMI functions with preallocated ctypes
buffers: fmpy's convenience ``getReal``/``setReal`` allocate two ctypes arrays
per call, which would dominate a 2.5 ms-sample closed loop.  Per sample the
FMU closed loop makes one FMI call per port and nothing else: the command
``u`` is read in the same ``getReal`` as the recorded Real outputs,
``direction`` is set only when it changes (without ``on_step``), the calls
keep the GIL (:meth:`FmuInstance.held_gil_function`), the motion
program is indexed as Python lists and the recordings are collected in lists
and copied into the result arrays at the end (``benchmarks/bench_speed.py``).
"""
from __future__ import annotations

import csv
import ctypes
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

__all__ = ["FmuInstance", "CosimError", "progress", "closed_loop", "open_loop",
           "PLANT_FMUS", "CONTROLLER_FMU", "controller_start_values", "open_plant",
           "open_controller", "controller_capacity", "run_uncontrolled", "run_controlled", "write_csv",
           "md_table", "libcosim_closed_loop"]


class CosimError(RuntimeError):
    """An FMI call returned an error status during a co-simulation."""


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
    """One instantiated co-simulation FMU, by variable names.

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
    """

    def __init__(self, path: Path, name: str, parameters: Mapping[str, object] | None = None,
                 logging: bool = False, start_time: float = 0.0):
        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self.unzipdir = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="sacfmu_"))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.unzipdir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(loggingOn=logging)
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

    def do_step(self, h: float) -> None:
        status = self._do_step(self.fmu.component, self.time, h, 1)
        if status > 1:
            raise CosimError(f"{self.path.name}: doStep at t={self.time!r} returned status {status}")
        self.time += h

    def close(self) -> None:
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            shutil.rmtree(self.unzipdir, ignore_errors=True)

    def __enter__(self) -> "FmuInstance":
        return self

    def __exit__(self, *exc) -> None:
        self.close()



def start_run(out: Path) -> tuple:
    """The common start of a scenario's ``run``.

    Returns
    -------
    tuple
        ``(plt, out, t_start)``: :mod:`matplotlib.pyplot` on the
        non-interactive Agg backend (imported here, not at module import),
        the output folder as a :class:`~pathlib.Path` (created), and
        ``time.perf_counter()`` at the start.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return plt, out, t_start


def progress(iterable: Iterable, total: int, label: str, enabled: bool = True,
             stream=sys.stderr, width: int = 30) -> Iterable:
    """A dependency-free text progress bar (updated about every 2%).

    On a terminal the bar is redrawn in place; into a file or pipe (CI logs)
    only quarter marks are written, one line each.
    """
    if not enabled or total <= 0:
        yield from iterable
        return
    tty = bool(getattr(stream, "isatty", lambda: False)())
    if not tty:
        marks = {max(0, (total * q) // 4 - 1) for q in (1, 2, 3, 4)}
        for i, item in enumerate(iterable):
            yield item
            if i in marks:
                stream.write(f"{label}: {100 * (i + 1) / total:5.1f}%\n")
                stream.flush()
        return
    step = max(1, total // 50)
    for i, item in enumerate(iterable):
        if i % step == 0 or i == total - 1:
            done = (i + 1) / total
            bar = "#" * int(width * done)
            stream.write(f"\r{label} [{bar:<{width}}] {100 * done:5.1f}%")
            stream.flush()
        yield item
    stream.write("\n")
    stream.flush()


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
    out = plant.port(["y", "velocity", "position"])
    inp = plant.port(["u"])
    rec = np.empty((n, 3))
    for k in range(n):
        if on_step is not None:
            on_step(k, plant)
        rec[k] = out.get()
        inp.set((u[k],))
        plant.do_step(h)
    return {"t": np.arange(n) * h, "u": np.asarray(u, float), "y": rec[:, 0],
            "velocity": rec[:, 1], "position": rec[:, 2]}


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
        recorded name (same exchange order and timing as the FMU).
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
        ``u`` and each recorded name: arrays of shape (n,).  ``y``,
        ``velocity``, ``position`` are sampled at ``t_k`` (before step
        ``k``), ``u[k]`` is the command the plant applies over step ``k``,
        recorded controller outputs are those of the controller's step ``k``.
    """
    if exchange not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"exchange must be 'gauss-seidel' or 'jacobi', got {exchange!r}")
    jacobi = exchange == "jacobi"
    n = len(u_ref)
    u_ref = np.asarray(u_ref, dtype=float)
    direction = np.asarray(direction, dtype=int)
    p_out = plant.port(["y", "velocity", "position"])
    p_in = plant.port(["u"])
    rec_p = np.empty((n, 3))
    rec_u = np.empty(n)
    rec_c = {name: np.empty(n) for name in record}
    steps = progress(range(n), n, label, enabled=label is not None)
    # plain Python numbers per sample (numpy scalars cost more to index and convert)
    u_ref_l = u_ref.tolist()
    dir_l = direction.tolist()
    rows_p = []
    rows_u = []
    rows_ua = []
    if isinstance(controller, FmuInstance):
        c_real_in = controller.port(["y", "u_ref"])
        c_int_in = controller.port(["direction"])
        # u is read together with the recorded Real outputs: one getReal per sample
        groups: dict[str, list[str]] = {"Real": ["u"]}
        for name in dict.fromkeys(record):  # each recorded name read once
            groups.setdefault(controller._kind(name), []).append(name)
        ports = [(kind, names, controller.port(names)) for kind, names in groups.items()]
        real_port = ports[0][2]
        other_ports = [(names, port) for kind, names, port in ports[1:]]
        real_names = ports[0][1][1:]
        u_prev = real_port.get()[0]
        p_get, p_set = p_out.get, p_in.set
        c_set_real, c_set_int, c_get_real = c_real_in.set, c_int_in.set, real_port.get
        other_gets = [port.get for _, port in other_ports]
        rec_real: list = []  # per sample [u, recorded Reals...]
        rec_other: list = [[] for _ in other_ports]  # per port, per sample its values
        # doStep inline (the raw FMI function, the times kept locally)
        c_ds, c_comp, tc = controller._do_step, controller.fmu.component, controller.time
        p_ds, p_comp, tp = plant._do_step, plant.fmu.component, plant.time
        d_set = None  # direction last set on the controller
        try:
            for k in steps:
                if on_step is not None:
                    controller.time, plant.time = tc, tp
                    on_step(k, plant, controller)
                yp = p_get()
                rows_p.append(yp)
                c_set_real((yp[0], u_ref_l[k]))
                d = dir_l[k]
                if d != d_set or on_step is not None:
                    # an FMU input keeps its value until it is set again: the
                    # direction changes a few times per motion program, set it then
                    c_set_int((d,))
                    d_set = d
                st = c_ds(c_comp, tc, h, 1)
                if st > 1:
                    raise CosimError(f"{controller.path.name}: doStep at t={tc!r} returned "
                                     f"status {st}")
                tc += h
                vals = c_get_real()
                rec_real.append(vals)
                for rows, get in zip(rec_other, other_gets):
                    rows.append(get())
                u = vals[0]
                if jacobi:
                    u, u_prev = u_prev, u
                rows_ua.append(u)
                p_set((u,))
                st = p_ds(p_comp, tp, h, 1)
                if st > 1:
                    raise CosimError(f"{plant.path.name}: doStep at t={tp!r} returned status {st}")
                tp += h
        finally:
            controller.time, plant.time = tc, tp
        if rows_p:
            real = np.array(rec_real, dtype=float)
            rows_u = real[:, 0]
            for i, name in enumerate(real_names, start=1):
                rec_c[name][:] = real[:, i]
            for (names, _), rows in zip(other_ports, rec_other):
                vals = np.array(rows, dtype=float)
                for j, name in enumerate(names):
                    rec_c[name][:] = vals[:, j]
    else:
        step = controller.step
        u_prev = 0.0
        for k in steps:
            if on_step is not None:
                on_step(k, plant, controller)
            yp = p_out.get()
            rows_p.append(yp)
            o = step(yp[0], u_ref_l[k], dir_l[k])
            u = float(o["u"])
            for name in record:
                rec_c[name][k] = o[name]
            rows_u.append(u)
            if jacobi:
                u, u_prev = u_prev, u
            rows_ua.append(u)
            p_in.set((u,))
            plant.do_step(h)
    if rows_p:
        rec_p[:] = rows_p
        rec_u[:] = rows_u
    result = {"t": np.arange(n) * h, "u_ref": u_ref, "direction": direction, "y": rec_p[:, 0],
              "velocity": rec_p[:, 1], "position": rec_p[:, 2], "u": rec_u,
              # the command the plant applied over [t_k, t_k + h]
              "u_applied": np.asarray(rows_ua, dtype=float)}
    result.update(rec_c)
    return result


# ---------------------------------------------------------------- scenario helpers

#: Plant FMU file of each arm preset (CONTRACT.md).
PLANT_FMUS: dict[str, str] = {
    "retracted": "CMMPlant_retracted.fmu",
    "mid": "CMMPlant_mid.fmu",
    "extended": "CMMPlant_extended.fmu",
}
#: Controller FMU file (CONTRACT.md).
CONTROLLER_FMU = "SupervisoryAdaptiveController.fmu"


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
    """
    fname = "CMMPlant.fmu" if preset == "tunable" else PLANT_FMUS.get(preset)
    if fname is None:
        raise ValueError(f"preset must be one of {sorted(PLANT_FMUS) + ['tunable']}, got {preset!r}")
    return FmuInstance(Path(dist) / fname, f"plant_{preset}", {"seed": int(seed), **parameters})


def open_controller(dist: Path, values: Mapping[str, object], name: str = "sac") -> FmuInstance:
    """Instantiate the controller FMU of ``dist`` with the given parameter values.

    Raises
    ------
    FileNotFoundError
        The controller FMU is not built (run ``sac-fmu build``).
    KeyError
        A parameter in ``values`` is not a variable of the FMU.
    ValueError
        ``values["n_max"]`` exceeds the FMU's build capacity.
    """
    path = Path(dist) / CONTROLLER_FMU
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: build the FMUs first (sac-fmu build)")
    declared = {v.name for v in read_model_description(str(path)).modelVariables}
    missing = sorted(set(values) - declared)
    if missing:
        raise KeyError(f"{path.name} has no parameter(s) {missing}")
    cap = controller_capacity(dist)
    need = int(values.get("n_max", 0))
    if need > cap:
        raise ValueError(f"n_max = {need} exceeds the capacity {cap} of {path}: rebuild the "
                         f"FMUs with `sac-fmu build --n-max {need}`")
    return FmuInstance(path, name, values)


def controller_capacity(dist: Path) -> int:
    """Build capacity of the controller FMU of ``dist`` (number of ``a[i]`` outputs)."""
    md = read_model_description(str(Path(dist) / CONTROLLER_FMU))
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


def write_csv(path: Path, columns: Mapping[str, Sequence]) -> None:
    """Write equal-length columns as a CSV file with a header row.

    Numbers are written with ``repr`` precision (``%.17g``), so values read
    back are the values computed; text with commas is quoted (``csv``).
    """
    names = list(columns)
    data = [np.asarray(columns[c]) for c in names]
    n = {len(d) for d in data}
    if len(n) != 1:
        raise ValueError(f"columns of {path} have different lengths {sorted(n)}")
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        for row in zip(*data):
            w.writerow([_cell(v) for v in row])


def _cell(v) -> str:
    if isinstance(v, (str, np.str_)):
        return str(v)
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return "%.17g" % float(v)


def md_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> list[str]:
    """Lines of a Markdown table."""
    lines = ["| " + " | ".join(str(h) for h in header) + " |",
             "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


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
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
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
