"""Supervisory adaptive controller (skeleton: API and output names only).

The full implementation replaces this skeleton; ``step`` raises
``NotImplementedError`` until then.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from controller.parameters import ControllerParameters

#: Names of the entries of the dict returned by ``step`` (FMU outputs).
#: ``a``, ``b``, ``loss`` are arrays of length ``n_max``: ``a[i]`` is the
#: contract's ``a[i+1]``, ``b[i]`` is ``b[i]``, ``loss[i]`` is ``loss[i+1]``.
OUTPUT_NAMES: tuple[str, ...] = (
    "u", "u_s", "u_c", "order", "order_test", "a", "b", "loss", "residual",
    "y_pred2", "noise_mean", "identifiable", "estimating", "abrupt_change",
    "variance_ratio", "cusum_high", "cusum_low", "mode",
)
ARRAY_OUTPUTS: tuple[str, ...] = ("a", "b", "loss")


class SupervisoryAdaptiveController:
    """Supervisory adaptive vibration controller (skeleton)."""

    def __init__(self, params: ControllerParameters | None = None, **parameters: Any) -> None:
        if params is None:
            params = ControllerParameters(**parameters)
        elif parameters:
            params = params.replace(**parameters)
        self.params = params

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        """One sample: see the full implementation's docstring."""
        raise NotImplementedError("SupervisoryAdaptiveController.step: skeleton only")
