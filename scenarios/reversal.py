"""Scenario ``reversal``: repeated direction reversals (paper section 3.2).

The arm fully extended (``CMMPlant_extended.fmu``, where the drive mode of
+X travel makes the two directions differ most), a program of ``cycles``
(default 6) back-and-forth cycles: +X move, rest, -X move, rest.  Every
start of a move opposite to the previous one is a reversal, a known abrupt
change (the ``direction`` input changes sign).  Co-simulated with the
controller FMU (defaults and ``paper`` preset) and without control.

Reported on a time line: ``direction``, ``abrupt_change`` (a detection or
the signalled reversal; on each, the controller resets its Kalman covariance
to ``kalman_reset * I``, paper 3.2), ``mode`` (0 = transient: supervisory
rule only), ``estimating``, and the change statistics ``variance_ratio``,
``cusum_high``, ``cusum_low``.  Per reversal: the delay to the first
``abrupt_change`` and the length of the transient mode after it; per cycle:
J (eq. 16) of the four events with and without control.

Written under ``results/reversal/``: ``timeseries.csv``, ``events.csv``
(every event of every cycle, all metrics), ``reversals.csv`` (detection delay
and transient length of each reversal), ``timeline.png``, ``j_per_cycle.png``,
``summary.md``.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from scenarios import cosim
from scenarios.metrics import EVENT_NAMES, compare_runs
from scenarios.motion import MotionProgram

__all__ = ["reversal_program", "reversal_stats", "run"]

PARAMETER_SETS: tuple[str, ...] = ("default", "paper")
RECORD: tuple[str, ...] = ("abrupt_change", "mode", "estimating", "variance_ratio",
                           "cusum_high", "cusum_low", "order", "u_c")
#: Samples after a reversal within which an ``abrupt_change`` counts as its detection.
DETECTION_WINDOW = 100


def reversal_program(cycles: int = 6, speed: float = 1.0, move: float = 1.0, rest: float = 0.8,
                     lead: float = 0.25, sample_period: float = 0.0025) -> MotionProgram:
    """Back-and-forth motion program.

    Parameters
    ----------
    cycles : int
        Number of +X/-X cycles (>= 1).
    speed : float
        Travel command (V, > 0).
    move, rest, lead : float
        Durations (s) of each move, each rest, and the first rest; a move
        and a rest must hold the 256 samples of J (0.64 s at 400 Hz).
    sample_period : float
        Sample period (s).

    Returns
    -------
    MotionProgram
        ``events`` named ``"c<i> <event>"`` (i = 1..cycles, event of
        :data:`scenarios.metrics.EVENT_NAMES`).
    """
    if int(cycles) < 1:
        raise ValueError(f"cycles must be an integer >= 1, got {cycles!r}")
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be a positive finite command in V, got {speed!r}")
    h = sample_period
    n_lead, n_move, n_rest = (int(round(x / h)) for x in (lead, move, rest))
    if min(n_move, n_rest) < 256:
        raise ValueError(f"move and rest must last at least 256 samples ({256 * h:g} s), "
                         f"got move = {move!r} s, rest = {rest!r} s")
    segs = [(0.0, 0, n_lead)]
    for _ in range(int(cycles)):
        segs += [(speed, 1, n_move), (0.0, 0, n_rest), (-speed, -1, n_move), (0.0, 0, n_rest)]
    u_ref = np.concatenate([np.full(n, v) for v, _, n in segs])
    direction = np.concatenate([np.full(n, d, dtype=int) for _, d, n in segs])
    starts = np.cumsum([0] + [n for _, _, n in segs])
    events = {}
    for c in range(int(cycles)):
        for j, name in enumerate(EVENT_NAMES):
            events[f"c{c + 1} {name}"] = int(starts[1 + 4 * c + j])
    text = (f"{lead:g} s rest, then {cycles} x (+X move at {speed:g} V for {move:g} s, "
            f"{rest:g} s rest, -X move for {move:g} s, {rest:g} s rest)")
    return MotionProgram(u_ref=u_ref, direction=direction, events=events, sample_period=h,
                         text=text)


def reversal_stats(direction: np.ndarray, abrupt: np.ndarray, mode: np.ndarray,
                   window: int = DETECTION_WINDOW) -> tuple[list[dict], int]:
    """Detection delay and transient length of every reversal.

    Parameters
    ----------
    direction : ndarray of int, shape (n,)
        Direction signal.
    abrupt : ndarray, shape (n,)
        ``abrupt_change`` output (nonzero = flagged).
    mode : ndarray, shape (n,)
        ``mode`` output (0 transient, 1 adaptive).
    window : int
        A flag within ``window`` samples from a reversal is its detection.

    Returns
    -------
    reversals : list of dict
        ``sample`` (first sample of the reversed move), ``to`` (+1/-1),
        ``delay`` (samples to the first flag, or -1 if none in the window),
        ``transient`` (samples in mode 0 from the reversal until mode 1 again,
        0 if the mode never left 1).
    false_alarms : int
        Flagged samples not within ``window`` samples after a reversal.
    """
    d = np.asarray(direction, dtype=int)
    a = np.asarray(abrupt) != 0
    m = np.asarray(mode)
    starts, last = [], 0
    for k in range(len(d)):
        if d[k] != 0 and (k == 0 or d[k - 1] != d[k]):
            if last != 0 and d[k] != last:
                starts.append(k)
            last = d[k]
    covered = np.zeros(len(d), bool)
    out = []
    for k in starts:
        covered[k:k + window] = True
        hits = np.nonzero(a[k:k + window])[0]
        j = k
        while j < len(m) and m[j] == 1 and j < k + window:
            j += 1
        if j < len(m) and m[j] == 0:
            e = j
            while e < len(m) and m[e] == 0:
                e += 1
            transient = e - k
        else:
            transient = 0
        out.append({"sample": int(k), "to": int(d[k]),
                    "delay": int(hits[0]) if len(hits) else -1, "transient": int(transient)})
    false_alarms = int(np.count_nonzero(a & ~covered))
    return out, false_alarms


@cosim.run_doc("Run the reversal scenario through the FMUs and write its results.",
               short="Two cycles only (for tests).",
               cycles=("int", "Number of +X/-X cycles."))
def run(dist: Path = Path("dist"), out: Path = Path("results/reversal"), short: bool = False,
        seed: int = 0, cycles: int = 6, show_progress: bool = True) -> str:
    plt, out, t_start = cosim.start_run(out)
    if short:
        cycles = 2
    prog = reversal_program(cycles)
    h = prog.sample_period
    preset = "extended"
    without = cosim.run_uncontrolled(dist, preset, prog.u_ref, h, seed)
    runs = {pset: cosim.run_controlled(
        dist, preset, prog.u_ref, prog.direction, h, cosim.controller_start_values(pset),
        seed=seed, record=RECORD, label=f"reversal {pset:7s}" if show_progress else None)
        for pset in PARAMETER_SETS}

    metrics = {p: compare_runs(without["y"], r["y"], without["velocity"], r["velocity"],
                               prog.events, h) for p, r in runs.items()}
    stats = {p: reversal_stats(prog.direction, r["abrupt_change"], r["mode"])
             for p, r in runs.items()}

    cols = {"t_s": without["t"], "u_ref_V": prog.u_ref, "direction": prog.direction,
            "y_without_V": without["y"]}
    for p, r in runs.items():
        cols[f"y_{p}_V"] = r["y"]
        cols[f"u_{p}_V"] = r["u"]
        for name in ("abrupt_change", "mode", "estimating", "order"):
            cols[f"{name}_{p}"] = r[name].astype(int)
        for name in ("variance_ratio", "cusum_high", "cusum_low"):
            cols[f"{name}_{p}"] = r[name]
    cosim.write_csv(out / "timeseries.csv", cols)
    ev_cols: dict[str, list] = {"parameter_set": [], "cycle": [], "event": [], "event_sample": [],
                                "J_without": [], "J_with": [], "J_improvement": [],
                                "motion_delay": []}
    for p, m in metrics.items():
        for name, k0 in prog.events.items():
            c, e = name.split(" ", 1)
            for key, val in (("parameter_set", p), ("cycle", int(c[1:])), ("event", e),
                             ("event_sample", k0), ("J_without", m[name]["J_without"]),
                             ("J_with", m[name]["J_with"]),
                             ("J_improvement", m[name]["J_improvement"]),
                             ("motion_delay", m[name]["motion_delay"])):
                ev_cols[key].append(val)
    cosim.write_csv(out / "events.csv", ev_cols)
    rv_cols: dict[str, list] = {"parameter_set": [], "sample": [], "t_s": [], "to": [],
                                "detection_delay_samples": [], "transient_samples": []}
    for p, (rv, _) in stats.items():
        for x in rv:
            for key, val in (("parameter_set", p), ("sample", x["sample"]),
                             ("t_s", x["sample"] * h), ("to", x["to"]),
                             ("detection_delay_samples", x["delay"]),
                             ("transient_samples", x["transient"])):
                rv_cols[key].append(val)
    cosim.write_csv(out / "reversals.csv", rv_cols)

    t = without["t"]
    # legends beside the panels, never on the data
    side = dict(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    fig, axes = plt.subplots(2 + 2 * len(runs), 1, figsize=(16, 11), sharex=True)
    axes[0].plot(t, without["y"], color="0.6", lw=0.6, label="without control")
    for p, col in zip(runs, ("C0", "C3")):
        axes[0].plot(t, runs[p]["y"], color=col, lw=0.6, label=p)
    axes[0].set_ylabel("y (V)")
    axes[0].legend(**side)
    axes[1].step(t, prog.direction, where="post", color="k", lw=0.8)
    axes[1].set_ylabel("direction")
    for i, (p, r) in enumerate(runs.items()):
        ax = axes[2 + 2 * i]
        ax.step(t, r["mode"], where="post", color="C1", lw=0.9, label="mode")
        ax.step(t, 0.5 * r["estimating"], where="post", color="C2", lw=0.7,
                label="estimating (0.5)")
        k = np.nonzero(r["abrupt_change"] > 0.5)[0]
        ax.plot(t[k], np.full(len(k), 1.15), "v", color="C3", ms=4,
                label="abrupt_change (Kalman reset)")
        ax.set_ylim(-0.1, 1.3)
        ax.set_ylabel(f"{p}\nsupervisor")
        ax.legend(**side)
        ax = axes[3 + 2 * i]
        ax.plot(t, r["variance_ratio"], lw=0.6, label="variance_ratio f")
        ax.plot(t, r["cusum_high"], lw=0.6, label="cusum_high")
        ax.plot(t, r["cusum_low"], lw=0.6, label="cusum_low")
        ax.set_yscale("symlog")
        ax.set_ylabel(f"{p}\nstatistics")
        ax.legend(**side)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "timeline.png", dpi=90)
    plt.close(fig)

    def cycle_j(m: dict, key: str) -> list[float]:
        return [sum(m[f"c{c + 1} {e}"][key] for e in EVENT_NAMES) for c in range(cycles)]

    fig, ax = plt.subplots(figsize=(9.5, 3.5))
    x = np.arange(1, cycles + 1)
    ax.bar(x - 0.27, cycle_j(metrics["default"], "J_without"), 0.27, color="0.6",
           label="without control")
    for i, p in enumerate(runs):
        ax.bar(x + i * 0.27, cycle_j(metrics[p], "J_with"), 0.27, label=p)
    ax.set_xlabel("cycle")
    ax.set_ylabel("J summed over the 4 events (V²)")
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(out / "j_per_cycle.png", dpi=100)
    plt.close(fig)

    elapsed = time.perf_counter() - t_start
    lines = ["# Direction reversals (FMUs, fmpy)", "",
             f"Plant `CMMPlant_{preset}.fmu`, seed {seed}. Program: {prog.describe()}.", "",
             "## J per cycle (sum over the four events) and improvement", ""]
    rows = []
    jw = cycle_j(metrics["default"], "J_without")
    for c in range(cycles):
        row = [c + 1, f"{jw[c]:.4f}"]
        for p in runs:
            jc = cycle_j(metrics[p], "J_with")[c]
            vals = [metrics[p][f"c{c + 1} {e}"]["J_improvement"] for e in EVENT_NAMES]
            row += [f"{jc:.4f}", f"{100 * (1 - jc / jw[c]):.1f}%",
                    f"{100 * min(vals):.1f}%"]
        rows.append(row)
    hdr = ["cycle", "J without"]
    for p in runs:
        hdr += [f"J {p}", f"improvement {p}", f"worst event {p}"]
    lines += cosim.md_table(hdr, rows)
    lines += ["", "## Reversals: detection and transient mode", "",
              f"Detection = first `abrupt_change` within {DETECTION_WINDOW} samples of the "
              "first sample of the reversed move (the signalled direction change counts); "
              "transient = samples from the reversal until `mode` is 1 again.", ""]
    rrows = []
    for p, (rv, fa) in stats.items():
        delays = [x["delay"] for x in rv]
        detected = [d for d in delays if d >= 0]
        tr = [x["transient"] for x in rv]
        n_flags = int(np.count_nonzero(runs[p]["abrupt_change"] > 0.5))
        rrows.append([p, len(rv), len(detected),
                      f"{min(detected)}-{max(detected)}" if detected else "n/a",
                      f"{min(tr)}-{max(tr)}" if tr else "n/a",
                      sum(1 for x in tr if x > 0), n_flags, fa])
    lines += cosim.md_table(["parameters", "reversals", "detected", "delay (samples)",
                             "transient (samples)", "reversals with a transient",
                             "abrupt_change samples", "flags outside reversals"], rrows)
    lines += ["", f"Run time: {elapsed:.1f} s."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
