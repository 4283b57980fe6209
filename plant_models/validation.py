"""Validation of the plant's values: one declaration class and the checks it uses.

:class:`ParameterSpec` declares one physical parameter of the plant (name,
Python type, default, allowed range or choices, unit, description, whether it
has one value per arm mode, FMI variability); its :meth:`ParameterSpec.check`
validates and normalises a value, naming the parameter, the value and what was
expected. :func:`check_real` is the check of a finite real number used for the
plant's inputs. Every error is a :class:`ValueError`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Tuple

__all__ = ["ParameterSpec", "check_real"]

_FMI_TYPES = {float: "Real", int: "Integer", str: "Integer"}  # str: code = index in choices


def check_real(name: str, value: Any) -> float:
    """A finite real number as a Python float.

    Parameters
    ----------
    name : str
        Name used in the error message.
    value : object
        A real number (int, float, numpy scalar); not a bool or a string.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Not a real number, or not finite.
    """
    if isinstance(value, (str, bytes, bool)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(float(x))


@dataclass(frozen=True)
class ParameterSpec:
    """Declaration of one plant parameter.

    Attributes
    ----------
    name : str
        Field name of :class:`plant_models.PlantParameters`; the FMI name (for a
        per-mode field, the FMI names are ``name[1]`` .. ``name[K]``).
    type : type
        ``float``, ``int`` or ``str`` (a choice among ``choices``).
    default : float, int, str or tuple of float
        Default value (a tuple, one value per arm mode, if ``per_mode``).
    min, max : float or None
        Allowed range (None = unbounded on that side).
    unit : str
        Unit, as an FMI unit name (``"1"`` = dimensionless).
    description : str
        One-line description.
    min_inclusive, max_inclusive : bool
        Whether the bounds themselves are allowed.
    choices : tuple, optional
        Allowed values (``str`` parameters: their FMI Integer code is the
        index here; ``int``: the allowed integers).
    per_mode : bool
        One value per arm mode (a tuple).
    variability : {"fixed", "tunable"}
        FMI variability: ``tunable`` may change during a run.
    """

    name: str
    type: type
    default: Any
    min: Optional[float]
    max: Optional[float]
    unit: str
    description: str
    min_inclusive: bool = True
    max_inclusive: bool = True
    choices: Optional[Tuple[Any, ...]] = None
    per_mode: bool = False
    variability: str = "fixed"

    @property
    def fmi_type(self) -> str:
        """FMI 2.0 type name (``Real`` or ``Integer``; a ``str`` choice is an Integer code)."""
        return _FMI_TYPES[self.type]

    def range_text(self) -> str:
        """Allowed values, e.g. ``(0, 1]`` or ``{2, 4, 6, 8}``."""
        if self.choices is not None:
            return "{" + ", ".join(str(c) for c in self.choices) + "}"
        lo = "-inf" if self.min is None else _fmt(self.min)
        hi = "inf" if self.max is None else _fmt(self.max)
        left = "[" if (self.min is not None and self.min_inclusive) else "("
        right = "]" if (self.max is not None and self.max_inclusive) else ")"
        return f"{left}{lo}, {hi}{right}"

    def fmi_names(self, n_modes: Optional[int] = None) -> Tuple[str, ...]:
        """FMI names: ``(name,)``, or ``name[1]`` .. ``name[K]`` for a per-mode field."""
        if not self.per_mode:
            return (self.name,)
        k = len(self.default) if n_modes is None else n_modes
        return tuple(f"{self.name}[{i}]" for i in range(1, k + 1))

    def to_fmi(self, value: Any) -> Any:
        """The FMI value of a (valid) scalar value: a ``str`` choice becomes its code."""
        return self.choices.index(value) if self.type is str else value

    def from_fmi(self, value: Any) -> Any:
        """The parameter value of an FMI value (a code of a ``str`` choice is looked up)."""
        if self.type is not str:
            return value
        if isinstance(value, bool) or not isinstance(value, int) \
                or not 0 <= value < len(self.choices):
            codes = ", ".join(f"{i} = {c}" for i, c in enumerate(self.choices))
            raise ValueError(f"{self.name} code must be one of {codes}, got {value!r}")
        return self.choices[value]

    def check(self, value: Any, n_modes: Optional[int] = None) -> Any:
        """Validate and normalise a value.

        Parameters
        ----------
        value : object
            A scalar, or for a per-mode field a sequence of ``n_modes`` scalars.
        n_modes : int, optional
            Required length of a per-mode value (default: any length >= 1).

        Returns
        -------
        float, int, str or tuple of float
            The value converted to the declared type (a tuple if per-mode).

        Raises
        ------
        ValueError
            Wrong type, wrong length, not finite, out of range or not a
            choice; the message names the parameter (``name[i]``, 1-based,
            for a mode), the value and what was expected.
        """
        if not self.per_mode:
            return self._check_one(self.name, value)
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise ValueError(
                f"{self.name} must be a sequence of real numbers (one per arm mode), got {value!r}")
        if n_modes is not None and len(value) != n_modes:
            raise ValueError(
                f"{self.name} must have {n_modes} entries (one per arm mode), "
                f"got {len(value)}: {value!r}")
        if len(value) < 1:
            raise ValueError(f"{self.name} must have at least one entry, got {value!r}")
        return tuple(self._check_one(f"{self.name}[{i}]", v) for i, v in enumerate(value, 1))

    def _check_one(self, name: str, value: Any) -> Any:
        if self.type is str:
            if value not in self.choices:  # choices are strings: no type coercion
                raise ValueError(f"{name} must be one of {list(self.choices)}, got {value!r}")
            return value
        if self.type is int:
            if isinstance(value, bool) or not hasattr(value, "__index__"):
                raise ValueError(f"{name} must be an integer in {self.range_text()}, got {value!r}")
            v = int(value.__index__())
            if self.choices is not None:
                if v not in self.choices:
                    raise ValueError(f"{name} must be one of {list(self.choices)}, got {value!r}")
                return v
        else:
            if isinstance(value, (str, bytes, bool)):
                raise ValueError(f"{name} must be a real number, got {value!r}")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a real number, got {value!r}") from None
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, in {self.range_text()}, got {value!r}")
        ok = True
        if self.min is not None:
            ok = ok and (v >= self.min if self.min_inclusive else v > self.min)
        if self.max is not None:
            ok = ok and (v <= self.max if self.max_inclusive else v < self.max)
        if not ok:
            kind = "an integer in" if self.type is int else "in"
            raise ValueError(f"{name} must be {kind} {self.range_text()}, got {value!r}")
        return v
