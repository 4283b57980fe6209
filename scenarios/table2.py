"""Scenario ``table2``: the paper's Table 2 and Figs. 8/9, co-simulated with fmpy.

The headline experiment (paper section 3.3): start and stop of a +X and a -X
move at each arm preset (``CMMPlant_retracted/mid/extended.fmu``), without
control (the plant driven by ``u = u_ref``) and in closed loop with the
controller FMU ``SupervisoryAdaptiveController.fmu``, once with the project
defaults and once with the paper's section 3.3 values (preset ``paper``).

Protocol
--------
The motion program (:meth:`scenarios.motion.MotionProgram.standard`) is run
``cycles`` times in a row (default 2) in one co-simulation; the events of
the *last* cycle are measured ("warm": the controller has seen each move
once, as a CMM running a measurement program does), those of the first cycle
are reported too ("cold": the controller meets the first start(+X) with no
model).  The uncontrolled run uses the same program and plant seed, so both
see the same motion and the same noise sequence.  Metrics are those of
:mod:`scenarios.metrics` (J of eq. 16 over the 256 samples from the event,
peak-to-peak, settling time against the uncontrolled run's band, velocity
rise/fall time and the motion delay = controlled minus uncontrolled).

Written under ``results/table2/``:

- ``timeseries_<preset>.csv``: t, u_ref, direction, and for each run
  (``without``, ``default``, ``paper``) y, u, velocity (and u_c, mode for the
  controlled runs);
- ``table2.csv``: one row per parameter set, preset, cycle and event with
  the event sample index and every metric;
- ``fig8.png``: y without / with control and the command u over the
  measured cycle, per preset (paper Fig. 8);
- ``fig9.png`` and ``spectra.csv``: Welch spectra of y over the measured
  cycle, without and with control (paper Fig. 9);
- ``ssp/table2_<preset>_default.ssp``: SSP archives of the set-up
  (controller FMU with the defaults + plant FMU), and
  ``table2_libcosim.csv``: the same experiment run from SSP archives under
  libcosim (``CosimExecution.from_ssp_file``) beside the fmpy master with
  libcosim's exchange order (both FMUs step with the outputs of the
  previous step), with a bit-for-bit comparison;
- ``summary.md``: the Table 2 replica beside the paper's numbers, the
  other metrics, which targets of issue 6 are met, and the libcosim check.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from scipy import signal

from controller.parameters import PRESETS
from scenarios import cosim
from scenarios.closed_loop import standard_cycles
from scenarios.metrics import EVENT_NAMES, compare_runs
from scenarios.motion import MotionProgram
from scenarios.paper_fidelity import diagnostics, paper_record, reason_lines

__all__ = ["PAPER_TABLE2", "TARGETS", "PARAMETER_SETS", "run", "event_table", "check_targets",
           "metric_rows", "METRIC_KEYS"]

#: The paper's Table 2 (J with index (16), V^2 on the paper's set-up).
PAPER_TABLE2: dict[str, tuple[float, ...]] = {
    "without": (37.9, 31.1, 25.6, 33.6),
    "with": (7.19, 6.34, 6.78, 8.03),
    "improvement": (0.810, 0.796, 0.735, 0.761),
}

#: Targets of issue 6 for the defaults, at every arm preset.
TARGETS: dict[str, float] = {
    "J_improvement_event": 0.735,   # every event
    "J_improvement_mean": 0.80,     # mean of the four events, per preset
    "p2p_improvement": 0.75,        # peak-to-peak -75 %
    "settling_improvement": 0.80,   # settling time -80 %
    "motion_delay_max": 0.100,      # s, every event
}

#: Controller parameter presets compared (controller.PRESETS names).
PARAMETER_SETS: tuple[str, ...] = ("default", "paper")

#: Columns of ``table2.csv`` after the identifying ones (keys of compare_runs).
METRIC_KEYS: tuple[str, ...] = (
    "J_without", "J_with", "J_improvement", "p2p_without", "p2p_with", "p2p_improvement",
    "settling_without", "settling_with", "settling_improvement", "motion_without",
    "motion_with", "motion_delay")

#: Controller outputs recorded in the closed-loop runs.
RECORD: tuple[str, ...] = ("u_s", "u_c", "mode")


def _pct(v: float) -> str:
    return "n/a" if not np.isfinite(v) else f"{100 * v:.1f}%"


def event_table(metrics: Mapping[str, Mapping[str, Mapping[str, float]]],
                title_col: str = "preset") -> list[str]:
    """Markdown lines of a Table 2 replica (J without / with / improvement per event).

    Parameters
    ----------
    metrics : mapping
        ``{row label: compare_runs result}``.
    title_col : str
        Header of the first column.
    """
    header = [title_col, "J"] + list(EVENT_NAMES) + ["mean"]
    rows = []
    for label, m in metrics.items():
        for key, name, fmt in (("J_without", "without control", lambda v: f"{v:.4f}"),
                               ("J_with", "with control", lambda v: f"{v:.4f}"),
                               ("J_improvement", "improvement", _pct)):
            vals = [m[e][key] for e in EVENT_NAMES]
            rows.append([label, name] + [fmt(v) for v in vals] + [fmt(float(np.mean(vals)))])
    for key, name, vals in (("without", "without control", PAPER_TABLE2["without"]),
                            ("with", "with control", PAPER_TABLE2["with"]),
                            ("improvement", "improvement", PAPER_TABLE2["improvement"])):
        fmt = _pct if key == "improvement" else (lambda v: f"{v:g}")
        rows.append(["**paper Table 2**", name] + [fmt(v) for v in vals]
                    + [fmt(float(np.mean(vals)))])
    return cosim.md_table(header, rows)


def _other_table(metrics: Mapping[str, Mapping[str, Mapping[str, float]]]) -> list[str]:
    header = ["preset", "quantity"] + list(EVENT_NAMES) + ["mean"]
    rows = []
    spec = (("p2p_without", "peak-to-peak without (V)", lambda v: f"{v:.4f}"),
            ("p2p_with", "peak-to-peak with (V)", lambda v: f"{v:.4f}"),
            ("p2p_improvement", "peak-to-peak improvement", _pct),
            ("settling_without", "settling without (s)", lambda v: f"{v:.3f}"),
            ("settling_with", "settling with (s)", lambda v: f"{v:.3f}"),
            ("settling_improvement", "settling improvement", _pct),
            ("motion_without", "velocity rise/fall without (ms)", lambda v: f"{1e3 * v:.1f}"),
            ("motion_with", "velocity rise/fall with (ms)", lambda v: f"{1e3 * v:.1f}"),
            ("motion_delay", "motion delay (ms)", lambda v: f"{1e3 * v:.1f}"))
    for label, m in metrics.items():
        for key, name, fmt in spec:
            vals = [m[e][key] for e in EVENT_NAMES]
            rows.append([label, name] + [fmt(v) for v in vals] + [fmt(float(np.mean(vals)))])
    return cosim.md_table(header, rows)


def check_targets(metrics: Mapping[str, Mapping[str, Mapping[str, float]]]) -> list[tuple[str, bool, str]]:
    """Which targets of issue 6 the runs meet.

    Parameters
    ----------
    metrics : mapping
        ``{preset: compare_runs result}`` of the defaults.

    Returns
    -------
    list of (str, bool, str)
        Target text, met, the figures (worst case and where).
    """
    def worst(key: str, largest: bool = False) -> tuple[float, str]:
        cells = [(m[e][key], f"{p} {e}") for p, m in metrics.items() for e in EVENT_NAMES]
        return (max if largest else min)(cells, key=lambda c: c[0])

    out = []
    v, where = worst("J_improvement")
    out.append((f"J improvement >= {_pct(TARGETS['J_improvement_event'])} on every event",
                v >= TARGETS["J_improvement_event"], f"worst {_pct(v)} ({where})"))
    means = {p: float(np.mean([m[e]["J_improvement"] for e in EVENT_NAMES]))
             for p, m in metrics.items()}
    pmin = min(means, key=means.get)
    out.append((f"J improvement >= {_pct(TARGETS['J_improvement_mean'])} on average at every preset",
                means[pmin] >= TARGETS["J_improvement_mean"],
                ", ".join(f"{p} {_pct(x)}" for p, x in means.items())))
    for key, tkey, text in (("p2p_improvement", "p2p_improvement", "peak-to-peak"),
                            ("settling_improvement", "settling_improvement", "settling time")):
        v, where = worst(key)
        allmean = float(np.mean([m[e][key] for m in metrics.values() for e in EVENT_NAMES]))
        out.append((f"{text} -{_pct(TARGETS[tkey])} on every event", v >= TARGETS[tkey],
                    f"worst {_pct(v)} ({where}); mean over all events {_pct(allmean)}"))
    v, where = worst("motion_delay", largest=True)
    out.append((f"motion delayed by at most {1e3 * TARGETS['motion_delay_max']:.0f} ms",
                v <= TARGETS["motion_delay_max"], f"largest {1e3 * v:.1f} ms ({where})"))
    return out


def metric_rows(label: str, preset: str, cycle: str, events: Mapping[str, int],
                m: Mapping[str, Mapping[str, float]]) -> list[list]:
    """Rows of ``table2.csv``-style files for one comparison."""
    return [[label, preset, cycle, e, int(events[e])] + [m[e][k] for k in METRIC_KEYS]
            for e in EVENT_NAMES]


def write_metric_csv(path: Path, rows: Sequence[Sequence], first: str = "parameter_set") -> None:
    """Write metric rows (see :func:`metric_rows`) as CSV."""
    names = [first, "preset", "cycle", "event", "event_sample"] + list(METRIC_KEYS)
    cols = {n: [r[i] for r in rows] for i, n in enumerate(names)}
    cosim.write_csv(path, cols)


def _ssp_section(dist: Path, out: Path, runs: dict, prog: MotionProgram, events: dict,
                 seed: int, short: bool, show_progress: bool) -> list[str]:
    """Run the set-up from SSP archives under libcosim; Markdown lines of the comparison."""
    import tempfile

    try:
        from fmu_src.ssp import write_closed_loop_ssp
        import libcosimpy  # noqa: F401
    except ImportError as exc:  # pragma: no cover - both are project dependencies
        return ["## The same set-up from the SSP archive under libcosim", "",
                f"Not run: {exc}."]
    h = prog.sample_period
    combos = ([("mid", "default")] if short else
              [(p, s) for p in cosim.PLANT_FMUS for s in PARAMETER_SETS])
    (out / "ssp").mkdir(exist_ok=True)
    rows, trows = [], []
    all_equal = True
    with tempfile.TemporaryDirectory(prefix="sacfmu_ssp_") as tmp:
        for preset, pset in combos:
            values = cosim.controller_start_values(pset)
            folder = out / "ssp" if pset == "default" else Path(tmp)
            path = write_closed_loop_ssp(
                folder / f"table2_{preset}_{pset}.ssp", Path(dist) / cosim.CONTROLLER_FMU,
                Path(dist) / cosim.PLANT_FMUS[preset], stop_time=len(prog.u_ref) * h,
                controller_parameters=values, plant_parameters={"seed": int(seed)})
            lc = cosim.libcosim_closed_loop(
                path, Path(dist) / cosim.CONTROLLER_FMU, Path(dist) / cosim.PLANT_FMUS[preset],
                prog.u_ref, prog.direction, h, record=RECORD,
                label=f"table2 {preset:9s} {pset:7s} libcosim" if show_progress else None)
            fj = cosim.run_controlled(
                dist, preset, prog.u_ref, prog.direction, h, values, seed=seed, record=RECORD,
                exchange="jacobi",
                label=f"table2 {preset:9s} {pset:7s} fmpy-jacobi" if show_progress else None)
            equal = (np.array_equal(lc["y"][1:], fj["y"][1:])
                     and np.array_equal(lc["u"][1:], fj["u_applied"][1:])
                     and np.array_equal(lc["u_c"], fj["u_c"]))
            all_equal &= equal
            w = runs[preset]["without"]
            m_lc = compare_runs(w["y"], lc["y"], w["velocity"], lc["velocity"], events, h)
            m_fj = compare_runs(w["y"], fj["y"], w["velocity"], fj["velocity"], events, h)
            m_gs = compare_runs(w["y"], runs[preset][pset]["y"], w["velocity"],
                                runs[preset][pset]["velocity"], events, h)
            rows += metric_rows(f"{pset} libcosim-ssp", preset, "last", events, m_lc)
            rows += metric_rows(f"{pset} fmpy-jacobi", preset, "last", events, m_fj)
            mean = lambda m: float(np.mean([m[e]["J_improvement"] for e in EVENT_NAMES]))  # noqa: E731
            trows.append([preset, pset] + [_pct(m_lc[e]["J_improvement"]) for e in EVENT_NAMES]
                         + [_pct(mean(m_lc)), _pct(mean(m_fj)), "yes" if equal else "NO",
                            _pct(mean(m_gs))])
    write_metric_csv(out / "table2_libcosim.csv", rows)
    lines = ["## The same set-up from the SSP archive under libcosim", "",
             "SSP archives of controller FMU + plant FMU (`fmu_src/ssp.py`; the defaults' "
             "archives are kept in `ssp/`), run with libcosimpy `CosimExecution.from_ssp_file`, "
             "the motion program fed by an override manipulator.  libcosim's fixed-step "
             "algorithm steps both FMUs with the outputs of the previous step (one sample of "
             "computation delay: the contract's timing, which the fmpy master above and the "
             "Python harness use too); the fmpy master run with that (Jacobi) order is the "
             "reference of the comparison.", ""]
    lines += cosim.md_table(["preset", "parameters"] + [f"libcosim {e}" for e in EVENT_NAMES]
                            + ["libcosim mean", "fmpy (same order) mean",
                               "bit-identical to fmpy", "fmpy (table above) mean"], trows)
    lines += ["", f"libcosim from the SSP equals fmpy with the same exchange order: "
              f"{'YES, bit for bit (y, u, u_c at every sample)' if all_equal else 'NO'}."]
    return lines


@cosim.run_doc("Run the Table 2 scenario through the FMUs and write its results.",
               short="Short moves and rests (0.9 s) and one cycle (for tests).",
               dist="Folder of the built FMUs (plants and controller).",
               extra={"ssp": ("bool", "Also run the SSP archives of the set-up under libcosim (see"
                                      " the module docstring; the short variant runs only mid with"
                                      " the defaults).")})
def run(dist: Path = Path("dist"), out: Path = Path("results/table2"), short: bool = False,
        seed: int = 0, cycles: int = 2, show_progress: bool = True, ssp: bool = True) -> str:
    plt, out, t_start = cosim.start_run(out)
    one, prog, events, cycles = standard_cycles(short, cycles)
    n_cycle = len(one.u_ref)
    h = prog.sample_period
    fs = 1.0 / h
    runs: dict[str, dict[str, dict]] = {}
    for preset in cosim.PLANT_FMUS:
        runs[preset] = {"without": cosim.run_uncontrolled(dist, preset, prog.u_ref, h, seed)}
        for pset in PARAMETER_SETS:
            runs[preset][pset] = cosim.run_controlled(
                dist, preset, prog.u_ref, prog.direction, h, cosim.controller_start_values(pset),
                seed=seed, record=RECORD + (paper_record(PRESETS["paper"].n_max)
                                            if pset == "paper" else ()),
                label=f"table2 {preset:9s} {pset:7s}" if show_progress else None)

    # metrics: warm (last cycle) and cold (first cycle, record cut at its end)
    warm: dict[str, dict[str, dict]] = {p: {} for p in PARAMETER_SETS}
    cold: dict[str, dict[str, dict]] = {p: {} for p in PARAMETER_SETS}
    rows = []
    # the measured (last) cycle is "warm" when the controller has run a cycle before
    label = "warm" if cycles > 1 else "cold"
    for preset, r in runs.items():
        w = r["without"]
        for pset in PARAMETER_SETS:
            c = r[pset]
            warm[pset][preset] = compare_runs(w["y"], c["y"], w["velocity"], c["velocity"],
                                              events, h)
            rows += metric_rows(pset, preset, label, events, warm[pset][preset])
            if cycles > 1:
                cold[pset][preset] = compare_runs(
                    w["y"][:n_cycle], c["y"][:n_cycle], w["velocity"][:n_cycle],
                    c["velocity"][:n_cycle], one.events, h)
                rows += metric_rows(pset, preset, "cold", one.events, cold[pset][preset])
    write_metric_csv(out / "table2.csv", rows)

    for preset, r in runs.items():
        cols: dict[str, np.ndarray] = {"t_s": r["without"]["t"], "u_ref_V": prog.u_ref,
                                       "direction": prog.direction}
        for name in ("without",) + PARAMETER_SETS:
            cols[f"y_{name}_V"] = r[name]["y"]
            cols[f"u_{name}_V"] = r[name]["u"]
            cols[f"velocity_{name}_m_per_s"] = r[name]["velocity"]
            if name != "without":
                cols[f"u_c_{name}_V"] = r[name]["u_c"]
                cols[f"mode_{name}"] = r[name]["mode"].astype(int)
        cosim.write_csv(out / f"timeseries_{preset}.csv", cols)

    # Fig. 8: time plots of the measured cycle
    k_meas = (cycles - 1) * n_cycle
    sl = slice(k_meas, k_meas + n_cycle)
    ncol = len(PARAMETER_SETS) + 1
    fig, axes = plt.subplots(len(runs), ncol, figsize=(6 * ncol, 3.0 * len(runs)), sharex=True,
                             squeeze=False)
    colours = dict(zip(PARAMETER_SETS, ("C0", "C3")))
    for i, (preset, r) in enumerate(runs.items()):
        t = r["without"]["t"][sl]
        for j, pset in enumerate(PARAMETER_SETS):
            ax = axes[i, j]
            # the uncontrolled trace on top, thin and dark: where control changes little
            # the controlled trace would otherwise hide it
            ax.plot(t, r[pset]["y"][sl], lw=1.1, color=colours[pset], zorder=2,
                    label=f"with control ({pset})")
            ax.plot(t, r["without"]["y"][sl], lw=0.45, color="k", alpha=0.75, zorder=3,
                    label="without control")
            ax.set_ylabel(f"{preset}\ny (V)" if j == 0 else "y (V)")
            if i == 0:
                ax.set_title(f"Fig. 8: vibration y, {pset} parameters")
        ax = axes[i, -1]
        ax.plot(t, prog.u_ref[sl], lw=0.9, color="0.6", label="u_ref (= u without control)")
        for pset in PARAMETER_SETS:
            ax.plot(t, r[pset]["u"][sl], lw=0.7, color=colours[pset], label=f"u ({pset})")
        ax.set_ylabel("u (V)")
        for a in axes[i]:
            for k, e in enumerate(EVENT_NAMES):
                a.axvline(events[e] * h, color="0.85", lw=0.8, zorder=0,
                          label="move events" if k == 0 else None)
    axes[0, -1].set_title("command u")
    # one legend below the panels (the traces fill them)
    handles, labels = [], []
    for a in axes[0]:
        for hnd, lab in zip(*a.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(hnd)
                labels.append(lab)
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    for a in axes[-1]:
        a.set_xlabel("time (s)")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(out / "fig8.png", dpi=100)
    plt.close(fig)

    # Fig. 9: spectra of the measured cycle
    spectra: dict[str, np.ndarray] = {}
    for preset, r in runs.items():
        for name in ("without",) + PARAMETER_SETS:
            seg = r[name]["y"][sl]
            f, pxx = signal.welch(seg, fs=fs, nperseg=min(512, len(seg)), detrend="constant")
            spectra["f_Hz"] = f
            spectra[f"psd_{preset}_{name}_V2_per_Hz"] = pxx
    cosim.write_csv(out / "spectra.csv", spectra)
    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 3.8), sharey=True)
    for ax, preset in zip(axes, runs):
        f = spectra["f_Hz"]
        for pset, col in zip(PARAMETER_SETS, ("C0", "C3")):
            ax.semilogy(f, spectra[f"psd_{preset}_{pset}_V2_per_Hz"], color=col, lw=1.3,
                        label=f"with control ({pset})")
        # on top, thin and dashed: visible where a controlled spectrum follows it
        ax.semilogy(f, spectra[f"psd_{preset}_without_V2_per_Hz"], color="k", lw=0.7,
                    ls="--", zorder=3, label="without control")
        ax.set_xlim(0, 80)
        ax.set_title(f"Fig. 9: {preset}")
        ax.set_xlabel("frequency (Hz)")
    axes[0].set_ylabel("PSD of y (V²/Hz)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig9.png", dpi=100)
    plt.close(fig)

    ssp_lines = _ssp_section(dist, out, runs, prog, events, seed, short, show_progress) if ssp else []

    elapsed = time.perf_counter() - t_start
    lines = ["# Table 2: supervisory adaptive control of the CMM arm vibration (FMUs, fmpy)", "",
             f"Motion program: {one.describe()}; run {cycles} time(s) in one co-simulation, "
             f"the last cycle measured ({label}); sample period {h * 1e3:g} ms; plant seed {seed}. "
             "Plant FMUs `CMMPlant_<preset>.fmu`, controller FMU "
             f"`{cosim.CONTROLLER_FMU}` with the project defaults and with the `paper` preset. "
             "J = sum of y^2 over the 256 samples from each event (eq. 16), in V^2 of this "
             "model's accelerometer signal: the absolute values are not comparable with the "
             "paper's (a different machine and signal scale), the improvements are.", ""]
    for pset in PARAMETER_SETS:
        lines += [f"## Table 2 replica, `{pset}` parameters ({label} cycle)", ""]
        lines += event_table(warm[pset]) + [""]
    lines += [f"## Peak-to-peak, settling time and motion delay ({label} cycle)", ""]
    for pset in PARAMETER_SETS:
        lines += [f"### `{pset}` parameters", ""] + _other_table(warm[pset]) + [""]
    if cycles > 1:
        lines += ["## Cold start (first cycle: no model at the first start(+X))", "",
                  "J improvement per event:", ""]
        hdr = ["parameters", "preset"] + list(EVENT_NAMES) + ["mean"]
        crow = []
        for pset in PARAMETER_SETS:
            for preset, m in cold[pset].items():
                v = [m[e]["J_improvement"] for e in EVENT_NAMES]
                crow.append([pset, preset] + [_pct(x) for x in v] + [_pct(float(np.mean(v)))])
        lines += cosim.md_table(hdr, crow) + [""]
    lines += [f"## Targets of issue 6 (defaults, {label} cycle, every preset)", ""]
    for text, ok, figures in check_targets(warm["default"]):
        lines.append(f"- {'MET' if ok else 'NOT MET'}: {text}: {figures}")
    lines += ["", "For comparison, the `paper` preset against the same targets:", ""]
    for text, ok, figures in check_targets(warm["paper"]):
        lines.append(f"- {'met' if ok else 'not met'}: {text}: {figures}")
    if "paper" in PARAMETER_SETS:
        diag = {p: diagnostics(runs[p]["paper"], PRESETS["paper"]) for p in runs}
        jm = {p: float(np.mean([warm["paper"][p][e]["J_improvement"] for e in EVENT_NAMES]))
              for p in runs}
        lines += [""] + reason_lines(diag, jm, list(runs))
    lines += [""] + ssp_lines
    lines += ["", f"Run time: {elapsed:.1f} s ({len(runs) * (1 + len(PARAMETER_SETS))} "
              f"co-simulations of {len(prog.u_ref)} samples, and the libcosim check)."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
