"""Thin FMU adapter of :class:`plant_models.CMMPlant` (the CMM X axis with its arm).

One variable table (:func:`plant_variables`) and one adapter class
(:class:`PlantSlave`); :func:`fmu_specs` lists the plant FMUs that
:func:`fmu_src.build.build_all` builds: ``CMMPlant`` (parameter
``arm_extension``, tunable) and the presets ``CMMPlant_retracted``,
``CMMPlant_mid``, ``CMMPlant_extended`` (same model, ``arm_extension`` start
preset).
"""
from __future__ import annotations

import dataclasses
from typing import Any

from fmu_src.fmi_base import FmuSpec, ThinSlave, VarSpec

#: Project packages bundled in the plant FMUs.
PACKAGES = ("plant_models",)

# Parameters of PlantParameters exposed as FMU parameters:
# name -> (type, variability, unit, min, max, description)
_PARAMETERS = {
    "arm_extension": ("Real", "tunable", "1", 0.0, 1.0,
                      "Horizontal arm extension: 0 = fully retracted, 1 = fully extended "
                      "(tunable: may change during a run)"),
    "noise_std": ("Real", "fixed", "V", 0.0, None,
                  "Standard deviation of the accelerometer measurement noise"),
    "sensor_bias": ("Real", "fixed", "V", None, None,
                    "Constant bias (mean) of the accelerometer measurement"),
    "seed": ("Integer", "fixed", "1", 0, None,
             "Seed of the measurement-noise generator (same seed, same run)"),
    "servo_gain": ("Real", "fixed", "m/(s.V)", None, None,
                   "Velocity-servo gain from command to steady carriage velocity"),
    "servo_frequency": ("Real", "fixed", "Hz", None, None,
                        "Natural frequency of the closed velocity loop"),
    "servo_damping": ("Real", "fixed", "1", None, None, "Damping ratio of the velocity loop"),
    "servo_delay": ("Real", "fixed", "s", None, None,
                    "Transport delay from command to servo"),
    "arm_length_retracted": ("Real", "fixed", "m", None, None,
                             "Free overhang of the arm at arm_extension = 0"),
    "arm_length_extended": ("Real", "fixed", "m", None, None,
                            "Free overhang of the arm at arm_extension = 1"),
    "drive_mode_frequency": ("Real", "fixed", "Hz", None, None,
                             "Natural frequency of the drive mode (+X only)"),
    "drive_mode_damping": ("Real", "fixed", "1", None, None, "Damping ratio of the drive mode"),
    "drive_mode_participation": ("Real", "fixed", "1", None, None,
                                 "Participation of the drive mode in the probe acceleration"),
    "direction_velocity": ("Real", "fixed", "m/s", None, None,
                           "Velocity scale of the smooth direction switch of the drive coupling"),
    "filter_cutoff": ("Real", "fixed", "Hz", None, None,
                      "Cut-off (-3 dB) of the anti-aliasing low-pass"),
    "filter_order": ("Integer", "fixed", "1", 2, 8,
                     "Order of the anti-aliasing low-pass (even: 2, 4, 6 or 8)"),
    "filter_type": ("Integer", "fixed", "1", 0, 1,
                    "Design of the anti-aliasing low-pass: 0 = butterworth, 1 = bessel "
                    "(code = index in plant_models.parameters.FILTER_TYPES)"),
    "accelerometer_sensitivity": ("Real", "fixed", "V/g", None, None,
                                  "Sensitivity of accelerometer and amplifier"),
}


def _defaults() -> dict:
    from plant_models import PlantParameters

    return {f.name: getattr(PlantParameters(), f.name) for f in dataclasses.fields(PlantParameters)}


def plant_variables(arm_extension: float | None = None) -> tuple:
    """Variable table of a plant FMU.

    Parameters
    ----------
    arm_extension : float, optional
        Start value of ``arm_extension`` (default: PlantParameters' default).

    Returns
    -------
    tuple of VarSpec
    """
    defaults = _defaults()
    rows = [
        VarSpec("u", "Real", "input", "continuous", "Servo command, held over the step",
                start=0.0, unit="V"),
        VarSpec("base_acceleration", "Real", "input", "continuous",
                "Floor vibration: X acceleration of the machine base, held over the step",
                start=0.0, unit="m/s2"),
        VarSpec("probe_force", "Real", "input", "continuous",
                "Force along X at the probe tip (e.g. a probe touch), held over the step",
                start=0.0, unit="N"),
        VarSpec("y", "Real", "output", "continuous",
                "Measured vibration: accelerometer after the anti-aliasing filter, with "
                "noise and bias", unit="V"),
        VarSpec("velocity", "Real", "output", "continuous", "X-axis carriage velocity",
                unit="m/s"),
        VarSpec("position", "Real", "output", "continuous", "X-axis carriage position",
                unit="m"),
    ]
    for name, (typ, var, unit, lo, hi, text) in _PARAMETERS.items():
        if name not in defaults:
            continue
        start = defaults[name] if not (name == "arm_extension" and arm_extension is not None) \
            else arm_extension
        if name == "filter_type":
            from plant_models.parameters import FILTER_TYPES

            start = FILTER_TYPES.index(start)
        start = float(start) if typ == "Real" else int(start)
        rows.append(VarSpec(name, typ, "parameter", var, text, start=start, unit=unit,
                            min=lo, max=hi))
    return tuple(rows)


def fmu_specs(n_max: int = 8) -> list[FmuSpec]:
    """The plant FMUs: ``CMMPlant`` and its three arm-extension presets.

    Parameters
    ----------
    n_max : int
        Unused (controller capacity); accepted for a uniform builder hook.
    """
    from plant_models import PRESETS

    common = dict(adapter_module="plant_slave", adapter_class="PlantSlave",
                  packages=PACKAGES, sample_period=0.0025, fixed_step=False, stop_time=1.0,
                  error_status=True)
    specs = [FmuSpec(
        "CMMPlant",
        "CMM X axis with its horizontal arm (plant_models.CMMPlant); parameter "
        "arm_extension in [0, 1]", plant_variables(), **common)]
    for preset, ext in PRESETS.items():
        specs.append(FmuSpec(
            f"CMMPlant_{preset}",
            f"CMM X axis with its horizontal arm, preset '{preset}' (arm_extension = {ext!r})",
            plant_variables(float(ext)), **common))
    return specs


class PlantSlave(ThinSlave):
    """pythonfmu adapter of :class:`plant_models.CMMPlant`."""

    def _pm(self) -> Any:
        pm = getattr(self, "_plant_models", None)
        if pm is None:
            pm = self._plant_models = self.bundled("plant_models")
        return pm

    def _build_model(self, params: dict) -> Any:
        pm = self._pm()
        values = dict(params)
        values["filter_type"] = pm.parameters.FILTER_TYPES[values["filter_type"]]
        return pm.CMMPlant(pm.PlantParameters(**values))

    @staticmethod
    def _by_name(o: Any) -> dict:
        # PlantOutputs (Python floats) by FMI name (a literal: twice as fast as _asdict)
        return {"y": o.y, "velocity": o.velocity, "position": o.position}

    def _model_outputs(self, model: Any) -> dict:
        return self._by_name(model.outputs())

    def _model_step(self, model: Any, inputs: dict, time: float, h: float) -> dict:
        return self._by_name(model.step(inputs["u"], h,
                                        base_acceleration=inputs["base_acceleration"],
                                        probe_force=inputs["probe_force"]))

    def _apply_tunable(self, model: Any, name: str, value: Any) -> None:
        if name != "arm_extension":
            raise ValueError(f"parameter {name} cannot be changed during the simulation")
        model.set_arm_extension(value)
