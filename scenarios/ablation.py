"""Scenario ``ablation``: from the paper's algorithm to the defaults, one addition at a time.

The ``paper`` preset is the published algorithm after the errata
(:data:`controller.parameters.PRESETS`); the defaults add the project's
changes.  This scenario starts at the paper preset and adds them one at a
time, cumulatively, in the order of :data:`STEPS`; the last step is the
defaults exactly (checked).  Each configuration runs the Table 2 experiment
(start and stop of a +X and a -X move, the program repeated ``cycles``
times, the last cycle measured) at the three arm presets through the FMUs,
and J per event (eq. 16, the 256 samples after the event) is compared with
the uncontrolled plant: a reader sees what each addition buys.

Written under ``results/ablation/``: ``ablation.csv`` (one row per step,
arm preset and event: J without and with control, improvement,
peak-to-peak, settling, motion delay), ``ablation.png`` (mean J improvement
per step and arm) and ``summary.md``.

The same steps and the leave-one-out set on the plant family, through the
FMUs with the campaign runner (one ``[variants]`` entry per configuration,
:func:`family_spec`; ``campaigns/ablation_family.toml`` is its 40-plant
instance)::

    python -m sac_fmu.campaign.ablation family [--plants 40] [--workers 2]

writes ``results/ablation-family/``: the spec it ran, the campaign's folder
(``campaign/``: ``results.csv``, ``summary.md``; an interrupted run resumes)
and ``summary.md``, the p10 and median of J improvement against no control
and against the feed-forward alone per step, cold and warm, with the commit
the figures are for.  ``python -m sac_fmu.campaign.ablation spec`` prints the spec
(to regenerate ``campaigns/ablation_family.toml`` after a change of
:data:`STEPS` or of the family).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from scenarios import cosim
from scenarios.closed_loop import standard_cycles
from scenarios.metrics import EVENT_NAMES, compare_runs

__all__ = ["STEPS", "DEFAULTS_STEP", "ablation_steps", "leave_one_out", "family_variants", "family_aliases",
           "family_spec", "run"]

#: The project's additions, in the order they are added to the paper preset:
#: (label, what it is, parameter values it sets).  Cumulative; after the last
#: one the parameters equal the defaults.
STEPS: tuple[tuple[str, str, Mapping[str, Any]], ...] = (
    ("paper", "the published algorithm after the errata", {}),
    ("+ increment model", "ARX on du = u(t) - u(t-1) instead of u (B(1) = 0 exactly)",
     {"increment_model": True}),
    ("+ estimation windows", "estimate only 300 samples after each move event",
     {"estimation_window": 300}),
    ("+ identifiability freeze", "estimation frozen while the information matrix is "
     "not informative", {"supervise_identifiability": True}),
    ("+ direction memory", "a model per travel direction, restored on a reversal",
     {"direction_memory": True}),
    ("+ stability check", "closed-loop poles of model + law checked on every rebuild",
     {"stability_check": True}),
    ("+ transient end test", "transient ends on the 2-step prediction test (40-400 samples) "
     "instead of a fixed 100", {"transient_min_samples": 40, "transient_max_samples": 400}),
    ("+ correction limit", "abs(u_c) <= 0.5 V; 20 samples at the bound = divergence",
     {"correction_limit": 0.5}),
    ("+ stuck / mean-step monitors", "stuck measurement and measurement-mean step",
     {"stuck_samples": 5, "mean_step_threshold": 0.0015}),
    ("+ multi-move horizon", "GPC: N_p 20, 5 control moves (absolute R 0.05)",
     {"horizon": 20, "control_horizon": 5}),
    ("+ relative weight", "R = 3 x sum g_i^2 of the model", {"relative_weight": True,
                                                              "control_weight": 3.0}),
    ("+ reference ramp", "40-sample (100 ms) moving average of u_ref before eq. (15)",
     {"shaping_samples": 40}),
    ("+ forgetting 0.998", "lambda 0.99 -> 0.998", {"forgetting": 0.998}),
    ("+ model interval 32", "model in use renewed every 32 samples while estimating",
     {"model_interval": 32}),
    ("+ order pinned at 12", "n_max = n_init = 12, decreases after 100000 "
     "indications (the robust boundary and the excitation gate on, inert while the order "
     "is held)",
     {"n_max": 12, "n_init": 12, "order_persistence_down": 100000, "order_robust": True,
      "order_excitation": True}),
    ("+ safety supervisor (= defaults)", "authority of the correction: dropped when it "
     "hurts, back only on a model that predicts", {"safety": True}),
)
#: The label of the last step (the defaults).
DEFAULTS_STEP: str = STEPS[-1][0]

#: Arm presets (plant FMUs).
ARMS: tuple[str, ...] = ("retracted", "mid", "extended")


def ablation_steps() -> list[tuple[str, str, Any]]:
    """The cumulative configurations of :data:`STEPS`.

    Returns
    -------
    list of (label, description, ControllerParameters)
        The first is ``PRESETS["paper"]``, the last equals ``PRESETS["default"]``.

    Raises
    ------
    RuntimeError
        If the last configuration is not the defaults (a default changed
        without this table).
    """
    from controller.parameters import PRESETS

    params = PRESETS["paper"]
    out = []
    for label, text, values in STEPS:
        params = params.replace(**dict(values))
        out.append((label, text, params))
    if out[-1][2] != PRESETS["default"]:
        diff = {k: (v, PRESETS["default"].as_dict()[k]) for k, v in out[-1][2].as_dict().items()
                if v != PRESETS["default"].as_dict()[k]}
        raise RuntimeError(f"the last ablation step must equal the defaults; differs in "
                           f"(step value, default) {diff}")
    return out


def leave_one_out() -> list[tuple[str, Any]]:
    """The defaults with one addition of :data:`STEPS` taken back to the paper's value.

    Returns
    -------
    list of (label, ControllerParameters)
        ``"defaults"`` first, then ``"- <addition>"`` for each step after the first.
    """
    from controller.parameters import PRESETS

    paper = PRESETS["paper"].as_dict()
    out = [("defaults", PRESETS["default"])]
    for label, _, values in STEPS[1:]:
        name = label.lstrip("+ ").split(" (= defaults)")[0]
        out.append((f"- {name}", PRESETS["default"].replace(**{k: paper[k] for k in values})))
    return out


#: The family campaign the ablation's plants come from (its ``[plant]`` table is reused).
FAMILY_SPEC = Path(__file__).resolve().parents[1] / "campaigns" / "family.toml"
#: The committed 40-plant family ablation (:func:`family_spec` with the defaults).
FAMILY_ABLATION_SPEC = FAMILY_SPEC.with_name("ablation_family.toml")


def family_variants() -> list[tuple[str, str, dict[str, Any]]]:
    """The ablation as campaign variants: the cumulative steps, then leave-one-out.

    Returns
    -------
    list of (name, preset, overrides)
        A cumulative step is the ``paper`` preset with the values of every
        step up to it; a leave-one-out entry is the ``default`` preset with
        that step's parameters at the paper preset's values.  A
        leave-one-out entry equal to a cumulative step (``defaults`` is the
        last step; the defaults without the last addition are the step
        before it) is left out: :func:`family_aliases` names it.
    """
    return _family_configs()[0]


def family_aliases() -> dict[str, str]:
    """Leave-one-out entries left out of :func:`family_variants`: name -> the equal step."""
    return _family_configs()[1]


def _family_configs() -> tuple[list[tuple[str, str, dict[str, Any]]], dict[str, str]]:
    from controller.parameters import PRESETS

    steps = ablation_steps()  # the last step is the defaults (raises otherwise)
    out: list[tuple[str, str, dict[str, Any]]] = []
    acc: dict[str, Any] = {}
    for label, _, values in STEPS:
        acc.update(values)
        out.append((label, "paper", dict(acc)))
    seen = {p: label for label, _, p in steps}
    paper = PRESETS["paper"].as_dict()
    aliases = {}
    for (label, params), (_, _, values) in zip(leave_one_out()[1:], STEPS[1:]):
        if params in seen:
            aliases[label] = seen[params]
            continue
        seen[params] = label
        out.append((label, "default", {k: paper[k] for k in values}))
    return out, aliases


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str)):
        return json.dumps(v) if not isinstance(v, float) else repr(float(v))
    raise TypeError(f"a variant value must be a bool, int, float or str, got {v!r}")


def family_spec(plants: int = 40, family_seed: int = 0,
                only: Sequence[str] | None = None) -> str:
    """The family ablation as a campaign spec (TOML text).

    The plants of ``campaigns/family.toml`` (its ``[plant]`` table, verbatim:
    the family's ranges), the Table 2 motion program twice (cycle 1 cold,
    cycle 2 warm), plant noise seed 0, and one ``[variants]`` entry per
    configuration of :func:`family_variants`.  No ramp baseline
    (``ramp_samples = [1]``): the ablation compares the controller's
    configurations, against no control and against their own feed-forward.

    Parameters
    ----------
    plants : int
        Plants of the family (indices 0 .. plants - 1), >= 1.
    family_seed : int
        The family seed (0: the tuning plants), >= 0.
    only : sequence of str, optional
        Run only these configurations (names of :func:`family_variants`), in
        this order (the campaign's run order): a subset run first; the full
        spec resumes it (a run's id does not depend on the variant's name or
        on the other variants).
    """
    if isinstance(plants, bool) or not isinstance(plants, int) or plants < 1:
        raise ValueError(f"plants must be an integer >= 1, got {plants!r}")
    if isinstance(family_seed, bool) or not isinstance(family_seed, int) or family_seed < 0:
        raise ValueError(f"family_seed must be an integer >= 0, got {family_seed!r}")
    text = FAMILY_SPEC.read_text()
    plant = text[text.index("\n[plant]\n") + 1:].rstrip() + "\n"
    variants = family_variants()
    if only is not None:
        names = [n for n, _, _ in variants]
        bad = [n for n in only if n not in names]
        if bad:
            raise ValueError(f"unknown ablation configuration(s) {bad}; expected names of "
                             f"{names}")
        by = {v[0]: v for v in variants}
        variants = [by[n] for n in dict.fromkeys(only)]  # in the order asked (run order)
    lines = [
        "# The ablation on the plant family: from the paper preset to the defaults, one",
        "# project addition at a time (cumulative, preset \"paper\"), then the defaults with",
        "# one addition taken back to the paper's value (leave one out, preset \"default\").",
        "# Generated by `python -m sac_fmu.campaign.ablation spec` from scenarios/ablation.py",
        "# STEPS and the [plant] table of campaigns/family.toml: regenerate, do not edit.",
        "#   python -m sac_fmu.campaign.ablation family --workers 2   (runs it, writes the table)",
        "#   sac-fmu campaign campaigns/ablation_family.toml --workers 2",
        "[campaign]",
        'name = "ablation_family"',
        f'description = "the ablation\'s {len(variants)} configurations on {plants} family plants, '
        'cold and warm"',
        'plant_fmu = "CMMPlant.fmu"',
        "cycles = 2",
        "seeds = [0]",
        f"plants = {plants}",
        f"family_seed = {family_seed}",
        "timeout = 600",
        "",
        "[motion]",
        "speed = 1.0",
        "move = 1.5",
        "rest = 1.5",
        "lead = 0.25",
        "",
        "[baseline]",
        "ramp_samples = [1]",
        "",
        "[controller]",
        'preset = "default"',
        "",
        "[variants]",
    ]
    for name, preset, values in variants:
        cells = [f"preset = {_toml_value(preset)}"]
        cells += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
        lines.append(f"{json.dumps(name)} = {{ {', '.join(cells)} }}")
    return "\n".join(lines) + "\n\n" + plant


@cosim.run_doc("Run the ablation through the FMUs and write its results.",
               short="Short moves and rests, one cycle, the mid arm only and no leave-one-out "
                     "table (for tests).")
def run(dist: Path = Path("dist"), out: Path = Path("results/ablation"), short: bool = False,
        seed: int = 0, cycles: int = 2, show_progress: bool = True) -> str:
    plt, out, t_start = cosim.start_run(out)
    one, prog, events, cycles = standard_cycles(short, cycles)
    h = prog.sample_period
    steps = ablation_steps()
    loo = [] if short else leave_one_out()
    arms = ("mid",) if short else ARMS
    capacity = cosim.controller_capacity(dist)
    rows: list[dict[str, Any]] = []
    mean_j: dict[tuple[str, str], float] = {}
    for arm in arms:
        without = cosim.run_uncontrolled(dist, arm, prog.u_ref, h, seed)
        configs = [(lab, p) for lab, _, p in steps] + [(lab, p) for lab, p in loo[1:]]
        for label, params in configs:
            if params.n_max > capacity:
                raise ValueError(f"step {label!r} needs n_max = {params.n_max}, the controller "
                                 f"FMU of {dist} has capacity {capacity}")
            c = cosim.run_controlled(dist, arm, prog.u_ref, prog.direction, h, params.as_dict(),
                                     seed=seed, record=("u_c",),
                                     label=f"ablation {arm:9s} {label[:24]:24s}"
                                     if show_progress else None)
            m = compare_runs(without["y"], c["y"], without["velocity"], c["velocity"], events, h)
            for e in EVENT_NAMES:
                rows.append({"step": label, "preset": arm, "event": e,
                             **{k: m[e][k] for k in ("J_without", "J_with", "J_improvement",
                                                     "p2p_improvement", "settling_improvement",
                                                     "motion_delay")}})
            mean_j[(label, arm)] = float(np.mean([m[e]["J_improvement"] for e in EVENT_NAMES]))
    cosim.write_csv(out / "ablation.csv", {k: [r[k] for r in rows] for k in rows[0]})

    labels = [s[0] for s in steps]
    fig, ax = plt.subplots(figsize=(11, 4.5))
    x = np.arange(len(labels))
    for i, arm in enumerate(arms):
        v = [100 * max(mean_j[(lab, arm)], -1.0) for lab in labels]
        ax.bar(x + (i - 1) * 0.27, v, width=0.27, label=arm)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("mean J improvement (%), clipped at -100")
    ax.axhline(0, color="k", lw=0.6)
    ax.legend(fontsize=8)
    ax.set_title("From the paper's algorithm to the defaults, one addition at a time")
    fig.tight_layout()
    fig.savefig(out / "ablation.png", dpi=100)
    plt.close(fig)

    by = {(r["step"], r["preset"], r["event"]): r for r in rows}
    lines = ["# Ablation: the paper's algorithm to the defaults, one addition at a time "
             "(FMUs, fmpy)", "",
             f"Motion program: {one.describe()}; {cycles} cycle(s), the last measured; plant "
             f"seed {seed}. Each row adds one change to the row above (cumulative); the first "
             "row is the `paper` preset, the last the defaults. J improvement per event "
             "(eq. 16, 256 samples) against the uncontrolled plant.", ""]
    for arm in arms:
        lines += [f"## {arm}", ""]
        trows = []
        for label, text, _ in steps:
            v = [100 * by[(label, arm, e)]["J_improvement"] for e in EVENT_NAMES]
            trows.append([label] + [f"{x:.1f}%" for x in v] + [f"{np.mean(v):.1f}%",
                          f"{1e3 * np.nanmax([by[(label, arm, e)]['motion_delay'] for e in EVENT_NAMES]):.1f}"])
        lines += cosim.md_table(["step"] + list(EVENT_NAMES) + ["mean", "max delay (ms)"], trows)
        lines += [""]
    lines += ["## Leave one out: the defaults without one addition", "",
              "(not in a short run)", ""] if not loo else [
              "## Leave one out: the defaults without one addition", "",
              "Each row is the defaults with one addition taken back to the paper's value "
              "(mean J improvement over the four events, and the worst event).", ""]
    lrows = []
    for label, _ in loo:
        key = DEFAULTS_STEP if label == "defaults" else label
        cells = [label]
        for arm in arms:
            v = [100 * by[(key, arm, e)]["J_improvement"] for e in EVENT_NAMES]
            cells += [f"{np.mean(v):.1f}%", f"{min(v):.1f}%"]
        lrows.append(cells)
    if lrows:
        lines += cosim.md_table(["configuration"] + [f"{a} {w}" for a in arms
                                                     for w in ("mean", "worst")], lrows)
    lines += ["", "## The steps", ""]
    lines += cosim.md_table(["step", "what it adds", "parameters"],
                            [[lab, text, ", ".join(f"`{k}` {v}" for k, v in vals.items()) or "-"]
                             for lab, text, vals in STEPS])
    lines += ["", "The same configurations on the plant family (p10 and median of J improvement "
              "against no control and against the feed-forward, cold and warm): "
              "`python -m sac_fmu.campaign.ablation family` (results/ablation-family/summary.md).",
              "", f"Run time: {time.perf_counter() - t_start:.1f} s."]
    summary = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(summary)
    return summary
