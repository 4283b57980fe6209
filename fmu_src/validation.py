"""Value checks of :mod:`fmu_src`, in one place.

Every check of a value that crosses into the FMU glue, the master or the
command line is written here once: the type and range of an FMI variable's
value (:func:`check_value`, used by :meth:`fmu_src.fmi_base.VarSpec.check_value`
and the adapters), a choice among names (:func:`check_choice`), a number in a
range (:func:`check_number`, :func:`check_int_range`).

Bad input raises a builtin error naming the value and what was expected.
:class:`UsageError` (a :class:`ValueError`) marks the errors a user of the
command line can fix by changing what they typed or by running another
command first; ``sac-fmu`` prints its message as one line, without a
traceback, and exits with status 2.

This module is copied into every FMU beside ``fmi_base`` (see
:mod:`fmu_src.build`): it imports nothing but the standard library.
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Optional

__all__ = ["UsageError", "MissingFmuError", "check_value", "check_real", "check_integer", "require_fmu",
           "check_choice", "check_number", "check_int_range"]


class UsageError(ValueError):
    """A request that cannot be carried out as given; the message says how to fix it."""


class MissingFmuError(UsageError, FileNotFoundError):
    """An FMU the request needs is not where it was looked for (not built yet)."""


def check_real(name: str, value: Any, finite: bool = True) -> float:
    """``value`` as a Python float, finite unless ``finite=False``.

    Raises
    ------
    TypeError
        Not a real number (a bool is not one).
    ValueError
        NaN or infinite (with ``finite``).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if finite and not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def check_integer(name: str, value: Any) -> int:
    """``value`` as a Python int (a bool is not one).

    Raises
    ------
    TypeError
        Not an integer.
    """
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    return int(value)


def _check_boolean(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, int)):
        raise TypeError(f"{name} must be a boolean, got {value!r}")
    return bool(value)


def _check_string(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, got {value!r}")
    return value


_CONVERT = {"Real": check_real, "Integer": check_integer, "Boolean": _check_boolean,
            "String": _check_string}


def check_value(name: str, type_: str, value: Any, lo: Optional[float] = None,
                hi: Optional[float] = None) -> Any:
    """Convert ``value`` to the Python type of an FMI ``type_`` and check ``[lo, hi]``.

    Parameters
    ----------
    name : str
        Variable name (for the message).
    type_ : {"Real", "Integer", "Boolean", "String"}
    value : object
    lo, hi : float, optional
        Inclusive bounds; ``None``: unbounded.

    Returns
    -------
    float, int, bool or str

    Raises
    ------
    TypeError
        The value has the wrong type.
    ValueError
        Not finite (Real) or outside ``[lo, hi]``.
    """
    v = _CONVERT[type_](name, value)
    if lo is not None and v < lo:
        raise ValueError(f"{name} must be >= {lo!r}, got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi!r}, got {v!r}")
    return v


def check_choice(name: str, value: Any, allowed: Iterable[Any],
                 error: type[ValueError] = ValueError) -> Any:
    """``value`` if it is one of ``allowed``, else ``error`` listing them."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise error(f"{name} must be one of {', '.join(map(str, allowed))}; got {value!r}")
    return value


def check_number(name: str, value: Any, lo: Optional[float] = None,
                 hi: Optional[float] = None, lo_open: bool = False, unit: str = "",
                 error: type[ValueError] = ValueError) -> float:
    """A finite real number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    Raises
    ------
    ValueError (or ``error``)
        Not a finite number, or out of range; the message names the range.
    """
    suffix = f" {unit}" if unit else ""
    low = "" if lo is None else (f"> {lo:g}{suffix}" if lo_open else f">= {lo:g}{suffix}")
    high = "" if hi is None else f"<= {hi:g}{suffix}"
    what = " and ".join(x for x in (low, high) if x) or "finite"
    try:
        v = check_real(name, value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a finite number {what}, got {value!r}") from None
    if lo is not None and (v <= lo if lo_open else v < lo) or hi is not None and v > hi:
        raise error(f"{name} must be {what}, got {v:g}{suffix}")
    return v


def check_int_range(name: str, value: Any, lo: int, hi: int,
                    error: type[ValueError] = ValueError) -> int:
    """An integer in ``[lo, hi]``; otherwise ``error`` naming the allowed range."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise error(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def require_fmu(path: Any, prefix: str = "") -> Any:
    """``path`` as a :class:`~pathlib.Path` if that FMU file exists.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file looked for.
    prefix : str
        List only the FMUs whose name starts with it when ``path`` is missing
        (e.g. ``"CMMPlant"``: the plants).

    Raises
    ------
    MissingFmuError
        ``path`` is not a file: the message names the FMUs its folder holds,
        or says to build them when it holds none.
    """
    from pathlib import Path

    path = Path(path)
    if path.is_file():
        return path
    folder = path.parent
    found = sorted(p.stem for p in folder.glob("*.fmu")) if folder.is_dir() else []
    if not found:
        out = "" if folder == Path("dist") else f" --out {folder}"
        raise MissingFmuError(f"no FMUs in {folder}/: run `sac-fmu build{out}` first")
    listed = [f for f in found if f.startswith(prefix)] or found
    raise MissingFmuError(f"{folder}/ has no {path.name}; found there: {', '.join(listed)}")
