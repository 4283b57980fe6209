"""A sensor-bias step at other times than the fault scenario's (Python harness).

The ``faults`` scenario puts its 50 mV bias step 50 ms after start(+X) of
cycle 3, in the move's transient.  This script moves the step: for each
``EVENT+OFFSET`` (an event of cycle 3 of :func:`scenarios.faults.repeated_program`
and a delay in s) and each plant seed, the controller (defaults, or
``--set`` overrides) runs the 6-cycle program on an arm preset (``--arm``,
the scenario's extended arm by default) twice,
with the step added to the ``y`` it is fed from that time on and without it,
as in the scenario (Python plant and controller, the contract's exchange,
which give the FMUs' figures).  Per timing: the seeds whose every event
window starting 2 s or more after the step has ``|J / J_ref - 1| <= 0.2``
(issue 8's criterion), the worst ``|J / J_ref - 1|`` there, and the error of
the controller's measurement mean at the last sample (``noise_mean`` of the
run with the step, minus the run without, minus the step).

Usage::

    python benchmarks/bias_step_timing.py [--seeds 12] [--step 0.05]
        [--at "c3 start(+X)+0.05" --at "c3 start(+X)+1.0" --at "c3 stop(+X)+0.8" ...]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from controller import ControllerParameters, SupervisoryAdaptiveController  # noqa: E402
from plant_models import PRESETS, PlantParameters  # noqa: E402
from scenarios import faults as F  # noqa: E402
from scenarios.closed_loop import run_closed_loop  # noqa: E402
from scenarios.metrics import J_SAMPLES  # noqa: E402

DEFAULT_AT = ("c3 start(+X)+0.05", "c3 start(+X)+1.0", "c3 stop(+X)+0.8", "c3 stop(+X)+1.2")


class _Biased:
    """The controller fed ``y + step`` from sample ``k0`` on."""

    def __init__(self, controller: SupervisoryAdaptiveController, k0: int, step: float) -> None:
        self.c, self.k0, self.step_v, self.k = controller, k0, step, 0

    def step(self, y: float, u_ref: float, direction: int) -> dict:
        y = y + (self.step_v if self.k >= self.k0 else 0.0)
        self.k += 1
        return self.c.step(y, u_ref, direction)


def one(seed: int, at: str, step: float, overrides: dict, arm: str = "extended") -> dict:
    """Both runs for one seed and timing; per-event J ratios after the deadline."""
    prog = F.repeated_program(6)
    h = prog.sample_period
    event, offset = at.rsplit("+", 1)
    t_step = prog.events[event] * h + float(offset)
    k0 = int(round(t_step / h))
    pp = PlantParameters(arm_extension=PRESETS[arm], seed=seed)
    params = ControllerParameters(**overrides)
    runs = {}
    for name, v in (("ref", 0.0), ("step", step)):
        runs[name] = run_closed_loop(pp, _Biased(SupervisoryAdaptiveController(params), k0, v),
                                     prog, record=("noise_mean",))
    worst, where = 0.0, ""
    for ev, k in sorted(prog.events.items(), key=lambda kv: kv[1]):
        if k * h < t_step + F.RECOVERY_TIME - 1e-9:
            continue
        ratio = float(np.sum(runs["step"]["y"][k:k + J_SAMPLES] ** 2)
                      / np.sum(runs["ref"]["y"][k:k + J_SAMPLES] ** 2))
        if abs(ratio - 1.0) > worst:
            worst, where = abs(ratio - 1.0), ev
    mean_error = float(runs["step"]["noise_mean"][-1] - runs["ref"]["noise_mean"][-1] - step)
    return {"seed": seed, "at": at, "worst": worst, "where": where, "mean_error": mean_error}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--step", type=float, default=0.05, help="bias step (V)")
    ap.add_argument("--at", action="append", help="EVENT+OFFSET_S (repeatable)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--arm", default="extended", choices=sorted(PRESETS))
    a = ap.parse_args(argv)
    overrides = {}
    for item in a.set:
        k, v = item.split("=", 1)
        overrides[k] = type(getattr(ControllerParameters(), k))(v) if v not in ("true", "false") \
            else v == "true"
    ats = a.at or list(DEFAULT_AT)
    from dask.distributed import Client, LocalCluster

    jobs = [(s, at) for at in ats for s in range(a.seeds)]
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cl, \
            Client(cl) as client:
        res = client.gather([client.submit(one, s, at, a.step, overrides, a.arm, pure=False)
                             for s, at in jobs])
    print("| step at | seeds within 20% | worst abs(J/J_ref - 1) (seed, event) | "
          "mean error at the end (mV) |")
    print("| --- | --- | --- | --- |")
    for at in ats:
        rows = [r for r in res if r["at"] == at]
        ok = sum(r["worst"] <= F.TOLERANCE for r in rows)
        w = max(rows, key=lambda r: r["worst"])
        me = [1e3 * r["mean_error"] for r in rows]
        print(f"| {at} s | {ok}/{len(rows)} | {w['worst']:.3f} ({w['seed']}, {w['where']}) | "
              f"{min(me):.2f} .. {max(me):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
