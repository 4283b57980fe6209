"""How long an excitation at rest needs to measure the input gain at the dominant mode.

Disturbance rejection needs the plant's input path right at its modes
(docs/defaults.md, "Caution over the estimate's spread").  This study asks
what an excitation at rest would cost.  Open loop, at rest, on an arm preset
of the default plant (noise seed 0), under the ``disturbance`` scenario's
floor vibration (:func:`scenarios.disturbance.floor_vibration`): a white
dither ``d`` on ``u`` whose own vibration power is ``FRAC`` of the floor's.
The reference is the H1 estimate ``S_yd / S_dd`` (``scipy.signal.csd`` and
``welch``, 1024-sample segments) of a 200-s dither-only run without noise or
floor.  For records of ``T`` s with the floor and the sensor noise, the same
estimate's relative error ``|G_hat - G| / |G|`` at the peak of ``|G|`` above
5 Hz (the mode the input drives most) is given as its median and 90th
percentile over 10 dither seeds.  The dither is independent of the floor, so
the estimate is consistent: its error is variance only, and it shrinks with
the dither's power and the record's length.

Usage::

    python benchmarks/dither_information.py [--arm mid] [--T 5 10 30 60] [--frac 0.1 0.5 1.0]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import scipy.signal as ss

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from plant_models import PRESETS, CMMPlant, PlantParameters  # noqa: E402
from scenarios.disturbance import floor_vibration  # noqa: E402

H = 0.0025
NPERSEG = 1024


def open_loop(u: np.ndarray, base_acceleration: np.ndarray, params: PlantParameters) -> np.ndarray:
    """Plant output (mean removed, V) for the command ``u`` (V) and the floor (m/s^2)."""
    plant = CMMPlant(params)
    y = np.empty(len(u))
    out = plant.outputs()
    for k in range(len(u)):
        y[k] = out.y
        out = plant.step(float(u[k]), H, base_acceleration=float(base_acceleration[k]))
    return y - y.mean()


def h1(d: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(f, S_yd / S_dd)``: the H1 frequency-response estimate from ``d`` to ``y``."""
    f, sdd = ss.welch(d, 1.0 / H, nperseg=NPERSEG)
    _, syd = ss.csd(d, y, 1.0 / H, nperseg=NPERSEG)
    return f, syd / sdd


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm", default="mid", choices=sorted(PRESETS))
    ap.add_argument("--T", type=float, nargs="+", default=[5.0, 10.0, 30.0, 60.0])
    ap.add_argument("--frac", type=float, nargs="+", default=[0.1, 0.5, 1.0])
    a = ap.parse_args(argv)
    pp = PlantParameters(arm_extension=PRESETS[a.arm], seed=0)
    quiet = dataclasses.replace(pp, noise_std=0.0)
    n0 = int(200 / H)
    d0 = np.random.default_rng(99).standard_normal(n0) * 0.01
    f, g = h1(d0, open_loop(d0, np.zeros(n0), quiet))
    k = int(np.argmax(np.abs(g) * (f > 5.0)))
    print(f"{a.arm} arm: the peak of |G| at {f[k]:.2f} Hz, |G| = {abs(g[k]):.3f} V/V\n")
    print("| record T (s) | dither power / floor power | relative error at the peak: median | p90 |")
    print("| --- | --- | --- | --- |")
    for T in a.T:
        n = int(T / H)
        floor = floor_vibration(n, H, 1)
        p_floor = float(np.var(open_loop(np.zeros(n), floor, pp)))
        unit = np.random.default_rng(5).standard_normal(n) * 0.01
        gain = float(np.var(open_loop(unit, np.zeros(n), quiet))) / 0.01 ** 2
        for frac in a.frac:
            sd = np.sqrt(frac * p_floor / gain)
            errs = []
            for s in range(10):
                d = np.random.default_rng(100 + s).standard_normal(n) * sd
                _, gh = h1(d, open_loop(d, floor, pp))
                errs.append(abs(gh[k] - g[k]) / abs(g[k]))
            print(f"| {T:g} | {frac:g} | {np.median(errs):.2f} | {np.percentile(errs, 90):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
