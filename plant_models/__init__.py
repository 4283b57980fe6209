"""CMM X-axis plant models (pure Python, no FMI).

Public names: :class:`PlantParameters` (all physical parameters, documented),
:data:`PRESETS` (arm extension of the preset FMUs), :class:`CMMPlant` (the
simulated plant, exact zero-order-hold stepping), :data:`PlantOutputs`,
:func:`linear_model` (continuous-time LTI model for design and references,
with the disturbance inputs :data:`DISTURBANCES` if asked),
:func:`disturbance_matrix`, :func:`filter_sections` (the anti-aliasing
filter's design) and :func:`simulate` (open-loop runs); :mod:`plant_models.beam` (tip-mass
cantilever, the source of the first arm mode's participation).
"""
from .parameters import PRESETS, STANDARD_GRAVITY, PlantParameters
from .cmm_plant import (
    DISTURBANCES,
    CMMPlant,
    PlantOutputs,
    continuous_matrices,
    direction_coupling,
    disturbance_matrix,
    filter_sections,
    linear_model,
    simulate,
)

__all__ = [
    "PRESETS",
    "STANDARD_GRAVITY",
    "PlantParameters",
    "CMMPlant",
    "PlantOutputs",
    "DISTURBANCES",
    "continuous_matrices",
    "direction_coupling",
    "disturbance_matrix",
    "filter_sections",
    "linear_model",
    "simulate",
]
