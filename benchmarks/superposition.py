"""Events over the safety bound: the feedback against the event on a quiet structure.

The campaign's safety bound compares, event by event, J with the feedback
against J of the same FMU with ``enable_control = false`` (its feed-forward
alone).  The feed-forward run enters each event with the residual vibration
of the events before it; the plant is linear, so the event's J is that of
the event on a structure at rest plus the cross term with the residual, and
a residual in anti-phase with the event's own vibration lowers J_ff by
chance.  A feedback that has removed the residual loses that luck.

For every event of a campaign's ``results.csv`` over the bound (``J_with >
1.1 J_ff + 256 sigma^2``) this script runs, in the Python harness (bit-
identical to the FMUs), the feed-forward alone on the same plant, noise seed
and arm extension (held at its value at the event) with the phase before
the event lengthened to 20 s, so that the residual of the events before has
rung down (e^-7.5 in energy at 0.5% damping and 12 Hz): ``J_alone``, the
event on a quiet structure.  It prints J_ff, J_with and J_alone; ``J_with
<= J_alone`` means the feedback's event carries less vibration than the
event itself makes, and the bound was missed on the feed-forward's
superposition, not on energy the feedback added.

Usage::

    python benchmarks/superposition.py RESULTS.csv [--family-seed 1]
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller import ControllerParameters, SupervisoryAdaptiveController  # noqa: E402
from plant_models.family import draw_family_plant, extension_schedule  # noqa: E402
from scenarios.closed_loop import repeat_program, run_closed_loop  # noqa: E402
from scenarios.metrics import J_SAMPLES  # noqa: E402
from scenarios.motion import MotionProgram  # noqa: E402

#: Length (s) of the phase before the event in the ``J_alone`` run.
QUIET = 20.0


def over_bound(rows: list[dict]) -> list[dict]:
    """Rows of a campaign ``results.csv`` with ``J_with > 1.1 J_ff + 256 sigma^2``."""
    out = []
    for r in rows:
        jf, jw, s = float(r["J_ff"]), float(r["J_with"]), float(r["noise_std"])
        if jw > 1.1 * jf + J_SAMPLES * s * s:
            out.append(r)
    return out


def event_alone(index: int, family_seed: int, seed: int, event: str, cycle: int) -> float:
    """J (V^2) of ``event`` on a quiet structure, feed-forward alone (see the module docstring).

    ``cycle`` (1 or 2) sets the arm extension: that of the campaign run at the
    event's sample (the drift of :func:`plant_models.family.extension_schedule`).
    """
    fam = draw_family_plant(index, family_seed)
    pp = fam.plant_parameters(seed=seed)
    base = MotionProgram.standard()
    prog, _ = repeat_program(base, 2)
    ext = extension_schedule(fam.parameters["arm_extension"], fam.arm_extension_final,
                             len(prog.u_ref))
    e_at = float(ext[base.events[event] + (cycle - 1) * len(base.u_ref)])
    # a stop after QUIET s of travel; a start after QUIET s of rest
    long = (MotionProgram.standard(move=QUIET) if event.startswith("stop")
            else MotionProgram.standard(rest=QUIET, lead=QUIET))
    k = long.events[event]
    ff = SupervisoryAdaptiveController(ControllerParameters(enable_control=False))
    r = run_closed_loop(pp, ff, long, record=("u_c",),
                        extension=np.full(len(long.u_ref), e_at))
    return float(np.sum(r["y"][k:k + J_SAMPLES] ** 2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="a campaign's results.csv")
    ap.add_argument("--family-seed", type=int, default=1,
                    help="the family seed of the campaign (1: family_unseen.toml)")
    a = ap.parse_args(argv)
    rows = over_bound(list(csv.DictReader(a.results.open())))
    print(f"{len(rows)} events over the bound in {a.results}")
    print("| plant | event | cycle | J_ff | J_with | J_alone | J_with / J_ff | J_with / J_alone |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    below = 0
    for r in rows:
        jf, jw = float(r["J_ff"]), float(r["J_with"])
        ja = event_alone(int(r["plant_index"]), a.family_seed, int(r["seed"]), r["event"],
                         int(r["cycle"]))
        below += jw <= ja
        print(f"| {r['plant_index']} | {r['event']} | {r['phase']} | {jf:.3f} | {jw:.3f} | "
              f"{ja:.3f} | {jw / jf:.2f} | {jw / ja:.2f} |")
    print(f"\n{below} of {len(rows)} events have J_with <= J_alone")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
