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
(read by libcosim; fmpy's ``simulate_ssp`` ignores them).

Used by the tests (libcosim ``from_ssp_file``, the ``ecos`` command line) and
by ``sac-fmu ssp`` (e.g. ``scenarios/table2.ssp`` beside the built FMUs).
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Mapping, Optional
from xml.etree.ElementTree import Element, SubElement, indent, tostring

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


def system_structure(controller_fmu: str, plant_fmu: str, stop_time: float = 2.0,
                     controller_parameters: Optional[Mapping[str, Any]] = None,
                     plant_parameters: Optional[Mapping[str, Any]] = None) -> bytes:
    """Text of ``SystemStructure.ssd`` for the closed loop.

    Parameters
    ----------
    controller_fmu, plant_fmu : str
        File names of the FMUs inside the archive's ``resources/``.
    stop_time : float
        Default experiment stop time (s).
    controller_parameters, plant_parameters : mapping, optional
        Parameter values written as ParameterBindings.

    Returns
    -------
    bytes
        UTF-8 XML.
    """
    root = Element("ssd:SystemStructureDescription",
                   {**_NS, "version": "1.0", "name": "sac_closed_loop"})
    system = SubElement(root, "ssd:System", {"name": "closed_loop"})
    elements = SubElement(system, "ssd:Elements")
    ctl = SubElement(elements, "ssd:Component", {
        "name": CONTROLLER, "type": "application/x-fmu-sharedlibrary",
        "source": f"resources/{controller_fmu}"})
    cons = SubElement(ctl, "ssd:Connectors")
    _connector(cons, "y", "input", "Real")
    _connector(cons, "u_ref", "input", "Real")
    _connector(cons, "direction", "input", "Integer")
    _connector(cons, "u", "output", "Real")
    _bindings(ctl, dict(controller_parameters or {}))
    plant = SubElement(elements, "ssd:Component", {
        "name": PLANT, "type": "application/x-fmu-sharedlibrary",
        "source": f"resources/{plant_fmu}"})
    cons = SubElement(plant, "ssd:Connectors")
    _connector(cons, "u", "input", "Real")
    _connector(cons, "y", "output", "Real")
    _bindings(plant, dict(plant_parameters or {}))
    conns = SubElement(system, "ssd:Connections")
    SubElement(conns, "ssd:Connection", {"startElement": PLANT, "startConnector": "y",
                                         "endElement": CONTROLLER, "endConnector": "y"})
    SubElement(conns, "ssd:Connection", {"startElement": CONTROLLER, "startConnector": "u",
                                         "endElement": PLANT, "endConnector": "u"})
    SubElement(root, "ssd:DefaultExperiment",
               {"startTime": "0.0", "stopTime": repr(float(stop_time))})
    indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8")


def write_closed_loop_ssp(out: Path, controller_fmu: Path, plant_fmu: Path,
                          stop_time: float = 2.0,
                          controller_parameters: Optional[Mapping[str, Any]] = None,
                          plant_parameters: Optional[Mapping[str, Any]] = None) -> Path:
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

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    out = Path(out)
    controller_fmu, plant_fmu = Path(controller_fmu), Path(plant_fmu)
    for f in (controller_fmu, plant_fmu):
        if not f.is_file():
            raise FileNotFoundError(f"FMU {f} not found (run sac-fmu build first)")
    out.parent.mkdir(parents=True, exist_ok=True)
    ssd = system_structure(controller_fmu.name, plant_fmu.name, stop_time,
                           controller_parameters, plant_parameters)
    tmp = out.with_suffix(".ssp.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(controller_fmu, f"resources/{controller_fmu.name}")
        z.write(plant_fmu, f"resources/{plant_fmu.name}")
    tmp.replace(out)
    return out
