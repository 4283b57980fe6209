"""The randomized family of CMM X-axis plants (wider than the three presets).

A family plant is one independent, seeded draw of the physical parameters of
:class:`plant_models.parameters.PlantParameters` over ranges that cover other
arm sections, probe heads, machine sizes, drive and servo tunings and sensor
settings.  The family is the ground on which the controller's defaults are
tuned and judged (never the three presets alone).

Draws
-----
Plant ``index`` of family ``family_seed`` is drawn by
``numpy.random.default_rng([family_seed, index])``, one value per row of
:data:`FAMILY_TABLE` in the table's order (a tuple field draws one value per
arm mode, mode 1 first), so plant ``i`` is the same whatever other plants are
drawn.  "log-uniform" is uniform in the logarithm.

=================================== ================================ ==========================
parameter                           range                            why
=================================== ================================ ==========================
``arm_extension``                   uniform [0, 1]                   whole Y stroke of the arm
drift of ``arm_extension``          final = start + U[-0.3, 0.3],    the arm moves in Z/Y while
                                    clipped to [0, 1], linear        X travels
``arm_mode_frequencies_extended``   default x log-uniform [0.75,     other arm sections, probe
                                    1.3], per mode                   heads, machine sizes
``arm_mode_damping``                log-uniform [0.005, 0.04]        bolted/welded steel and
                                                                     aluminium structures
``arm_mode_participation[1]``       uniform [0.9, 1.5]               tip-mass ratio 0.3..3
``arm_mode_participation[2..4]``    uniform [0.03, 0.3]              secondary modes 10-25 dB
                                                                     below the first
``drive_mode_frequency``            uniform [24, 40] Hz              belt tension, guide preload
``drive_mode_damping``              log-uniform [0.01, 0.04]
``drive_mode_participation``        uniform [0, 0.25]
``servo_frequency``                 uniform [8, 20] Hz               velocity-loop tuning
``servo_damping``                   uniform [0.6, 1.0]
``servo_gain``                      uniform [0.035, 0.07] m/s/V      drive scaling
``servo_delay``                     uniform [0.001, 0.006] s         D/A + amplifier
``filter_cutoff``                   uniform [40, 60] Hz              anti-aliasing filter
``filter_order``                    choice {2, 4}                    (drawn always; used where
                                                                     the plant has it)
``accelerometer_sensitivity``       log-uniform [0.5, 2] V/g         amplifier gain setting
``sensor_bias``                     uniform [-0.05, 0.05] V          amplifier offset
``noise_std``                       log-uniform [0.0005, 0.005] V    sensor + floor
=================================== ================================ ==========================

Values are returned under the plant FMU's parameter names: a tuple field
becomes one scalar per arm mode, ``field[1]`` .. ``field[4]`` (1-based).
:func:`family_plant_parameters` turns such a dict into
:class:`~plant_models.parameters.PlantParameters` for the Python harness.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .parameters import PlantParameters

__all__ = [
    "FamilyRange",
    "FAMILY_TABLE",
    "FamilyPlant",
    "draw_family_plant",
    "sample_family_plant",
    "family_plant_parameters",
    "extension_schedule",
]

_N_ARM_MODES = len(PlantParameters().arm_mode_frequencies_extended)


@dataclass(frozen=True)
class FamilyRange:
    """One row of the family table.

    Attributes
    ----------
    name : str
        FMU parameter name (``field[i]`` for one arm mode, 1-based), or
        ``"arm_extension_drift"`` for the drift of the extension over a run.
    kind : str
        ``"uniform"``, ``"log-uniform"``, ``"scale-log-uniform"`` (the
        field's default times a log-uniform factor) or ``"choice"``.
    low, high : float
        Range (factor range for ``"scale-log-uniform"``); for ``"choice"``
        the two choices.
    unit : str
        Unit of the value.
    """

    name: str
    kind: str
    low: float
    high: float
    unit: str = ""

    def draw(self, rng: np.random.Generator, default: float = 1.0) -> float:
        """One value from ``rng`` (exactly one call of the generator)."""
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.kind == "log-uniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        if self.kind == "scale-log-uniform":
            return float(default * math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        if self.kind == "choice":
            return float(self.low if rng.integers(0, 2) == 0 else self.high)
        raise ValueError(f"kind must be uniform, log-uniform, scale-log-uniform or choice, "
                         f"got {self.kind!r}")


def _modes(field: str, kind: str, low: float, high: float, unit: str = "",
           first: tuple[float, float] | None = None) -> tuple[FamilyRange, ...]:
    rows = []
    for i in range(1, _N_ARM_MODES + 1):
        lo, hi = first if (first is not None and i == 1) else (low, high)
        rows.append(FamilyRange(f"{field}[{i}]", kind, lo, hi, unit))
    return tuple(rows)


#: The family, in draw order (see the module docstring).
FAMILY_TABLE: tuple[FamilyRange, ...] = (
    FamilyRange("arm_extension", "uniform", 0.0, 1.0),
    FamilyRange("arm_extension_drift", "uniform", -0.3, 0.3),
    *_modes("arm_mode_frequencies_extended", "scale-log-uniform", 0.75, 1.3, "Hz"),
    *_modes("arm_mode_damping", "log-uniform", 0.005, 0.04),
    *_modes("arm_mode_participation", "uniform", 0.03, 0.3, first=(0.9, 1.5)),
    FamilyRange("drive_mode_frequency", "uniform", 24.0, 40.0, "Hz"),
    FamilyRange("drive_mode_damping", "log-uniform", 0.01, 0.04),
    FamilyRange("drive_mode_participation", "uniform", 0.0, 0.25),
    FamilyRange("servo_frequency", "uniform", 8.0, 20.0, "Hz"),
    FamilyRange("servo_damping", "uniform", 0.6, 1.0),
    FamilyRange("servo_gain", "uniform", 0.035, 0.07, "m/s/V"),
    FamilyRange("servo_delay", "uniform", 0.001, 0.006, "s"),
    FamilyRange("filter_cutoff", "uniform", 40.0, 60.0, "Hz"),
    FamilyRange("filter_order", "choice", 2.0, 4.0),
    FamilyRange("accelerometer_sensitivity", "log-uniform", 0.5, 2.0, "V/g"),
    FamilyRange("sensor_bias", "uniform", -0.05, 0.05, "V"),
    FamilyRange("noise_std", "log-uniform", 0.0005, 0.005, "V"),
)

_INDEXED = re.compile(r"^([a-z_]+)\[(\d+)\]$")


def _default_of(name: str) -> float:
    m = _INDEXED.match(name)
    d = PlantParameters()
    if m:
        return float(getattr(d, m.group(1))[int(m.group(2)) - 1])
    return float(getattr(d, name)) if hasattr(d, name) else 1.0


@dataclass(frozen=True)
class FamilyPlant:
    """One plant of the family.

    Attributes
    ----------
    index, family_seed : int
        Which draw.
    parameters : dict of str to float or int
        Plant FMU parameter values (``arm_extension`` is its start value;
        ``filter_order`` an int).
    arm_extension_final : float
        ``arm_extension`` at the end of a run (linear drift from the start).
    """

    index: int
    family_seed: int
    parameters: dict
    arm_extension_final: float

    def plant_parameters(self, seed: int = 0) -> PlantParameters:
        """:class:`PlantParameters` of this plant (noise ``seed``)."""
        return family_plant_parameters(self.parameters, seed=seed)


def _check_index(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def draw_family_plant(index: int, family_seed: int = 0) -> FamilyPlant:
    """Draw plant ``index`` of family ``family_seed``.

    Parameters
    ----------
    index : int
        Plant index (>= 0).
    family_seed : int
        Seed of the family (>= 0).

    Returns
    -------
    FamilyPlant
        The FMU parameter values and the drift of the extension.
    """
    index = _check_index("index", index)
    family_seed = _check_index("family_seed", family_seed)
    rng = np.random.default_rng([family_seed, index])
    values: dict[str, Any] = {}
    drift = 0.0
    for row in FAMILY_TABLE:
        v = row.draw(rng, _default_of(row.name))
        if row.name == "arm_extension_drift":
            drift = v
        elif row.name == "filter_order":
            values[row.name] = int(v)
        else:
            values[row.name] = v
    final = min(max(values["arm_extension"] + drift, 0.0), 1.0)
    return FamilyPlant(index=index, family_seed=family_seed, parameters=values,
                       arm_extension_final=float(final))


def sample_family_plant(index: int, family_seed: int = 0) -> dict:
    """Plant FMU parameter values of family plant ``index`` (see :func:`draw_family_plant`).

    Returns
    -------
    dict of str to float or int
        ``{fmu parameter name: value}``; ``arm_extension`` is the start value
        (the drift's end: :attr:`FamilyPlant.arm_extension_final`).
    """
    return dict(draw_family_plant(index, family_seed).parameters)


def family_plant_parameters(values: Mapping[str, Any], seed: int = 0,
                            base: PlantParameters | None = None) -> PlantParameters:
    """:class:`PlantParameters` from plant FMU parameter values.

    Parameters
    ----------
    values : mapping of str to value
        FMU parameter names (``field[i]`` for one arm mode, 1-based).
    seed : int
        Noise seed of the plant.
    base : PlantParameters, optional
        Values not given (default: the plant defaults).

    Returns
    -------
    PlantParameters

    Raises
    ------
    ValueError
        An unknown name or an arm-mode index out of range.  ``filter_order``
        is passed on where :class:`PlantParameters` has the field; a plant
        model without it (a fixed 2nd-order filter) ignores it.
    """
    base = PlantParameters() if base is None else base
    fields = {f.name for f in dataclasses.fields(PlantParameters)}
    changes: dict[str, Any] = {}
    tuples: dict[str, list] = {}
    for name, v in values.items():
        m = _INDEXED.match(name)
        if m:
            field, i = m.group(1), int(m.group(2))
            if field not in fields or not isinstance(getattr(base, field), tuple):
                raise ValueError(f"{name!r} is not an arm-mode parameter of the plant")
            cur = tuples.setdefault(field, list(getattr(base, field)))
            if not 1 <= i <= len(cur):
                raise ValueError(f"{name!r}: mode index must be in 1..{len(cur)}, got {i}")
            cur[i - 1] = float(v)
        elif name in fields:
            changes[name] = v
        elif name == "filter_order":
            continue   # this plant model's filter is 2nd order (no such field)
        else:
            raise ValueError(f"{name!r} is not a plant parameter")
    changes.update({k: tuple(v) for k, v in tuples.items()})
    changes["seed"] = int(seed)
    return dataclasses.replace(base, **changes)


def extension_schedule(start: float, final: float, n_samples: int, every: int = 40) -> np.ndarray:
    """Arm extension per sample for a linear drift, held over blocks of ``every`` samples.

    The plant recomputes its step map whenever the extension changes, so a
    drift is applied in steps of ``every`` samples (0.1 s at 400 Hz by
    default); each block takes the linear value at its middle.

    Returns
    -------
    ndarray, shape (n_samples,)
        Extension in [0, 1] at each sample.
    """
    if n_samples < 1 or every < 1:
        raise ValueError(f"n_samples and every must be >= 1, got {n_samples}, {every}")
    k = np.arange(n_samples)
    mid = (k // every) * every + (every - 1) / 2.0
    frac = np.clip(mid / max(n_samples - 1, 1), 0.0, 1.0)
    return np.clip(start + (final - start) * frac, 0.0, 1.0)
