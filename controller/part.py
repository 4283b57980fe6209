"""Base class of the supervisor's parts: a state made of named fields and blocks.

Every part of :class:`controller.sac.SupervisoryAdaptiveController` (order
supervision, change detection, transient mode, ...) keeps its own state and
declares it in two class attributes:

``FIELDS``
    attributes holding plain values: ``bool``, ``int``, ``float``, ``str``,
    a list of floats, a numpy array, or a snapshot (``None`` or a dict of
    such values);
``BLOCKS``
    attributes holding building blocks with their own ``get_state()`` /
    ``set_state()`` (an identifier, a Kalman filter, a CUSUM, ...).

:meth:`Part.get_state` returns a dict of copies keyed by those names;
:meth:`Part.set_state` checks that every name is present and that each
field keeps its kind (and an array or list its shape), then restores.  The
controller's state is the dict of its parts' states, so a new rule adds its
fields to its part and nothing else.
"""
from __future__ import annotations

import copy
from typing import Any, ClassVar

import numpy as np

__all__ = ["Part"]


def _copy(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, list):
        return list(value)
    if isinstance(value, dict):
        return copy.deepcopy(value)
    return value


def _conform(current: Any, value: Any, where: str) -> Any:
    """``value`` converted to the kind (and shape) of ``current``; ValueError if it is not one."""
    if current is None or isinstance(current, dict):           # a snapshot
        if value is not None and not isinstance(value, dict):
            raise ValueError(f"{where} must be None or a dict, got {type(value).__name__}")
        return copy.deepcopy(value)
    if isinstance(current, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where} must be a bool, got {value!r}")
        return bool(value)
    if isinstance(current, int):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if isinstance(current, float):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
            raise ValueError(f"{where} must be a real number, got {value!r}")
        return float(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a str, got {value!r}")
        return value
    if isinstance(current, list):
        arr = np.asarray(value, dtype=float)
        if arr.shape != (len(current),):
            raise ValueError(f"{where} must have length {len(current)}, got shape {arr.shape}")
        return arr.tolist()
    if isinstance(current, np.ndarray):
        arr = np.array(value, dtype=current.dtype)
        if arr.shape != current.shape:
            raise ValueError(f"{where} must have shape {current.shape}, got {arr.shape}")
        if not current.flags.writeable:
            arr.flags.writeable = False
        return arr
    raise TypeError(f"{where}: field of unsupported kind {type(current).__name__}")


class Part:
    """A part of the supervisor with a declared state (see the module docstring)."""

    #: Names of the attributes with plain values.
    FIELDS: ClassVar[tuple[str, ...]] = ()
    #: Names of the attributes with building blocks (own get_state/set_state).
    BLOCKS: ClassVar[tuple[str, ...]] = ()

    def get_state(self) -> dict[str, Any]:
        """State of the part: ``{name: copy of the value or the block's state}``."""
        st = {name: _copy(getattr(self, name)) for name in self.FIELDS}
        for name in self.BLOCKS:
            st[name] = getattr(self, name).get_state()
        return st

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`get_state`.

        Raises
        ------
        ValueError
            Not a dict, a name missing, or a value of another kind or shape.
        """
        where = type(self).__name__
        if not isinstance(state, dict):
            raise ValueError(f"{where} state must be a dict, got {type(state).__name__}")
        missing = [name for name in self.FIELDS + self.BLOCKS if name not in state]
        if missing:
            raise ValueError(f"{where} state is missing {missing}")
        values = {name: _conform(getattr(self, name), state[name], f"{where}.{name}")
                  for name in self.FIELDS}
        for name in self.BLOCKS:
            getattr(self, name).set_state(state[name])
        for name, value in values.items():
            setattr(self, name, value)
        self._restored()

    def _restored(self) -> None:
        """Hook after :meth:`set_state` (rebuild what derives from the state)."""
