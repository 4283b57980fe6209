"""Scenario ``disturbance``: structural disturbances at rest and in constant-velocity travel.

What no feed-forward can do: damp what a disturbance excites.  The plant
gets two structural disturbance inputs (see :class:`plant_models.CMMPlant`):

floor vibration (``base_acceleration``)
    Gaussian noise, band-limited by a 4th-order Butterworth band-pass
    5-80 Hz (``scipy.signal``), flat in acceleration inside the band, rms
    ``FLOOR_RMS`` = 0.03 m/s^2 (3 mg) over the whole run.  Judgement: the
    broadband floor of a production hall near machine tools and traffic, a
    few mg; the band covers the machine's structural modes (8-70 Hz in the
    plant family) and stays below the 400 Hz sampling's Nyquist frequency.
probe touches (``probe_force``)
    Rectangular force pulses of ``TOUCH_FORCE`` = 5 N over one sample
    (2.5 ms, an impulse of 12.5 mN s: a probe touching a part or a stylus
    change bumping the arm), one in the middle of every rest and of every
    travel at constant speed.

Motion: ``LEAD`` s at rest, a +X move of ``MOVE`` s, ``REST`` s at rest, a
-X move, ``REST`` s at rest (1 V, the Table 2 speed).  Measured: the
vibration power ``P = mean((y - mean y)^2)`` in 1-s windows from 1 s after
each event to the next one (at constant speed or at rest; the move's own
transient has died out by then), for the controller with its feedback
(``fb``) and for the same controller with ``enable_control = false``
(``ff``: its feed-forward alone, which holds the command constant here), on
the same plant, noise and disturbance sequence.  The reduction is
``1 - P_fb / P_ff`` per window.

Python harness (``scenarios.closed_loop``; the FMU closed loop is
bit-identical to it).  Written under ``results/disturbance/``:
``windows.csv`` and ``summary.md``.
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from plant_models import PRESETS, PlantParameters
from scenarios.closed_loop import run_closed_loop
from scenarios.motion import MotionProgram

__all__ = ["FLOOR_RMS", "FLOOR_BAND", "TOUCH_FORCE", "program", "floor_vibration",
           "probe_touches", "window_powers", "run_plant", "run"]

#: rms of the floor's base acceleration (m/s^2).
FLOOR_RMS: float = 0.03
#: Band of the floor vibration (Hz).
FLOOR_BAND: tuple[float, float] = (5.0, 80.0)
#: Force of a probe touch (N), held over one sample.
TOUCH_FORCE: float = 5.0
LEAD, MOVE, REST = 0.25, 4.0, 4.0
#: Windows start this long after an event (s), and last WINDOW s.
SETTLE, WINDOW = 1.0, 1.0


def program(h: float = 0.0025, short: bool = False) -> MotionProgram:
    """The motion program (rest, +X, rest, -X, rest); ``short``: 2 s moves and rests."""
    move, rest = (2.0, 2.0) if short else (MOVE, REST)
    return MotionProgram.standard(speed=1.0, move=move, rest=rest, lead=LEAD, sample_period=h)


def floor_vibration(n: int, h: float, seed: int, rms: float = FLOOR_RMS,
                    band: tuple[float, float] = FLOOR_BAND) -> np.ndarray:
    """Band-limited floor acceleration (m/s^2), shape (n,), scaled to ``rms`` exactly.

    Seeded by ``numpy.random.default_rng([seed, 7])`` (independent of the
    plant's measurement noise).
    """
    rng = np.random.default_rng([int(seed), 7])
    sos = scipy.signal.butter(4, band, btype="bandpass", fs=1.0 / h, output="sos")
    x = scipy.signal.sosfilt(sos, rng.standard_normal(n + 400))[400:]
    return x * (rms / np.sqrt(np.mean(x * x)))


def probe_touches(prog: MotionProgram, force: float = TOUCH_FORCE) -> np.ndarray:
    """Probe force (N), shape (n,): one one-sample pulse in the middle of every segment."""
    n = len(prog.u_ref)
    k = sorted(prog.events.values())
    bounds = [0, *k, n]
    f = np.zeros(n)
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a > 4:
            f[(a + b) // 2] = force
    return f


def windows(prog: MotionProgram) -> list[tuple[str, int, int]]:
    """``(label, k0, k1)`` of the 1-s measurement windows (at speed or at rest)."""
    h = prog.sample_period
    n = len(prog.u_ref)
    ev = sorted(prog.events.items(), key=lambda kv: kv[1])
    out = []
    for i, (name, k) in enumerate(ev):
        end = ev[i + 1][1] if i + 1 < len(ev) else n
        phase = "travel " + name[-3:-1] if name.startswith("start") else "rest after " + name
        k0 = k + int(round(SETTLE / h))
        w = int(round(WINDOW / h))
        j = 0
        while k0 + w <= end:
            out.append((f"{phase} #{j}", k0, k0 + w))
            k0 += w
            j += 1
    return out


def window_powers(y: np.ndarray, wins: list[tuple[str, int, int]]) -> np.ndarray:
    """Vibration power ``mean((y - mean y)^2)`` (V^2) of each window, shape (len(wins),)."""
    return np.array([float(np.var(y[a:b])) for _, a, b in wins])


def run_plant(pp: PlantParameters, params: Any, seed: int = 0, short: bool = False,
              extension: np.ndarray | None = None) -> dict[str, Any]:
    """Feedback and feed-forward runs on one plant under the disturbances.

    Returns
    -------
    dict
        ``windows`` (labels), ``P_ff``, ``P_fb`` (V^2, per window),
        ``reduction`` (``1 - P_fb / P_ff``), ``sat_fraction`` of ``fb``.
    """
    import dataclasses

    from controller import SupervisoryAdaptiveController

    pp = dataclasses.replace(pp, seed=int(seed))
    prog = program(short=short)
    n = len(prog.u_ref)
    dist = {"base_acceleration": floor_vibration(n, prog.sample_period, seed),
            "probe_force": probe_touches(prog)}
    wins = windows(prog)
    ff = run_closed_loop(pp, SupervisoryAdaptiveController(params.replace(enable_control=False)),
                         prog, record=("u_c",), extension=extension, disturbance=dist)
    fb = run_closed_loop(pp, SupervisoryAdaptiveController(params), prog, record=("u_c",),
                         extension=extension, disturbance=dist)
    p_ff = window_powers(ff["y"], wins)
    p_fb = window_powers(fb["y"], wins)
    at_lim = np.abs(fb["u_c"]) >= params.correction_limit * (1 - 1e-12)
    return {"windows": [w[0] for w in wins], "P_ff": p_ff.tolist(), "P_fb": p_fb.tolist(),
            "reduction": (1.0 - p_fb / p_ff).tolist(), "sat_fraction": float(at_lim.mean())}


def run(out: Path = Path("results/disturbance"), seed: int = 0, short: bool = False) -> str:
    """The scenario at the three arm presets (controller defaults); returns the summary text."""
    from controller import ControllerParameters

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = ControllerParameters()
    rows = []
    lines = ["# disturbance", "",
             f"Floor vibration {FLOOR_RMS} m/s^2 rms, {FLOOR_BAND[0]:g}-{FLOOR_BAND[1]:g} Hz; "
             f"probe touches {TOUCH_FORCE} N x 2.5 ms; plant seed {seed}; controller defaults.",
             "", "| preset | windows | median reduction | worst window P_fb/P_ff | at limit |",
             "| --- | --- | --- | --- | --- |"]
    for name, e in PRESETS.items():
        r = run_plant(PlantParameters(arm_extension=e), params, seed, short)
        red = np.array(r["reduction"])
        for w, a, b, c in zip(r["windows"], r["P_ff"], r["P_fb"], r["reduction"]):
            rows.append([name, w, a, b, c])
        lines.append(f"| {name} | {len(red)} | {100 * np.median(red):.1f}% | "
                     f"{np.max(1 - red):.2f} | {100 * r['sat_fraction']:.2f}% |")
    with open(out / "windows.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["preset", "window", "P_ff", "P_fb", "reduction"])
        wr.writerows(rows)
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


if __name__ == "__main__":
    print(run())
