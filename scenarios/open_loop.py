"""Scenario ``open-loop``: the plant FMUs without control (paper Figs. 3 and 4).

For each arm preset (retracted, mid, extended) the plant FMU is driven by the
motion program alone (``u = u_ref``): a +X move (command step up, hold, step
back to zero), a dwell, then the same move in -X. Written under
``results/open-loop/``:

- ``timeseries_<preset>.csv``: t, u, y, velocity, position;
- ``spectra.csv`` and ``spectra.png``: Welch spectra of the vibration during
  +X and -X travel at each preset (Fig. 3: extended vs retracted; Fig. 4: +X
  vs -X at full extension);
- ``step_responses.png``: y and velocity after start and stop of each move;
- ``summary.md``: the uncontrolled index J (sum of y^2 over the 256 samples
  after each event), peak-to-peak and settling time per event and preset,
  and the spectral peaks found.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import signal

from fmu_src.master import FmuInstance, open_loop as run_open_loop
from scenarios.metrics import EVENT_NAMES, event_metrics
from scenarios.motion import MotionProgram

PRESET_FMUS = {
    "retracted": "CMMPlant_retracted.fmu",
    "mid": "CMMPlant_mid.fmu",
    "extended": "CMMPlant_extended.fmu",
}

#: Frequencies (Hz) of the paper's Figs. 3 and 4 that the summary reports.
PAPER_PEAKS_HZ = (21.2, 26.5, 30.8, 34.2)


def _travel_spectrum(y: np.ndarray, start: int, stop: int, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD of the vibration from a move's start to the next event."""
    seg = y[start:stop] - np.mean(y[start:stop])
    f, pxx = signal.welch(seg, fs=fs, nperseg=min(512, len(seg)), detrend="constant")
    return f, pxx


def _peaks(f: np.ndarray, pxx: np.ndarray, prominence_db: float = 3.0) -> list[float]:
    """Local maxima of a PSD standing ``prominence_db`` above their surroundings (Hz)."""
    idx, _ = signal.find_peaks(10 * np.log10(pxx), prominence=prominence_db)
    return [float(f[i]) for i in idx]


def run(dist: Path = Path("dist"), out: Path = Path("results/open-loop"), short: bool = False,
        seed: int = 0) -> str:
    """Run the open-loop scenario and write its results.

    Parameters
    ----------
    dist : Path
        Folder with the built plant FMUs.
    out : Path
        Output folder.
    short : bool
        Shorter moves (for tests).
    seed : int
        Plant noise seed.

    Returns
    -------
    str
        The Markdown summary.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    program = MotionProgram.standard(short=short)
    h = program.sample_period
    fs = 1.0 / h
    runs = {}
    for preset, fname in PRESET_FMUS.items():
        with FmuInstance(dist / fname, f"plant_{preset}", {"seed": seed}) as plant:
            runs[preset] = run_open_loop(plant, program.u_ref, h)
        r = runs[preset]
        np.savetxt(out / f"timeseries_{preset}.csv",
                   np.column_stack([r["t"], r["u"], r["y"], r["velocity"], r["position"]]),
                   delimiter=",", header="t_s,u_V,y_V,velocity_m_per_s,position_m", comments="")

    ev = program.events
    spectra = {}
    for preset, r in runs.items():
        spectra[(preset, "+X")] = _travel_spectrum(r["y"], ev["start(+X)"], ev["start(-X)"], fs)
        spectra[(preset, "-X")] = _travel_spectrum(r["y"], ev["start(-X)"], len(r["y"]), fs)
    f0 = spectra[("extended", "+X")][0]
    cols = [f0] + [spectra[k][1] for k in spectra]
    header = "f_Hz," + ",".join(f"psd_{p}_{d.replace('+', 'plus').replace('-', 'minus')}_V2_per_Hz"
                                for p, d in spectra)
    np.savetxt(out / "spectra.csv", np.column_stack(cols), delimiter=",", header=header, comments="")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for preset in ("retracted", "extended"):
        f, p = spectra[(preset, "+X")]
        axes[0].semilogy(f, p, label=f"{preset}, +X")
    axes[0].set_title("Fig. 3: arm extension (+X travel)")
    for d in ("+X", "-X"):
        f, p = spectra[("extended", d)]
        axes[1].semilogy(f, p, label=f"extended, {d}")
    axes[1].set_title("Fig. 4: direction of travel (extended)")
    for ax in axes:
        for fp in PAPER_PEAKS_HZ:
            ax.axvline(fp, color="0.8", lw=0.8, zorder=0)
        ax.set_xlim(0, 60)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("PSD of y (V²/Hz)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "spectra.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 4, figsize=(15, 6), sharex=True)
    for j, name in enumerate(EVENT_NAMES):
        k0 = ev[name]
        sl = slice(k0, min(k0 + 400, len(program.u_ref)))
        for preset, r in runs.items():
            t = r["t"][sl] - r["t"][k0]
            axes[0, j].plot(t, r["y"][sl], lw=0.8, label=preset)
            axes[1, j].plot(t, r["velocity"][sl], lw=0.8, label=preset)
        axes[0, j].set_title(name)
        axes[1, j].set_xlabel("time after event (s)")
    axes[0, 0].set_ylabel("y (V)")
    axes[1, 0].set_ylabel("velocity (m/s)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "step_responses.png", dpi=110)
    plt.close(fig)

    lines = ["# Open loop (no control): plant FMUs driven by u = u_ref", "",
             f"Motion program: {program.describe()}; sample period {h * 1e3:g} ms; plant seed {seed}.",
             "", "## Uncontrolled index J = sum of y^2 over the 256 samples after each event", "",
             "| preset | " + " | ".join(EVENT_NAMES) + " |", "| --- |" + " --- |" * len(EVENT_NAMES)]
    metrics = {p: event_metrics(r["y"], r["velocity"], ev, h) for p, r in runs.items()}
    for p in runs:
        lines.append(f"| {p} | " + " | ".join(f"{metrics[p][e]['J']:.3f}" for e in EVENT_NAMES) + " |")
    lines += ["", "## Peak-to-peak of y (V) in the 256 samples after each event", "",
              "| preset | " + " | ".join(EVENT_NAMES) + " |", "| --- |" + " --- |" * len(EVENT_NAMES)]
    for p in runs:
        lines.append(f"| {p} | " + " | ".join(f"{metrics[p][e]['peak_to_peak']:.3f}" for e in EVENT_NAMES) + " |")
    lines += ["", "## Settling time (s) after each event", "",
              "| preset | " + " | ".join(EVENT_NAMES) + " |", "| --- |" + " --- |" * len(EVENT_NAMES)]
    for p in runs:
        lines.append(f"| {p} | " + " | ".join(f"{metrics[p][e]['settling_time']:.3f}" for e in EVENT_NAMES) + " |")
    lines += ["", "## Spectral peaks during travel (Hz, local maxima with 3 dB prominence, 5-60 Hz)", ""]
    for (p, d), (f, pxx) in spectra.items():
        pk = [x for x in _peaks(f, pxx) if 5 < x < 60]
        lines.append(f"- {p}, {d}: " + ", ".join(f"{x:.1f}" for x in pk))
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
