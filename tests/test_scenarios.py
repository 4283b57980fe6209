"""The scenarios of issue 6, each run in its short variant through the FMUs.

Every scenario is run once (module-scoped fixtures) and what it wrote is
checked against independent references: the J of its tables recomputed from
its own time series, the uncontrolled plant FMU against the Python plant
model, the controller FMU in the fmpy master against the Python controller
in the Python harness (same exchange order), the LQG's discrete model
against the plant's step response and its gain against scipy's Riccati
solver, and the physics (control lowers J where the issue requires it).
"""
from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from scenarios.metrics import EVENT_NAMES, J_SAMPLES


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.reader(f))
    header, data = rows[0], rows[1:]
    cols = {}
    for i, name in enumerate(header):
        vals = [r[i] for r in data]
        try:
            cols[name] = np.array([float(v) for v in vals])
        except ValueError:
            cols[name] = np.array(vals)
    return cols


def _j(y: np.ndarray, k0: int) -> float:
    seg = y[k0:k0 + J_SAMPLES]
    assert len(seg) == J_SAMPLES
    return float(np.sum(seg ** 2))


@pytest.fixture(scope="module")
def table2_out(sac_dist, tmp_path_factory) -> Path:
    from sac_fmu.cli import main

    res = tmp_path_factory.mktemp("results")
    assert main(["run", "table2", "--short", "--dist", str(sac_dist),
                 "--results", str(res)]) == 0
    return res / "table2-short"


def test_cli_registry_names_every_scenario():
    import importlib

    from sac_fmu.cli import SCENARIOS

    for name in ("table2", "order-tracking", "reversal", "baselines", "forgetting"):
        assert callable(importlib.import_module(SCENARIOS[name]).run)


def test_table2_files_and_recomputed_metrics(table2_out):
    for name in ("summary.md", "table2.csv", "fig8.png", "fig9.png", "spectra.csv",
                 "timeseries_retracted.csv", "timeseries_mid.csv", "timeseries_extended.csv"):
        assert (table2_out / name).stat().st_size > 0, name
    tab = _read_csv(table2_out / "table2.csv")
    assert set(tab["parameter_set"]) == {"default", "paper"}
    summary = (table2_out / "summary.md").read_text()
    for preset in ("retracted", "mid", "extended"):
        ts = _read_csv(table2_out / f"timeseries_{preset}.csv")
        # "without control" is the plant driven by u = u_ref
        assert np.array_equal(ts["u_without_V"], ts["u_ref_V"])
        for pset in ("default", "paper"):
            sel = ((tab["preset"] == preset) & (tab["parameter_set"] == pset)
                   & (tab["cycle"] == tab["cycle"][0]))
            assert sel.sum() == 4
            for i in np.nonzero(sel)[0]:
                k0 = int(tab["event_sample"][i])
                jw, jc = _j(ts["y_without_V"], k0), _j(ts[f"y_{pset}_V"], k0)
                assert tab["J_without"][i] == pytest.approx(jw, rel=1e-12)
                assert tab["J_with"][i] == pytest.approx(jc, rel=1e-12)
                assert tab["J_improvement"][i] == pytest.approx(1 - jc / jw, rel=1e-12)
                seg = ts[f"y_{pset}_V"][k0:k0 + J_SAMPLES]
                assert tab["p2p_with"][i] == pytest.approx(seg.max() - seg.min(), rel=1e-12)
            # the summary's Table 2 rows show the same improvements
            block = summary.split(f"## Table 2 replica, `{pset}` parameters")[1]
            row = next(l for l in block.splitlines() if l.startswith(f"| {preset} | improvement"))
            shown = [float(x) for x in re.findall(r"(-?[\d.]+)%", row)][:4]
            order = [list(tab["event"][sel]).index(e) for e in EVENT_NAMES]
            expect = [100 * tab["J_improvement"][sel][j] for j in order]
            assert shown == pytest.approx(expect, abs=0.051)
        # physics: the defaults lower J on every measured event
        sel = (tab["preset"] == preset) & (tab["parameter_set"] == "default")
        assert np.all(tab["J_with"][sel] < tab["J_without"][sel])
    assert "paper Table 2" in summary and "81.0%" in summary and "Targets of issue 6" in summary


def test_table2_ssp_under_libcosim_equals_fmpy(table2_out):
    """The SSP archive run by libcosim against the fmpy master with libcosim's exchange order."""
    assert (table2_out / "ssp" / "table2_mid_default.ssp").stat().st_size > 0
    lc = _read_csv(table2_out / "table2_libcosim.csv")
    a = lc["parameter_set"] == "default libcosim-ssp"
    b = lc["parameter_set"] == "default fmpy-jacobi"
    assert a.sum() == 4 and b.sum() == 4
    assert np.array_equal(lc["J_with"][a], lc["J_with"][b])
    assert "YES, bit for bit" in (table2_out / "summary.md").read_text()
    # the headline table uses the contract's (libcosim's) exchange order too
    tab = _read_csv(table2_out / "table2.csv")
    head = (tab["preset"] == "mid") & (tab["parameter_set"] == "default")
    assert np.array_equal(tab["J_with"][head], lc["J_with"][a])


def test_table2_uncontrolled_fmu_equals_python_plant(table2_out):
    """The master's open loop (FMU) against the Python plant model, same seed."""
    import dataclasses

    from plant_models import PRESETS, PlantParameters
    from scenarios.closed_loop import repeat_program, run_open_loop
    from scenarios.motion import MotionProgram

    prog, _ = repeat_program(MotionProgram.standard(short=True), 1)
    ts = _read_csv(table2_out / "timeseries_mid.csv")
    ref = run_open_loop(dataclasses.replace(PlantParameters(arm_extension=PRESETS["mid"]),
                                            seed=0), prog)
    assert np.allclose(ts["y_without_V"], ref["y"], rtol=0, atol=1e-12)


def test_table2_controller_fmu_equals_python_closed_loop(table2_out):
    """Controller FMU in the fmpy master against the Python controller in the Python harness."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PRESETS, PlantParameters
    from scenarios.closed_loop import repeat_program, run_closed_loop
    from scenarios.motion import MotionProgram

    prog, _ = repeat_program(MotionProgram.standard(short=True), 1)
    ts = _read_csv(table2_out / "timeseries_extended.csv")
    sac = SupervisoryAdaptiveController(ControllerParameters.preset("default"))
    ref = run_closed_loop(PlantParameters(arm_extension=PRESETS["extended"], seed=0), sac, prog,
                          record=("u_c",))
    assert np.allclose(ts["u_default_V"], ref["u"], rtol=0, atol=1e-9)
    assert np.allclose(ts["y_default_V"], ref["y"], rtol=0, atol=1e-9)


def test_order_tracking(sac_dist, tmp_path):
    from scenarios import order_tracking
    from scenarios.order_tracking import arm_profile, prediction_scores

    out = tmp_path / "order-tracking"
    summary = order_tracking.run(sac_dist, out, short=True, show_progress=False)
    for name in ("fig5_order.png", "fig6_prediction.png", "timeseries_extended.csv",
                 "timeseries_z-move.csv", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    ts = _read_csv(out / "timeseries_z-move.csv")
    # the arm goes 1 -> 0 during +X travel and back to 1 during -X travel
    d, arm = ts["direction"].astype(int), ts["arm_extension"]
    assert np.array_equal(arm, arm_profile(d, levels=8))
    plus = np.nonzero(d == 1)[0]
    gaps = np.nonzero(np.diff(plus) > 1)[0]
    end = plus[gaps[0]] if len(gaps) else plus[-1]
    assert arm[plus[0] - 1] == 1.0 and arm[end] == 0.0
    assert np.all(np.diff(arm[plus[0]:end + 1]) <= 0)
    aligned = 0
    for case in ("extended", "z-move"):
        ts = _read_csv(out / f"timeseries_{case}.csv")
        for pset in ("default", "paper"):
            y, p = ts[f"y_{pset}_V"], ts[f"y_pred2_{pset}_V"]
            mask = ts[f"estimating_{pset}"] > 0.5
            s = prediction_scores(y, p, mask)
            row = next(l for l in summary.splitlines() if l.startswith(f"| {case} | {pset} | "
                                                                      f"{s['samples']} |"))
            assert f"| {s['nrmse']:.3f} |" in row
            # the Fig. 6 forecast from the ARX model in use, scored the same way
            sa = prediction_scores(y, ts[f"y_pred2_arx_{pset}_V"], mask)
            assert f"| {sa['nrmse']:.3f} |" in row and sa["samples"] == s["samples"]
            # y_pred2(k) predicts y(k+2): where the prediction is informative (well
            # ahead of the trivial prediction y(k)), the lag of best agreement is 2
            if s["rms_error"] < 0.5 * s["rms_trivial"]:
                k = np.nonzero(mask[:-5])[0]
                errs = [np.mean((y[k + lag] - p[k]) ** 2) for lag in range(5)]
                assert int(np.argmin(errs)) == 2
                aligned += 1
            assert s["nrmse"] < 1.0
            # order in use within the candidate set, order_test too
            assert ts[f"order_{pset}"].min() >= 1 and ts[f"order_test_{pset}"].min() >= 1
    assert aligned >= 1
    # Discussion 3: the paper preset over order_window x order_confidence
    from scenarios.order_tracking import DISCUSSION3_CONFIDENCES, DISCUSSION3_WINDOWS
    d3 = _read_csv(out / "discussion3.csv")
    grid = sorted(zip(d3["order_window"].astype(int), d3["order_confidence"]))
    assert grid == sorted((n, c) for n in DISCUSSION3_WINDOWS for c in DISCUSSION3_CONFIDENCES)
    assert np.all((d3["mean_order"] >= 1) & (d3["mean_order"] <= 8))
    assert "## Discussion 3" in summary


def test_reversal(sac_dist, tmp_path):
    from scenarios import reversal
    from scenarios.reversal import reversal_program, reversal_stats

    out = tmp_path / "reversal"
    reversal.run(sac_dist, out, short=True, show_progress=False)
    for name in ("timeseries.csv", "events.csv", "reversals.csv", "timeline.png",
                 "j_per_cycle.png", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    ts = _read_csv(out / "timeseries.csv")
    ev = _read_csv(out / "events.csv")
    rv = _read_csv(out / "reversals.csv")
    prog = reversal_program(2)
    assert np.array_equal(ts["direction"].astype(int), prog.direction)
    for i in range(len(ev["event"])):
        k0 = int(ev["event_sample"][i])
        p = ev["parameter_set"][i]
        assert ev["J_without"][i] == pytest.approx(_j(ts["y_without_V"], k0), rel=1e-12)
        assert ev["J_with"][i] == pytest.approx(_j(ts[f"y_{p}_V"], k0), rel=1e-12)
    for p in ("default", "paper"):
        stats, _ = reversal_stats(ts["direction"], ts[f"abrupt_change_{p}"], ts[f"mode_{p}"])
        sel = rv["parameter_set"] == p
        assert [s["sample"] for s in stats] == list(rv["sample"][sel].astype(int))
        assert [s["delay"] for s in stats] == list(rv["detection_delay_samples"][sel].astype(int))
        # 2 cycles: +X, -X, +X, -X -> three reversals, each signalled by the direction input
        assert len(stats) == 3 and all(s["delay"] >= 0 for s in stats)
    # physics: the defaults lower J on every event
    sel = ev["parameter_set"] == "default"
    assert np.all(ev["J_with"][sel] < ev["J_without"][sel])


def test_reversal_stats_on_synthetic_signals():
    from scenarios.reversal import reversal_stats

    d = np.array([0] * 5 + [1] * 10 + [0] * 5 + [-1] * 10 + [0] * 5 + [1] * 10)
    a = np.zeros(len(d))
    a[[22, 40]] = 1      # reversal at 20 detected after 2 samples; 35 after 5; 2 false alarms
    a[[3, 12]] = 1
    m = np.ones(len(d))
    m[22:30] = 0         # transient of the first reversal ends at 30
    stats, fa = reversal_stats(d, a, m, window=8)
    assert [(s["sample"], s["to"], s["delay"], s["transient"]) for s in stats] == [
        (20, -1, 2, 10), (35, 1, 5, 0)]
    assert fa == 2


def test_baselines(sac_dist, tmp_path):
    from scenarios import baselines

    out = tmp_path / "baselines"
    summary = baselines.run(sac_dist, out, short=True, show_progress=False)
    for name in ("baselines.csv", "lqg_tuning.csv", "baselines.png", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    tab = _read_csv(out / "baselines.csv")
    assert set(tab["controller"]) == set(baselines.CONTROLLERS)
    for preset in ("retracted", "mid", "extended"):
        sel = tab["preset"] == preset
        # one uncontrolled run per preset: the same J_without for every controller
        for e in EVENT_NAMES:
            jw = tab["J_without"][sel & (tab["event"] == e)]
            assert np.all(jw == jw[0])
        ok = np.isfinite(tab["J_with"][sel])
        assert np.allclose(tab["J_improvement"][sel][ok],
                           1 - tab["J_with"][sel][ok] / tab["J_without"][sel][ok], rtol=1e-12)
        d = sel & (tab["controller"] == "defaults")
        assert np.all(tab["J_with"][d] < tab["J_without"][d])
    # the LQG is at least useful at its design preset
    d = (tab["preset"] == "mid") & (tab["controller"] == "fixed LQG (mid)")
    assert np.all(tab["J_with"][d] < tab["J_without"][d])
    assert "Must show" in summary


def test_lqg_model_and_gain_against_independent_references():
    """Discrete delayed model vs the plant's noiseless step response; K vs scipy's DARE."""
    import dataclasses

    from scipy.linalg import solve_discrete_are

    from plant_models import CMMPlant, PlantParameters
    from scenarios.lqg import FixedLQG, LQGDesign

    ctrl = FixedLQG(LQGDesign(control_weight=0.3))
    pp = dataclasses.replace(ctrl.plant, noise_std=0.0, sensor_bias=0.0)
    plant = CMMPlant(pp, fixed_direction=1)
    n = 300
    u = np.where(np.arange(n) >= 7, 0.8, 0.0)
    y, out = [], plant.outputs()
    for k in range(n):
        y.append(out[0])
        out = plant.step(float(u[k]), ctrl.design.sample_period)
    x, ym = np.zeros(ctrl.A.shape[0]), []
    for k in range(n):
        ym.append(float(ctrl.C[0] @ x))
        x = ctrl.A @ x + ctrl.B[:, 0] * u[k]
    assert np.max(np.abs(np.array(y) - ym)) < 1e-9 * np.max(np.abs(y))
    r = 0.3 * ctrl.gain_energy
    S = solve_discrete_are(ctrl.A, ctrl.B, ctrl.C.T @ ctrl.C, np.array([[r]]))
    K = np.linalg.solve(ctrl.B.T @ S @ ctrl.B + r, ctrl.B.T @ S @ ctrl.A)
    assert np.allclose(ctrl.K, K, rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(ctrl.A - ctrl.B @ ctrl.K))) < 1.0
    # steady state: no correction for a constant reference once settled
    for _ in range(3000):
        o = ctrl.step(0.01, 0.7, 1)
    assert abs(o["u_c"]) < 1e-6


def test_forgetting(sac_dist, tmp_path):
    from scenarios import forgetting

    out = tmp_path / "forgetting"
    forgetting.run(sac_dist, out, short=True, show_progress=False)
    for name in ("forgetting.csv", "best_forgetting.csv", "best_forgetting.json",
                 "forgetting.png", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    tab = _read_csv(out / "forgetting.csv")
    best = json.loads((out / "best_forgetting.json").read_text())["table"]
    for b in best:
        sel = tab["speed_V"] == b["speed_V"]
        factors = sorted(set(tab["forgetting"][sel]))
        means = [np.mean(tab["J_improvement_mean"][sel & (tab["forgetting"] == f)])
                 for f in factors]
        assert b["best_forgetting"] == factors[int(np.argmax(means))]
        assert b["J_improvement_mean"] == pytest.approx(max(means), rel=1e-12)
        per_event = np.column_stack([tab[f"J_improvement {e}"][sel] for e in EVENT_NAMES])
        assert np.allclose(per_event.mean(axis=1), tab["J_improvement_mean"][sel], rtol=1e-12)
    bc = _read_csv(out / "best_forgetting.csv")
    assert list(bc["best_forgetting"]) == [b["best_forgetting"] for b in best]
