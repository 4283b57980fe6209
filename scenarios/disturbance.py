"""Scenario ``disturbance``: structural disturbances at rest and in constant-velocity travel.

What no feed-forward can do: damp what a disturbance excites.  The plant
gets two structural disturbance inputs (the plant FMU's ``base_acceleration``
and ``probe_force``, :class:`plant_models.CMMPlant`):

floor vibration (``base_acceleration``)
    Gaussian noise, band-limited by a 4th-order Butterworth band-pass
    5-80 Hz (``scipy.signal``), flat in acceleration inside the band, rms
    ``FLOOR_RMS`` = 0.03 m/s^2 (3 mg) over the whole run: a one-sided
    density of 0.03^2 / 75 Hz = 1.2e-5 (m/s^2)^2/Hz (3.5 mm/s^2/sqrt(Hz)).
    Judgement: the broadband floor of a production hall near machine tools
    and traffic, a few mg; in the one-third octave band at 10 Hz it is
    5.3 mm/s^2, a floor velocity of 84 um/s, above the VC-A criterion of
    precision-metrology rooms (50 um/s) and below the ISO 2631 workshop
    curve (800 um/s): the floor of a CMM on a shop floor without an
    isolated foundation.  The band covers the machine's structural modes
    (8-70 Hz in the plant family) and stays below the 400 Hz sampling's
    Nyquist frequency.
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
``1 - P_fb / P_ff`` per window; the safety bound of every window is
``P_fb <= 1.1 P_ff``.  Beside them, the headroom: the plant oracle
(:class:`scenarios.lqg.PlantOracle`, an LQG designed on the plant's own
linear model, same exchange and feed-forward) in the same master.

Two ways to run it:

- :func:`run` (``sac-fmu run disturbance``): through the built FMUs (the
  controller FMU and the plant FMU with its disturbance inputs, co-simulated
  by :func:`fmu_src.master.closed_loop`) at the three arm presets and on
  held-out family plants; ``windows.csv``, ``summary.md`` and plots.
- :func:`run_plant`: the Python harness (:mod:`scenarios.closed_loop`), the
  same numbers without FMUs (the test checks both agree), used by
  ``benchmarks/disturbance_family.py``.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from plant_models import PRESETS, PlantParameters
from scenarios.closed_loop import run_closed_loop
from scenarios.motion import MotionProgram

__all__ = ["FLOOR_RMS", "FLOOR_BAND", "TOUCH_FORCE", "ORACLE", "FAMILY_PLANTS", "program",
           "floor_vibration", "probe_touches", "windows", "window_powers", "disturbances",
           "run_plant", "run_fmu_plant", "run"]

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


def disturbances(prog: MotionProgram, seed: int) -> dict[str, np.ndarray]:
    """The scenario's disturbance inputs over ``prog``: ``base_acceleration`` (m/s^2) and
    ``probe_force`` (N), shape (n,) each (floor vibration of noise ``seed``)."""
    n = len(prog.u_ref)
    return {"base_acceleration": floor_vibration(n, prog.sample_period, seed),
            "probe_force": probe_touches(prog)}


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
    dist = disturbances(prog, seed)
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



#: The oracle's design in this scenario (the weight chosen on the tuning plants,
#: ``benchmarks/oracle_family.py``).
ORACLE = {"control_weight": 0.03, "velocity_weight": 1.0}
#: Held-out family plants (family seed 0) of the full and of the short run.
FAMILY_PLANTS: tuple[int, ...] = (1000, 1001, 1002, 1003)
FAMILY_PLANTS_SHORT: tuple[int, ...] = (1000,)


def run_fmu_plant(dist: Path, plant: str | dict, seed: int = 0, short: bool = False,
                  controller: dict | None = None, oracle: bool = True) -> dict[str, Any]:
    """Feedback, feed-forward (and oracle) runs on one plant FMU under the disturbances.

    The plant FMU's inputs ``base_acceleration`` and ``probe_force`` are set
    before each of its steps (held over it, as the Python harness holds them).

    Parameters
    ----------
    dist : Path
        Folder of the built FMUs.
    plant : str or dict
        An arm preset (``retracted``, ``mid``, ``extended``: its plant FMU) or
        plant FMU parameter values of the tunable ``CMMPlant.fmu`` (e.g.
        :func:`plant_models.family.sample_family_plant`).
    seed : int
        Plant noise seed and floor-vibration seed.
    short : bool
        The short program (2-s moves and rests).
    controller : dict, optional
        Controller FMU start values (default: the defaults).
    oracle : bool
        Also run the plant oracle (Python, in the same master, on the plant FMU).

    Returns
    -------
    dict
        ``windows`` (labels), ``P_ff``, ``P_fb`` and (with ``oracle``)
        ``P_or`` (V^2 per window, ndarray), ``reduction`` (``1 - P_fb /
        P_ff``), ``sat_fraction`` (correction at its limit, share of
        samples), ``runs`` (the closed-loop records ``ff``, ``fb``, ``or``).
    """
    from controller import ControllerParameters
    from fmu_src import master
    from plant_models.family import family_plant_parameters
    from scenarios.lqg import OracleDesign, PlantOracle

    prog = program(short=short)
    h = prog.sample_period
    d = disturbances(prog, seed)
    ab, pf = d["base_acceleration"].tolist(), d["probe_force"].tolist()
    wins = windows(prog)
    cp = ControllerParameters.preset("default", **(controller or {}))
    values = cp.as_dict()
    if isinstance(plant, str):
        preset, params = plant, {}
        pp = PlantParameters(arm_extension=PRESETS[plant], seed=int(seed))
    else:
        preset, params = "tunable", dict(plant)
        pp = family_plant_parameters(params, seed=int(seed))
    # the input port of the plant instance of the current run: made at its first
    # sample (k = 0) and never reused across runs (a port keyed by id() could meet
    # a later instance at the freed one's address, and write into a freed FMU)
    ports: dict = {}

    def on_step(k: int, plant_fmu: Any, _ctrl: Any) -> None:
        if k == 0 or ports.get("fmu") is not plant_fmu:
            ports["fmu"] = plant_fmu
            ports["port"] = plant_fmu.port(["base_acceleration", "probe_force"])
        ports["port"].set((ab[k], pf[k]))

    runs = {}
    for name, ctrl in (("ff", dict(values, enable_control=False)), ("fb", values)):
        runs[name] = master.run_controlled(dist, preset, prog.u_ref, prog.direction, h, ctrl,
                                           seed=seed, record=("u_c",), on_step=on_step,
                                           plant_parameters=params)
    if oracle:
        runs["or"] = master.run_controlled(
            dist, preset, prog.u_ref, prog.direction, h,
            PlantOracle(pp, OracleDesign(**ORACLE), controller_params=cp), seed=seed,
            record=("u_c",), on_step=on_step, plant_parameters=params)
    out: dict[str, Any] = {"windows": [w[0] for w in wins], "runs": runs}
    for name, r in runs.items():
        out[f"P_{name}"] = window_powers(r["y"], wins)
    out["reduction"] = 1.0 - out["P_fb"] / out["P_ff"]
    lim = cp.correction_limit
    out["sat_fraction"] = float(np.mean(np.abs(runs["fb"]["u_c"]) >= lim * (1 - 1e-12)))
    return out


def _pct(v: float) -> str:
    return f"{100 * v:.1f}%"


def run(dist: Path = Path("dist"), out: Path = Path("results/disturbance"), short: bool = False,
        seed: int = 0, show_progress: bool = True) -> str:
    """The scenario through the FMUs: the three presets and held-out family plants.

    Parameters
    ----------
    dist : Path
        Folder of the built FMUs.
    out : Path
        Output folder: ``windows.csv`` (one row per plant and window),
        ``summary.md``, ``disturbance.png`` (signal and spectra at the mid
        preset), ``windows.png`` (every window's ``P_fb / P_ff``).
    short : bool
        2-s moves and rests, the mid preset and one family plant (a smoke run).
    seed : int
        Plant noise and floor-vibration seed of the presets (a family plant
        ``i`` uses seed ``i``, as ``benchmarks/disturbance_family.py``).
    show_progress : bool
        One line per plant on stderr.

    Returns
    -------
    str
        The Markdown summary.
    """
    import sys

    import scipy.signal

    from plant_models.family import sample_family_plant
    from scenarios import cosim

    plt, out, t_start = cosim.start_run(out)
    presets = ("mid",) if short else tuple(PRESETS)
    plants: list[tuple[str, str | dict, int]] = [(p, p, seed) for p in presets]
    for i in (FAMILY_PLANTS_SHORT if short else FAMILY_PLANTS):
        plants.append((f"family {i}", sample_family_plant(i), i))
    cols: dict[str, list] = {k: [] for k in ("plant", "window", "P_ff", "P_fb", "P_oracle",
                                             "reduction", "reduction_oracle", "bound_ok")}
    table = []
    results = {}
    for name, plant, s in plants:
        if show_progress:
            print(f"disturbance: {name}", file=sys.stderr, flush=True)
        r = run_fmu_plant(dist, plant, s, short)
        results[name] = r
        red_or = 1.0 - r["P_or"] / r["P_ff"]
        ok = r["P_fb"] <= 1.1 * r["P_ff"]
        for w, a, b, c, x, y, z in zip(r["windows"], r["P_ff"], r["P_fb"], r["P_or"],
                                       r["reduction"], red_or, ok):
            for key, v in zip(cols, (name, w, a, b, c, x, y, z)):
                cols[key].append(v)
        red = r["reduction"]
        rest = np.array([w.startswith("rest") for w in r["windows"]])
        table.append((name, len(red), _pct(np.median(red[rest])), _pct(np.median(red[~rest])),
                      _pct(np.percentile(red, 10)), _pct(np.min(red)),
                      f"{np.max(r['P_fb'] / r['P_ff']):.2f}", f"{int(np.sum(~ok))}",
                      f"{100 * r['sat_fraction']:.2f}%", _pct(np.median(red_or))))
    cosim.write_csv(out / "windows.csv", cols)
    red_all = np.array(cols["reduction"])
    red_or_all = np.array(cols["reduction_oracle"])
    lines = ["# disturbance", "",
             f"Floor vibration {FLOOR_RMS} m/s^2 rms, {FLOOR_BAND[0]:g}-{FLOOR_BAND[1]:g} Hz "
             f"(4th-order Butterworth band, flat in acceleration); probe touches "
             f"{TOUCH_FORCE:g} N x 2.5 ms mid-segment; {program(short=short).text}; "
             f"1-s windows from 1 s after each event. Through the FMUs (fmpy master, the "
             f"interface's exchange); controller defaults; `ff` = the same controller FMU "
             f"with `enable_control = false`; oracle = LQG on the plant's own linear model "
             f"(`scenarios.lqg.PlantOracle`, weight {ORACLE['control_weight']:g}). Presets: "
             f"plant seed {seed}; family plant i (family seed 0, held out): seed i, "
             f"extension held.", "",
             *cosim.md_table(("plant", "windows", "median reduction at rest",
                              "median reduction at speed", "p10", "worst", "max P_fb/P_ff",
                              "windows with P_fb > 1.1 P_ff", "correction at limit",
                              "oracle: median reduction"), table), "",
             f"All {red_all.size} windows: reduction p0 / p10 / median "
             f"{_pct(np.min(red_all))} / {_pct(np.percentile(red_all, 10))} / "
             f"{_pct(np.median(red_all))}; oracle {_pct(np.min(red_or_all))} / "
             f"{_pct(np.percentile(red_or_all, 10))} / {_pct(np.median(red_or_all))}; "
             f"safety bound P_fb <= 1.1 P_ff fails on {int(np.sum(~np.array(cols['bound_ok'])))}"
             f" of {red_all.size} windows.", "",
             f"Run time {time.perf_counter() - t_start:.0f} s."]
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)

    # signal and spectra at the mid preset
    r = results["mid"]
    h = program(short=short).sample_period
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4))
    t = np.arange(len(r["runs"]["ff"]["y"])) * h
    for key, lab in (("ff", "feed-forward alone"), ("fb", "feedback (defaults)"),
                     ("or", "oracle LQG")):
        y = r["runs"][key]["y"]
        a1.plot(t, y, lw=0.5, label=lab)
        f, pxx = scipy.signal.welch(y - np.mean(y), fs=1 / h, nperseg=512)
        a2.semilogy(f, pxx, label=lab)
    a1.set(xlabel="t (s)", ylabel="y (V)", title="mid preset under floor vibration and touches")
    a2.set(xlabel="f (Hz)", ylabel="PSD of y (V^2/Hz)", xlim=(0, 120), title="whole run")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "disturbance.png", dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    names = list(results)
    for j, name in enumerate(names):
        rr = results[name]
        ax.scatter(np.full(len(rr["P_ff"]), j) - 0.1, rr["P_fb"] / rr["P_ff"], s=10, c="C0",
                   label="feedback" if j == 0 else None)
        ax.scatter(np.full(len(rr["P_ff"]), j) + 0.1, rr["P_or"] / rr["P_ff"], s=10, c="C2",
                   label="oracle" if j == 0 else None)
    ax.axhline(1.1, color="r", lw=0.8, label="safety bound 1.1")
    ax.axhline(0.5, color="k", lw=0.5, ls="--", label="target 0.5")
    ax.set_xticks(range(len(names)), names, rotation=20)
    ax.set(ylabel="P / P_ff per 1-s window", yscale="log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "windows.png", dpi=100)
    plt.close(fig)
    return text
