"""Scenario ``forgetting``: J improvement against forgetting factor and travel speed.

The paper leaves open (section 4) how the forgetting factor should be chosen.
This scenario runs the Table 2 experiment (:mod:`scenarios.table2` protocol:
two cycles of the standard program, the last measured) through the FMUs for
every forgetting factor of :data:`FORGETTING` and travel speed of
:data:`SPEEDS` (the command amplitude of the moves), with the controller's
defaults otherwise, at the three arm presets.

The best forgetting factor per speed is the one with the largest mean J
improvement over the presets and events (ties: the larger factor); the
worst event and the largest motion delay are reported beside it.

Written under ``results/forgetting/``: ``forgetting.csv`` (speed,
forgetting, preset: J improvement of every event, mean, worst, largest motion
delay), ``best_forgetting.csv`` and ``best_forgetting.json`` (the table a
user can load: per speed the best factor and its figures, and the default's),
``forgetting.png``, ``summary.md``.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from scenarios import cosim
from scenarios.closed_loop import repeat_program
from scenarios.metrics import EVENT_NAMES, compare_runs
from scenarios.motion import MotionProgram

__all__ = ["FORGETTING", "SPEEDS", "best_per_speed", "run"]

#: Forgetting factors of the study (0.90 to 0.999; 0.99 is the paper's,
#: 0.998 the project default).
FORGETTING: tuple[float, ...] = (0.90, 0.95, 0.98, 0.99, 0.995, 0.998, 0.999)
#: Travel speeds: command amplitude of the moves (V).
SPEEDS: tuple[float, ...] = (0.5, 1.0, 1.5)


def best_per_speed(table: list[dict]) -> list[dict]:
    """Best forgetting factor per speed.

    Parameters
    ----------
    table : list of dict
        Rows with ``speed_V``, ``forgetting``, ``preset``,
        ``J_improvement_mean`` (mean over the events of that preset),
        ``J_improvement_worst``, ``motion_delay_max_s``.

    Returns
    -------
    list of dict
        Per speed (ascending): ``speed_V``, ``best_forgetting``,
        ``J_improvement_mean`` (mean over presets), ``J_improvement_worst``
        (worst event over presets), ``motion_delay_max_s``, and the same three
        figures of every factor under ``by_forgetting``.
    """
    out = []
    for s in sorted({r["speed_V"] for r in table}):
        by = {}
        for f in sorted({r["forgetting"] for r in table if r["speed_V"] == s}):
            rows = [r for r in table if r["speed_V"] == s and r["forgetting"] == f]
            by[f] = {"J_improvement_mean": float(np.mean([r["J_improvement_mean"] for r in rows])),
                     "J_improvement_worst": float(np.min([r["J_improvement_worst"] for r in rows])),
                     "motion_delay_max_s": float(np.max([r["motion_delay_max_s"] for r in rows]))}
        finite = {f: v for f, v in by.items() if np.isfinite(v["J_improvement_mean"])}
        best = max(finite, key=lambda f: (finite[f]["J_improvement_mean"], f)) if finite else None
        row = {"speed_V": s, "best_forgetting": best}
        row.update(by[best] if best is not None else
                   {"J_improvement_mean": float("nan"), "J_improvement_worst": float("nan"),
                    "motion_delay_max_s": float("nan")})
        row["by_forgetting"] = {repr(f): v for f, v in by.items()}
        out.append(row)
    return out


def _json_safe(obj):
    """NaN -> None (strict JSON), recursively."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


@cosim.run_doc("Run the forgetting-factor study through the FMUs and write its results.",
               short="Two factors, one speed, the mid preset, short moves, one cycle (for tests).",
               progress="Progress bar on stderr.")
def run(dist: Path = Path("dist"), out: Path = Path("results/forgetting"), short: bool = False,
        seed: int = 0, cycles: int = 2, show_progress: bool = True) -> str:
    from controller import ControllerParameters

    plt, out, t_start = cosim.start_run(out)
    if short:
        cycles = 1
    factors = (0.95, 0.998) if short else FORGETTING
    speeds = (1.0,) if short else SPEEDS
    presets = ("mid",) if short else tuple(cosim.PLANT_FMUS)
    default_f = ControllerParameters.preset("default").forgetting
    jobs = [(s, p, f) for s in speeds for p in presets for f in factors]
    table: list[dict] = []
    without: dict[tuple[float, str], dict] = {}
    programs = {}
    for s in speeds:
        programs[s] = repeat_program(MotionProgram.standard(speed=s, short=short), cycles)
    for s, p, f in cosim.progress(jobs, len(jobs), "forgetting", enabled=show_progress):
        prog, events = programs[s]
        h = prog.sample_period
        if (s, p) not in without:
            without[(s, p)] = cosim.run_uncontrolled(dist, p, prog.u_ref, h, seed)
        w = without[(s, p)]
        try:
            r = cosim.run_controlled(dist, p, prog.u_ref, prog.direction, h,
                                     cosim.controller_start_values("default", forgetting=f),
                                     seed=seed, record=())
            m = compare_runs(w["y"], r["y"], w["velocity"], r["velocity"], events, h)
            jv = [m[e]["J_improvement"] for e in EVENT_NAMES]
            delay = float(np.nanmax([m[e]["motion_delay"] for e in EVENT_NAMES]))
        except cosim.CosimError:
            # a controller FMU error (e.g. a diverged run) counts as no result
            jv, delay = [float("nan")] * len(EVENT_NAMES), float("nan")
        row = {"speed_V": s, "forgetting": f, "preset": p}
        row.update({f"J_improvement {e}": v for e, v in zip(EVENT_NAMES, jv)})
        row.update({"J_improvement_mean": float(np.mean(jv)),
                    "J_improvement_worst": float(np.min(jv)), "motion_delay_max_s": delay})
        table.append(row)
    cosim.write_csv(out / "forgetting.csv", {k: [r[k] for r in table] for k in table[0]})
    best = best_per_speed(table)
    flat = [{k: v for k, v in b.items() if k != "by_forgetting"} for b in best]
    for b, fl in zip(best, flat):
        d = b["by_forgetting"].get(repr(default_f))
        fl["default_forgetting"] = default_f
        fl["default_J_improvement_mean"] = d["J_improvement_mean"] if d else float("nan")
    cosim.write_csv(out / "best_forgetting.csv", {k: [r[k] for r in flat] for k in flat[0]})
    (out / "best_forgetting.json").write_text(json.dumps(
        {"description": "best forgetting factor per travel speed (command amplitude, V): "
                        "largest mean J improvement over the arm presets "
                        f"{list(presets)} and the four Table 2 events, controller defaults "
                        "otherwise",
         "presets": list(presets), "forgetting_factors": list(factors),
         "table": _json_safe(best)}, indent=2, allow_nan=False))

    fig, ax = plt.subplots(figsize=(8.5, 4))
    for b in best:
        fs = sorted(float(f) for f in b["by_forgetting"])
        ax.plot(fs, [100 * b["by_forgetting"][repr(f)]["J_improvement_mean"] for f in fs], "o-",
                label=f"{b['speed_V']:g} V")
    ax.axvline(default_f, color="0.7", lw=0.8, ls="--", label=f"default {default_f:g}")
    ax.set_xlabel("forgetting factor")
    ax.set_ylabel("mean J improvement (%)")
    ax.set_title("J improvement against forgetting factor and travel speed")
    ax.legend(title="travel speed", loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(out / "forgetting.png", dpi=100)
    plt.close(fig)

    elapsed = time.perf_counter() - t_start
    pct = lambda v: "n/a" if not np.isfinite(v) else f"{100 * v:.1f}%"  # noqa: E731
    lines = ["# Forgetting factor against travel speed (FMUs, fmpy)", "",
             f"Controller defaults with `forgetting` varied; presets {', '.join(presets)}; "
             f"Table 2 program at each speed, {cycles} cycles, the last measured; seed {seed}.", "",
             "## Mean J improvement (over presets and events)", ""]
    hdr = ["speed (V)"] + [f"{f:g}" for f in factors]
    lines += cosim.md_table(hdr, [[f"{b['speed_V']:g}"] + [
        pct(b["by_forgetting"][repr(f)]["J_improvement_mean"]) for f in factors] for b in best])
    lines += ["", "## Best forgetting factor per speed (`best_forgetting.csv` / `.json`)", ""]
    lines += cosim.md_table(
        ["speed (V)", "best forgetting", "mean J improvement", "worst event",
         "max motion delay (ms)", f"default {default_f:g}: mean J improvement"],
        [[f"{fl['speed_V']:g}",
          "n/a" if fl["best_forgetting"] is None else f"{fl['best_forgetting']:g}", pct(fl["J_improvement_mean"]),
          pct(fl["J_improvement_worst"]), f"{1e3 * fl['motion_delay_max_s']:.1f}",
          pct(fl["default_J_improvement_mean"])] for fl in flat])
    lines += ["", f"Run time: {elapsed:.1f} s ({len(jobs)} controlled co-simulations)."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
