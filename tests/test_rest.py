"""Tests of the constant-command control (controller/rest.py) against batch and simulated references."""
import dataclasses
import math

import numpy as np
import pytest
import scipy.signal

from controller import ControllerParameters, SupervisoryAdaptiveController
from controller.predictive import KalmanFilter, PredictiveLaw, arx_to_observer_ss
from controller.rest import REST_B_FORGETTING, REST_FORGETTING, REST_NB, RestControl, predicted_ratio

N_AR = 6


def _mode(f_hz: float, r: float, h: float = 0.0025) -> np.ndarray:
    """``[a_1, a_2]`` of a pole pair at ``f_hz`` with modulus ``r``."""
    th = 2 * math.pi * f_hz * h
    return np.array([-2 * r * math.cos(th), r * r])


def _fed_rest(seed: int = 0, samples: int = 4000):
    """A RestControl fed the data of an ARX plant under coloured noise, with three ramps.

    Returns the part and the recorded ``y_c``, ``du`` and identifier flags.
    """
    p = ControllerParameters(n_max=N_AR, n_init=N_AR, rest_control=True, enable_control=False)
    rest = RestControl(p)
    rng = np.random.default_rng(seed)
    a = np.r_[_mode(20.0, 0.99), 0.0]                       # y(t) = -a1 y(t-1) - a2 y(t-2) + ...
    b = np.array([0.0, 0.02, 0.01])
    noise = scipy.signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal(samples)) * 1e-5
    u = np.zeros(samples)
    for k0 in (200, 1500, 2800):                            # 40-sample ramps up and down
        u[k0:k0 + 40] += np.linspace(0.025, 1.0, 40)
        u[k0 + 40:k0 + 400] += 1.0
        u[k0 + 400:k0 + 440] += np.linspace(0.975, 0.0, 40)
    u += 0.002 * (rng.random(samples) < 0.01)               # sparse input blips at rest
    du = np.r_[0.0, np.diff(u)]
    y = np.zeros(samples)
    fed = np.zeros(samples, dtype=bool)
    for t in range(samples):
        acc = noise[t]
        for i in range(3):
            if t - 1 - i >= 0:
                acc += -a[i] * y[t - 1 - i] + b[i] * du[t - 1 - i]
        y[t] = acc
        fed[t] = any(k0 <= t < k0 + 300 for k0 in (200, 640, 1500, 1940, 2800, 3240))
        rest.control(y[t], 1000, False, 0.0, False)
        rest.after(u[t], 0.0, bool(fed[t]), False)
    return rest, y, du


def test_fits_equal_weighted_batch_least_squares():
    """a: AR fit over the constant-command rows; b: A(q) y on du lags over the excited rows,
    both with the forgetting weights, against numpy's least squares on the recorded data."""
    rest, y, du = _fed_rest()
    a, b = np.r_[_mode(20.0, 0.99), 0.0], np.array([0.0, 0.02, 0.01])
    assert rest.renew() or rest.b.any()
    n, N = N_AR, REST_NB
    # the part's history starts as zeros: so does the reference's
    pad = N + 2
    y, du = np.r_[np.zeros(pad), y], np.r_[np.zeros(pad), du]
    ar_rows, ex_rows = [], []
    for t in range(pad, len(y)):
        v = du[t - N:t][::-1]                                # du(t-1), ..., du(t-N)
        if np.any(v):
            ex_rows.append(t)
        elif du[t - N - 1] == 0.0:
            ar_rows.append(t)
    assert len(ar_rows) > 500 and len(ex_rows) > 500
    # AR: y(t) = -sum a_i y(t-i) + c, weights REST_FORGETTING^age
    X = np.array([np.r_[y[t - n:t][::-1], 1.0] for t in ar_rows])
    sw = np.sqrt(REST_FORGETTING ** np.arange(len(ar_rows) - 1, -1, -1.0))
    sol = np.linalg.lstsq(X * sw[:, None], y[ar_rows] * sw, rcond=None)[0]
    a_ref = -sol[:n]
    np.testing.assert_allclose(rest.a, a_ref, rtol=1e-7, atol=1e-9)
    # B given that A: A(q) y(t) = sum b_j du(t-1-j), weights lambda^age
    lam = REST_B_FORGETTING
    lhs = np.array([y[t] + a_ref @ y[t - n:t][::-1] for t in ex_rows])
    V = np.array([du[t - N:t][::-1] for t in ex_rows])
    sw = np.sqrt(lam ** np.arange(len(ex_rows) - 1, -1, -1.0))
    b_ref = np.linalg.lstsq(V * sw[:, None], lhs * sw, rcond=None)[0]
    np.testing.assert_allclose(rest.b, b_ref, rtol=1e-6, atol=1e-8 * np.abs(b_ref).max())
    # the plant's response is found although the noise is coloured (the AR fit at rest holds
    # the noise's pole too, and B the same factor): B/A of the fit against the plant's
    errs = []
    for f_hz in (5.0, 12.0, 20.0, 30.0, 60.0):
        q = np.exp(-2j * math.pi * f_hz * 0.0025) ** np.arange(N + 1)
        g_fit = (q[1:] @ rest.b) / (q[:n + 1] @ np.r_[1.0, rest.a])
        g_true = (q[1:4] @ b) / (q[:4] @ np.r_[1.0, a])
        errs.append(abs(g_fit / g_true - 1.0))
    assert max(errs) < 0.1, errs


def test_law_output_equals_the_law_on_the_dead_beat_state():
    rest, _, _ = _fed_rest(seed=1)
    assert rest.renew()
    A, B, C = rest.model()
    p = ControllerParameters()
    law = PredictiveLaw(A, B, C, p.horizon, p.control_weight, p.control_horizon, p.relative_weight)
    kf = KalmanFilter(1)
    kf.set_model(A, B, C, noise_var=1.0)
    m = A.shape[0]
    kf.rebuild_from_history(rest.y[-m:], rest.u[-(m - 1):])
    ref = law.control(kf.x, 0.3)
    assert rest.law_output(0.3) == pytest.approx(ref, rel=1e-9, abs=1e-15)


def test_predicted_ratio_matches_a_simulated_loop():
    """var(y) / var(y_d) of the loop simulated sample by sample (dead-beat state rebuilt from
    the history, the law applied with authority alpha) against the exact prediction."""
    a_d = _mode(20.0, 0.97)
    # the model on du, as RestControl builds it: A(q) y = B(q) (1 - q^-1) u
    a = np.r_[a_d, 0.0]
    b = np.array([0.0, 0.03, 0.01])
    a_u = np.r_[a, 0.0]
    b_u = np.r_[b, 0.0] - np.r_[0.0, b]
    A, B, C = arx_to_observer_ss(a_u, b_u)
    law = PredictiveLaw(A, B, C, 20, 3.0, 5, True)
    alpha = 0.5
    pred = predicted_ratio(a_d, A, B, law.Kx, alpha)
    assert 0.05 < pred < 0.95
    rng = np.random.default_rng(7)
    T = 60000
    yd = scipy.signal.lfilter([0.0, 1.0], np.r_[1.0, a_d], rng.standard_normal(T))
    m = A.shape[0]
    kf = KalmanFilter(1)
    kf.set_model(A, B, C, noise_var=1.0)
    xg = np.zeros(m)                       # the model's own state, driven by u
    y = np.zeros(T)
    u = np.zeros(T)
    for t in range(T):
        y[t] = yd[t] + C @ xg
        if t >= m:
            kf.rebuild_from_history(y[t - m + 1:t + 1], u[t - m + 1:t])
            u[t] = alpha * law.control(kf.x, 0.0)
        xg = A @ xg + B * u[t]
    ratio = np.var(y[1000:]) / np.var(yd[1000:])
    assert ratio == pytest.approx(pred, rel=0.05)


def test_predicted_ratio_of_no_correction_is_one_and_unstable_is_inf():
    a_d = _mode(25.0, 0.98)
    A, B, _ = arx_to_observer_ss(np.r_[a_d, 0.0], np.array([0.0, 0.01, -0.01]))
    assert predicted_ratio(a_d, A, B, np.zeros(3), 1.0) == pytest.approx(1.0, rel=1e-9)
    # u = -Kx x with a huge gain on y: the loop of model and law is unstable
    assert predicted_ratio(a_d, A, B, np.array([-500.0, 0.0, 0.0]), 1.0) == math.inf
    assert predicted_ratio(np.array([-2.0, 1.01]), A, B, np.zeros(3), 1.0) == math.inf


def _family_run(index: int, **params):
    from plant_models.family import draw_family_plant
    from scenarios import disturbance as D
    from scenarios.closed_loop import run_closed_loop

    pp = dataclasses.replace(draw_family_plant(index).plant_parameters(seed=index), seed=index)
    prog = D.program()
    dist = D.disturbances(prog, index)
    r = run_closed_loop(pp, SupervisoryAdaptiveController(ControllerParameters(**params)), prog,
                        record=("u_c",), disturbance=dist)
    return D.window_powers(r["y"], D.windows(prog))


def test_rest_control_lowers_the_floor_vibration_on_a_family_plant():
    """Family plant 14 (seed 0) under the disturbance scenario: with the rest control every
    window is within the safety bound of the feed-forward alone, and the windows from the
    second move on lose at least a third of their power; the defaults hold them."""
    ff = _family_run(14, enable_control=False)
    off = _family_run(14)
    on = _family_run(14, rest_control=True)
    assert np.all(on <= 1.1 * ff)
    assert np.median(on[3:] / ff[3:]) < 0.67
    assert np.median(off[3:] / ff[3:]) > 0.95


def test_state_round_trip_with_rest_control_is_bit_exact():
    """Mid-run, with the rest correction on: get_state -> codec -> set_state continues bit for bit."""
    codec = pytest.importorskip("fmu_src.state_codec")
    from plant_models import CMMPlant
    from plant_models.family import draw_family_plant
    from scenarios import disturbance as D

    pp = dataclasses.replace(draw_family_plant(14).plant_parameters(seed=14), seed=14)
    prog = D.program()
    dist = D.disturbances(prog, 14)
    h = prog.sample_period

    def drive(sac, plant, k0, k1, y, u_prev):
        # the contract's exchange: u computed from y(t_k) is applied over [t_k + h, t_k + 2h]
        outs = []
        for k in range(k0, k1):
            o = sac.step(y, float(prog.u_ref[k]), int(prog.direction[k]))
            outs.append(o)
            uk, u_prev = u_prev, o["u"]
            y = plant.step(uk, h, base_acceleration=float(dist["base_acceleration"][k]),
                           probe_force=float(dist["probe_force"][k])).y
        return outs, y, u_prev

    sac = SupervisoryAdaptiveController(ControllerParameters(rest_control=True))
    # the fresh state (no model yet: ratio, spread, impulse are inf) passes the codec too
    fresh = codec.decode_state(codec.encode_state(sac.get_state(), "SupervisoryAdaptiveController",
                                                  "0" * 16), "SupervisoryAdaptiveController", "0" * 16)
    assert fresh["parts"]["rest"]["ratio"] == math.inf
    SupervisoryAdaptiveController().set_state(fresh)
    plant = CMMPlant(pp)
    k_mid = int(prog.events["stop(+X)"]) + 900
    _, y, u_prev = drive(sac, plant, 0, k_mid, plant.outputs().y, 0.0)
    assert sac.rest.active and sac.rest.alpha > 0.0
    blob = codec.encode_state(sac.get_state(), "SupervisoryAdaptiveController", "0" * 16)
    twin = SupervisoryAdaptiveController()
    twin.set_state(codec.decode_state(blob, "SupervisoryAdaptiveController", "0" * 16))
    plant2 = CMMPlant(pp)
    plant2.set_state(plant.get_state())
    ref, _, _ = drive(sac, plant, k_mid, k_mid + 400, y, u_prev)
    got, _, _ = drive(twin, plant2, k_mid, k_mid + 400, y, u_prev)
    assert any(o["u_c"] != 0.0 for o in ref)
    for o1, o2 in zip(ref, got):
        assert o1["u"] == o2["u"] and o1["u_c"] == o2["u_c"]
