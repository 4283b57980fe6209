"""Validation of everything that enters the controller package, in one place.

Every check raises a builtin error whose message names the value and what
was expected, e.g. ``forgetting must be in (0, 1], got 1.2``:

* :class:`TypeError` for a value of the wrong type (a float for an integer,
  a bool for a number, anything ``float()`` cannot read for a real number);
* :class:`ValueError` for a value of the right type out of its range, or
  not finite.

Used by the parameter table (:class:`controller.parameters.ParameterSpec`),
the building blocks' constructors and parameter dataclasses, and
:meth:`controller.sac.SupervisoryAdaptiveController.step` (one sample's
inputs).  The per-sample checks inside the blocks' hot paths
(``math.isfinite`` of one value) stay inline there.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["fmt_number", "range_text", "check_finite", "check_real", "is_integer", "check_int", "check_bool",
           "all_finite", "finite_vector", "check_state_space", "check_horizons", "check_sample"]


def fmt_number(x: float) -> str:
    """``x`` as text: an integral value without a decimal point (``1``, ``0.5``)."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def range_text(lo: float | None, hi: float | None, lo_inclusive: bool = True,
               hi_inclusive: bool = True) -> str:
    """The allowed range in words: ``in [1, 24]``, ``in (0, 1]``, ``>= 1``, ``> 0``, ``<= 5``.

    ``lo``/``hi`` None: unbounded on that side; both None: ``""``.
    """
    if lo is not None and hi is not None:
        return (f"in {'[' if lo_inclusive else '('}{fmt_number(lo)}, "
                f"{fmt_number(hi)}{']' if hi_inclusive else ')'}")
    if lo is not None:
        return f"{'>=' if lo_inclusive else '>'} {fmt_number(lo)}"
    if hi is not None:
        return f"{'<=' if hi_inclusive else '<'} {fmt_number(hi)}"
    return ""


def _in_range(v: float, lo: float | None, hi: float | None, lo_inclusive: bool,
              hi_inclusive: bool) -> bool:
    if lo is not None and not (v >= lo if lo_inclusive else v > lo):
        return False
    if hi is not None and not (v <= hi if hi_inclusive else v < hi):
        return False
    return True


def check_finite(name: str, value: Any) -> float:
    """``value`` as a finite float.

    Raises
    ------
    ValueError
        Not convertible to a float, or not finite.
    """
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite real number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ValueError(f"{name} must be a finite real number, got {x!r}")
    return x


def check_real(name: str, value: Any, lo: float | None = None, hi: float | None = None, *,
               lo_inclusive: bool = True, hi_inclusive: bool = True) -> float:
    """``value`` as a finite float within the range.

    Raises
    ------
    TypeError
        A bool, or not a real number.
    ValueError
        Not finite, or out of the range.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        rng = range_text(lo, hi, lo_inclusive, hi_inclusive)
        raise ValueError(f"{name} must be finite{' and ' + rng if rng else ''}, got {value!r}")
    if not _in_range(v, lo, hi, lo_inclusive, hi_inclusive):
        raise ValueError(f"{name} must be {range_text(lo, hi, lo_inclusive, hi_inclusive)}, "
                         f"got {value!r}")
    return v


def is_integer(value: Any) -> bool:
    """An int or numpy integer, not a bool."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer))


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None, *,
              integral_float: bool = False) -> int:
    """``value`` as an int within ``[lo, hi]``.

    Parameters
    ----------
    integral_float : bool
        Also accept a float with an integral value (as FMI tools may send).

    Raises
    ------
    TypeError
        A bool, a float (unless integral and accepted), or not an integer.
    ValueError
        Out of the range.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, (int, np.integer)):
        v = int(value)
    elif integral_float and isinstance(value, float) and value.is_integer():
        v = int(value)
    elif not isinstance(value, (float, np.floating)) and hasattr(value, "__index__"):
        v = int(value.__index__())
    else:
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if not _in_range(v, lo, hi, True, True):
        raise ValueError(f"{name} must be an integer {range_text(lo, hi)}, got {value!r}")
    return v


def check_bool(name: str, value: Any) -> bool:
    """``value`` as a bool: a bool, a numpy bool, or the integers 0 and 1.

    Raises
    ------
    TypeError
        Anything else.
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise TypeError(f"{name} must be a bool, got {value!r}")


def all_finite(arr: NDArray[np.float64]) -> bool:
    """Every element finite (one Python sum; an overflowing sum falls back to the exact test)."""
    return math.isfinite(sum(arr.ravel().tolist())) or bool(np.isfinite(arr).all())


def finite_vector(name: str, value: ArrayLike, length: int | None = None) -> NDArray[np.float64]:
    """``value`` as a new finite 1-D float array (of ``length`` elements if given).

    Raises
    ------
    ValueError
        Not 1-D, another length, or not finite.
    """
    arr = np.array(value, dtype=float, copy=True)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {arr.shape[0]}")
    if not all_finite(arr):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_state_space(A: ArrayLike, B: ArrayLike,
                      C: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                             NDArray[np.float64]]:
    """A single-input single-output model ``(A, B, C)``: new arrays, shapes (n, n), (n,), (n,).

    Raises
    ------
    ValueError
        ``A`` not square (n >= 1), ``B`` or ``C`` not of length n, or not finite.
    """
    A = np.array(A, dtype=float, copy=True)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
        raise ValueError(f"A must be a square (n, n) matrix with n >= 1, got shape {A.shape}")
    n = A.shape[0]
    B = finite_vector("B", np.ravel(B), n)
    C = finite_vector("C", np.ravel(C), n)
    if not all_finite(A):
        raise ValueError(f"A must be finite, got {A.tolist()}")
    return A, B, C


def check_horizons(horizon: Any, control_horizon: Any) -> tuple[int, int]:
    """Prediction horizon ``>= 1`` and control horizon in ``[1, horizon]``.

    Raises
    ------
    TypeError, ValueError
    """
    Np = check_int("horizon", horizon, 1)
    Nu = check_int("control_horizon", control_horizon, 1, Np)
    return Np, Nu


def check_sample(y: Any, u_ref: Any, direction: Any) -> tuple[float, float, int]:
    """One sample's inputs: finite ``y`` and ``u_ref`` (V), ``direction`` in {-1, 0, 1}.

    Raises
    ------
    ValueError
        Naming the bad value (the controller's state is not touched before).
    """
    if (type(y) is float and type(u_ref) is float and type(direction) is int
            and -1 <= direction <= 1 and math.isfinite(y) and math.isfinite(u_ref)):
        return y, u_ref, direction          # the usual case: plain Python numbers
    try:
        yf = float(y)
        uf = float(u_ref)
    except (TypeError, ValueError):
        raise ValueError(f"y and u_ref must be finite real numbers, got y={y!r}, "
                         f"u_ref={u_ref!r}") from None
    if not (math.isfinite(yf) and math.isfinite(uf)):
        raise ValueError(f"y and u_ref must be finite, got y={y!r}, u_ref={u_ref!r}")
    try:
        bad_dir = isinstance(direction, bool) or direction not in (-1, 0, 1)
    except TypeError:   # e.g. an array
        bad_dir = True
    if bad_dir:
        raise ValueError(f"direction must be -1, 0 or 1, got {direction!r}")
    return yf, uf, int(direction)
