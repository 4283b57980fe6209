"""SSP 1.0 archive of the closed loop: controller FMU + plant FMU.

:func:`write_closed_loop_ssp` writes ``<name>.ssp`` (a zip of
``SystemStructure.ssd`` and ``resources/<FMU>.fmu``) with the two
connections of the contract's co-simulation exchange::

    plant.y           -> controller.y
    controller.u      -> plant.u

``controller.u_ref`` and ``controller.direction`` (the motion program) are
left unconnected: a host sets them (libcosim: an override manipulator), or
they keep their start values 0 (the machine at rest). Optional parameter
values of either component are written as SSD ``ParameterBindings``
(read by libcosim; fmpy's ``simulate_ssp`` ignores them: pass it
:func:`fmpy_parameter_set` of the archive).

For fmpy's ``simulate_ssp`` (FMPy 0.3.x) write the archive with
``motion_inputs=True``: the motion program then enters through system-level
input connectors ``u_ref`` and ``direction`` connected to the controller.
fmpy cannot leave an input open: ``fmpy.ssp.ssd.get_connections`` does not
check that a connection was found for an input connector and reuses the
start connector of the previous input (``start_p`` is left over from the
last loop iteration), so open ``controller.u_ref`` and
``controller.direction`` would silently be wired to ``plant.y``.
libcosim (libcosimpy 0.0.6 ``from_ssp_file``) does not load such an archive
("Unable to create execution from path"): write one archive per host.
``controller_outputs`` / ``plant_outputs`` add unconnected output
connectors, which ``simulate_ssp`` records (libcosim loads those).

Used by the tests (libcosim ``from_ssp_file``, the ``ecos`` command line) and
by ``sac-fmu ssp`` (e.g. ``scenarios/table2.ssp`` beside the built FMUs).
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence
from xml.etree.ElementTree import Element, SubElement, indent, tostring

from fmu_src.validation import UsageError, check_number, require_fmu

_NS = {
    "xmlns:ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "xmlns:ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "xmlns:ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}

#: Component names used in the SSD.
CONTROLLER = "controller"
PLANT = "plant"


def _connector(parent: Element, name: str, kind: str, typ: str) -> None:
    c = SubElement(parent, "ssd:Connector", {"name": name, "kind": kind})
    SubElement(c, f"ssc:{typ}")


def _bindings(comp: Element, values: Mapping[str, Any]) -> None:
    if not values:
        return
    pbs = SubElement(comp, "ssd:ParameterBindings")
    pb = SubElement(pbs, "ssd:ParameterBinding")
    pv = SubElement(pb, "ssd:ParameterValues")
    ps = SubElement(pv, "ssv:ParameterSet", {"version": "1.0", "name": "parameters"})
    params = SubElement(ps, "ssv:Parameters")
    for name, value in values.items():
        p = SubElement(params, "ssv:Parameter", {"name": name})
        if isinstance(value, bool):
            SubElement(p, "ssv:Boolean", {"value": "true" if value else "false"})
        elif isinstance(value, int):
            SubElement(p, "ssv:Integer", {"value": str(value)})
        else:
            SubElement(p, "ssv:Real", {"value": repr(float(value))})


#: Controller inputs that carry the motion program (SSD connector types).
MOTION_INPUTS = (("u_ref", "Real"), ("direction", "Integer"))


def system_structure(controller_fmu: str, plant_fmu: str, stop_time: float = 2.0,
                     controller_parameters: Optional[Mapping[str, Any]] = None,
                     plant_parameters: Optional[Mapping[str, Any]] = None,
                     motion_inputs: bool = False,
                     controller_outputs: Optional[Mapping[str, str]] = None,
                     plant_outputs: Optional[Mapping[str, str]] = None) -> bytes:
    """Text of ``SystemStructure.ssd`` for the closed loop.

    Parameters
    ----------
    controller_fmu, plant_fmu : str
        File names of the FMUs inside the archive's ``resources/``.
    stop_time : float
        Default experiment stop time (s).
    controller_parameters, plant_parameters : mapping, optional
        Parameter values written as ParameterBindings.
    motion_inputs : bool
        Add system input connectors ``u_ref`` (Real) and ``direction``
        (Integer) connected to the controller's inputs of the same names.
    controller_outputs, plant_outputs : mapping of str to str, optional
        Further (unconnected) output connectors: variable name -> SSC type
        (``"Real"``, ``"Integer"``, ``"Boolean"``).

    Returns
    -------
    bytes
        UTF-8 XML.
    """
    root = Element("ssd:SystemStructureDescription",
                   {**_NS, "version": "1.0", "name": "sac_closed_loop"})
    system = SubElement(root, "ssd:System", {"name": "closed_loop"})
    if motion_inputs:
        cons = SubElement(system, "ssd:Connectors")
        for name, typ in MOTION_INPUTS:
            _connector(cons, name, "input", typ)
    elements = SubElement(system, "ssd:Elements")
    ctl = SubElement(elements, "ssd:Component", {
        "name": CONTROLLER, "type": "application/x-fmu-sharedlibrary",
        "source": f"resources/{controller_fmu}"})
    cons = SubElement(ctl, "ssd:Connectors")
    _connector(cons, "y", "input", "Real")
    _connector(cons, "u_ref", "input", "Real")
    _connector(cons, "direction", "input", "Integer")
    _connector(cons, "u", "output", "Real")
    for name, typ in (controller_outputs or {}).items():
        _connector(cons, name, "output", typ)
    _bindings(ctl, dict(controller_parameters or {}))
    plant = SubElement(elements, "ssd:Component", {
        "name": PLANT, "type": "application/x-fmu-sharedlibrary",
        "source": f"resources/{plant_fmu}"})
    cons = SubElement(plant, "ssd:Connectors")
    _connector(cons, "u", "input", "Real")
    _connector(cons, "y", "output", "Real")
    for name, typ in (plant_outputs or {}).items():
        _connector(cons, name, "output", typ)
    _bindings(plant, dict(plant_parameters or {}))
    conns = SubElement(system, "ssd:Connections")
    SubElement(conns, "ssd:Connection", {"startElement": PLANT, "startConnector": "y",
                                         "endElement": CONTROLLER, "endConnector": "y"})
    SubElement(conns, "ssd:Connection", {"startElement": CONTROLLER, "startConnector": "u",
                                         "endElement": PLANT, "endConnector": "u"})
    if motion_inputs:
        for name, _ in MOTION_INPUTS:
            # no startElement: the system's own connector
            SubElement(conns, "ssd:Connection", {"startConnector": name,
                                                 "endElement": CONTROLLER, "endConnector": name})
    SubElement(root, "ssd:DefaultExperiment",
               {"startTime": "0.0", "stopTime": repr(float(stop_time))})
    indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8")


def _output_types(fmu: Path, names: Sequence[str]) -> dict[str, str]:
    """SSC type of each named output of ``fmu``."""
    if not names:
        return {}
    from fmpy import read_model_description

    variables = {v.name: v for v in read_model_description(str(fmu)).modelVariables}
    types = {}
    for name in names:
        v = variables.get(name)
        if v is None or v.causality != "output":
            raise KeyError(f"{fmu.name} has no output {name!r}")
        types[name] = "Integer" if v.type == "Enumeration" else v.type
    return types


def check_stop_time(stop_time: float) -> float:
    """``stop_time`` if it is a finite time > 0 s (else :class:`~fmu_src.validation.UsageError`)."""
    return check_number("stop_time", stop_time, lo=0.0, lo_open=True, unit="s", error=UsageError)


def write_closed_loop_ssp(out: Path, controller_fmu: Path, plant_fmu: Path,
                          stop_time: float = 2.0,
                          controller_parameters: Optional[Mapping[str, Any]] = None,
                          plant_parameters: Optional[Mapping[str, Any]] = None,
                          motion_inputs: bool = False,
                          controller_outputs: Sequence[str] = (),
                          plant_outputs: Sequence[str] = ()) -> Path:
    """Write the closed-loop SSP archive.

    Parameters
    ----------
    out : pathlib.Path
        The ``.ssp`` file to write (its folder is created).
    controller_fmu, plant_fmu : pathlib.Path
        The built FMUs (copied into the archive).
    stop_time : float
        Default experiment stop time (s).
    controller_parameters, plant_parameters : mapping, optional
        Parameter values (SSD ParameterBindings).
    motion_inputs : bool
        System input connectors ``u_ref`` and ``direction`` wired to the
        controller (needed by fmpy's ``simulate_ssp``, see the module
        docstring; libcosim does not load it); default ``False``: the
        controller's inputs are left open (libcosim).
    controller_outputs, plant_outputs : sequence of str
        Further output variables of either FMU declared as (unconnected)
        connectors, e.g. ``("u_c", "mode")``; their types are read from the
        FMU's model description.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    fmu_src.validation.MissingFmuError
        An FMU does not exist (a :class:`FileNotFoundError`).
    fmu_src.validation.UsageError
        ``stop_time`` is not a finite time > 0.
    KeyError
        A name in ``controller_outputs`` / ``plant_outputs`` is not an output
        of that FMU.
    """
    out = Path(out)
    check_stop_time(stop_time)
    controller_fmu = require_fmu(controller_fmu)
    plant_fmu = require_fmu(plant_fmu, prefix="CMMPlant")
    extra = [_output_types(controller_fmu, controller_outputs),
             _output_types(plant_fmu, plant_outputs)]
    out.parent.mkdir(parents=True, exist_ok=True)
    ssd = system_structure(controller_fmu.name, plant_fmu.name, stop_time,
                           controller_parameters, plant_parameters,
                           motion_inputs=motion_inputs, controller_outputs=extra[0],
                           plant_outputs=extra[1])
    tmp = out.with_suffix(".ssp.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(controller_fmu, f"resources/{controller_fmu.name}")
        z.write(plant_fmu, f"resources/{plant_fmu.name}")
    tmp.replace(out)
    return out


def fmpy_parameter_set(ssp: Path) -> Any:
    """The archive's own ParameterBindings as a parameter set for fmpy.

    fmpy's ``simulate_ssp(..., parameter_set=...)`` ignores the components'
    ParameterBindings and applies one ``fmpy.ssp.ssd.ParameterSet`` whose
    parameter names carry the component name (``controller.forgetting``).
    Its ``set_value`` sets a Boolean as ``value != 0.0``, so the SSV text
    ``"false"`` would become ``True``: values are converted here to Python
    ``float``, ``int`` and ``bool``.

    Parameters
    ----------
    ssp : pathlib.Path
        An archive of :func:`write_closed_loop_ssp`.

    Returns
    -------
    fmpy.ssp.ssd.ParameterSet
        Parameters ``<component>.<name>`` with typed values.
    """
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd

    convert = {"Real": float, "Integer": int,
               "Boolean": lambda text: text.strip().lower() in ("true", "1")}
    pset = ParameterSet(name="parameters")
    for comp in find_components(read_ssd(str(ssp)).system):
        for binding in comp.parameterBindings:
            for values in binding.parameterValues:
                for p in values.parameters:
                    if p.type not in convert:
                        raise ValueError(f"parameter {comp.name}.{p.name} has type {p.type}, "
                                         f"expected one of {sorted(convert)}")
                    pset.parameters.append(Parameter(name=f"{comp.name}.{p.name}", type=p.type,
                                                     value=convert[p.type](p.value)))
    return pset
