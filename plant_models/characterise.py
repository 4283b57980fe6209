"""Open-loop characterisation of the CMM plant: ``python -m plant_models.characterise``.

Prints the parameter table, the mode frequencies at the presets, the
peak-to-peak of ``y`` for a 1 V step, the uncontrolled index J of Table 2
(``J = sum of y^2 over the 256 samples after an event``, measured y with bias
and noise, h = 2.5 ms) and the open-loop settling times, and the time per
``CMMPlant.step`` at a fixed step.

Definitions used here
---------------------
* Moves: from rest, ``u = +1 V`` (+X) or ``-1 V`` (-X) held for 1 s, then 0.
  Events: start at ``t = 0`` (sample 0), stop at ``t = 1 s`` (sample 400).
  J sums ``y[k]^2`` for the 256 samples ``k = k_event + 1 .. k_event + 256``
  (``y[k]`` measured at ``t_k``, before ``u[k]`` is applied).
* Settling time: on the noiseless response, the time after the event of the
  last sample with ``|y - bias| >= 5 %`` of the event's peak ``|y - bias|``
  (peak and settling searched over 3 s after the event with the command held;
  the start event uses a separate run with ``u`` held for 3 s).
"""
from __future__ import annotations

import dataclasses
import time as _time
from typing import Dict

import numpy as np

from .cmm_plant import CMMPlant, simulate
from .parameters import PARAMETER_SPECS, PRESETS, PlantParameters

H = 0.0025
N_J = 256


def event_index(y: np.ndarray, k_event: int, n: int = N_J) -> float:
    """Table 2 index ``J = sum_{k=k_e+1}^{k_e+n} y[k]^2`` [V^2]."""
    return float(np.sum(y[k_event + 1: k_event + 1 + n] ** 2))


def settling_time(y: np.ndarray, bias: float, k_event: int, h: float, fraction: float = 0.05) -> float:
    """Time [s] after the event until ``|y - bias|`` stays below ``fraction`` of its peak."""
    r = np.abs(y[k_event:] - bias)
    above = np.nonzero(r >= fraction * r.max())[0]
    return float(above[-1] * h) if above.size else 0.0


def characterise(extension: float) -> Dict[str, float]:
    """Figures of one extension; see the module docstring for the definitions."""
    out: Dict[str, float] = {}
    noisy = PlantParameters(arm_extension=extension)
    clean = dataclasses.replace(noisy, noise_std=0.0)
    step = simulate(clean, np.ones(800), H)
    out["pp_step"] = float(np.ptp(step["y"]))
    out["peak_step"] = float(np.max(np.abs(step["y"] - clean.sensor_bias)))
    for d, name in ((1, "+X"), (-1, "-X")):
        u = np.r_[np.full(400, float(d)), np.zeros(1200)]
        y = simulate(noisy, u, H)["y"]
        out[f"J start {name}"] = event_index(y, 0)
        out[f"J stop {name}"] = event_index(y, 400)
        y0 = simulate(clean, u, H)["y"]
        out[f"J0 start {name}"] = event_index(y0 - clean.sensor_bias, 0)
        out[f"J0 stop {name}"] = event_index(y0 - clean.sensor_bias, 400)
        out[f"Ts stop {name}"] = settling_time(y0[400:], clean.sensor_bias, 0, H)
        hold = simulate(clean, np.full(1200, float(d)), H)["y"]
        out[f"Ts start {name}"] = settling_time(hold, clean.sensor_bias, 0, H)
    return out


def step_time(n: int = 40000) -> float:
    """Mean wall time [s] of ``CMMPlant.step`` at a fixed 2.5 ms step (after warm-up)."""
    plant = CMMPlant(PlantParameters())
    for k in range(100):
        plant.step(1.0, H)
    t0 = _time.perf_counter()
    for k in range(n):
        plant.step(1.0 if (k // 400) % 2 == 0 else 0.0, H)
    return (_time.perf_counter() - t0) / n


def main() -> None:
    """Print the characterisation tables."""
    print("| parameter | default | unit | allowed | description |")
    print("| --- | --- | --- | --- | --- |")
    for spec in PARAMETER_SPECS:
        print(f"| {spec.name} | {spec.default} | {spec.unit} | {spec.range_text()} | "
              f"{spec.description} |")
    print()
    print("| preset | e | L [m] | arm modes [Hz] | drive [Hz] |")
    print("| --- | --- | --- | --- | --- |")
    for name, e in PRESETS.items():
        q = PlantParameters(arm_extension=e)
        modes = ", ".join(f"{f:.1f}" for f in q.arm_mode_frequencies())
        print(f"| {name} | {e} | {q.arm_length():.2f} | {modes} | {q.drive_mode_frequency} |")
    print()
    rows = {name: characterise(e) for name, e in PRESETS.items()}
    keys = list(next(iter(rows.values())).keys())
    print("| figure | " + " | ".join(rows) + " |")
    print("| --- |" + " --- |" * len(rows))
    for k in keys:
        print(f"| {k} | " + " | ".join(f"{rows[r][k]:.4g}" for r in rows) + " |")
    print()
    print(f"CMMPlant.step at fixed h = {H} s: {step_time() * 1e6:.1f} us per step")


if __name__ == "__main__":
    main()
