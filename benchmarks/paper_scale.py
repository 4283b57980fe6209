"""The plant's uncontrolled J against the paper's scale, and what R = 0.05 means there.

The paper's Table 2 has J without control of 25.6-37.9 per event (eq. 16,
256 samples); the plant gives 0.27-4.5 (retracted to extended).  J of a
linear plant is quadratic in the size of the speed change: this script

1. checks that scaling (noise and bias off: J at 3x ``servo_gain`` over J),
2. prints the uncontrolled J per event at the three arm presets for the
   default plant and for a few physical parameters changed one at a time
   (travel speed = ``servo_gain`` per volt of the 1 V step, velocity-loop
   bandwidth, amplifier gain, arm damping),
3. runs the ``paper`` preset (Python closed loop, the same as the FMUs) at
   the default speed and at 3x (the paper's J scale) and prints the weight
   ratio ``R / sum_{i=1..4} g_i^2`` of eq. (10) for the model in use while
   in control (median, p10, p90) and the J improvement per event.

Run: ``python benchmarks/paper_scale.py`` (about 40 s).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from controller import SupervisoryAdaptiveController
from controller.parameters import PRESETS
from plant_models import CMMPlant, PlantParameters
from plant_models import PRESETS as ARM
from scenarios.closed_loop import repeat_program, run_events, run_open_loop
from scenarios.metrics import EVENT_NAMES
from scenarios.motion import MotionProgram

H = 0.0025


def event_j(pp: PlantParameters, prog: MotionProgram) -> np.ndarray:
    """Uncontrolled J (V^2) per event of one cycle of ``prog``."""
    r = run_open_loop(pp, prog)
    return np.array([np.sum(r["y"][prog.events[e]:prog.events[e] + 256] ** 2)
                     for e in EVENT_NAMES])


def weight_ratio(pp: PlantParameters, prog: MotionProgram) -> np.ndarray:
    """``R / sum g_i^2`` of the paper preset's law at every sample in control."""
    params = PRESETS["paper"]
    sac = SupervisoryAdaptiveController(params)
    plant = CMMPlant(pp)
    out = plant.outputs()
    u_prev = 0.0
    ratios = []
    for k in range(len(prog.u_ref)):
        o = sac.step(out.y, float(prog.u_ref[k]), int(prog.direction[k]))
        law = sac.model.law
        if o["mode"] == 1 and law is not None:
            ratios.append(params.control_weight / float(np.sum(law.g ** 2)))
        out = plant.step(u_prev, H)     # one sample of computation delay
        u_prev = o["u"]
    return np.array(ratios)


def main() -> None:
    one = MotionProgram.standard()
    base = PlantParameters(seed=0)
    print(f"default plant: servo_gain {base.servo_gain} m/s/V (1 V step), servo_frequency "
          f"{base.servo_frequency} Hz, accelerometer {base.accelerometer_sensitivity} V/g, "
          f"noise {base.noise_std} V, bias {base.sensor_bias} V")
    quiet = dataclasses.replace(base, noise_std=0.0, sensor_bias=0.0)
    ratio = event_j(dataclasses.replace(quiet, servo_gain=3 * quiet.servo_gain), one) / event_j(
        quiet, one)
    print("1. J(3 x servo_gain) / J, noise and bias off:", np.round(ratio, 4))
    print("2. uncontrolled J per event", list(EVENT_NAMES), "(paper: 37.9 31.1 25.6 33.6)")
    for arm in ARM:
        print(f"   {arm:9s} default          ",
              np.round(event_j(dataclasses.replace(base, arm_extension=ARM[arm]), one), 3))
    changes = (("servo_gain", 0.10), ("servo_gain", 0.15), ("servo_frequency", 20.0),
               ("accelerometer_sensitivity", 3.0),
               ("arm_mode_damping", (0.01, 0.0075, 0.0075, 0.0075)))
    for name, value in changes:
        pp = dataclasses.replace(base, arm_extension=1.0, **{name: value})
        print(f"   extended  {name} = {value}:", np.round(event_j(pp, one), 2))
    print("3. paper preset (2 cycles, the last measured)")
    prog, _ = repeat_program(one, 2)
    for gain in (base.servo_gain, 3 * base.servo_gain):
        for arm in ARM:
            pp = dataclasses.replace(base, arm_extension=ARM[arm], servo_gain=gain)
            r = weight_ratio(pp, prog)
            ev = run_events(pp, PRESETS["paper"], seed=0, cycles=2)
            j = [100 * ev["metrics"][e]["J_improvement"] for e in EVENT_NAMES]
            jw = [ev["metrics"][e]["J_without"] for e in EVENT_NAMES]
            print(f"   servo_gain {gain:.2f} {arm:9s} J without {np.round(jw, 2)}; "
                  f"R/sum g^2 median {np.median(r):.3g} p10 {np.percentile(r, 10):.3g} "
                  f"p90 {np.percentile(r, 90):.3g}; J improvement {np.round(j, 1)} "
                  f"mean {np.mean(j):.1f}%")


if __name__ == "__main__":
    main()
