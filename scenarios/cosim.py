"""Shared pieces of the scenarios: the co-simulation master and the output helpers.

The master itself is :mod:`fmu_src.master` (fmpy and libcosim, one closed
loop); its names are available here under the same names (``cosim.closed_loop``,
``cosim.FmuInstance``, ``cosim.open_plant`` ...), so a scenario imports one
module. Added here: :func:`start_run` (the common start of a scenario's
``run``), :func:`run_doc` (the docstring of its parameters),
:func:`write_csv` and :func:`md_table` (its outputs).
"""
from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence, TypeVar

import numpy as np

from fmu_src.master import (CONTROLLER_FMU, PLANT_FMUS, CosimError, FmuInstance,  # noqa: F401
                            closed_loop, controller_capacity, controller_start_values, drive,
                            libcosim_closed_loop, open_controller, open_loop, open_plant,
                            progress, run_controlled, run_uncontrolled)

__all__ = ["FmuInstance", "CosimError", "progress", "closed_loop", "open_loop", "drive",
           "PLANT_FMUS", "CONTROLLER_FMU", "controller_start_values", "open_plant",
           "open_controller", "controller_capacity", "run_uncontrolled", "run_controlled",
           "libcosim_closed_loop", "start_run", "run_doc", "write_csv", "md_table"]

_F = TypeVar("_F", bound=Callable)


def run_doc(summary: str, short: str, *, dist: str = "Folder of the built FMUs.",
            seed: str = "Plant noise seed.",
            cycles: tuple[str, str] = ("int", "Repetitions of the motion program; the last one "
                                              "is measured."),
            progress: str = "Progress bars on stderr.",
            extra: Mapping[str, tuple[str, str]] | None = None) -> Callable[[_F], _F]:
    """Decorator: the numpydoc docstring of a scenario's ``run``.

    Every scenario's ``run(dist, out, short, seed, cycles, show_progress)``
    (``sac-fmu run SCENARIO`` calls it) documents the same parameters; the
    decorated function gets ``summary`` and those parameters with the
    scenario's own texts.

    Parameters
    ----------
    summary : str
        The first line.
    short : str
        What ``short`` changes.
    dist, seed, progress : str
        Texts of ``dist``, ``seed`` and ``show_progress``.
    cycles : (str, str)
        Type and text of ``cycles``.
    extra : mapping name -> (type, text), optional
        Further parameters, after ``show_progress``.
    """
    params = [("dist", "Path", dist), ("out", "Path", "Output folder."), ("short", "bool", short),
              ("seed", "int", seed), ("cycles", *cycles), ("show_progress", "bool", progress)]
    params += [(k, t, text) for k, (t, text) in (extra or {}).items()]

    def wrap(text: str) -> list[str]:
        import textwrap

        return textwrap.wrap(text, width=84, initial_indent="        ",
                             subsequent_indent="        ")

    lines = [summary, "", "    Parameters", "    ----------"]
    for name, kind, text in params:
        lines += [f"    {name} : {kind}", *wrap(text)]
    lines += ["", "    Returns", "    -------", "    str", "        The Markdown summary.", "    "]

    def deco(f: _F) -> _F:
        f.__doc__ = "\n".join(lines)
        return f

    return deco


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
