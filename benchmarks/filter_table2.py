"""Table 2 against the anti-aliasing filter: how the filter choice moves J.

Run: ``python benchmarks/filter_table2.py [--filters 2:butterworth 4:butterworth ...]
[--seed 0] [--cycles 2] [--no-control]``.  Prints a Markdown table.

For each filter (plant parameters ``filter_order`` and ``filter_type``, 50 Hz
cut-off) and each arm preset: the uncontrolled J of Table 2 per event (``J``
= sum of y^2 over the 256 samples after the event, measured y with bias and
noise, the last cycle of ``cycles`` repetitions of the standard motion
program) and, unless ``--no-control``, the project defaults' J improvement
per event and its mean (Python closed loop of
:func:`scenarios.closed_loop.run_events`, the same exchange as the FMUs').
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller.parameters import ControllerParameters  # noqa: E402
from plant_models import PRESETS, PlantParameters  # noqa: E402
from scenarios.closed_loop import run_events  # noqa: E402
from scenarios.metrics import EVENT_NAMES, performance_index  # noqa: E402


def _filter(text: str) -> tuple[int, str]:
    order, _, kind = text.partition(":")
    return int(order), kind or "butterworth"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--filters", type=_filter, nargs="+",
                    default=[(2, "butterworth"), (4, "butterworth"), (4, "bessel"),
                             (6, "butterworth")])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--no-control", action="store_true", help="uncontrolled J only")
    args = ap.parse_args()
    t0 = time.perf_counter()
    ctrl = None if args.no_control else ControllerParameters.preset("default")
    head = "| filter | preset | " + " | ".join(f"J0 {e}" for e in EVENT_NAMES) + " | J0 mean |"
    sep = "| --- | --- |" + " ---: |" * (len(EVENT_NAMES) + 1)
    if ctrl is not None:
        head += " " + " | ".join(f"J impr. {e}" for e in EVENT_NAMES) + " | mean J impr. |"
        sep += " ---: |" * (len(EVENT_NAMES) + 1)
    lines = [f"# Table 2 against the anti-aliasing filter (seed {args.seed}, "
             f"last of {args.cycles} cycles, J0 in V^2, defaults' J improvement)", "", head, sep]
    for order, kind in args.filters:
        for preset, e in PRESETS.items():
            p = PlantParameters(arm_extension=e, filter_order=order, filter_type=kind)
            r = run_events(p, ctrl, seed=args.seed, cycles=args.cycles)
            j0 = [performance_index(r["without"]["y"], r["events"][ev]) for ev in EVENT_NAMES]
            row = (f"| {order} {kind} | {preset} | " + " | ".join(f"{v:.3f}" for v in j0)
                   + f" | {np.mean(j0):.3f} |")
            if ctrl is not None:
                imp = [r["metrics"][ev]["J_improvement"] for ev in EVENT_NAMES]
                row += " " + " | ".join(f"{100 * v:.1f}%" for v in imp) + f" | {100 * np.mean(imp):.1f}% |"
            lines.append(row)
            print(lines[-1], file=sys.stderr)
    lines.append("")
    lines.append(f"({time.perf_counter() - t0:.0f} s)")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
