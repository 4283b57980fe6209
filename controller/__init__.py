"""Supervisory adaptive vibration controller for a CMM (plain Python, no FMI).

Public API::

    from controller import DDSIdentifier, SupervisoryAdaptiveController
    from controller import ControllerParameters, PRESETS

``DDSIdentifier`` and ``SupervisoryAdaptiveController`` are imported on first
access (PEP 562), so ``import controller`` works while one of the modules is
being written and does not pay for importing all of them.
"""
from __future__ import annotations

from typing import Any

from controller.parameters import PARAMETER_SPECS, PRESETS, ControllerParameters

__all__ = [
    "DDSIdentifier",
    "SupervisoryAdaptiveController",
    "ControllerParameters",
    "PARAMETER_SPECS",
    "PRESETS",
]

_LAZY = {
    "DDSIdentifier": "controller.identification",
    "SupervisoryAdaptiveController": "controller.sac",
    "OUTPUT_NAMES": "controller.sac",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'controller' has no attribute {name!r}")
