"""The Python harness of ``campaigns/disturbance.toml``: the same 4800 windows in 2 minutes.

The campaign co-simulates the FMUs (3.5-6.5 min on 2 workers); this script
runs the same experiment with the Python plant and controller, which give
the FMUs' outputs bit for bit (checked on the session-10 defaults: the same
28 windows above 1.1x, the worst at 5.36x, every ratio equal to 4 decimals).
Conditions as in the spec: family seed 0, plant noise seed 0 for every plant,
the floor vibration seeded by it (3 mg rms), 5 N probe touches, 2 cycles of
the disturbance program (0.25 s lead, 4 s moves and rests), the extension
held at its start.  Controller overrides (``--set name=value``) let a
variant be compared with the defaults before it is built.

Output: one line per plant (``index``, the 24 window ratios ``P_with /
P_ff``, cold then warm, in the order of :func:`scenarios.disturbance.windows`,
and the count above 1.1) and a total line; ``--compare FILE`` prints the
windows whose side of the 1.1 bound differs from an earlier output.

Usage::

    python benchmarks/disturbance_campaign.py --plants 0:200 [--set rest_control=true] > out.txt
    python benchmarks/disturbance_campaign.py --plants 1000:1200 --compare base.txt
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller import ControllerParameters  # noqa: E402

H = 0.0025
CYCLES = 2


def _value(name: str, text: str):
    """``text`` as the type of the default of controller parameter ``name``."""
    current = getattr(ControllerParameters(), name)
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ValueError(f"{name} must be true or false, got {text!r}")
        return text.lower() == "true"
    return type(current)(text)


def plant_windows(index: int, overrides: dict) -> tuple[int, list[float]]:
    """``(index, [P_with / P_ff per window])`` for family plant ``index`` (family seed 0)."""
    from controller import SupervisoryAdaptiveController
    from plant_models.family import draw_family_plant, family_plant_parameters
    from scenarios import disturbance as D
    from scenarios.closed_loop import repeat_program, run_closed_loop
    from scenarios.motion import MotionProgram

    one = MotionProgram.standard(speed=1.0, move=4.0, rest=4.0, lead=0.25, sample_period=H)
    prog, _ = repeat_program(one, CYCLES)
    n1, n = len(one.u_ref), len(prog.u_ref)
    dist = {"base_acceleration": D.floor_vibration(n, H, 0, rms=D.FLOOR_RMS),
            "probe_force": np.tile(D.probe_touches(one, D.TOUCH_FORCE), CYCLES)}
    pp = family_plant_parameters(draw_family_plant(index, 0).parameters, seed=0)
    p = ControllerParameters(**overrides)
    ff = run_closed_loop(pp, SupervisoryAdaptiveController(p.replace(enable_control=False)),
                         prog, record=("u_c",), disturbance=dist)
    fb = run_closed_loop(pp, SupervisoryAdaptiveController(p), prog, record=("u_c",),
                         disturbance=dist)
    ratios = []
    for c in range(CYCLES):
        for _, a, b in D.windows(one):
            a, b = a + c * n1, b + c * n1
            ratios.append(float(np.var(fb["y"][a:b]) / np.var(ff["y"][a:b])))
    return index, ratios


def _load(path: Path) -> dict[int, list[float]]:
    out = {}
    for line in path.read_text().splitlines():
        if line and line[0].isdigit():
            head = line.split("|")[0].split()
            out[int(head[0])] = [float(v) for v in head[1:]]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", default="0:200", help="LO:HI family indices")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--compare", type=Path, help="an earlier output of this script")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    lo, hi = (int(v) for v in a.plants.split(":"))
    overrides = {}
    for item in a.set:
        name, text = item.split("=", 1)
        overrides[name] = _value(name, text)
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=a.workers, threads_per_worker=1, dashboard_address=None) as cl, \
            Client(cl) as client:
        res = dict(client.gather(client.map(plant_windows, list(range(lo, hi)),
                                            overrides=overrides, pure=False)))
    allr = []
    for idx in sorted(res):
        r = res[idx]
        allr += r
        print(idx, " ".join(f"{v:.4f}" for v in r), "| over", sum(v > 1.1 for v in r))
    v = np.array(allr)
    print(f"total: {len(v)} windows, {int((v > 1.1).sum())} above 1.1 P_ff, worst {v.max():.2f}x, "
          f"reduction median {100 * (1 - np.median(v)):.1f}% p10 {100 * (1 - np.percentile(v, 90)):.1f}%, "
          f"{int((np.abs(v - 1) > 0.01).sum())} windows changed by more than 1%")
    if a.compare:
        base = _load(a.compare)
        new = fixed = 0
        for idx in sorted(set(base) & set(res)):
            for j, (x, y) in enumerate(zip(base[idx], res[idx])):
                if (x > 1.1) != (y > 1.1):
                    tag = "new" if y > 1.1 else "fixed"
                    new += tag == "new"
                    fixed += tag == "fixed"
                    print(f"  plant {idx} window {j}: {x:.3f} -> {y:.3f} ({tag})")
        print(f"against {a.compare}: {new} new above the bound, {fixed} fixed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
