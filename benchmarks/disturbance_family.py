"""The ``disturbance`` scenario over family plants (Python harness, dask LocalCluster).

For each family plant (:mod:`plant_models.family`, extension held at its
start value), :func:`scenarios.disturbance.run_plant` with the controller
defaults: the vibration power of every 1-s window at rest and at constant
speed, feedback against the feed-forward alone, under the floor vibration
and the probe touches.  Prints the p0 / p10 / median of the power reduction
``1 - P_fb / P_ff`` over all windows and over each plant's median, and the
windows with ``P_fb > 1.1 P_ff`` (the issue's safety bound).

Usage::

    python benchmarks/disturbance_family.py --plants 1000:1024 [--short] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller import ControllerParameters  # noqa: E402
from plant_models.family import draw_family_plant  # noqa: E402
from scenarios.disturbance import run_plant  # noqa: E402


def one(index: int, short: bool = False) -> dict:
    """Disturbance runs on family plant ``index`` (noise seed = index)."""
    pp = draw_family_plant(index).plant_parameters(seed=index)
    r = run_plant(pp, ControllerParameters(), seed=index, short=short)
    r["index"] = index
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="1000:1024")
    ap.add_argument("--short", action="store_true")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    lo, hi = (int(v) for v in a.plants.split(":"))
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cl, \
            Client(cl) as client:
        res = client.gather(client.map(one, list(range(lo, hi)), short=a.short, pure=False))
    red = np.concatenate([r["reduction"] for r in res])
    per_plant = np.array([np.median(r["reduction"]) for r in res])
    worse = int(np.sum(red < -0.1))
    q = lambda v: " / ".join(f"{100 * np.percentile(v, p):.1f}%" for p in (0, 10, 50))  # noqa: E731
    print(f"{len(res)} plants, {len(red)} windows: reduction p0 / p10 / median {q(red)}; "
          f"per-plant median {q(per_plant)}; windows with P_fb > 1.1 P_ff: {worse}; "
          f"correction at its limit max {100 * max(r['sat_fraction'] for r in res):.2f}%")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
