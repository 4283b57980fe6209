"""Thin FMU adapter of :class:`plant_models.CMMPlant` (the CMM X axis with its arm).

One variable table (:func:`plant_variables`), declared from the plant's own
parameter table :data:`plant_models.parameters.PARAMETER_SPECS` (every
physical parameter, per-mode fields as ``field[1]`` .. ``field[K]``), and one
adapter class (:class:`PlantSlave`); :func:`fmu_specs` lists the plant FMUs
that :func:`fmu_src.build.build_all` builds: ``CMMPlant`` (parameter
``arm_extension``, tunable) and the presets ``CMMPlant_retracted``,
``CMMPlant_mid``, ``CMMPlant_extended`` (same model, ``arm_extension`` start
preset).
"""
from __future__ import annotations

from typing import Any

from fmu_src.fmi_base import FmuSpec, ThinSlave, VarSpec

#: Project packages bundled in the plant FMUs.
PACKAGES = ("plant_models",)

#: Inputs and outputs: name -> (causality, unit, description); inputs start at 0.
_SIGNALS = {
    "u": ("input", "V", "Servo command, held over the step"),
    "base_acceleration": ("input", "m/s2",
                          "Floor vibration: X acceleration of the machine base, held over the "
                          "step (it excites the structure like the carriage acceleration)"),
    "probe_force": ("input", "N",
                    "Force along X at the probe tip (e.g. a probe touch), held over the step"),
    "y": ("output", "V",
          "Measured vibration: accelerometer after the anti-aliasing filter, with noise and bias"),
    "velocity": ("output", "m/s", "X-axis carriage velocity (relative to the base)"),
    "position": ("output", "m", "X-axis carriage position (relative to the base)"),
}


def _parameter_rows(arm_extension: float | None) -> list:
    from plant_models.parameters import PARAMETER_SPECS, PlantParameters

    start = PlantParameters() if arm_extension is None \
        else PlantParameters(arm_extension=arm_extension)
    values = start.to_fmi()
    rows = []
    for spec in PARAMETER_SPECS:
        typ = spec.fmi_type
        if spec.type is str:
            lo, hi = 0, len(spec.choices) - 1
        elif typ == "Integer":
            lo = None if spec.min is None else int(spec.min)
            hi = None if spec.max is None else int(spec.max)
        else:
            lo = None if spec.min is None else float(spec.min)
            hi = None if spec.max is None else float(spec.max)
        text = spec.description
        if spec.type is not str:
            text += f"; allowed {spec.range_text()}"
        names = spec.fmi_names(start.n_modes)
        for i, name in enumerate(names, 1):
            label = f"{text} (arm mode {i})" if spec.per_mode else text
            value = values[name]
            value = float(value) if typ == "Real" else int(value)
            rows.append(VarSpec(name, typ, "parameter", spec.variability, label, start=value,
                                unit=spec.unit, min=lo, max=hi))
    return rows


def plant_variables(arm_extension: float | None = None) -> tuple:
    """Variable table of a plant FMU.

    Parameters
    ----------
    arm_extension : float, optional
        Start value of ``arm_extension`` (default: PlantParameters' default).

    Returns
    -------
    tuple of VarSpec
        Inputs, outputs, then every parameter of
        :data:`plant_models.parameters.PARAMETER_SPECS` in its order.
    """
    rows = [VarSpec(name, "Real", causality, "continuous", text,
                    start=0.0 if causality == "input" else None, unit=unit)
            for name, (causality, unit, text) in _SIGNALS.items()]
    return tuple(rows + _parameter_rows(arm_extension))


def fmu_specs(n_max: int = 8) -> list[FmuSpec]:
    """The plant FMUs: ``CMMPlant`` and its three arm-extension presets.

    Parameters
    ----------
    n_max : int
        Unused (controller capacity); accepted for a uniform builder hook.
    """
    from plant_models import PRESETS
    from plant_models.parameters import SPEC_BY_NAME

    extension = SPEC_BY_NAME["arm_extension"]

    common = dict(adapter_module="plant_slave", adapter_class="PlantSlave",
                  packages=PACKAGES, sample_period=0.0025, fixed_step=False, stop_time=1.0,
                  error_status=True)
    specs = [FmuSpec(
        "CMMPlant",
        "CMM X axis with its horizontal arm (plant_models.CMMPlant); parameter "
        f"arm_extension in {extension.range_text()}", plant_variables(), **common)]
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
        return pm.CMMPlant(pm.PlantParameters.from_fmi(params))

    @staticmethod
    def _by_name(o: Any) -> dict:
        # PlantOutputs (Python floats) by FMI name (a literal: twice as fast as _asdict)
        return {"y": o.y, "velocity": o.velocity, "position": o.position}

    def _model_outputs(self, model: Any) -> dict:
        return self._by_name(model.outputs())

    def _model_step(self, model: Any, inputs: dict, time: float, h: float) -> dict:
        ab = inputs["base_acceleration"]
        fp = inputs["probe_force"]
        if ab or fp:  # (floats, checked at set time; NaN is refused there)
            return self._by_name(model.step(inputs["u"], h, base_acceleration=ab,
                                            probe_force=fp))
        return self._by_name(model.step(inputs["u"], h))

    def _apply_tunable(self, model: Any, name: str, value: Any) -> None:
        if name != "arm_extension":
            raise ValueError(f"parameter {name} cannot be changed during the simulation")
        model.set_arm_extension(value)
