"""Generic base of the thin pythonfmu 0.7.0 adapters of sac-fmu.

An FMU is described once by an :class:`FmuSpec`: its variable table
(:class:`VarSpec` rows) and options. :class:`ThinSlave` registers the FMI
variables from that table, writes a complete ``modelDescription.xml`` from it
(:meth:`ThinSlave.to_xml`), keeps the values of all variables in one dict keyed
by FMI name, and leaves to a subclass only the model calls
(``_build_model``, ``_model_outputs``, ``_model_step``, ``_apply_tunable``).

It also works around these faults of pythonfmu 0.7.0's C++ wrapper:

- A Python exception in any FMI call becomes ``fmi2Fatal`` and the wrapper then
  releases the instance's Python objects while still using them. Every entry
  point the wrapper calls therefore catches everything, logs it with status
  ``fmi2Error`` and returns normally. The wrapper maps only one return value to
  a status: ``do_step`` returning ``False`` gives ``fmi2Discard``; all other
  calls return ``fmi2OK`` unless they raise. So an error in a setter, in
  ``setFMUstate`` (bytes that are not a state of this FMU) or in the
  initialization is latched and the next ``doStep`` is refused (``False`` ->
  ``fmi2Discard``, with a log line naming the error); the variable, parameter
  or state is left unchanged. With ``FmuSpec.error_status`` (the controller)
  the FMU's binary is a C forwarder (``status_forwarder.c``) in front of the
  pythonfmu binary: every warning or error logged during a call is reported
  to it (``sacfmu_report``, per thread) and that call itself returns
  ``fmi2Warning`` / ``fmi2Error``; nothing is latched then.
  ``_fmu_state_from_bytes`` (a class method: the wrapper calls it on the
  class) already validates the bytes, so ``deSerializeFMUstate`` rejects them.
- Each ``fmi2Instantiate`` does one ``Py_DECREF`` of the slave module's
  globals dict, which it only borrowed: :func:`keep_module_globals` adds
  exactly one matching owner-less reference per instantiation.
- The state passed to the wrapper is immutable ``bytes`` produced by
  :mod:`fmu_src.state_codec` (no aliasing; deterministic; validated on reading).
- The process could crash at exit (pythonfmu destroys its interpreter holder
  twice, in every host; in non-Python hosts scipy's ``_uarray`` also frees a
  type still in use during finalization): :meth:`ThinSlave._register_exit_hook`
  asks the loader shim (``pyload_shim.c``) to reset the holder early from an
  ``atexit`` handler (in Python hosts too), and, in non-Python hosts,
  :func:`pin_extension_modules` keeps extension modules alive through the
  interpreter's finalization.
- Outputs are kept as the mapping returned by ``_model_step`` and expanded to
  FMI names only when an output that is not a key of it is read or the state
  is taken (a host reading only ``u`` pays nothing for ``a``, ``b``, ``loss``).
- ``DEFER_PARAMETER_VALIDATION`` (the controller): parameters set before
  ``exitInitializationMode`` are checked one by one and the model is built,
  and the parameter set validated as a whole, at ``exitInitializationMode``.
- Step sizes within a few ulps of the sample period (libcosim computes
  ``h = t(k+1) - t(k)`` from its integer-ns clock) are taken as exactly one
  sample period.

This module is copied into every FMU under a unique module name (with the
import of the codec rewritten accordingly), see :mod:`fmu_src.build`.
"""
from __future__ import annotations

import atexit
import ctypes
import dataclasses
import hashlib
import importlib
import json
import math
import sys
import traceback
import uuid
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Any, ClassVar, Mapping, Optional, Sequence
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu._version import __version__ as PYTHONFMU_VERSION
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from fmu_src import state_codec as _codec
from fmu_src.validation import check_choice
from fmu_src.validation import check_value as _check_value

#: SI base-unit exponents of the units the variable tables may use.
UNIT_DEFINITIONS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "V2": {"kg": 2, "m": 4, "s": -6, "A": -2},
    "m/(s.V)": {"kg": -1, "m": -1, "s": 2, "A": 1},
    # V per standard gravity (9.80665 m/s2)
    "V/g": {"kg": 1, "m": 1, "s": -1, "A": -1, "factor": 1.0 / 9.80665},
}

_TYPES = ("Real", "Integer", "Boolean", "String")
_CAUSALITIES = ("parameter", "input", "output", "local")
_VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
_BAD_VALUE = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}

# Owner-less references added by keep_module_globals (one per instantiation).
_KEPT_GLOBALS_COUNT = [0]


def keep_module_globals(module_globals: dict) -> None:
    """Compensate the wrapper's stray ``Py_DECREF`` of the slave module globals.

    pythonfmu 0.7.0's ``findClass`` (run by every ``fmi2Instantiate``)
    re-executes the slave script into a fresh locals dict and then calls
    ``Py_DECREF`` on the *borrowed* result of ``PyModule_GetDict``. It also
    leaks its MRO list, which keeps the re-executed copy of the slave class
    alive: if that class defines a method in the script, the method's
    ``__globals__`` balances the stray decrement by accident; a thin slave
    class without methods (ours) loses one reference per instantiation and
    the module globals are freed after a few instantiations. This adds one
    reference that nobody releases, exactly balancing it.
    :meth:`ThinSlave.__init__` calls it once per instantiation (the wrapper
    constructs the slave object once per ``fmi2Instantiate``, right after
    ``findClass``).

    Parameters
    ----------
    module_globals : dict
        ``__dict__`` of the slave script's module.
    """
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(module_globals))
    _KEPT_GLOBALS_COUNT[0] += 1


def pin_extension_modules() -> int:
    """Keep the loaded extension modules alive through interpreter finalization.

    Run (as a Python ``atexit`` handler) only in non-Python hosts, where the
    pythonfmu wrapper finalizes its embedded interpreter at process exit:
    there, scipy's ``_uarray`` module frees its exception type on module
    deallocation while the GC still references it (valgrind: invalid read in
    ``Py_FinalizeEx``; an intermittent SIGSEGV at exit). An owner-less
    reference per extension module means their deallocation never runs; the
    process ends right after, so nothing is lost.

    Returns
    -------
    int
        Number of modules pinned.
    """
    n = 0
    for name, module in list(sys.modules.items()):
        f = getattr(module, "__file__", None) or ""
        if f.endswith((".so", ".pyd")):
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(module))
            n += 1
    return n


@dataclass(frozen=True)
class VarSpec:
    """One FMI scalar variable of an FMU's variable table.

    Parameters
    ----------
    name : str
        FMI name (``u``, ``a[1]`` ...).
    type : {"Real", "Integer", "Boolean", "String"}
    causality : {"parameter", "input", "output", "local"}
    variability : {"constant", "fixed", "tunable", "discrete", "continuous"}
    description : str
        Non-empty description.
    start : float, int, bool or str, optional
        Start value (required for inputs and parameters).
    unit : str, optional
        Unit; required for Real (a key of :data:`UNIT_DEFINITIONS`). Written
        to the modelDescription for Real only (FMI 2.0 has no unit on other
        types); shown in the HTML documentation for all.
    min, max, nominal : float, optional
    initial : {"exact", "approx", "calculated"}, optional
    """

    name: str
    type: str
    causality: str
    variability: str
    description: str
    start: Any = None
    unit: Optional[str] = None
    min: Optional[float] = None
    max: Optional[float] = None
    nominal: Optional[float] = None
    initial: Optional[str] = None

    def __post_init__(self) -> None:
        check_choice(f"variable {self.name}: type", self.type, _TYPES)
        check_choice(f"variable {self.name}: causality", self.causality, _CAUSALITIES)
        check_choice(f"variable {self.name}: variability", self.variability, _VARIABILITIES)
        if not self.description:
            raise ValueError(f"variable {self.name}: description must be non-empty")
        if self.causality in ("parameter", "input") and self.start is None:
            raise ValueError(f"variable {self.name}: a {self.causality} needs a start value")
        if self.causality == "parameter" and self.variability not in ("fixed", "tunable"):
            raise ValueError(
                f"variable {self.name}: a parameter must be fixed or tunable, got {self.variability!r}")
        if self.type != "Real" and self.variability == "continuous":
            raise ValueError(f"variable {self.name}: a {self.type} cannot be continuous")
        if self.unit is not None:
            check_choice(f"variable {self.name}: unit", self.unit, sorted(UNIT_DEFINITIONS))
        if self.type == "Real" and self.unit is None:
            raise ValueError(f"variable {self.name}: a Real needs a unit")
        if self.start is not None:
            self.check_value(self.start)

    def check_value(self, value: Any) -> Any:
        """Convert ``value`` to this variable's Python type and check its range.

        Raises
        ------
        ValueError, TypeError
            If the value has the wrong type, is not finite (Real) or is out of
            ``[min, max]`` (see :func:`fmu_src.validation.check_value`).
        """
        return _check_value(self.name, self.type, value, self.min, self.max)


@dataclass(frozen=True)
class FmuSpec:
    """Everything that defines one FMU: identifier, options, variable table.

    Parameters
    ----------
    model_identifier : str
        FMI modelIdentifier = model name = FMU file stem = slave class name.
    description : str
    variables : tuple of VarSpec
        The variable table, in value-reference order.
    adapter_module : str
        Module of :mod:`fmu_src` holding the adapter class (a ThinSlave).
    adapter_class : str
        Name of the adapter class in that module.
    packages : tuple of str
        Project packages bundled in the FMU resources and imported privately.
    sample_period : float
        Sample period (s); the DefaultExperiment step size.
    fixed_step : bool
        Reject ``doStep`` with a step size other than ``sample_period``.
    error_status : bool
        Give the FMU a C forwarding binary (``fmu_src/status_forwarder.c``)
        so that a call that fails on the Python side returns ``fmi2Error``
        (and a warning ``fmi2Warning``) itself, instead of the latched error
        refused at the next ``doStep`` (see :class:`ThinSlave`).
    stop_time : float
        DefaultExperiment stop time (s).
    author, version, license : str
    """

    model_identifier: str
    description: str
    variables: tuple
    adapter_module: str
    adapter_class: str
    packages: tuple = ()
    sample_period: float = 0.0025
    fixed_step: bool = False
    error_status: bool = False
    stop_time: float = 1.0
    author: str = "sac-fmu"
    version: str = "0.1.0"
    license: str = "MIT"

    def __post_init__(self) -> None:
        if not self.model_identifier.isidentifier():
            raise ValueError(
                f"model_identifier must be a Python identifier, got {self.model_identifier!r}")
        names = [v.name for v in self.variables]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.model_identifier}: duplicate variable names")
        if not self.sample_period > 0:
            raise ValueError(f"sample_period must be > 0, got {self.sample_period!r}")

    def to_json(self) -> str:
        """Canonical JSON text of the spec (floats written exactly)."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> "FmuSpec":
        """Inverse of :meth:`to_json`."""
        d = json.loads(text)
        d["variables"] = tuple(VarSpec(**v) for v in d["variables"])
        d["packages"] = tuple(d["packages"])
        return cls(**d)

    @property
    def fingerprint(self) -> str:
        """Short hash of the interface: a state is only valid for the same one."""
        return hashlib.sha256(self.to_json().encode("utf-8")).hexdigest()[:20]

    @property
    def guid(self) -> str:
        """Deterministic GUID derived from the interface."""
        return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "sac-fmu:" + self.to_json())) + "}"

    def var(self, name: str) -> VarSpec:
        """The row of variable ``name``."""
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(f"{self.model_identifier} has no variable {name!r}")


def _fmt_start(var: VarSpec, value: Any) -> str:
    if var.type == "Real":
        return repr(float(value))
    if var.type == "Integer":
        return str(int(value))
    if var.type == "Boolean":
        return "true" if value else "false"
    return str(value)


def model_description_xml(spec: FmuSpec, log_categories: Mapping[str, str]) -> Element:
    """The ``fmiModelDescription`` element of an FMU spec.

    Written in the FMI 2.0 schema order, with UnitDefinitions, units, ranges
    and descriptions, explicit variability, exact (``repr``) start values and
    ModelStructure Outputs + InitialUnknowns.
    """
    root = Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": spec.model_identifier,
        "guid": spec.guid,
        "description": spec.description,
        "author": spec.author,
        "version": spec.version,
        "license": spec.license,
        "generationTool": f"sac-fmu {spec.version} (PythonFMU {PYTHONFMU_VERSION})",
        "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0",
    })
    SubElement(root, "CoSimulation", {
        "modelIdentifier": spec.model_identifier,
        "needsExecutionTool": "true",
        "canHandleVariableCommunicationStepSize": "false" if spec.fixed_step else "true",
        "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false",
    })
    used = sorted({v.unit for v in spec.variables if v.type == "Real" and v.unit})
    if used:
        units = SubElement(root, "UnitDefinitions")
        for name in used:
            u = SubElement(units, "Unit", {"name": name})
            SubElement(u, "BaseUnit", {k: (repr(e) if isinstance(e, float) else str(e))
                                      for k, e in UNIT_DEFINITIONS[name].items()})
    cats = SubElement(root, "LogCategories")
    for name, text in log_categories.items():
        SubElement(cats, "Category", {"name": name, "description": text})
    SubElement(root, "DefaultExperiment", {
        "startTime": "0.0", "stopTime": repr(float(spec.stop_time)),
        "stepSize": repr(float(spec.sample_period))})
    mv = SubElement(root, "ModelVariables")
    for vr, v in enumerate(spec.variables):
        attrib = {"name": v.name, "valueReference": str(vr), "description": v.description,
                  "causality": v.causality, "variability": v.variability}
        if v.initial is not None:
            attrib["initial"] = v.initial
        sv = SubElement(mv, "ScalarVariable", attrib)
        t = {}
        if v.type == "Real":
            t["unit"] = v.unit
            if v.nominal is not None:
                t["nominal"] = repr(float(v.nominal))
        if v.type in ("Real", "Integer"):
            conv = (lambda x: repr(float(x))) if v.type == "Real" else (lambda x: str(int(x)))
            if v.min is not None:
                t["min"] = conv(v.min)
            if v.max is not None:
                t["max"] = conv(v.max)
        if v.start is not None and v.causality != "output":
            t["start"] = _fmt_start(v, v.start)
        SubElement(sv, v.type, t)
    ms = SubElement(root, "ModelStructure")
    outs = [i + 1 for i, v in enumerate(spec.variables) if v.causality == "output"]
    if outs:
        o = SubElement(ms, "Outputs")
        for i in outs:
            # outputs change only in doStep: no direct feedthrough from inputs
            SubElement(o, "Unknown", {"index": str(i), "dependencies": ""})
        iu = SubElement(ms, "InitialUnknowns")
        for i in outs:
            SubElement(iu, "Unknown", {"index": str(i)})
    return root


def documentation_html(spec: FmuSpec) -> str:
    """HTML page (``documentation/index.html``) generated from the variable table."""
    rows = []
    for vr, v in enumerate(spec.variables):
        rng = ""
        if v.min is not None or v.max is not None:
            rng = f"[{'' if v.min is None else v.min!r}, {'' if v.max is None else v.max!r}]"
        start = "" if v.start is None else _fmt_start(v, v.start)
        rows.append(
            "<tr>" + "".join(f"<td>{escape(str(c))}</td>" for c in (
                v.name, vr, v.type, v.causality, v.variability, v.unit or "", start, rng,
                v.description)) + "</tr>")
    options = (f"<p>FMI 2.0 co-simulation, modelIdentifier <code>{escape(spec.model_identifier)}</code>; "
               f"sample period {spec.sample_period!r} s; communication step: "
               + ("exactly one sample period (other step sizes are refused)" if spec.fixed_step
                  else "any positive step size")
               + "; getting, setting and serializing the FMU state are supported (the state "
                 "includes the parameters and the FMU time).</p>")
    if spec.error_status:
        notes = ("<p>Errors (a value out of range, a fixed parameter set after initialization, "
                 "an invalid parameter set at exitInitializationMode, bytes that are not a "
                 "state of this FMU, a step size other than the sample period) are logged and "
                 "the failing call returns fmi2Error; the value or state is left unchanged. "
                 "Warnings (e.g. a bad input sample, skipped) return fmi2Warning. If the FMU "
                 "was built without a C compiler, errors are instead logged and the next "
                 "doStep is refused with fmi2Discard.</p>")
    else:
        notes = ("<p>Errors (a value out of range, a fixed parameter set after initialization, "
                 "bytes that are not a state of this FMU) are logged with status fmi2Error, the "
                 "value or state is left unchanged, and the next doStep is refused with "
                 "fmi2Discard (the pythonfmu 0.7.0 wrapper cannot return fmi2Error from other "
                 "calls without releasing the instance).</p>")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>"
            f"{escape(spec.model_identifier)}</title></head><body>\n"
            f"<h1>{escape(spec.model_identifier)}</h1>\n<p>{escape(spec.description)}</p>\n"
            f"{options}\n{notes}\n<h2>Variables</h2>\n<table border=\"1\">\n"
            "<tr><th>name</th><th>value reference</th><th>type</th><th>causality</th>"
            "<th>variability</th><th>unit</th><th>start</th><th>range</th><th>description</th></tr>\n"
            + "\n".join(rows) + "\n</table>\n</body></html>\n")


def import_bundled(package: str, vendor_dir: Optional[Path], alias: str) -> Any:
    """Import ``package`` from ``vendor_dir`` privately, or normally if absent.

    The package and all its modules are imported with their own names (so
    their absolute imports work; access submodules as attributes, e.g.
    ``pkg.sac``, not through a lazy package ``__getattr__``),
    with any module of that name already loaded in the process set aside, and
    then moved in ``sys.modules`` to ``alias + "." + name``; the previous
    modules are put back. Several FMUs bundling the same package (and a
    Python host that has it imported) thus each use their own copy.

    Parameters
    ----------
    package : str
        Top-level package name, e.g. ``"plant_models"``.
    vendor_dir : pathlib.Path or None
        Folder holding the package; ``None`` or missing: normal import.
    alias : str
        Unique prefix for the private ``sys.modules`` entries.

    Returns
    -------
    module
    """
    key = f"{alias}.{package}"
    if key in sys.modules:
        return sys.modules[key]
    if vendor_dir is None or not (Path(vendor_dir) / package).is_dir():
        return importlib.import_module(package)

    def mine(name: str) -> bool:
        return name == package or name.startswith(package + ".")

    saved = {k: sys.modules.pop(k) for k in list(sys.modules) if mine(k)}
    sys.path.insert(0, str(vendor_dir))
    try:
        importlib.invalidate_caches()
        module = importlib.import_module(package)
        # every module of the package now, while the vendor folder is on the
        # path: a lazy import later (PEP 562 __getattr__) would find the
        # checkout's or an installed copy instead of the bundled one
        for f in sorted((Path(vendor_dir) / package).glob("*.py")):
            if f.stem != "__init__":
                importlib.import_module(f"{package}.{f.stem}")
    finally:
        sys.path.remove(str(vendor_dir))
        loaded = {k: sys.modules.pop(k) for k in list(sys.modules) if mine(k)}
        sys.modules.update(saved)
        for k, m in loaded.items():
            sys.modules[f"{alias}.{k}"] = m
    return module


#: Status forwarders loaded in this process: (model identifier, binary path) -> library.
#: One FMU extracted twice (fmpy and libcosim in one process) gives two loaded
#: forwarders that share this module: each instance reports to its own.
_STATUS_LIBS: dict = {}


class _Rejected:
    """Marker returned by ``_fmu_state_from_bytes`` for invalid bytes."""

    __slots__ = ("reason",)

    def __init__(self, reason: str) -> None:
        self.reason = reason


def _output_getter(typ: str, conv: Any):
    """``get_real``/``get_integer``/``get_boolean`` of :class:`ThinSlave`: the scalar
    outputs of the last step read straight from what the step returned (no
    further call level); anything else through ``_get_many``."""
    def get(self, vrs):
        raw = self._raw_out
        if raw is not None:
            names = self._names_by_type[typ]
            try:
                return [conv(raw[names[vr]]) for vr in vrs]
            except Exception:  # noqa: BLE001
                pass
        return self._get_many(vrs, typ, conv)
    get.__name__ = get.__qualname__ = f"get_{typ.lower()}"
    return get


class ThinSlave(Fmi2Slave):
    """Base of the sac-fmu pythonfmu slaves, driven by a :class:`FmuSpec`.

    Subclasses (the adapters) set nothing but the model calls below; the
    generated slave class of each FMU sets :attr:`SPEC`.
    """

    #: The FMU spec; set by the generated slave class of each FMU.
    SPEC: ClassVar[FmuSpec]
    #: Compensate pythonfmu's stray decrement of the slave module globals
    #: (see :func:`keep_module_globals`); False only in the test showing the fault.
    KEEP_MODULE_GLOBALS: ClassVar[bool] = True
    #: Parameters set before ``exitInitializationMode`` are only checked one by
    #: one (type, declared range); the model is built (and the parameter set
    #: validated as a whole) at ``exitInitializationMode``. False: the model
    #: is rebuilt on every parameter set (each value checked at once).
    DEFER_PARAMETER_VALIDATION: ClassVar[bool] = False

    # ---------------------------------------------------------------- model hooks
    def _build_model(self, params: dict) -> Any:
        """Create the wrapped model from the parameter values (dict by FMI name)."""
        raise NotImplementedError

    def _model_outputs(self, model: Any) -> dict:
        """Current outputs of the model, dict by FMI name."""
        raise NotImplementedError

    def _model_step(self, model: Any, inputs: dict, time: float, h: float) -> Optional[Mapping]:
        """Advance the model over ``[time, time + h]``; return the outputs at ``time + h``.

        ``inputs`` is the adapter's own table of current values by FMI name
        (inputs included; read it, never modify it).

        The mapping may hold scalar outputs by FMI name and anything else
        :meth:`_expand_outputs` turns into FMI names (read lazily, only when
        an output that is not a key is read or the state is taken). ``None``:
        the sample was skipped (the adapter logged why), the outputs hold.
        """
        raise NotImplementedError

    def _expand_outputs(self, raw: Mapping) -> Mapping:
        """All outputs by FMI name from what :meth:`_model_step` returned."""
        return raw

    def _check_input(self, var: VarSpec, value: Any) -> Any:
        """Convert and check an input value at set time (default: type and range)."""
        return var.check_value(value)

    def _apply_tunable(self, model: Any, name: str, value: Any) -> None:
        """Apply a tunable parameter change during the simulation."""
        raise ValueError(f"parameter {name} cannot be changed during the simulation")

    def _model_get_state(self, model: Any) -> dict:
        return model.get_state()

    def _model_set_state(self, model: Any, state: dict) -> None:
        model.set_state(state)

    # ---------------------------------------------------------------- set-up
    def __init__(self, **kwargs: Any) -> None:
        if self.KEEP_MODULE_GLOBALS and type(self).__module__ in sys.modules:
            keep_module_globals(vars(sys.modules[type(self).__module__]))
        super().__init__(**kwargs)
        spec = self.SPEC
        self.modelName = spec.model_identifier
        self.description = spec.description
        self.author = spec.author
        self.version = spec.version
        self.license = spec.license
        self.default_experiment = DefaultExperiment(
            start_time=0.0, stop_time=spec.stop_time, step_size=spec.sample_period)
        self._vars_by_vr = list(spec.variables)
        self._values: dict[str, Any] = {
            v.name: (v.check_value(v.start) if v.start is not None else _BAD_VALUE[v.type])
            for v in spec.variables}
        self._phase = "instantiated"
        self._time = 0.0
        self._pending_error: Optional[str] = None
        self._model: Any = None
        self._raw_out: Optional[Mapping] = None  # outputs of the last step, not yet expanded
        # the step size of the last accepted doStep (as passed, and as used): the fast path
        self._fast_step: Optional[float] = None
        self._fast_h = 0.0
        self._params_dirty = False
        # by value reference, for the get*/set* fast paths: every name per type,
        # the input variables per type
        self._names_by_type: dict = {"Real": {}, "Integer": {}, "Boolean": {}, "String": {}}
        self._fast_inputs: dict = {}
        for vr, v in enumerate(spec.variables):
            self._names_by_type[v.type][vr] = v.name
            if v.causality == "input":
                self._fast_inputs.setdefault(v.type, {})[vr] = v
        self._status_lib: Any = None
        self._load_status_forwarder()
        for v in spec.variables:
            self.register_variable(self._pythonfmu_variable(v), nested=False)
        self._register_exit_hook()
        try:
            self._model = self._build_model(self._params())
            self._values.update(self._model_outputs(self._model))
        except Exception as exc:  # noqa: BLE001 - never across the FMI boundary
            self._fail("instantiate", exc)

    def _register_exit_hook(self) -> None:
        # non-Python hosts: let the loader shim finalize the interpreter at
        # exit before pythonfmu's faulty double destruction (see pyload_shim.c)
        try:
            if not self.resources or not sys.platform.startswith("linux"):
                return
            mi = self.SPEC.model_identifier
            binaries = Path(self.resources).parent / "binaries" / "linux64"
            shim = binaries / f"lib{mi}_pyload.so"
            if shim.is_file():
                lib = ctypes.CDLL(str(shim))
                lib.sacfmu_register_exit_hook.argtypes = [ctypes.c_char_p]
                lib.sacfmu_register_exit_hook.restype = ctypes.c_int
                # with the status forwarder, the pythonfmu binary is renamed
                inner = binaries / f"lib{mi}_pythonfmu.so"
                target = inner if inner.is_file() else binaries / f"{mi}.so"
                status = lib.sacfmu_register_exit_hook(str(target).encode())
                if status == 1:  # non-Python host (in a Python host: 2)
                    atexit.register(pin_extension_modules)
                elif status < 0:
                    self._log("could not register the interpreter exit hook",
                              Fmi2Status.warning)
        except Exception as exc:  # noqa: BLE001
            self._log(f"exit hook: {type(exc).__name__}: {exc}", Fmi2Status.warning)

    def _load_status_forwarder(self) -> None:
        # the C forwarding binary (FmuSpec.error_status) exports
        # sacfmu_report(level, message): the status of the current FMI call
        # on this thread is raised to fmi2Warning (1) or fmi2Error (2)
        try:
            if not self.SPEC.error_status or not self.resources:
                return
            mi = self.SPEC.model_identifier
            so = (Path(self.resources).parent / "binaries" / "linux64" / f"{mi}.so").resolve()
            lib = _STATUS_LIBS.get((mi, str(so)))
            if lib is None:
                if not so.is_file():
                    return
                lib = ctypes.PyDLL(str(so))
                if not hasattr(lib, "sacfmu_report"):
                    return  # built without gcc: latched errors (Python hosts)
                lib.sacfmu_report.argtypes = [ctypes.c_int, ctypes.c_char_p]
                lib.sacfmu_report.restype = None
                _STATUS_LIBS[(mi, str(so))] = lib
            self._status_lib = lib
        except Exception as exc:  # noqa: BLE001
            self._status_lib = None
            self._log(f"status forwarder not available ({type(exc).__name__}: {exc}); "
                      "errors are refused at the next doStep", Fmi2Status.warning)

    def _pythonfmu_variable(self, v: VarSpec):
        cls = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}[v.type]
        kw = dict(causality=Fmi2Causality[v.causality],
                  variability=Fmi2Variability[v.variability], description=v.description)
        if v.initial is not None:
            kw["initial"] = Fmi2Initial[v.initial]
        name = v.name
        return cls(name, start=v.start,
                   getter=lambda n=name: self._value(n),
                   setter=lambda x, n=name: self._set_one(self.SPEC.var(n), x), **kw)

    def to_xml(self, model_options: Optional[dict] = None) -> Element:  # noqa: D401
        """Complete modelDescription written from the spec (called by the builder)."""
        return model_description_xml(self.SPEC, self.log_categories)

    def bundled(self, package: str) -> Any:
        """A project package bundled in this FMU's resources (private import)."""
        mi = self.SPEC.model_identifier
        vendor = Path(self.resources) / f"{mi}_vendor" if self.resources else None
        # the build's module tag (fmu_src.build.build_token): unique per build
        return import_bundled(package, vendor, f"_sacfmu_{getattr(self, 'MODULE_TAG', mi)}")

    # ---------------------------------------------------------------- helpers
    def _params(self) -> dict:
        return {v.name: self._values[v.name] for v in self.SPEC.variables
                if v.causality == "parameter"}

    def _materialize(self) -> None:
        raw = self._raw_out
        if raw is not None:
            self._values.update(self._expand_outputs(raw))
            self._raw_out = None

    def _value(self, name: str) -> Any:
        raw = self._raw_out
        if raw is not None:
            if name in raw:
                return raw[name]
            self._materialize()
        return self._values[name]

    def _log(self, msg: str, status: Fmi2Status) -> None:
        text = f"[{self.SPEC.model_identifier}:{self.instance_name}] {msg}"
        try:
            self.log(text, status)
        except Exception:  # noqa: BLE001
            pass
        lib = getattr(self, "_status_lib", None)
        if lib is not None and status in (Fmi2Status.warning, Fmi2Status.error):
            try:
                lib.sacfmu_report(2 if status == Fmi2Status.error else 1, None)
            except Exception:  # noqa: BLE001
                pass

    def _error(self, where: str, msg: str) -> None:
        text = f"{where}: {msg}"
        self._log(text, Fmi2Status.error)
        # without the status forwarder the wrapper returns fmi2OK: latch the
        # error, the next doStep is refused (fmi2Discard) naming it
        if getattr(self, "_status_lib", None) is None and self._pending_error is None:
            self._pending_error = text

    def _fail(self, where: str, exc: BaseException) -> None:
        tb = traceback.extract_tb(exc.__traceback__)
        loc = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        self._error(where, f"{type(exc).__name__}: {exc}{loc}")

    # ---------------------------------------------------------------- FMI calls
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None) -> None:
        try:
            self._time = float(start_time)
        except Exception as exc:  # noqa: BLE001
            self._fail("setupExperiment", exc)

    def enter_initialization_mode(self) -> None:
        try:
            self._phase = "initialization"
        except Exception as exc:  # noqa: BLE001
            self._fail("enterInitializationMode", exc)

    def exit_initialization_mode(self) -> None:
        self._fast_step = None
        try:
            if self._params_dirty or self._model is None:
                try:
                    model = self._build_model(self._params())
                    self._model = model
                    self._raw_out = None
                    self._values.update(self._model_outputs(model))
                    self._params_dirty = False
                except Exception as exc:  # noqa: BLE001
                    self._model = None
                    self._fail("exitInitializationMode: invalid parameters", exc)
            self._phase = "step"
            if self._model is None:
                self._error("exitInitializationMode", "the model could not be created")
        except Exception as exc:  # noqa: BLE001
            self._fail("exitInitializationMode", exc)

    def terminate(self) -> None:
        try:
            self._phase = "terminated"
        except Exception as exc:  # noqa: BLE001
            self._fail("terminate", exc)

    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            if (step_size == self._fast_step and current_time == self._time
                    and self._pending_error is None and self._phase == "step"):
                # the step size accepted by the last step, from the FMU's own time:
                # every check of _accept_step passed for it and nothing it reads
                # has changed (the sample period is a fixed parameter; a restored
                # state or a new initialisation clears _fast_step)
                t, h = current_time, self._fast_h
            else:
                accepted = self._accept_step(current_time, step_size)
                if accepted is None:
                    return False
                t, h = accepted
            outputs = self._model_step(self._model, self._values, t, h)
            if outputs is not None:
                # every step returns all outputs: the previous ones are replaced
                self._raw_out = outputs
            self._time = t + h
            return True
        except Exception as exc:  # noqa: BLE001
            self._fast_step = None
            self._fail(f"doStep(t={current_time!r}, h={step_size!r})", exc)
            self._pending_error = None  # reported now, by this refusal
            return False

    def _accept_step(self, current_time: float, step_size: float) -> Optional[tuple]:
        """Check a doStep call; ``(t, h)`` to step with, or None (refusal logged).

        An accepted step size is remembered for doStep's fast path.
        """
        self._fast_step = None
        if self._pending_error is not None:
            msg, self._pending_error = self._pending_error, None
            self._log(f"doStep(t={current_time!r}, h={step_size!r}) refused after an "
                      f"earlier error: {msg}", Fmi2Status.error)
            return None
        spec = self.SPEC
        h = float(step_size)
        t = float(current_time)
        if self._phase != "step" or self._model is None:
            self._log(f"doStep called in state {self._phase!r}, expected after a "
                      "successful exitInitializationMode", Fmi2Status.error)
            return None
        if not (math.isfinite(h) and h > 0.0):
            self._log(f"doStep: step size must be > 0, got {h!r}", Fmi2Status.error)
            return None
        # a parameter "sample_period" (controller) overrides the build-time value
        tsp = float(self._values.get("sample_period", spec.sample_period))
        if h != tsp and abs(h - tsp) <= 4.0 * math.ulp(max(abs(t), abs(t + h), tsp)):
            # the host's floating-point time arithmetic (libcosim passes
            # h = t(k+1) - t(k) of its integer-ns clock): one sample period
            h = tsp
        if spec.fixed_step and h != tsp:
            self._log(f"doStep: communication step size {h!r} s differs from the sample "
                      f"period {tsp!r} s (one step = one sample)", Fmi2Status.error)
            return None
        if abs(t - self._time) > 1e-6 * h:
            self._log(f"doStep: currentCommunicationPoint {t!r} s differs from the FMU "
                      f"time {self._time!r} s", Fmi2Status.error)
            return None
        self._fast_step, self._fast_h = step_size, h
        return t, h

    def _set_one(self, var: VarSpec, value: Any) -> None:
        if var.causality == "input" and self._phase != "terminated":
            self._values[var.name] = self._check_input(var, value)
            return
        if var.causality == "output" or var.variability == "constant":
            raise ValueError(f"{var.name} is a {var.causality} ({var.variability}) and cannot be set")
        if self._phase == "terminated":
            raise ValueError(f"{var.name} cannot be set after terminate")
        v = var.check_value(value)
        if var.causality == "parameter":
            if var.variability == "fixed" and self._phase == "step":
                raise ValueError(f"{var.name} is a fixed parameter: it can only be set before "
                                 "exitInitializationMode")
            if self._phase == "step":
                self._apply_tunable(self._model, var.name, v)
            elif self.DEFER_PARAMETER_VALIDATION:
                self._values[var.name] = v
                self._params_dirty = True
                return
            else:
                params = self._params()
                params[var.name] = v
                model = self._build_model(params)  # validates the parameter set
                self._model = model
                self._raw_out = None
                self._values[var.name] = v
                self._values.update(self._model_outputs(model))
                return
        self._values[var.name] = v

    def _get_many(self, vrs: Sequence[int], typ: str, conv: Any) -> list:
        out = []
        by_vr = self._vars_by_vr
        raw = self._raw_out
        for vr in vrs:
            try:
                var = by_vr[vr]
                if var.type != typ:
                    raise TypeError(f"value reference {vr} ({var.name}) is a {var.type}, not a {typ}")
                name = var.name
                if raw is not None:
                    if name in raw:  # a scalar output of the last step, not yet expanded
                        out.append(conv(raw[name]))
                        continue
                    self._materialize()
                    raw = None
                out.append(conv(self._values[name]))
            except Exception as exc:  # noqa: BLE001
                self._fail(f"get{typ}(vr={vr!r})", exc)
                out.append(_BAD_VALUE[typ])
        return out

    def _set_many(self, vrs: Sequence[int], values: Sequence[Any], typ: str) -> None:
        try:
            pairs = list(zip(vrs, values))
        except Exception as exc:  # noqa: BLE001
            self._fail(f"set{typ}", exc)
            return
        for vr, value in pairs:
            try:
                if not 0 <= vr < len(self._vars_by_vr):
                    raise ValueError(f"no variable with value reference {vr}")
                var = self._vars_by_vr[vr]
                if var.type != typ:
                    raise TypeError(f"value reference {vr} ({var.name}) is a {var.type}, not a {typ}")
                self._set_one(var, value)
            except Exception as exc:  # noqa: BLE001
                self._fail(f"set{typ}(vr={vr!r}, value={value!r})", exc)

    # get*/set*: a fast path for the per-step traffic (scalar outputs of the last
    # step, inputs), everything else - another type, an unknown reference, an
    # output not returned by the step, a value the adapter refuses, any phase
    # but stepping - falls to _get_many/_set_many, which check and report it
    # (a set is idempotent: values set before a refusal are set again there)
    get_real = _output_getter("Real", float)
    get_integer = _output_getter("Integer", int)
    get_boolean = _output_getter("Boolean", bool)

    def get_string(self, vrs):
        return self._get_many(vrs, "String", str)

    def _set_inputs(self, vrs, values, typ: str) -> None:
        fast = self._fast_inputs.get(typ)
        if fast is not None and self._phase != "terminated":
            check, table = self._check_input, self._values
            try:
                for vr, value in zip(vrs, values, strict=True):
                    var = fast[vr]
                    table[var.name] = check(var, value)
                return
            except Exception:  # noqa: BLE001
                pass
        self._set_many(vrs, values, typ)

    def set_real(self, vrs, values):
        self._set_inputs(vrs, values, "Real")

    def set_integer(self, vrs, values):
        self._set_inputs(vrs, values, "Integer")

    def set_boolean(self, vrs, values):
        self._set_inputs(vrs, values, "Boolean")

    def set_string(self, vrs, values):
        self._set_inputs(vrs, values, "String")

    # ---------------------------------------------------------------- FMU state
    def capture_state(self) -> dict:
        """The complete FMU state as a plain dict (parameters, time, values, model)."""
        self._materialize()
        return {
            "time": float(self._time),
            "values": dict(self._values),
            "model": self._model_get_state(self._model),
        }

    def restore_state(self, state: dict) -> None:
        """Restore a dict from :meth:`capture_state`; all or nothing.

        Raises
        ------
        ValueError
            If the state does not fit this FMU; nothing is changed then.
        """
        if not isinstance(state, dict) or set(state) != {"time", "values", "model"}:
            raise ValueError("FMU state must have exactly the keys time, values, model")
        values = state["values"]
        names = {v.name for v in self.SPEC.variables}
        if not isinstance(values, dict) or set(values) != names:
            raise ValueError("FMU state variables do not match this FMU's variables")
        checked = {}
        for v in self.SPEC.variables:
            checked[v.name] = v.check_value(values[v.name]) if v.causality != "output" \
                else values[v.name]
        t = float(state["time"])
        params = {v.name: checked[v.name] for v in self.SPEC.variables
                  if v.causality == "parameter"}
        model = self._build_model(params)
        self._model_set_state(model, state["model"])
        # nothing above changed self: commit
        self._model = model
        self._raw_out = None
        self._values = checked
        self._time = t
        self._params_dirty = False
        self._fast_step = None

    def _get_fmu_state(self):
        try:
            return _codec.encode_state(self.capture_state(), self.SPEC.model_identifier,
                                       self.SPEC.fingerprint)
        except Exception as exc:  # noqa: BLE001
            self._fail("getFMUstate", exc)
            return _Rejected(f"getFMUstate failed: {exc}")

    def _set_fmu_state(self, state) -> None:
        try:
            if isinstance(state, _Rejected):
                raise ValueError(f"rejected FMU state: {state.reason}")
            if not isinstance(state, (bytes, bytearray)):
                raise TypeError(f"FMU state of type {type(state).__name__} is not a state of "
                                f"{self.SPEC.model_identifier}")
            self.restore_state(_codec.decode_state(state, self.SPEC.model_identifier,
                                                   self.SPEC.fingerprint))
        except Exception as exc:  # noqa: BLE001
            self._fail("setFMUstate (state left unchanged)", exc)

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        # called on the class, twice per serialization (size, then bytes):
        # the state already is the deterministic byte string
        if isinstance(state, (bytes, bytearray)):
            return bytes(state)
        return b""

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes):
        # called on the (generated) class: the bytes are checked against this
        # FMU here already (decode_state validates magic, version, model
        # identifier, interface fingerprint, checksum, payload), so that with
        # the status forwarder deSerializeFMUstate itself returns fmi2Error;
        # _set_fmu_state decodes (and checks) again
        try:
            raw = bytes(data)
            spec = getattr(cls, "SPEC", None)
            if spec is not None:
                _codec.decode_state(raw, spec.model_identifier, spec.fingerprint)
            return raw
        except Exception as exc:  # noqa: BLE001
            reason = f"{type(exc).__name__}: {exc}"
            mi = getattr(getattr(cls, "SPEC", None), "model_identifier", "")
            # no instance here: report to every forwarder of this FMU (the one
            # running this call returns fmi2Error; the others clear the level
            # at the start of their next call)
            for (lib_mi, _), lib in list(_STATUS_LIBS.items()):
                if lib_mi != mi:
                    continue
                try:
                    lib.sacfmu_report(2, f"deSerializeFMUstate: bytes rejected ({reason})"
                                      .encode("utf-8", "replace")[:400])
                except Exception:  # noqa: BLE001
                    pass
            return _Rejected(reason)
