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

from fmu_src.master import FmuInstance, open_loop as run_open_loop, progress
from plant_models import PRESETS, PlantParameters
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
        seed: int = 0, show_progress: bool = True) -> str:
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
    show_progress : bool
        Progress (one line per preset run) on stderr.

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
    for preset, fname in progress(PRESET_FMUS.items(), len(PRESET_FMUS), "open-loop",
                                  enabled=show_progress):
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

    # the nominal plant's marks: first arm mode when retracted (above the filter), filter cutoff
    nominal = PlantParameters()
    f_retracted = nominal.arm_mode_frequencies(PRESETS["retracted"])[0]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for preset in ("retracted", "extended"):
        f, p = spectra[(preset, "+X")]
        axes[0].semilogy(f, p, lw=0.9, label=f"{preset}, +X")
    axes[0].set_title("Fig. 3: arm extension (+X travel)")
    for d, ls in (("+X", "-"), ("-X", "--")):
        f, p = spectra[("extended", d)]
        axes[1].semilogy(f, p, lw=0.9, ls=ls, label=f"extended, {d}")
    axes[1].set_title("Fig. 4: direction of travel (extended)")
    for ax in axes:
        for i, fp in enumerate(PAPER_PEAKS_HZ):
            ax.axvline(fp, color="0.75", lw=0.8, zorder=0,
                       label="peaks of the paper's Figs. 3-4: " + ", ".join(
                           f"{x:g}" for x in PAPER_PEAKS_HZ) + " Hz" if i == 0 else None)
        ax.axvline(nominal.filter_cutoff, color="0.4", lw=0.8, ls="--", zorder=0,
                   label=f"anti-aliasing filter cutoff {nominal.filter_cutoff:g} Hz")
        ax.axvline(f_retracted, color="0.4", lw=0.8, ls=":", zorder=0,
                   label=f"retracted arm's first mode {f_retracted:.1f} Hz")
        ax.set_xlim(0, fs / 2)          # up to the Nyquist frequency
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("PSD of y (V²/Hz)")
    # one legend for both panels, below them (the spectra fill the panels)
    handles, labels = [], []
    for ax in axes:
        for hnd, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(hnd)
                labels.append(lab)
    marks = ("peaks", "anti-aliasing", "retracted arm")
    order = sorted(range(len(labels)), key=lambda i: labels[i].startswith(marks))
    fig.legend([handles[i] for i in order], [labels[i] for i in order], loc="lower center",
               ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(out / "spectra.png", dpi=110)
    plt.close(fig)

    # the arm barely loads the servo, so the three velocity traces coincide: distinct
    # line styles and widths keep each visible, and the largest difference is written above
    styles = {"retracted": dict(lw=2.6, ls="-", alpha=0.55), "mid": dict(lw=1.4, ls="--"),
              "extended": dict(lw=1.0, ls=":")}
    fig, axes = plt.subplots(2, 4, figsize=(15, 6.4), sharex=True)
    for j, name in enumerate(EVENT_NAMES):
        k0 = ev[name]
        sl = slice(k0, min(k0 + 400, len(program.u_ref)))
        vel = {}
        for preset, r in runs.items():
            t = r["t"][sl] - r["t"][k0]
            axes[0, j].plot(t, r["y"][sl], lw=0.8, label=preset)
            axes[1, j].plot(t, r["velocity"][sl], label=preset, **styles.get(preset, {}))
            vel[preset] = r["velocity"][sl]
        spread = np.max(np.ptp(np.vstack(list(vel.values())), axis=0))
        axes[1, j].set_title(f"velocity: the presets differ by at most {spread:.1g} m/s",
                             fontsize=8)
        axes[0, j].set_title(name)
        axes[1, j].set_xlabel("time after event (s)")
    axes[0, 0].set_ylabel("y (V)")
    axes[1, 0].set_ylabel("velocity (m/s)")
    handles, labels = axes[1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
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
