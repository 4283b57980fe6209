"""Campaign specifications: reading, validation against the FMUs, expansion into runs.

A campaign spec is a TOML file (read with :mod:`tomllib`) with the tables
``[campaign]``, ``[motion]``, ``[baseline]``, ``[controller]`` and
``[plant]`` (``docs/campaigns.md`` describes every key).  In ``[motion]``,
``[controller]`` and ``[plant]`` a value is

* a scalar: fixed for every run;
* a list: a grid (the campaign runs the cartesian product of all grids);
* (``[plant]`` only) a table ``{dist = "uniform" | "log-uniform" | "choice",
  ...}``: drawn for every plant of the family.

Plants are drawn by ``numpy.random.default_rng([family_seed, plant_index])``,
one draw per randomised parameter in the order of the spec (a drift is drawn
right after the value it drifts).  ``uniform`` is ``rng.uniform(low, high)``,
``log-uniform`` is ``exp(rng.uniform(log low, log high))``, ``choice`` is
``values[rng.integers(len(values))]``; ``scale = "default"`` multiplies the
draw by the FMU's start value of the parameter.

Nothing runs before the whole spec has been checked: every section and key
is known (a typo is named, with the closest known key), every parameter is a
parameter of the plant or controller FMU (by the FMU's
``modelDescription.xml``), every value and every range lies within the
variable's declared limits, and every run's controller parameters pass
:class:`controller.ControllerParameters` and every drawn plant
:class:`plant_models.PlantParameters`.  Errors are :class:`SpecError`
(a :class:`ValueError`).
"""
from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from fmu_src.validation import UsageError

__all__ = ["SpecError", "Distribution", "CampaignSpec", "FmuVariables", "RunSpec", "load_spec",
           "read_fmu_variables", "expand_runs", "file_digest", "run_id", "DISTRIBUTIONS"]

#: Distribution names accepted in ``[plant]`` tables.
DISTRIBUTIONS = ("uniform", "log-uniform", "choice")

_CAMPAIGN_KEYS = {"name": str, "description": str, "plant_fmu": str, "cycles": int,
                  "seeds": list, "plants": int, "family_seed": int, "timeout": float,
                  "drift_step": float, "kind": str}
_MOTION_KEYS = ("speed", "move", "rest", "lead")
_BASELINE_KEYS = ("ramp_samples", "max_delay")
_SECTIONS = ("campaign", "motion", "baseline", "controller", "plant", "fault", "disturbance")
#: Keys of ``[disturbance]`` and their defaults (the ``disturbance`` scenario's).
_DISTURBANCE_DEFAULTS = {"floor_rms": 0.03, "touch_force": 5.0, "hold_extension": True}
_FAULT_KEYS = ("kind", "cycle")
#: Faults a campaign can inject (:func:`scenarios.faults.faults_for`, timed on
#: start(+X) of the fault cycle).
FAULT_NAMES = ("sensor stuck", "sensor bias step", "actuator saturation", "arm switch")
_DIST_KEYS = ("dist", "low", "high", "values", "scale", "drift")


class SpecError(UsageError):
    """A campaign spec that cannot run; the message names the key and what was expected.

    A :class:`fmu_src.validation.UsageError` (a :class:`ValueError`): the
    command line prints it as one line and exits with status 2.
    """


def _close(word: str, known: Sequence[str]) -> str:
    m = difflib.get_close_matches(word, list(known), n=1, cutoff=0.6)
    return f" (did you mean {m[0]!r}?)" if m else ""


def _unknown(where: str, key: str, known: Sequence[str]) -> SpecError:
    return SpecError(f"{where}: unknown key {key!r}{_close(key, known)}; expected one of "
                     f"{sorted(known)}")


@dataclass(frozen=True)
class Distribution:
    """A seeded distribution of one plant parameter.

    Attributes
    ----------
    kind : str
        ``"uniform"``, ``"log-uniform"`` or ``"choice"``.
    low, high : float
        Bounds of ``uniform`` / ``log-uniform`` (``low < high``; ``low > 0``
        for ``log-uniform``).
    values : tuple
        The choices of ``choice``.
    scale : bool
        Multiply the draw by the parameter's default (FMU start value).
    drift : Distribution or None
        Change of the value over a run (final = start + drift draw, clipped
        to the variable's declared range); only for tunable parameters.
    """

    kind: str
    low: float = math.nan
    high: float = math.nan
    values: tuple = ()
    scale: bool = False
    drift: "Distribution | None" = None

    def draw(self, rng: np.random.Generator) -> float | int:
        """One draw (before scaling) from ``rng``."""
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.kind == "log-uniform":
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        v = self.values[int(rng.integers(len(self.values)))]
        return v

    def support(self) -> tuple:
        """The extreme values a draw can take (before scaling)."""
        if self.kind == "choice":
            return (min(self.values), max(self.values))
        return (self.low, self.high)


def _parse_distribution(where: str, d: Mapping[str, Any], allow_drift: bool = True) -> Distribution:
    for k in d:
        if k not in _DIST_KEYS:
            raise _unknown(where, k, _DIST_KEYS)
    kind = d.get("dist")
    if kind not in DISTRIBUTIONS:
        raise SpecError(f"{where}: dist must be one of {list(DISTRIBUTIONS)}, got {kind!r}"
                        f"{_close(str(kind), DISTRIBUTIONS)}")
    scale = d.get("scale", None)
    if scale not in (None, "default"):
        raise SpecError(f"{where}: scale must be \"default\" (multiply by the FMU's start "
                        f"value) or absent, got {scale!r}")
    drift = None
    if "drift" in d:
        if not allow_drift:
            raise SpecError(f"{where}: a drift cannot itself drift")
        dd = d["drift"]
        if not isinstance(dd, Mapping):
            raise SpecError(f"{where}.drift must be a table {{dist = ...}}, got {dd!r}")
        drift = _parse_distribution(f"{where}.drift", dd, allow_drift=False)
        if drift.scale:
            raise SpecError(f"{where}.drift: scale is not allowed on a drift")
    if kind == "choice":
        if "low" in d or "high" in d:
            raise SpecError(f"{where}: a choice takes values = [...], not low/high")
        vals = d.get("values")
        if not isinstance(vals, list) or not vals:
            raise SpecError(f"{where}: choice needs a non-empty list values = [...], got {vals!r}")
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SpecError(f"{where}: choice values must be finite numbers, got {v!r}")
        return Distribution("choice", values=tuple(vals), scale=bool(scale), drift=drift)
    if "values" in d:
        raise SpecError(f"{where}: {kind} takes low and high, not values")
    lo, hi = d.get("low"), d.get("high")
    for name, v in (("low", lo), ("high", hi)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SpecError(f"{where}: {name} must be a finite number, got {v!r}")
    if not lo < hi:
        raise SpecError(f"{where}: bad range, low must be < high, got low = {lo!r}, high = {hi!r}")
    if kind == "log-uniform" and not lo > 0:
        raise SpecError(f"{where}: bad range, log-uniform needs low > 0, got low = {lo!r}")
    return Distribution(kind, float(lo), float(hi), scale=bool(scale), drift=drift)


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign spec (structure checked; see :func:`expand_runs` for the rest).

    Attributes
    ----------
    path : Path
        The TOML file.
    name, description : str
        Campaign name and text.
    plant_fmu : str
        File name of the plant FMU in the FMU folder (``CMMPlant.fmu``).
    cycles : int
        Motion cycles per run (cycle 1 cold, 2+ warm).
    seeds : tuple of int
        Plant noise seeds; every plant and grid point runs each seed.
    plants : int
        Number of plants drawn (1 without ``[plant]`` distributions).
    family_seed : int
        First entry of the seed of each plant's generator.
    timeout : float
        Wall-time limit of one run (s).
    drift_step : float
        Time between updates of a drifting parameter (s).
    motion, controller, plant : dict
        Parameter name to a scalar, a tuple (grid) or a :class:`Distribution`.
    controller_preset : str
        Controller parameter preset the values override.
    ramp_samples : tuple of int
        Ramp lengths tried for the linear-ramp baseline (samples).
    ramp_max_delay : float
        Upper bound of the ramp's motion budget (s): the budget is the
        controller's largest motion delay in the run, at most this.
    faults : tuple of str
        Faults injected (a grid; empty: none).
    fault_cycle : int
        Cycle (1-based) of the fault.
    disturbance : dict or None
        ``[disturbance]``: ``floor_rms`` (m/s^2), ``touch_force`` (N),
        ``hold_extension`` (bool); None: a motion (J per event) campaign.
    """

    path: Path
    name: str
    description: str
    plant_fmu: str
    cycles: int
    seeds: tuple
    plants: int
    family_seed: int
    timeout: float
    drift_step: float
    motion: dict = field(default_factory=dict)
    controller: dict = field(default_factory=dict)
    plant: dict = field(default_factory=dict)
    controller_preset: str = "default"
    ramp_samples: tuple = (1, 10, 20, 30, 40, 50, 60)
    ramp_max_delay: float = 0.1
    faults: tuple = ()
    fault_cycle: int = 3
    disturbance: dict | None = None


def _num(where: str, v: Any, kind: type) -> Any:
    if kind is str:
        if not isinstance(v, str):
            raise SpecError(f"{where} must be a string, got {v!r}")
        return v
    if kind is list:
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SpecError(f"{where} must be a number, got {v!r}")
    if kind is int:
        if not isinstance(v, int):
            raise SpecError(f"{where} must be an integer, got {v!r}")
        return v
    if not math.isfinite(v):
        raise SpecError(f"{where} must be finite, got {v!r}")
    return float(v)


def _value_or_grid(where: str, v: Any) -> Any:
    if isinstance(v, list):
        if not v:
            raise SpecError(f"{where}: a grid needs at least one value, got []")
        for x in v:
            if isinstance(x, (list, dict)):
                raise SpecError(f"{where}: grid values must be scalars, got {x!r}")
        if len(set(map(repr, v))) != len(v):
            raise SpecError(f"{where}: grid values repeat: {v!r}")
        return tuple(v)
    if isinstance(v, dict):
        raise SpecError(f"{where}: a distribution is allowed in [plant] only, got {v!r}")
    return v


def load_spec(path: Path | str) -> CampaignSpec:
    """Read and structurally check a campaign spec.

    Parameters
    ----------
    path : Path or str
        The TOML file.

    Returns
    -------
    CampaignSpec

    Raises
    ------
    SpecError
        Unknown section or key, wrong type, bad range, bad distribution.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"campaign spec {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    for k in doc:
        if k not in _SECTIONS:
            raise _unknown(f"{path}", k, _SECTIONS)
        if not isinstance(doc[k], dict):
            raise SpecError(f"{path}: [{k}] must be a table, got {doc[k]!r}")
    camp = doc.get("campaign", {})
    for k in camp:
        if k not in _CAMPAIGN_KEYS:
            raise _unknown("[campaign]", k, list(_CAMPAIGN_KEYS))
    c = {k: _num(f"[campaign] {k}", v, _CAMPAIGN_KEYS[k]) for k, v in camp.items()}
    kind = c.get("kind", "closed-loop")
    if kind != "closed-loop":
        raise SpecError(f"[campaign] kind must be \"closed-loop\", got {kind!r}")
    cycles = c.get("cycles", 2)
    if cycles < 1:
        raise SpecError(f"[campaign] cycles must be >= 1, got {cycles}")
    seeds = c.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise SpecError(f"[campaign] seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise SpecError(f"[campaign] seeds repeat: {seeds!r}")
    timeout = c.get("timeout", 600.0)
    if not timeout > 0:
        raise SpecError(f"[campaign] timeout must be > 0 s, got {timeout!r}")
    drift_step = c.get("drift_step", 0.1)
    if not drift_step > 0:
        raise SpecError(f"[campaign] drift_step must be > 0 s, got {drift_step!r}")

    motion = {}
    for k, v in doc.get("motion", {}).items():
        if k not in _MOTION_KEYS:
            raise _unknown("[motion]", k, _MOTION_KEYS)
        v = _value_or_grid(f"[motion] {k}", v)
        for x in (v if isinstance(v, tuple) else (v,)):
            x = _num(f"[motion] {k}", x, float)
            if not x > 0:
                raise SpecError(f"[motion] {k} must be > 0, got {x!r}")
        motion[k] = v

    base = doc.get("baseline", {})
    for k in base:
        if k not in _BASELINE_KEYS:
            raise _unknown("[baseline]", k, _BASELINE_KEYS)
    ramps = base.get("ramp_samples", [1, 10, 20, 30, 40, 50, 60])
    if not isinstance(ramps, list) or not ramps or not all(
            isinstance(r, int) and not isinstance(r, bool) and r >= 1 for r in ramps):
        raise SpecError(f"[baseline] ramp_samples must be a non-empty list of integers >= 1, "
                        f"got {ramps!r}")
    ramps = tuple(sorted(set(ramps) | {1}))  # 1 = no ramp, always feasible
    max_delay = _num("[baseline] max_delay", base.get("max_delay", 0.1), float)
    if not max_delay >= 0:
        raise SpecError(f"[baseline] max_delay must be >= 0 s, got {max_delay!r}")

    ctrl = dict(doc.get("controller", {}))
    preset = ctrl.pop("preset", "default")
    controller = {k: _value_or_grid(f"[controller] {k}", v) for k, v in ctrl.items()}

    plant: dict[str, Any] = {}
    for k, v in doc.get("plant", {}).items():
        if k == "seed":
            raise SpecError("[plant] seed: the plant noise seeds are [campaign] seeds = [...]")
        if isinstance(v, dict):
            plant[k] = _parse_distribution(f"[plant] {k}", v)
        else:
            plant[k] = _value_or_grid(f"[plant] {k}", v)
    fault = doc.get("fault", {})
    for k in fault:
        if k not in _FAULT_KEYS:
            raise _unknown("[fault]", k, _FAULT_KEYS)
    kinds = fault.get("kind", [])
    kinds = [kinds] if isinstance(kinds, str) else kinds
    if fault and (not isinstance(kinds, list) or not kinds):
        raise SpecError(f"[fault] kind must be a fault name or a list of them, got {kinds!r}")
    for k in kinds:
        if k not in FAULT_NAMES:
            raise SpecError(f"[fault] kind: unknown fault {k!r}{_close(str(k), FAULT_NAMES)}; "
                            f"expected one of {list(FAULT_NAMES)}")
    fault_cycle = fault.get("cycle", 3)
    if fault and not (isinstance(fault_cycle, int) and 1 <= fault_cycle < cycles):
        raise SpecError(f"[fault] cycle must be an integer in [1, cycles - 1] = [1, {cycles - 1}]"
                        f" (a cycle after the fault is measured), got {fault_cycle!r}")
    disturbance = _parse_disturbance(doc["disturbance"]) if "disturbance" in doc else None
    if disturbance is not None and kinds:
        raise SpecError("[fault] and [disturbance] cannot be combined: a disturbance campaign "
                        "measures vibration power in windows, a fault campaign J per event")
    has_random = any(isinstance(v, Distribution) for v in plant.values())
    plants = c.get("plants", 1)
    if plants < 1:
        raise SpecError(f"[campaign] plants must be >= 1, got {plants}")
    if plants > 1 and not has_random:
        raise SpecError(f"[campaign] plants = {plants} needs at least one [plant] distribution "
                        "({dist = ...}); without one every plant would be the same")
    return CampaignSpec(
        path=path, name=c.get("name", path.stem), description=c.get("description", ""),
        plant_fmu=c.get("plant_fmu", "CMMPlant.fmu"), cycles=cycles, seeds=tuple(seeds),
        plants=plants, family_seed=c.get("family_seed", 0), timeout=timeout,
        drift_step=drift_step, motion=motion, controller=controller, plant=plant,
        controller_preset=preset, ramp_samples=ramps, ramp_max_delay=max_delay,
        faults=tuple(kinds),
        fault_cycle=fault_cycle, disturbance=disturbance)


def _parse_disturbance(table: Mapping[str, Any]) -> dict:
    """``[disturbance]`` checked, with the scenario's defaults filled in."""
    out = dict(_DISTURBANCE_DEFAULTS)
    for k, v in table.items():
        if k not in _DISTURBANCE_DEFAULTS:
            raise _unknown("[disturbance]", k, list(_DISTURBANCE_DEFAULTS))
        if k == "hold_extension":
            if not isinstance(v, bool):
                raise SpecError(f"[disturbance] hold_extension must be true or false, got {v!r}")
            out[k] = v
            continue
        x = _num(f"[disturbance] {k}", v, float)
        if not (math.isfinite(x) and x >= 0):
            raise SpecError(f"[disturbance] {k} must be a finite number >= 0, got {v!r}")
        out[k] = float(x)
    return out


# ------------------------------------------------------------------ FMU variables

@dataclass(frozen=True)
class FmuVariable:
    """A parameter of an FMU as its model description declares it."""

    name: str
    type: str
    variability: str
    start: Any
    min: float | None
    max: float | None


@dataclass(frozen=True)
class FmuVariables:
    """The parameters of one FMU file and the file's SHA-256."""

    path: Path
    digest: str
    parameters: dict
    outputs: tuple


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_fmu_variables(path: Path) -> FmuVariables:
    """Read the parameters of an FMU from its ``modelDescription.xml``.

    Raises
    ------
    SpecError
        The file does not exist (build the FMUs first).
    """
    from fmpy import read_model_description

    path = Path(path)
    if not path.exists():
        raise SpecError(f"{path} does not exist: build the FMUs first (sac-fmu build)")
    md = read_model_description(str(path))
    conv = {"Real": float, "Integer": int, "Boolean": lambda s: str(s).lower() in ("true", "1")}
    params = {}
    outputs = []
    for v in md.modelVariables:
        if v.causality == "output":
            outputs.append(v.name)
        if v.causality != "parameter":
            continue
        start = None if v.start is None else conv.get(v.type, str)(v.start)
        params[v.name] = FmuVariable(v.name, v.type, v.variability, start,
                                     None if v.min is None else float(v.min),
                                     None if v.max is None else float(v.max))
    return FmuVariables(path, file_digest(path), params, tuple(outputs))


def _check_fmu_value(where: str, var: FmuVariable, value: Any) -> Any:
    """``value`` converted to the variable's type, within its declared range."""
    if var.type == "Boolean":
        if not isinstance(value, bool):
            raise SpecError(f"{where} is Boolean, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where} must be a number ({var.type}), got {value!r}")
    if var.type == "Integer":
        if isinstance(value, float) and not value.is_integer():
            raise SpecError(f"{where} is Integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise SpecError(f"{where} must be finite, got {value!r}")
    if var.min is not None and value < var.min or var.max is not None and value > var.max:
        raise SpecError(f"{where} = {value!r} is outside the FMU's declared range "
                        f"[{var.min}, {var.max}]")
    return value


def _lookup(where: str, name: str, fmu: FmuVariables) -> FmuVariable:
    var = fmu.parameters.get(name)
    if var is None:
        raise SpecError(f"{where}: unknown parameter {name!r}{_close(name, fmu.parameters)}: "
                        f"{fmu.path.name} has no such parameter (its parameters: "
                        f"{', '.join(sorted(fmu.parameters))})")
    return var


# ------------------------------------------------------------------ runs

@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign.

    Attributes
    ----------
    id : str
        16 hex digits of the SHA-256 of :attr:`config` (canonical JSON).
    index : int
        Position in the campaign (the order of the result rows).
    config : dict
        The full configuration (JSON types): FMU files and digests, plant
        start values (seed included), drift, controller start values, motion,
        cycles, baseline ramps, timeout.
    labels : dict
        The values that vary over the campaign, by parameter name (the
        columns of the result rows).
    swept : tuple of str
        The labels that are grid values (the others are drawn or seeds).
    """

    id: str
    index: int
    config: dict
    labels: dict
    swept: tuple = ()


def run_id(config: Mapping[str, Any]) -> str:
    """Hash of a run's full configuration (16 hex digits of SHA-256 of canonical JSON)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plant_parameters_check(values: Mapping[str, Any]) -> None:
    """Check plant FMU parameter values with :class:`plant_models.PlantParameters`.

    Through :meth:`plant_models.PlantParameters.from_fmi` (FMI names, a
    per-mode field as ``field[i]``): the plant's own cross-checks, e.g.
    ``arm_length_retracted <= arm_length_extended``.

    Raises
    ------
    ValueError
        From :class:`plant_models.PlantParameters` (names the field).
    """
    from plant_models import PlantParameters

    PlantParameters.from_fmi(dict(values))


def _disturbance_run(r: RunSpec, disturbance: dict) -> RunSpec:
    """A run of a ``[disturbance]`` campaign: its config carries the disturbance (and, with
    ``hold_extension``, no drift: the plants are drawn as in the motion campaigns, drift
    included, and the extension is held at its start)."""
    config = {**r.config, "disturbance": dict(disturbance)}
    labels = dict(r.labels)
    if disturbance["hold_extension"]:
        for name in config["drift"]:
            labels.pop(f"{name}_end", None)
        config["drift"] = {}
    return RunSpec(run_id(config), r.index, config, labels, r.swept)


def expand_runs(spec: CampaignSpec, plant: FmuVariables, controller: FmuVariables,
                controller_capacity: int | None = None) -> list[RunSpec]:
    """Every run of ``spec``, validated against the FMUs before anything runs.

    Parameters
    ----------
    spec : CampaignSpec
        From :func:`load_spec`.
    plant, controller : FmuVariables
        The plant FMU named by the spec and the controller FMU.
    controller_capacity : int, optional
        Build capacity of the controller FMU (``n_max`` may not exceed it).

    Returns
    -------
    list of RunSpec
        In campaign order: plant index, then the grids (plant, motion,
        controller, in spec order), then seeds.

    Raises
    ------
    SpecError
        Unknown parameter, value or range outside the declared limits, a
        drift on a fixed parameter, a controller or plant parameter set that
        does not validate.
    """
    from controller import ControllerParameters

    # --- plant entries
    fixed_plant: dict[str, Any] = {}
    grids: list[tuple[str, str, tuple]] = []  # (section, name, values)
    randoms: list[tuple[str, Distribution, FmuVariable]] = []
    for name, v in spec.plant.items():
        var = _lookup("[plant]", name, plant)
        where = f"[plant] {name}"
        if isinstance(v, Distribution):
            mult = 1.0
            if v.scale:
                if var.start is None:
                    raise SpecError(f"{where}: scale = \"default\" needs a start value, the FMU "
                                    "declares none")
                mult = float(var.start)
            for x in v.support():
                label = f"{where} (range end {x!r} x default {mult!r})" if v.scale \
                    else f"{where} (range end)"
                _check_fmu_value(label, var, x * mult)
            if var.type == "Integer" and v.kind != "choice":
                raise SpecError(f"{where} is Integer: use dist = \"choice\", got {v.kind!r}")
            if v.drift is not None and var.variability != "tunable":
                raise SpecError(f"{where}: a drift needs a tunable parameter, {name} is "
                                f"{var.variability}")
            randoms.append((name, v, var))
        elif isinstance(v, tuple):
            grids.append(("plant", name, tuple(_check_fmu_value(where, var, x) for x in v)))
        else:
            fixed_plant[name] = _check_fmu_value(where, var, v)
    # --- motion
    motion_fixed = {"speed": 1.0, "move": 1.5, "rest": 1.5, "lead": 0.25}
    for k, v in spec.motion.items():
        if isinstance(v, tuple):
            grids.append(("motion", k, tuple(float(x) for x in v)))
        else:
            motion_fixed[k] = float(v)
    # --- controller
    from controller.parameters import SPEC_BY_NAME

    ctrl_fixed: dict[str, Any] = {}
    for name, v in spec.controller.items():
        if name not in SPEC_BY_NAME:
            raise SpecError(f"[controller]: unknown parameter {name!r}"
                            f"{_close(name, list(SPEC_BY_NAME))}; known: "
                            f"{', '.join(sorted(SPEC_BY_NAME))}")
        var = _lookup("[controller]", name, controller)
        where = f"[controller] {name}"
        if isinstance(v, tuple):
            grids.append(("controller", name, tuple(_check_fmu_value(where, var, x) for x in v)))
        else:
            ctrl_fixed[name] = _check_fmu_value(where, var, v)
    try:
        ControllerParameters.preset(spec.controller_preset)
    except (KeyError, ValueError) as exc:
        raise SpecError(f"[controller] preset: {exc}") from None

    # --- column names must not collide
    if spec.faults:
        grids.append(("fault", "fault", spec.faults))
    labels_seen: dict[str, str] = {}
    for sec, name, _ in grids:
        if name in labels_seen:
            raise SpecError(f"[{sec}] {name}: also a grid in [{labels_seen[name]}]; the result "
                            "columns are named by parameter")
        labels_seen[name] = sec

    plant_file = plant.path.name
    fmus = {"plant": {"file": plant_file, "sha256": plant.digest},
            "controller": {"file": controller.path.name, "sha256": controller.digest}}
    runs: list[RunSpec] = []
    grid_values = [g[2] for g in grids]
    ctrl_cache: dict[str, dict] = {}
    for p_index in range(spec.plants):
        rng = np.random.default_rng([spec.family_seed, p_index])
        drawn: dict[str, Any] = {}
        drift: dict[str, float] = {}
        for name, dist, var in randoms:
            x = dist.draw(rng)
            if dist.scale:
                x = x * float(var.start)
            x = _check_fmu_value(f"[plant] {name} (plant {p_index})", var, x)
            drawn[name] = x
            if dist.drift is not None:
                d = dist.drift.draw(rng)
                lo = -math.inf if var.min is None else var.min
                hi = math.inf if var.max is None else var.max
                drift[name] = float(min(max(x + d, lo), hi))
        for combo in itertools.product(*grid_values):
            g_plant = {n: v for (s, n, _), v in zip(grids, combo) if s == "plant"}
            g_motion = {n: v for (s, n, _), v in zip(grids, combo) if s == "motion"}
            g_ctrl = {n: v for (s, n, _), v in zip(grids, combo) if s == "controller"}
            pvals = {**fixed_plant, **g_plant, **drawn}
            try:
                plant_parameters_check(pvals)
            except ValueError as exc:
                raise SpecError(f"[plant] plant {p_index} {g_plant or ''}: {exc}") from None
            key = json.dumps({**ctrl_fixed, **g_ctrl}, sort_keys=True)
            if key not in ctrl_cache:
                try:
                    cp = ControllerParameters.preset(spec.controller_preset,
                                                     **{**ctrl_fixed, **g_ctrl})
                except (KeyError, ValueError, TypeError) as exc:
                    raise SpecError(f"[controller] {g_ctrl or ctrl_fixed}: {exc}") from None
                cvals = cp.as_dict()
                if controller_capacity is not None and int(cvals["n_max"]) > controller_capacity:
                    raise SpecError(f"[controller] n_max = {cvals['n_max']} exceeds the "
                                    f"capacity {controller_capacity} of {controller.path.name}: "
                                    f"rebuild with `sac-fmu build --n-max {cvals['n_max']}`")
                ctrl_cache[key] = {k: (v if isinstance(v, (bool, int, float, str)) else float(v))
                                   for k, v in cvals.items()}
            cvals = ctrl_cache[key]
            mvals = {**motion_fixed, **g_motion}
            g_fault = [v for (s, n, _), v in zip(grids, combo) if s == "fault"]
            for seed in spec.seeds:
                config = {
                    "fmus": fmus,
                    "plant": {**pvals, "seed": int(seed)},
                    "drift": drift,
                    "drift_step": spec.drift_step,
                    "controller": cvals,
                    "motion": mvals,
                    "cycles": spec.cycles,
                    "ramp_samples": list(spec.ramp_samples),
                    "ramp_max_delay": spec.ramp_max_delay,
                    "timeout": spec.timeout,
                }
                if g_fault:
                    config["fault"] = {"name": g_fault[0], "cycle": spec.fault_cycle}
                labels: dict[str, Any] = {}
                if spec.plants > 1:
                    labels["plant_index"] = p_index
                labels["seed"] = int(seed)
                labels.update({n: v for (s, n, _), v in zip(grids, combo)})
                labels.update(drawn)
                labels.update({f"{n}_end": v for n, v in drift.items()})
                runs.append(RunSpec(run_id(config), len(runs), config, labels,
                                    tuple(n for _, n, _ in grids)))
    if spec.disturbance is not None:
        runs = [_disturbance_run(r, spec.disturbance) for r in runs]
    ids = [r.id for r in runs]
    if len(set(ids)) != len(ids):
        raise SpecError(f"{spec.path}: two runs have the same configuration (a repeated grid "
                        "value or seed)")
    return runs
