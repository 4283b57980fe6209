"""Campaign results: ``results.csv`` (and ``results.parquet``), ``summary.md``, plots.

One row per run and event (per cycle); a failed run has one row with its
status and empty metrics.  Rows follow the campaign order (the spec's
expansion), so the same spec gives the same file whatever the number or
order of workers; ``wall_time`` is the only column that differs between two
executions.
"""
from __future__ import annotations

import csv
import math
import shlex
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from .runner import METRIC_COLUMNS
from .spec import RunSpec

__all__ = ["result_rows", "write_csv", "write_parquet", "distribution", "write_summary",
           "variant_table", "variant_markdown", "VARIANT_HEADER", "write_disturbance_summary",
           "QUANTILES"]

#: Quantiles of the summary's distribution table (besides the minimum).
QUANTILES: tuple[float, ...] = (0.05, 0.10, 0.50)


def result_rows(runs: Sequence[RunSpec], results: Mapping[str, dict]) -> list[dict]:
    """Rows of every run of ``runs`` found in ``results`` (campaign order).

    Returns
    -------
    list of dict
        ``run``, the run's labels, then :data:`METRIC_COLUMNS`.
    """
    rows = []
    for r in runs:
        res = results.get(r.id)
        if res is None:
            continue
        base = {"run": r.id, **r.labels}
        tail = {"wall_time": res["wall_time"], "status": res["status"]}
        if res["status"] == "ok" and res["rows"]:
            for m in res["rows"]:
                extra = {c: v for c, v in m.items() if c not in METRIC_COLUMNS}
                rows.append({**base, **{c: m.get(c) for c in METRIC_COLUMNS[:-2]}, **extra,
                             **tail})
        else:
            empty = {c: (math.nan if c not in ("event", "phase") else "")
                     for c in METRIC_COLUMNS[:-2]}
            rows.append({**base, **empty, **tail})
    return rows


def _columns(rows: Sequence[dict]) -> list[str]:
    cols: dict[str, None] = {}
    for r in rows:
        for k in r:
            cols.setdefault(k, None)
    return list(cols)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "%.17g" % float(v)
    return str(v)


def write_csv(path: Path, rows: Sequence[dict]) -> None:
    """Write rows as CSV (numbers at full precision, ``nan`` for missing metrics)."""
    cols = _columns(rows)
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])


def write_parquet(path: Path, rows: Sequence[dict]) -> bool:
    """Write rows as Parquet if :mod:`pyarrow` is importable; True if written."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    cols = _columns(rows)
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        if all(isinstance(v, str) or v is None for v in vals):
            data[c] = pa.array(vals, type=pa.string())
        elif all(isinstance(v, bool) for v in vals):
            data[c] = pa.array(vals, type=pa.bool_())
        else:
            data[c] = pa.array([math.nan if v is None or isinstance(v, str) else float(v)
                                for v in vals], type=pa.float64())
    pq.write_table(pa.table(data), str(path))
    return True


def distribution(values: Iterable[float]) -> dict[str, float]:
    """``n``, ``min`` and the :data:`QUANTILES` of the finite values (numpy, linear)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    out = {"n": int(v.size), "min": float(v.min()) if v.size else math.nan}
    for q in QUANTILES:
        out[f"p{round(100 * q)}"] = float(np.quantile(v, q)) if v.size else math.nan
    return out


def _pct(v: float) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{100 * v:.1f}%"


def _ff_improvement(r: dict) -> float:
    jw, jf = r.get("J_without"), r.get("J_ff")
    if jw is None or jf is None or not (np.isfinite(jw) and np.isfinite(jf)) or jw == 0:
        return math.nan
    return 1.0 - jf / jw


def reproduce_command(spec_path: str, run: str, dist: str | None = None) -> str:
    """The command that reruns one run alone (``--dist`` when not the default)."""
    cmd = ["sac-fmu", "campaign", spec_path, "--only", run]
    if dist and Path(dist) != Path("dist"):
        cmd += ["--dist", str(dist)]
    return " ".join(shlex.quote(c) for c in cmd)



def _header(title: str, spec_path: str, runs: Sequence[RunSpec], rows: list[dict], kind: str,
            elapsed: float | None) -> tuple[list[dict], list[dict], list[str]]:
    """The ok and failed rows, and the first lines of a summary (title, counts, time)."""
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] != "ok"]
    n_runs = len({r["run"] for r in rows})
    lines = [title, "",
             f"Spec `{spec_path}`: {len(runs)} runs, {n_runs} recorded, "
             f"{len({r['run'] for r in failed})} failed; {len(ok)} {kind} rows."]
    if elapsed is not None:
        lines[-1] += f" This execution: {elapsed:.1f} s."
    return ok, failed, lines

def write_summary(out: Path, name: str, spec_path: str, runs: Sequence[RunSpec],
                  rows: Sequence[dict], elapsed: float | None = None, worst: int = 8,
                  plots: bool = True, dist: str | None = None) -> str:
    """Write ``summary.md`` (and the plots) for the rows of a campaign; return the text."""
    if any(r.get("segment") for r in rows):
        return write_disturbance_summary(out, name, spec_path, runs, rows, elapsed, worst,
                                         plots, dist)
    ok, failed, lines = _header(f"# Campaign `{name}`", spec_path, runs, rows, "event",
                                elapsed)
    wall = [r["wall_time"] for r in {r["run"]: r for r in rows}.values()
            if r["wall_time"] is not None and np.isfinite(r["wall_time"])]
    if wall:
        lines[-1] += f" Run wall time: median {np.median(wall):.2f} s, total {sum(wall):.0f} s."
    lines += ["", "J = sum of y^2 over the 256 samples after each event; improvement = "
              "1 - J/J_without (no controller); the feed-forward is the same controller FMU "
              "with enable_control = false; the ramp is the best linear reference ramp whose "
              "motion delay stays within the controller's in the same run.", "",
              "## Distribution over events", ""]
    metrics = [("improvement (with control vs none)", "improvement"),
               ("feed-forward alone vs none", "_ff"),
               ("with control vs feed-forward", "improvement_vs_ff"),
               ("best linear ramp vs none", "improvement_ramp")]
    tab = []
    for phase in ("cold", "warm", "all"):
        sel = [r for r in ok if phase == "all" or r["phase"] == phase]
        if not sel:
            continue
        for label, key in metrics:
            vals = [_ff_improvement(r) if key == "_ff" else r[key] for r in sel]
            d = distribution(vals)
            tab.append([phase, label, d["n"], _pct(d["min"]), _pct(d["p5"]), _pct(d["p10"]),
                        _pct(d["p50"])])
    lines += _md(["cycles", "J improvement", "events", "min", "p5", "p10", "median"], tab)
    if ok:
        md = [r["motion_delay"] for r in ok if np.isfinite(r["motion_delay"])]
        lim = sum(int(r["limit_samples"]) for r in ok)
        lines += ["", f"Largest motion delay: {1e3 * max(md):.1f} ms (median "
                  f"{1e3 * float(np.median(md)):.1f} ms). Samples with the correction at its "
                  f"limit in the event windows: {lim} of {256 * len(ok)} "
                  f"({100 * lim / (256 * len(ok)):.2f}%).", ""]
        lines += ["## Worst runs", "",
                  "The events with the lowest J improvement (one per run); each command "
                  "reruns that run alone.", ""]
        by_run: dict[str, dict] = {}
        for r in sorted(ok, key=lambda r: (r["improvement"] if np.isfinite(r["improvement"])
                                           else -math.inf)):
            by_run.setdefault(r["run"], r)
        label_cols = [c for c in runs[0].labels] if runs else []
        wrows = []
        for r in list(by_run.values())[:worst]:
            params = ", ".join(f"{c}={_short(r.get(c))}" for c in label_cols)
            wrows.append([r["run"], f"{r['event']} c{r['cycle']}", _pct(r["improvement"]),
                          _pct(r["improvement_vs_ff"]), _pct(r["improvement_ramp"]), params,
                          f"`{reproduce_command(spec_path, r['run'], dist)}`"])
        lines += _md(["run", "event", "improvement", "vs ff", "ramp", "parameters", "reproduce"],
                     wrows)
    lines += _variant_section(ok, runs)
    lines += _grid_section(ok, runs)
    lines += _fault_section(ok)
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += _md(["run", "status", "reproduce"],
                     [[r["run"], r["status"].replace("|", "/"),
                       f"`{reproduce_command(spec_path, r['run'], dist)}`"] for r in failed])
    if plots and ok:
        names = _plots(out, ok, [c for c in (runs[0].labels if runs else {})
                                 if c != "plant_index"])
        lines += ["", "## Plots", ""] + [f"![{n}]({n})" for n in names]
    text = "\n".join(lines) + "\n"
    (Path(out) / "summary.md").write_text(text)
    return text


def write_disturbance_summary(out: Path, name: str, spec_path: str, runs: Sequence[RunSpec],
                              rows: Sequence[dict], elapsed: float | None = None,
                              worst: int = 8, plots: bool = True, dist: str | None = None) -> str:
    """``summary.md`` (and ``reduction_ecdf.png``) of a ``[disturbance]`` campaign.

    Rows are 1-s windows (``segment`` rest or travel); the reduction is
    ``1 - P_with / P_ff`` against the same controller FMU with
    ``enable_control = false``; the safety bound is ``P_with <= 1.1 P_ff``.
    """
    ok, failed, lines = _header(f"# Campaign `{name}` (disturbance)", spec_path, runs, rows,
                                "window", elapsed)
    lines += ["", "Vibration power P = var(y) in 1-s windows at rest and at constant speed "
              "under floor vibration and probe touches (the `disturbance` scenario); "
              "reduction = 1 - P_with / P_ff, P_ff: the same controller FMU with "
              "enable_control = false. Safety bound per window: P_with <= 1.1 P_ff.", "",
              "## Distribution over windows", ""]
    tab = []
    for phase in ("cold", "warm", "all"):
        for seg in ("rest", "travel", "all"):
            sel = [r for r in ok if (phase == "all" or r["phase"] == phase)
                   and (seg == "all" or r["segment"] == seg)]
            if not sel:
                continue
            d = distribution(r["reduction"] for r in sel)
            bad = sum(1 for r in sel if not r["bound_ok"])
            tab.append([phase, seg, d["n"], _pct(d["min"]), _pct(d["p5"]), _pct(d["p10"]),
                        _pct(d["p50"]), bad])
    lines += _md(["cycles", "windows", "n", "min", "p5", "p10", "median",
                  "P_with > 1.1 P_ff"], tab)
    by_plant: dict[str, list[float]] = {}
    for r in ok:
        by_plant.setdefault(r["run"], []).append(r["reduction"])
    med = [float(np.median(v)) for v in by_plant.values()]
    if med:
        d = distribution(med)
        lim = sum(int(r["limit_samples"]) for r in ok)
        lines += ["", f"Per-run median reduction: min {_pct(d['min'])}, p10 {_pct(d['p10'])}, "
                  f"median {_pct(d['p50'])} over {d['n']} runs. Samples with the correction "
                  f"at its limit in the windows: {lim} of {400 * len(ok)} "
                  f"({100 * lim / (400 * len(ok)):.2f}%).", "",
                  "## Worst windows", "", "The lowest reduction (one window per run); each "
                  "command reruns that run alone.", ""]
        first: dict[str, dict] = {}
        for r in sorted(ok, key=lambda r: r["reduction"] if np.isfinite(r["reduction"])
                        else -math.inf):
            first.setdefault(r["run"], r)
        label_cols = [c for c in runs[0].labels] if runs else []
        wrows = []
        for r in list(first.values())[:worst]:
            params = ", ".join(f"{c}={_short(r.get(c))}" for c in label_cols)
            wrows.append([r["run"], f"{r['event']} c{r['cycle']}", _pct(r["reduction"]),
                          f"{r['P_with'] / r['P_ff']:.2f}", params,
                          f"`{reproduce_command(spec_path, r['run'], dist)}`"])
        lines += _md(["run", "window", "reduction", "P_with/P_ff", "parameters", "reproduce"],
                     wrows)
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += _md(["run", "status", "reproduce"],
                     [[r["run"], r["status"].replace("|", "/"),
                       f"`{reproduce_command(spec_path, r['run'], dist)}`"] for r in failed])
    if plots and ok:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for phase in ("cold", "warm"):
            for seg in ("rest", "travel"):
                v = np.sort([100 * r["reduction"] for r in ok if r["phase"] == phase
                             and r["segment"] == seg and np.isfinite(r["reduction"])])
                if v.size:
                    ax.step(v, np.arange(1, v.size + 1) / v.size, where="post",
                            label=f"{phase}, {seg}")
        ax.axvline(-10, color="r", lw=0.8, label="safety bound (1.1 x)")
        ax.set(xlabel="power reduction against the feed-forward (%)",
               ylabel="fraction of windows", xlim=(-100, 100))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(Path(out) / "reduction_ecdf.png", dpi=90)
        plt.close(fig)
        lines += ["", "## Plots", "", "![reduction_ecdf.png](reduction_ecdf.png)"]
    text = "\n".join(lines) + "\n"
    (Path(out) / "summary.md").write_text(text)
    return text


def _grid_section(ok: Sequence[dict], runs: Sequence[RunSpec]) -> list[str]:
    """J improvement per value of each grid parameter."""
    if not ok or not runs:
        return []
    out: list[str] = []
    for col in runs[0].swept:
        if col == "variant":
            continue  # its own section
        values = list(dict.fromkeys(r.labels[col] for r in runs))
        if len(values) < 2:
            continue
        if not out:
            out = ["", "## By swept parameter", "",
                   "J improvement with control against none over the events of each value "
                   "(warm cycles where there are any).", ""]
        tab = []
        for v in values:
            sel = [r for r in ok if r.get(col) == v]
            warm = [r for r in sel if r["phase"] == "warm"] or sel
            d = distribution(r["improvement"] for r in warm)
            mean = float(np.nanmean([r["improvement"] for r in warm])) if warm else math.nan
            tab.append([f"{col} = {_short(v)}", d["n"], _pct(mean), _pct(d["min"]),
                        _pct(d["p10"]), _pct(d["p50"]),
                        f"{1e3 * np.nanmax([r['motion_delay'] for r in warm]):.1f}"])
        out += _md(["value", "events", "mean", "min", "p10", "median", "max delay (ms)"], tab)
        out.append("")
    return out


def variant_table(rows: Sequence[dict], variants: Sequence[str]) -> list[list]:
    """Per variant and cycle phase: J improvement p10 / median against none and the feed-forward.

    Parameters
    ----------
    rows : sequence of dict
        Result rows (``status`` ok) with a ``variant`` column.
    variants : sequence of str
        The variants, in table order.

    Returns
    -------
    list of list
        One row per variant: name, runs, then for ``cold`` and ``warm`` the
        p10 and median of ``improvement`` (with control against none) and
        of ``improvement_vs_ff`` (against the same FMU's feed-forward alone)
        as fractions, then the largest motion delay (s) and the events worse
        than -2% against no control.
    """
    out = []
    for v in variants:
        sel = [r for r in rows if r.get("variant") == v]
        cells: list = [v, len({r["run"] for r in sel})]
        for phase in ("cold", "warm"):
            ph = [r for r in sel if r["phase"] == phase]
            for key in ("improvement", "improvement_vs_ff"):
                d = distribution(r[key] for r in ph)
                cells += [d["p10"], d["p50"]]
        md = [r["motion_delay"] for r in sel if np.isfinite(r["motion_delay"])]
        cells += [max(md) if md else math.nan,
                  sum(1 for r in sel if np.isfinite(r["improvement"]) and r["improvement"] < -0.02)]
        out.append(cells)
    return out


#: Header of :func:`variant_table` as Markdown columns.
VARIANT_HEADER = ("variant", "runs", "cold p10", "cold median", "cold vs ff p10",
                  "cold vs ff median", "warm p10", "warm median", "warm vs ff p10",
                  "warm vs ff median", "max delay (ms)", "events < -2%")


def variant_markdown(rows: Sequence[dict], variants: Sequence[str]) -> list[str]:
    """:func:`variant_table` as Markdown lines (percentages, delay in ms)."""
    tab = []
    for r in variant_table(rows, variants):
        tab.append([r[0], r[1], *(_pct(x) for x in r[2:10]),
                    "n/a" if not np.isfinite(r[10]) else f"{1e3 * r[10]:.1f}", r[11]])
    return _md(VARIANT_HEADER, tab)


def _variant_section(ok: Sequence[dict], runs: Sequence[RunSpec]) -> list[str]:
    """The variants side by side (specs with ``[variants]``)."""
    if not ok or not runs or "variant" not in runs[0].labels:
        return []
    variants = list(dict.fromkeys(r.labels["variant"] for r in runs))
    return ["", "## By variant", "",
            "J improvement over the events of each variant's runs: p10 and median against no "
            "control, and against the same controller FMU's feed-forward alone (vs ff).", "",
            *variant_markdown(ok, variants), ""]


def _fault_section(ok: Sequence[dict]) -> list[str]:
    """Recovery per fault (rows with a ``fault`` column)."""
    rows = [r for r in ok if r.get("fault")]
    if not rows:
        return []
    out = ["", "## Faults", "",
           "Recovered: every event window starting 2 s or more after the fault's end has "
           "|J_fault / J_ref - 1| <= 20%, and u within its limits.", ""]
    tab = []
    for name in dict.fromkeys(r["fault"] for r in rows):
        sel = [r for r in rows if r["fault"] == name]
        by_run = {r["run"]: r["recovered"] for r in sel}
        dev = [abs(r["fault_ratio"] - 1) for r in sel if r["fault_window"] == "after"]
        tab.append([name, f"{sum(by_run.values())}/{len(by_run)}",
                    _pct(float(np.median(dev))) if dev else "n/a",
                    _pct(max(dev)) if dev else "n/a"])
    out += _md(["fault", "runs recovered", "median abs(J/J_ref - 1) after",
                "worst abs(J/J_ref - 1) after"], tab)
    return out


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _md(header: Sequence[str], rows: Iterable[Sequence]) -> list[str]:
    out = ["| " + " | ".join(map(str, header)) + " |", "|" + " --- |" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return out


def _plots(out: Path, ok: Sequence[dict], params: Sequence[str]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, phase in zip(axes, ("cold", "warm")):
        sel = [r for r in ok if r["phase"] == phase]
        for label, get in (("with control", lambda r: r["improvement"]),
                           ("feed-forward alone", _ff_improvement),
                           ("best linear ramp", lambda r: r["improvement_ramp"])):
            v = np.sort([100 * get(r) for r in sel if np.isfinite(get(r))])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=label)
        ax.set_title(f"{phase} cycle{'s' if phase == 'warm' else ''}")
        ax.set_xlabel("J improvement against no control (%)")
        lo = min([100 * r["improvement"] for r in sel if np.isfinite(r["improvement"])] or [0])
        ax.set_xlim(max(lo - 5, -100), 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fraction of events")
    axes[1].legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(Path(out) / "ecdf.png", dpi=90)
    plt.close(fig)
    names.append("ecdf.png")
    numeric = [p for p in params if all(isinstance(r.get(p), (int, float)) for r in ok)]
    if numeric:
        ncol = min(4, len(numeric))
        nrow = math.ceil(len(numeric) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
        for ax, p in zip(axes.ravel(), numeric):
            for phase, mk in (("cold", "x"), ("warm", ".")):
                sel = [r for r in ok if r["phase"] == phase]
                ax.plot([r[p] for r in sel], [100 * r["improvement"] for r in sel], mk,
                        ms=3, alpha=0.6, label=phase)
            ax.set_xlabel(p, fontsize=8)
            ax.set_ylim(max(-100, ax.get_ylim()[0]), 100)
            ax.grid(alpha=0.3)
        for ax in axes.ravel()[len(numeric):]:
            ax.set_visible(False)
        axes[0][0].set_ylabel("J improvement (%)")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(Path(out) / "improvement_vs_parameters.png", dpi=90)
        plt.close(fig)
        names.append("improvement_vs_parameters.png")
    return names
