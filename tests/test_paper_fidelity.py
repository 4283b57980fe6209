"""The ``paper`` preset, the ``y_pred2_arx`` forecast, the N_f rule, the identifiability
threshold and the covariance reset, against independent references.

References: the paper's section 3.3 values, a noise-free ARX process simulated
with ``scipy.signal.lfilter`` (where a two-step forecast is exact), a second
implementation of the order-change rule run on the recorded F-test
indications, the batch information matrix, and the documented reset value.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from controller import PRESETS, SupervisoryAdaptiveController
from controller.forecast import ArxForecaster, arx_two_step
from controller.identification import DDSIdentifier
from controller.monitors import IdentifiabilityMonitor
from plant_models import CMMPlant, PlantParameters
from plant_models import PRESETS as ARM
from scenarios.motion import MotionProgram

H = 0.0025


def _run(params, arm: str = "extended", seed: int = 0, cycles: int = 1, spy=None):
    """Closed loop (one sample of computation delay) on the short program; outputs per sample."""
    prog = MotionProgram.standard(short=True)
    u_ref = np.tile(prog.u_ref, cycles)
    dirs = np.tile(prog.direction, cycles)
    sac = SupervisoryAdaptiveController(params)
    if spy is not None:
        spy(sac)
    plant = CMMPlant(PlantParameters(arm_extension=ARM[arm], seed=seed))
    out = plant.outputs()
    rec: dict[str, list] = {}
    u_prev = 0.0
    for k in range(len(u_ref)):
        o = sac.step(out.y, float(u_ref[k]), int(dirs[k]))
        o = dict(o, y=out.y)
        for key, v in o.items():
            rec.setdefault(key, []).append(np.array(v, copy=True))
        out = plant.step(u_prev, H)
        u_prev = o["u"]
    return {k: np.array(v) for k, v in rec.items()}, prog, dirs


_CACHE: dict[str, tuple] = {}


def _preset_run(name: str):
    """``_run`` of a named preset at full extension, computed once per test session."""
    if name not in _CACHE:
        _CACHE[name] = _run(PRESETS[name])
    return _CACHE[name]


# ------------------------------------------------------------------ the preset
def test_paper_preset_is_the_published_algorithm_with_nothing_added():
    p = PRESETS["paper"]
    # section 3.3 items 1-4
    assert (p.sample_period, p.n_max, p.n_init, p.forgetting, p.order_window,
            p.order_confidence) == (0.0025, 8, 2, 0.99, 120, 0.99)
    assert (p.horizon, p.control_weight, p.control_horizon, p.relative_weight) == (
        4, 0.05, 1, False)                                   # eq. (10), R absolute
    assert (p.order_persistence, p.order_persistence_down) == (3, 3)   # N_f both ways
    assert (p.change_window_1, p.change_window_2, p.change_f_alpha, p.cusum_delta,
            p.smoothing) == (50, 50, 2.73, 0.1, 0.95)
    # eq. (1) / Table 1 step 1 on u, continuous estimation, the newest estimate in use
    assert not p.increment_model and p.estimation_window == 0 and p.model_interval == 1
    # eq. (11) only, no project monitors, no shaping, no memory, no bound, no check
    assert p.noise_mean_forgetting == 1.0 and p.mean_step_threshold == 0.0
    assert p.stuck_samples == 0 and p.shaping_samples == 1
    assert not p.direction_memory and not p.stability_check
    assert p.correction_limit > p.u_max - p.u_min          # never binds
    assert p.transient_min_samples == p.transient_max_samples == 100   # fixed period
    assert not p.supervise_identifiability                 # removed in the experiment
    assert p.supervise_order and p.supervise_mean and p.supervise_change
    assert p.supervise_transient and p.enable_control


def test_paper_preset_estimates_every_sample_and_the_order_moves():
    r, _, _ = _preset_run("paper")
    assert np.all(r["estimating"])
    assert np.count_nonzero(np.diff(r["order"])) > 0      # on-line order determination on
    assert not np.any(r["u_c"][r["mode"] == 0])            # transient: u = u_s


def test_paper_preset_transient_lasts_exactly_n1_plus_n2_samples():
    r, _, _ = _preset_run("paper")
    mode = r["mode"].astype(int)
    starts = np.nonzero(r["abrupt_change"])[0]
    assert len(starts) >= 1
    for k in starts:
        if k + 101 < len(mode) and not np.any(r["abrupt_change"][k + 1:k + 101]):
            # entered on sample k: u = u_s on samples k..k+99 (100 samples); the mode
            # output (set at the end of a step) turns 1 on the 100th of them
            assert np.all(r["u_c"][k:k + 100] == 0.0), k
            assert np.all(mode[k:k + 99] == 0) and mode[k + 99] == 1, k


# ------------------------------------------------------------- y_pred2_arx
def test_arx_two_step_is_exact_on_a_noise_free_arx_process():
    rng = np.random.default_rng(3)
    a = np.array([-1.62, 0.93, -0.21, 0.05])
    b = np.array([0.4, -0.31, 0.12, 0.02])
    u = rng.standard_normal(400)
    for t in (37, 150, 399 - 2):
        u[t + 1] = u[t]                     # the forecast's assumption u(t+1) = u(t)
    y = signal.lfilter(np.concatenate(([0.0], b)), np.concatenate(([1.0], a)), u)
    for t in (37, 150, 397):
        assert arx_two_step(a, b, y[: t + 1], u[: t + 1]) == pytest.approx(y[t + 2], rel=1e-12)
    # without the held input it is the forecast with u(t+1) := u(t): off by b_0 du
    t = 200
    err = y[t + 2] - arx_two_step(a, b, y[: t + 1], u[: t + 1])
    assert err == pytest.approx(b[0] * (u[t + 1] - u[t]), rel=1e-9)


def test_arx_forecaster_without_model_and_bad_input():
    f = ArxForecaster()
    assert f.order == 0 and f.forecast([1.0], [], 2.0) == 0.0
    with pytest.raises(ValueError, match="same length"):
        f.set_model([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="at least n = 2"):
        arx_two_step([0.1, 0.2], [1.0, 0.5], [1.0], [1.0, 2.0])


@pytest.mark.parametrize("preset", ["paper", "default"])
def test_y_pred2_arx_is_the_model_in_use_run_on_the_measured_past(preset):
    """Recomputed from the recorded outputs: y - noise_mean, u, and the model (a, b)."""
    params = PRESETS[preset]
    r, _, _ = _preset_run(preset)
    yc = r["y"] - r["noise_mean"]
    u = r["u"]
    checked = 0
    for t in range(40, len(u) - 1, 7):
        k = int(r["order"][t])
        a, b = r["a"][t][:k], r["b"][t][:k]
        if params.increment_model:
            # A y = B' (1 - q^-1) u: order k + 1
            a = np.append(a, 0.0)
            b = np.convolve(b, [1.0, -1.0])
        n = len(a)
        # regressors of the one-step and two-step forecasts (u(t+1) = u(t))
        y1 = -a @ yc[t - n + 1:t + 1][::-1] + b @ u[t - n + 1:t + 1][::-1]
        ypast = np.concatenate(([y1], yc[t - n + 2:t + 1][::-1]))
        upast = np.concatenate(([u[t]], u[t - n + 2:t + 1][::-1]))
        ref = -a @ ypast + b @ upast + r["noise_mean"][t]
        assert r["y_pred2_arx"][t] == pytest.approx(ref, rel=1e-9, abs=1e-12)
        checked += 1
    assert checked > 100


def test_y_pred2_arx_survives_a_state_round_trip():
    params = PRESETS["default"]
    prog = MotionProgram.standard(short=True)
    sac = SupervisoryAdaptiveController(params)
    plant = CMMPlant(PlantParameters(arm_extension=ARM["mid"], seed=1))
    out = plant.outputs()
    for k in range(300):
        o = sac.step(out.y, float(prog.u_ref[k]), int(prog.direction[k]))
        out = plant.step(o["u"], H)
    twin = SupervisoryAdaptiveController(PRESETS["paper"])
    twin.set_state(sac.get_state())
    for k in range(300, 400):
        o1 = sac.step(out.y, float(prog.u_ref[k]), int(prog.direction[k]))
        o2 = twin.step(out.y, float(prog.u_ref[k]), int(prog.direction[k]))
        assert o1["y_pred2_arx"] == o2["y_pred2_arx"]
        out = plant.step(o1["u"], H)


# ------------------------------------------------------------------ N_f rule
def _reference_rule(order_test: np.ndarray, n_init: int, nf_up: int, nf_down: int) -> list[int]:
    """Section 2.3, second implementation: a new order is accepted iff the number of
    consecutive tests indicating a change in one direction is greater than N_f; the
    accepted order is the most conservative indication of the run."""
    acc, run, target, direction = n_init, 0, n_init, 0
    out = []
    for k in order_test:
        k = int(k)
        d = int(np.sign(k - acc))
        if d == 0:
            run, direction, target = 0, 0, acc
        elif d == direction:
            run += 1
            target = min(target, k) if d > 0 else max(target, k)
        else:
            run, direction, target = 1, d, k
        if d != 0 and run > (nf_up if d > 0 else nf_down):
            acc, run, direction = target, 0, 0
        out.append(acc)
    return out


def test_order_in_use_follows_the_greater_than_nf_rule_in_the_composed_controller():
    p = PRESETS["paper"]
    r, _, _ = _preset_run("paper")
    acc = _reference_rule(r["order_test"], p.n_init, p.order_persistence, p.order_persistence_down)
    # the order accepted after sample t's update is the model in use at t + 1
    assert np.array_equal(r["order"][1:], np.array(acc[:-1]))
    assert np.count_nonzero(np.diff(r["order"])) >= 3
    # N_f = 3 consecutive indications are not enough: some runs of exactly 3 were refused
    # (a rule with ">=" would have accepted them)
    acc_ge = _reference_rule(r["order_test"], p.n_init, p.order_persistence - 1,
                             p.order_persistence_down - 1)
    assert acc_ge != acc


# ----------------------------------------------------- covariance reset on reversal
@pytest.mark.parametrize("preset", ["paper", "default"])
def test_a_reversal_resets_the_kalman_covariance_once_to_kalman_reset(preset):
    params = PRESETS[preset]
    calls: list[tuple[int, float, np.ndarray]] = []

    def spy(sac):
        kf = sac.kf
        orig = kf.reset_covariance

        def reset(p_s):
            orig(p_s)
            calls.append((sac.history.t, p_s, kf.P.copy()))
        kf.reset_covariance = reset

    r, prog, dirs = _run(params, spy=spy)
    k_rev = int(prog.events["start(-X)"])
    assert dirs[k_rev] == -1 and dirs[k_rev - 1] != -1
    at_rev = [c for c in calls if c[0] == k_rev]
    assert len(at_rev) == 1                                 # once
    _, p_s, P = at_rev[0]
    assert p_s == params.kalman_reset                       # to the documented value
    np.testing.assert_array_equal(P, params.kalman_reset * np.eye(P.shape[0]))
    # one reset per abrupt change, and none elsewhere
    assert sorted(c[0] for c in calls) == list(np.nonzero(r["abrupt_change"])[0])


# ---------------------------------------------------- identifiability threshold
def test_identifiability_threshold_is_an_absolute_pivot_floor_against_batch_information():
    lam, info_init = 0.97, 1e4
    rng = np.random.default_rng(5)
    u = rng.standard_normal(600)
    u[250:450] *= 0.01                                     # weak excitation
    y = signal.lfilter([0.0, 0.5, 0.2], [1.0, -1.2, 0.5], u) + 1e-3 * rng.standard_normal(600)
    ident = DDSIdentifier(n_max=2, forgetting=lam, info_init=info_init)
    floor = 0.05
    mon = IdentifiabilityMonitor(info_init=info_init, min_pivot=floor)
    plain = IdentifiabilityMonitor(info_init=info_init)
    Z = np.zeros((600, 4))
    for i in (1, 2):
        Z[i:, 2 * (i - 1)] = y[:-i]
        Z[i:, 2 * (i - 1) + 1] = u[:-i]
    differ = 0
    for t in range(600):
        ident.update(y[t], u[t])
        ok = mon.check(ident.pivots, ident.positive_definite)
        ok_plain = plain.check(ident.pivots, ident.positive_definite)
        differ += ok != ok_plain
        if t % 25 == 24:
            w = lam ** (t - np.arange(t + 1))
            S = (Z[: t + 1] * w[:, None]).T @ Z[: t + 1] + np.eye(4) / info_init
            piv = np.diag(np.linalg.cholesky(S)) ** 2
            ref = piv.min() >= max(100.0 / info_init, floor) and piv.min() >= 1e-9 * piv.max()
            assert ok == ref, t
    assert differ > 0                                       # the floor decides somewhere
    with pytest.raises(ValueError, match="min_pivot"):
        IdentifiabilityMonitor(min_pivot=-1.0)


def test_identifiability_threshold_changes_the_composed_controller():
    base = PRESETS["default"].replace(estimation_window=0)
    r_low, _, _ = _run(base.replace(identifiability_threshold=1e-10), arm="mid")
    r_0, _, _ = _run(base.replace(identifiability_threshold=0.0), arm="mid")
    r_high, _, _ = _run(base.replace(identifiability_threshold=1e3), arm="mid")
    # below the relative floor 100/info_init (1e-4 V^2) it changes nothing
    assert np.array_equal(r_low["u"], r_0["u"])
    # far above any pivot: estimation never runs, the model is never identified
    assert not np.any(r_high["estimating"]) and not np.any(r_high["identifiable"])
    assert not np.any(r_high["a"])
    assert np.any(r_low["estimating"])


# ------------------------------------------------------------------- scenarios
def _read_csv(path):
    import csv

    with open(path) as f:
        rows = list(csv.DictReader(f))
    return rows


def test_ablation_steps_go_from_the_paper_preset_to_the_defaults():
    from scenarios.ablation import STEPS, ablation_steps, leave_one_out

    steps = ablation_steps()
    assert steps[0][2] == PRESETS["paper"] and steps[-1][2] == PRESETS["default"]
    # one addition per step: each step changes only the parameters it names
    for (label, _, prev), (_, _, cur), (_, _, values) in zip(steps, steps[1:], STEPS[1:]):
        changed = {k for k, v in cur.as_dict().items() if v != prev.as_dict()[k]}
        assert changed and changed <= set(values), label
    # leave one out: the defaults with exactly that step's parameters at the paper's values
    for (label, p), (_, _, values) in zip(leave_one_out()[1:], STEPS[1:]):
        diff = {k for k, v in p.as_dict().items() if v != PRESETS["default"].as_dict()[k]}
        assert diff <= set(values) and diff, label


def test_family_ablation_spec_is_the_steps_and_is_committed(sac_dist):
    """The family spec's variants expand to the ablation's configurations (by the campaign's
    own expansion), and campaigns/ablation_family.toml is the current spec."""
    from sac_fmu.campaign import prepare
    from scenarios.ablation import (FAMILY_ABLATION_SPEC, ablation_steps, family_aliases,
                                    family_spec, leave_one_out)

    assert FAMILY_ABLATION_SPEC.read_text() == family_spec(40), (
        "campaigns/ablation_family.toml is stale: python -m sac_fmu.campaign.ablation spec > "
        "campaigns/ablation_family.toml")
    _, runs, _ = prepare(FAMILY_ABLATION_SPEC, sac_dist)
    by = {}
    for r in runs:
        by.setdefault(r.labels["variant"], []).append(r)
    expected = {label: p for label, _, p in ablation_steps()}
    loo = dict(leave_one_out()[1:])
    for label in family_aliases():
        assert loo.pop(label) in expected.values()   # run once, as that step
    expected.update(loo)
    assert list(by) == list(expected)
    for label, params in expected.items():
        assert len(by[label]) == 40 and [r.labels["plant_index"] for r in by[label]] == \
            list(range(40))
        assert by[label][0].config["controller"] == pytest.approx(params.as_dict()), label
    # the same plants for every configuration
    assert len({json.dumps(r.config["plant"], sort_keys=True) for r in runs}) == 40


def test_ablation_scenario_rows_equal_direct_runs(sac_dist, tmp_path):
    from scenarios import ablation, cosim
    from scenarios.metrics import EVENT_NAMES, compare_runs

    out = tmp_path / "ablation"
    summary = ablation.run(sac_dist, out, short=True, show_progress=False)
    for name in ("ablation.csv", "ablation.png", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    rows = _read_csv(out / "ablation.csv")
    assert len(rows) == len(ablation.STEPS) * len(EVENT_NAMES)
    prog = MotionProgram.standard(short=True)
    w = cosim.run_uncontrolled(sac_dist, "mid", prog.u_ref, prog.sample_period, 0)
    for step, preset in (("paper", "paper"), (ablation.DEFAULTS_STEP, "default")):
        c = cosim.run_controlled(sac_dist, "mid", prog.u_ref, prog.direction,
                                 prog.sample_period, cosim.controller_start_values(preset))
        m = compare_runs(w["y"], c["y"], w["velocity"], c["velocity"], prog.events,
                         prog.sample_period)
        for e in EVENT_NAMES:
            row = next(r for r in rows if r["step"] == step and r["event"] == e)
            assert float(row["J_with"]) == m[e]["J_with"]
            assert float(row["J_improvement"]) == m[e]["J_improvement"]
    assert "| paper |" in summary


def test_kalman_two_step_equals_the_arx_forecast_in_this_filter_design():
    """With the ARX equation error on the first state and no measurement noise (R = 0),
    the Kalman update sets x_1 = y and leaves the other states at their model prediction,
    whatever P (also right after a covariance reset): the state is the ARX predictor's,
    so y_pred2 (Fig. 7) equals y_pred2_arx (Fig. 6) to rounding."""
    r, _, _ = _preset_run("paper")
    scale = np.max(np.abs(r["y"]))
    np.testing.assert_allclose(r["y_pred2"], r["y_pred2_arx"], rtol=0, atol=1e-12 * scale)
    assert np.any(r["abrupt_change"])                      # resets happened in this run
