"""Why the ``paper`` preset gives what it gives: measured diagnostics of its runs.

Shared by the ``table2`` and ``baselines`` scenarios, which report the paper
preset beside the defaults.  From a recorded closed-loop run (the outputs
:data:`PAPER_RECORD` of the controller FMU) it measures what limits the
published algorithm on this plant:

- the weight ratio ``R / sum_{i=1..N_p} g_i^2`` of eq. (10) for the model in
  use while in control (``g_i`` = impulse response of the model, eq. 8:
  ``g_i = C A^(i-1) B``): eq. (10) is ``u_c = -sum g_i f_i / (sum g_i^2 + R)``,
  so with a ratio ``r`` its correction is ``1 / (1 + r)`` of the unweighted
  law's;
- the largest correction, the share of samples in control (``mode = 1``)
  and the number of changes of the order in use.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from scipy import signal

__all__ = ["paper_record", "weight_ratios", "diagnostics", "reason_lines"]


def paper_record(n_max: int) -> tuple[str, ...]:
    """Controller outputs to record for :func:`diagnostics` (model of order <= ``n_max``)."""
    return (("u_c", "mode", "order") + tuple(f"a[{i}]" for i in range(1, n_max + 1))
            + tuple(f"b[{i}]" for i in range(n_max)))


def weight_ratios(run: Mapping[str, np.ndarray], params: Any) -> np.ndarray:
    """``R / sum g_i^2`` of the model in use at each sample in control.

    Parameters
    ----------
    run : mapping
        Recorded run with the outputs of :func:`paper_record`.
    params : ControllerParameters
        The run's parameters (absolute weight: ``relative_weight`` False).

    Returns
    -------
    ndarray, shape (m,)
        One ratio per sample with ``mode = 1`` (inf where all ``g_i`` are 0).
    """
    if params.relative_weight:
        raise ValueError("weight_ratios needs an absolute weight (relative_weight False)")
    order = np.asarray(run["order"], dtype=int)
    mode = np.asarray(run["mode"]).astype(int)
    out = []
    last_key, last = None, np.inf
    imp = np.zeros(params.horizon + 1)
    imp[0] = 1.0
    for k in np.nonzero(mode == 1)[0]:
        n = int(order[k])
        a = np.array([run[f"a[{i}]"][k] for i in range(1, n + 1)])
        b = np.array([run[f"b[{i}]"][k] for i in range(n)])
        key = (n, a.tobytes(), b.tobytes())
        if key != last_key:
            if params.increment_model:
                b = np.convolve(b, [1.0, -1.0])     # model on du: B'(q) (1 - q^-1) on u
            # (8) g_i = C A^(i-1) B: the impulse response of q^-1 B(q) / A(q), i = 1..N_p
            g = signal.lfilter(np.concatenate(([0.0], b)), np.concatenate(([1.0], a)), imp)[1:]
            s = float(np.sum(g * g))
            last = params.control_weight / s if s > 0.0 else np.inf
            last_key = key
        out.append(last)
    return np.asarray(out)


def diagnostics(run: Mapping[str, np.ndarray], params: Any) -> dict[str, float]:
    """Measured figures of one run of the paper preset.

    Returns
    -------
    dict
        ``ratio_median``, ``ratio_p10`` (of :func:`weight_ratios`),
        ``u_c_max`` (V), ``in_control`` (share of samples with mode 1),
        ``order_changes``, ``order_min``, ``order_max``.
    """
    r = weight_ratios(run, params)
    order = np.asarray(run["order"], dtype=int)
    return {"ratio_median": float(np.median(r)) if len(r) else float("nan"),
            "ratio_p10": float(np.percentile(r, 10)) if len(r) else float("nan"),
            "u_c_max": float(np.max(np.abs(run["u_c"]))),
            "in_control": float(np.mean(np.asarray(run["mode"]) == 1)),
            "order_changes": int(np.count_nonzero(np.diff(order))),
            "order_min": int(order.min()), "order_max": int(order.max())}


def reason_lines(diag: Mapping[str, Mapping[str, float]], j_mean: Mapping[str, float],
                 presets: Sequence[str]) -> list[str]:
    """Markdown lines: what the paper preset gives and the measured reason.

    Parameters
    ----------
    diag : mapping preset -> :func:`diagnostics`
    j_mean : mapping preset -> mean J improvement (fraction)
    presets : sequence of str
        Arm presets, in table order.
    """
    pct = lambda v: f"{100 * v:.1f}%"  # noqa: E731
    rows = [f"| {p} | {pct(j_mean[p])} | {diag[p]['ratio_median']:.3g} | "
            f"{diag[p]['ratio_p10']:.3g} | {diag[p]['u_c_max']:.3g} | "
            f"{pct(diag[p]['in_control'])} | {diag[p]['order_min']}-{diag[p]['order_max']} "
            f"({diag[p]['order_changes']} changes) |" for p in presets]
    return [
        "## Why the `paper` preset gives what it gives", "",
        "The `paper` preset is the published algorithm after the errata, nothing added "
        "(docs/paper-fidelity.md). Measured on its runs above:", "",
        "| preset | mean J improvement | R / sum g_i^2, median in control | p10 | max abs(u_c) (V) "
        "| samples in control | order in use |",
        "| --- | --- | --- | --- | --- | --- | --- |", *rows, "",
        "- R = 0.05 is absolute in eq. (9); eq. (10) scales the unweighted correction by "
        "1 / (1 + R / sum g_i^2). On this plant's signal scale the model's gains over N_p = 4 "
        "are small (y in V of a 1 V/g accelerometer per V of a 50 mm/s/V servo), so the median "
        "ratio above makes the correction a small fraction of the law's: the feedback is weak, "
        "and J moves by a few points either way.",
        "- Where the ratio is low (the p10 column) the correction is strong, on a model whose "
        "order may change every few samples (n_init 2, N_f 3) and with no stability check of "
        "model + law. The `ablation` scenario adds the project's changes one at a time and "
        "shows what each one buys.",
        "- At the paper's signal scale (its uncontrolled J is 25.6-37.9 per event; this plant "
        "gives that at 3x the travel speed) the same R weighs much less against sum g_i^2: "
        "`python benchmarks/paper_scale.py` measures it and the paper preset there.",
    ]
