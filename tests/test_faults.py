"""Tests of the ``faults`` scenario (scenarios/faults.py), short variant, through the FMUs.

References:

* a second implementation of the faulty closed loop in plain Python
  (:class:`controller.SupervisoryAdaptiveController` and
  :class:`plant_models.CMMPlant`, the faults applied by hand): the FMU
  co-simulation must give the same plant output and commands, bit for bit;
* the fault-free reference run: every faulty run equals it up to the fault's
  first sample (nothing leaks before the fault);
* the definition of each fault on the recorded signals (frozen value, added
  step, clipping) and of J (eq. 16) recomputed from the time series;
* issue 8's criteria per fault: ``u`` within its limits, J back within 20% of
  the fault-free run within 2 s of the fault's end.
"""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from scenarios import faults as F
from scenarios.metrics import performance_index


@pytest.fixture(scope="module")
def short_run(sac_dist, tmp_path_factory):
    from sac_fmu.cli import main

    res = tmp_path_factory.mktemp("results")
    assert main(["run", "faults", "--short", "--dist", str(sac_dist), "--results", str(res)]) == 0
    out = res / "faults-short"
    summary = (out / "summary.md").read_text()
    with open(out / "timeseries.csv") as f:
        rows = list(csv.DictReader(f))
    ts = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    with open(out / "events.csv") as f:
        events = list(csv.DictReader(f))
    prog = F.repeated_program(4, short=True)
    return {"out": out, "summary": summary, "ts": ts, "events": events, "prog": prog,
            "faults": {f.name: f for f in F.faults_for(prog)}}


def _key(name: str) -> str:
    return name.replace(" ", "_")


def test_outputs_written(short_run):
    out = short_run["out"]
    for name in ("timeseries.csv", "events.csv", "faults.png", "summary.md"):
        assert (out / name).stat().st_size > 0
    for name in short_run["faults"]:
        assert f"| {name} |" in short_run["summary"]


def test_summary_json_agrees_with_events_csv(short_run):
    """summary.json: the ratios of events.csv, and the verdict recomputed from them."""
    import json

    doc = json.loads((short_run["out"] / "summary.json").read_text())
    prog, h = short_run["prog"], short_run["prog"].sample_period
    assert doc["tolerance"] == F.TOLERANCE
    for name, f in short_run["faults"].items():
        res = doc["faults"][name]
        rows = {r["event"]: r for r in short_run["events"] if r["run"] == name}
        assert set(res["ratios"]) == set(rows)
        for ev, ratio in res["ratios"].items():
            r = rows[ev]
            assert ratio == pytest.approx(float(r["J"]) / float(r["J_reference"]), rel=1e-12)
        deadline = f.samples(h)[1] + round(F.RECOVERY_TIME / h)
        late = [res["ratios"][ev] for ev in rows if prog.events[ev] >= deadline]
        verdict = (len(late) >= 2 and max(abs(v - 1) for v in late) <= F.TOLERANCE
                   and res["u_within_limits"])
        assert res["passed"] == verdict, name


def test_faults_are_injected_as_defined(short_run):
    ts, h = short_run["ts"], short_run["prog"].sample_period
    fs = short_run["faults"]
    ref_y = ts["y_reference_arm1_V"]
    for name, f in fs.items():
        k0, k1 = f.samples(h)
        y, y_fed = ts[f"y_{_key(name)}_V"], ts[f"y_fed_{_key(name)}_V"]
        u_c, u_a = ts[f"u_controller_{_key(name)}_V"], ts[f"u_applied_{_key(name)}_V"]
        # nothing happens before the fault: bit-identical to the fault-free run
        assert np.array_equal(y[:k0 + 1], ref_y[:k0 + 1]), name
        assert np.array_equal(u_c[:k0], ts["u_reference_arm1_V"][:k0]), name
        if f.kind == "stuck":
            assert k1 - k0 == round(0.5 / h)
            assert np.all(y_fed[k0:k1] == y[k0 - 1])
            assert np.array_equal(y_fed[:k0], y[:k0]) and np.array_equal(y_fed[k1:], y[k1:])
        elif f.kind == "bias":
            np.testing.assert_allclose(y_fed[k0:] - y[k0:], f.value, rtol=0, atol=1e-15)
            assert np.array_equal(y_fed[:k0], y[:k0])
        else:
            assert np.array_equal(y_fed, y)
        if f.kind == "saturation":
            assert k1 - k0 == round(1.0 / h)
            assert np.array_equal(u_a[k0:k1], np.clip(u_c[k0:k1], -f.value, f.value))
            assert np.abs(u_c[k0:k1]).max() > f.value   # the limit was active
            assert np.array_equal(u_a[:k0], u_c[:k0]) and np.array_equal(u_a[k1:], u_c[k1:])
        else:
            assert np.array_equal(u_a, u_c)


def test_fmu_cosimulation_equals_python_closed_loop(short_run):
    """The same faulty loop with the Python controller and plant: identical signals."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import CMMPlant, PlantParameters

    prog, ts = short_run["prog"], short_run["ts"]
    h = prog.sample_period
    for name, f in short_run["faults"].items():
        sac = SupervisoryAdaptiveController(ControllerParameters())
        plant = CMMPlant(PlantParameters(arm_extension=1.0, seed=0))
        k0, k1 = f.samples(h)
        out = plant.outputs()
        n = len(prog.u_ref)
        y, u = np.empty(n), np.empty(n)
        last = held = 0.0
        prev = 0.0  # the contract's exchange: the plant applies the previous command
        for k in range(n):
            if f.kind == "arm" and k == k0:
                plant.set_arm_extension(f.value)
            y[k] = out.y
            fed = out.y
            if f.kind == "stuck" and k0 <= k < k1:
                if k == k0:
                    held = last   # the last value read before the fault
                fed = held
            elif f.kind == "bias" and k >= k0:
                fed = out.y + f.value
            last = fed
            u[k] = sac.step(fed, float(prog.u_ref[k]), int(prog.direction[k]))["u"]
            ua = min(max(u[k], -f.value), f.value) if (
                f.kind == "saturation" and k0 <= k < k1) else u[k]
            applied, prev = prev, ua
            out = plant.step(applied, h)
        assert np.array_equal(ts[f"y_{_key(name)}_V"], y), name
        assert np.array_equal(ts[f"u_controller_{_key(name)}_V"], u), name


def test_event_j_recomputed_from_the_time_series(short_run):
    ts, prog = short_run["ts"], short_run["prog"]
    col = {"reference arm 1": "y_reference_arm1_V", "reference arm 0": "y_reference_arm0_V"}
    col.update({name: f"y_{_key(name)}_V" for name in short_run["faults"]})
    assert {r["run"] for r in short_run["events"]} == set(col)
    for r in short_run["events"]:
        y = ts[col[r["run"]]]
        k0 = prog.events[r["event"]]
        assert int(r["event_sample"]) == k0
        assert float(r["J"]) == pytest.approx(float(np.sum(y[k0:k0 + 256] ** 2)), rel=1e-12)
        assert float(r["ratio"]) == pytest.approx(float(r["J"]) / float(r["J_reference"]),
                                                  rel=1e-12)


def test_recovery_definition_on_a_hand_made_case():
    h = 0.0025
    events = {"a": 100, "b": 400, "c": 800, "d": 1200, "e": 2000}
    ref = dict.fromkeys(events, 1.0)
    j = {"a": 5.0, "b": 1.5, "c": 1.1, "d": 0.9, "e": 1.19}
    r = F.recovery(j, ref, events, fault_end=300, h=h)
    # windows from 300 on: b (out), c, d, e (in): back in band from c, (800 - 300) h = 1.25 s
    assert r["first_in_band"] == "c" and r["recovery_time"] == pytest.approx(500 * h)
    assert r["events_after"] == 4
    # deadline 300 + 800 samples: d and e start after it
    assert r["n_after_deadline"] == 2 and r["worst_after"] == pytest.approx(0.19)
    assert F._recovered(r)
    j["e"] = 1.3
    r = F.recovery(j, ref, events, 300, h)
    assert math.isinf(r["recovery_time"]) and not F._recovered(r)
    # the last window before the deadline out of the band: recovered, recovery time > 2 s
    j.update(c=2.0, e=1.0)
    r = F.recovery(j, ref, events, 300, h)
    assert F._recovered(r) and r["recovery_time"] == pytest.approx(900 * h)


def test_u_within_limits_for_every_fault(short_run):
    from controller import ControllerParameters

    p = ControllerParameters()
    ts = short_run["ts"]
    for name in short_run["faults"]:
        u = ts[f"u_controller_{_key(name)}_V"]
        assert np.isfinite(u).all()
        assert p.u_min <= u.min() and u.max() <= p.u_max, name
        # the correction u - u_s stays within correction_limit (u_s is within u_ref's range)
        assert np.abs(u).max() <= np.abs(ts["u_ref_V"]).max() + p.correction_limit + 1e-12


@pytest.mark.parametrize("name", [
    "sensor stuck",
    "sensor bias step",
    "actuator saturation",
    "arm switch",
])
def test_j_recovers_within_two_seconds(short_run, name):
    f = short_run["faults"][name]
    prog, ts = short_run["prog"], short_run["ts"]
    h = prog.sample_period
    ref = ts["y_reference_arm0_V" if f.kind == "arm" else "y_reference_arm1_V"]
    y = ts[f"y_{_key(name)}_V"]
    names = [n for n, k in prog.events.items() if k + 256 <= len(y)]
    end = f.samples(h)[1]
    deadline = end + round(2.0 / h)
    late = [n for n in names if prog.events[n] >= deadline]
    assert len(late) >= 2
    for n in late:
        k0 = prog.events[n]
        j, j_ref = performance_index(y, k0), performance_index(ref, k0)
        assert abs(j / j_ref - 1.0) <= 0.20, (n, j, j_ref)
