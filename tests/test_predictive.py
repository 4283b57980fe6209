"""Tests of controller.predictive against independent references.

References used: direct ARX difference-equation recursion (predictions, free and forced
responses built column by column), python-control (transfer function, closed-loop
poles via ``feedback``, steady-state Kalman gain via ``dlqe``), a textbook Kalman filter
written here, and numpy.linalg.lstsq / scipy.optimize.minimize on cost (9).
"""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.optimize import minimize

from controller.predictive import (
    KalmanFilter,
    PredictiveLaw,
    arx_to_observer_ss,
    predict_outputs,
    two_step_prediction,
)


def random_arx(rng: np.random.Generator, n: int, radius: float = 0.97) -> tuple[np.ndarray, np.ndarray]:
    """Stable ARX(n, n-1): lightly damped complex poles (vibration modes), random b."""
    poles = []
    while len(poles) < n - 1:
        r, w = rng.uniform(0.8, radius), rng.uniform(0.2, 2.8)
        poles += [r * np.exp(1j * w), r * np.exp(-1j * w)]
    if len(poles) < n:
        poles.append(rng.uniform(-0.9, 0.9))
    a = np.real(np.poly(poles[:n]))[1:]
    b = rng.normal(size=n)
    return a, b


def arx_sim(a, b, y_past, u_past, u_future, v_future=None):
    """Direct recursion of eq. (1): y(t) = -sum a_i y(t-i) + sum b_i u(t-1-i) + v(t).

    y_past ends with y(k), u_past ends with u(k-1); u_future = u(k), u(k+1), ...
    Returns y(k+1), ..., y(k+len(u_future)).
    """
    n = len(a)
    y = list(y_past)
    u = list(u_past) + list(u_future)
    k = len(y_past) - 1          # index of y(k) in y; u(k) is u[len(u_past)]
    off = len(u_past) - k        # u index of sample t is t + off
    out = []
    for i, _ in enumerate(u_future):
        t = k + 1 + i
        val = 0.0
        for j in range(1, n + 1):
            val += -a[j - 1] * y[t - j]
        for j in range(n):
            val += b[j] * u[t - 1 - j + off]
        if v_future is not None:
            val += v_future[i]
        y.append(val)
        out.append(val)
    return np.array(out)


def arx_data(rng, a, b, T, noise=0.1):
    n = len(a)
    u = rng.normal(size=T)
    v = noise * rng.normal(size=T)
    y = np.zeros(T)
    for t in range(T):
        acc = v[t]
        for j in range(1, n + 1):
            if t - j >= 0:
                acc += -a[j - 1] * y[t - j]
        for j in range(n):
            if t - 1 - j >= 0:
                acc += b[j] * u[t - 1 - j]
        y[t] = acc
    return y, u


def run_kf(kf, y, u, upto):
    """Filter y[0..upto] with inputs u[0..upto-1]; returns after update(y[upto])."""
    for t in range(upto + 1):
        kf.update(y[t])
        if t < upto:
            kf.predict(u[t])


# --------------------------------------------------------------------------- model

@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_observer_form_transfer_function_equals_arx(n):
    rng = np.random.default_rng(10 + n)
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    ss = control.ss(A, B[:, None], C[None, :], 0, dt=True)
    # ARX: Y/U = (b_0 z^-1 + ... + b_{n-1} z^-n) / (1 + a_1 z^-1 + ... + a_n z^-n)
    tf = control.tf(b, np.concatenate(([1.0], a)), dt=True)
    z = np.exp(1j * np.linspace(0.1, 3.0, 7))
    np.testing.assert_allclose(ss(z), tf(z), rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- predictions

@pytest.mark.parametrize("n", [1, 3, 8])
def test_kf_predictions_match_arx_recursion(n):
    rng = np.random.default_rng(100 + n)
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    y, u = arx_data(rng, a, b, 120)
    kf = KalmanFilter(n)
    kf.set_model(A, B, C, noise_var=0.01)
    k, Np = 80, 6
    run_kf(kf, y, u, k)
    u_future = rng.normal(size=Np)
    ref = arx_sim(a, b, y[: k + 1], u[:k], u_future)
    np.testing.assert_allclose(predict_outputs(A, B, C, kf.x, u_future), ref, rtol=1e-9, atol=1e-9)
    assert two_step_prediction(A, B, C, kf.x, u_future[0], u_future[1]) == pytest.approx(ref[1], abs=1e-9)
    # the filter's precomputed two-step prediction, input held: the ARX recursion
    held = np.full(2, u_future[0])
    assert kf.two_step(held[0]) == pytest.approx(arx_sim(a, b, y[: k + 1], u[:k], held)[1], abs=1e-9)
    # output form: the first state is the measured output, P(k|k) is dead-beat zero
    assert kf.x[0] == pytest.approx(y[k], abs=1e-12)
    np.testing.assert_allclose(kf.P, 0.0, atol=1e-9)


@pytest.mark.parametrize("n", [1, 2, 6])
def test_rebuild_from_history_is_exact(n):
    rng = np.random.default_rng(200 + n)
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    y, u = arx_data(rng, a, b, 60)
    k = 40
    kf = KalmanFilter(n)
    kf.set_model(A, B, C, noise_var=1.0)
    kf.rebuild_from_history(y[: k + 1], u[:k])
    u_future = rng.normal(size=5)
    ref = arx_sim(a, b, y[: k + 1], u[:k], u_future)
    np.testing.assert_allclose(predict_outputs(A, B, C, kf.x, u_future), ref, rtol=1e-10, atol=1e-10)
    assert np.all(kf.P == 0.0)
    x_long = kf.x.copy()
    kf.rebuild_from_history(y[k - n + 1: k + 1], u[k - n + 1: k])     # exactly n and n-1 samples
    np.testing.assert_array_equal(kf.x, x_long)
    # and continuing to filter from the rebuilt state stays on the ARX predictor
    kf.predict(u[k])
    pred = arx_sim(a, b, y[: k + 1], u[:k], [u[k]])[0]
    assert kf.x[0] == pytest.approx(pred, abs=1e-10)
    kf.rebuild_from_history(y[: k + 1], u[:k], p_reset=3.0)
    np.testing.assert_array_equal(kf.P, 3.0 * np.eye(n))
    with pytest.raises(ValueError, match="y_hist"):
        kf.rebuild_from_history(y[: n - 1], u[:k])


# --------------------------------------------------------------------------- Kalman filter

def textbook_kf(A, B, C, Q, R, x0, P0, ys, us):
    """Plain KF: measurement update with y(k), then time update with u(k)."""
    x, P = x0.copy(), P0.copy()
    out = []
    for yk, uk in zip(ys, us):
        S = C @ P @ C + R
        K = P @ C / S
        x = x + K * (yk - C @ x)
        P = (np.eye(len(x)) - np.outer(K, C)) @ P
        out.append((x.copy(), P.copy()))
        x = A @ x + B * uk
        P = A @ P @ A.T + Q
    return out


@pytest.mark.parametrize("general_c,r", [(False, 0.05), (True, 0.05), (False, 0.0), (True, 0.0)])
def test_kf_matches_textbook_filter(general_c, r):
    # r = 0 with C = e_1 runs the dead-beat fast path (P = 0 / P = Q) after n samples
    rng = np.random.default_rng(7)
    n = 4
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    if general_c:
        C = rng.normal(size=n)
    y, u = arx_data(rng, a, b, 50)
    s2 = 0.3
    kf = KalmanFilter(n, p_init=2.0)
    kf.set_model(A, B, C, noise_var=s2, meas_var=r)
    Q = np.zeros((n, n))
    Q[0, 0] = s2
    ref = textbook_kf(A, B, C, Q, r, np.zeros(n), 2.0 * np.eye(n), y, u)
    for t in range(len(y)):
        kf.update(y[t])
        np.testing.assert_allclose(kf.x, ref[t][0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(kf.P, ref[t][1], rtol=1e-8, atol=1e-12)
        kf.predict(u[t])
    # after a covariance reset the general path runs again, still equal to the textbook filter
    kf.update(y[0])
    kf.reset_covariance(4.0)
    ref = textbook_kf(A, B, C, Q, r, kf.x, 4.0 * np.eye(n), y[1:20], u[1:20])
    for t in range(19):
        kf.update(y[t + 1])
        np.testing.assert_allclose(kf.x, ref[t][0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(kf.P, ref[t][1], rtol=1e-8, atol=1e-12)
        kf.predict(u[t + 1])


def test_kf_model_order_change_redimensions():
    rng = np.random.default_rng(12)
    kf = KalmanFilter(2)
    a, b = random_arx(rng, 5)
    kf.set_model(*arx_to_observer_ss(a, b), noise_var=0.1)
    assert kf.x.shape == (5,) and kf.P.shape == (5, 5) and kf.n == 5
    y, u = arx_data(rng, a, b, 30)
    run_kf(kf, y, u, 20)
    assert kf.x[0] == pytest.approx(y[20], abs=1e-12)


def test_kf_steady_state_matches_dlqe():
    rng = np.random.default_rng(8)
    n = 5
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    s2, r = 0.5, 0.2
    kf = KalmanFilter(n)
    kf.set_model(A, B, C, noise_var=s2, meas_var=r)
    for _ in range(3000):
        kf.update(0.0)
        kf.predict(0.0)
    G = np.zeros((n, 1))
    G[0, 0] = 1.0
    L, P, _ = control.dlqe(A, G, C[None, :], [[s2]], [[r]])
    np.testing.assert_allclose(kf.P, P, rtol=1e-7, atol=1e-10)   # a-priori covariance
    k_filter = kf.P @ C / (C @ kf.P @ C + r)
    np.testing.assert_allclose(A @ k_filter, L[:, 0], rtol=1e-7, atol=1e-10)  # predictor gain


def test_kf_dead_beat_without_sensor_noise():
    # R = 0: steady state P(k+1|k) = Q (the state is known exactly from the data)
    rng = np.random.default_rng(9)
    n = 6
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    kf = KalmanFilter(n, p_init=10.0)
    kf.set_model(A, B, C, noise_var=0.7)
    for _ in range(n + 1):
        kf.update(rng.normal())
        kf.predict(rng.normal())
    Q = np.zeros((n, n))
    Q[0, 0] = 0.7
    np.testing.assert_allclose(kf.P, Q, atol=1e-9)


def test_kf_state_round_trip_and_validation():
    rng = np.random.default_rng(11)
    a, b = random_arx(rng, 3)
    A, B, C = arx_to_observer_ss(a, b)
    kf = KalmanFilter(3)
    kf.set_model(A, B, C, noise_var=0.1, meas_var=0.01)
    ys, us = rng.normal(size=20), rng.normal(size=20)
    for t in range(10):
        kf.update(ys[t])
        kf.predict(us[t])
    st = kf.get_state()
    kf2 = KalmanFilter(1)
    kf2.set_state(st)
    st["x"][0] = 99.0                               # the saved arrays are copies
    for t in range(10, 20):
        for f in (kf, kf2):
            f.update(ys[t])
            f.predict(us[t])
    np.testing.assert_array_equal(kf.x, kf2.x)
    np.testing.assert_array_equal(kf.P, kf2.P)
    before = kf.get_state()
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="y must be finite"):
            kf.update(bad)
        with pytest.raises(ValueError, match="u must be finite"):
            kf.predict(bad)
    after = kf.get_state()
    np.testing.assert_array_equal(before["x"], after["x"])
    np.testing.assert_array_equal(before["P"], after["P"])
    kf.reset_covariance(5.0)
    np.testing.assert_array_equal(kf.P, 5.0 * np.eye(3))
    with pytest.raises(ValueError, match="p_s must be > 0"):
        kf.reset_covariance(-1.0)
    with pytest.raises(ValueError, match="noise_var must be > 0"):
        kf.set_model(A, B, C, noise_var=0.0)


# --------------------------------------------------------------------------- control law

def stacked_by_recursion(a, b, y_past, u_past, u_s, Np, Nu):
    """Free response f (u = u_s held) and forced matrix G, all by ARX recursion."""
    f = arx_sim(a, b, y_past, u_past, np.full(Np, u_s))
    G = np.empty((Np, Nu))
    for j in range(Nu):
        uc = np.zeros(Np)
        uc[j] = 1.0
        G[:, j] = arx_sim(a, b, y_past, u_past, u_s + uc) - f
    return f, G


def cost9(a, b, y_past, u_past, u_s, Np, R, uc_moves):
    """Cost (9) as used: sum yhat^2 + R sum u_c^2, predictions by ARX recursion."""
    uc = np.zeros(Np)
    uc[: len(uc_moves)] = uc_moves
    yhat = arx_sim(a, b, y_past, u_past, u_s + uc)
    return float(yhat @ yhat + R * np.sum(np.asarray(uc_moves) ** 2))


@pytest.mark.parametrize("n,Np,Nu,weight,rel", [
    (2, 4, 1, 0.05, False), (4, 4, 1, 0.5, False), (8, 4, 1, 0.05, False),
    (4, 6, 3, 0.05, False), (6, 8, 8, 0.2, False), (5, 4, 1, 0.1, True), (5, 6, 2, 0.3, True),
])
def test_law_minimises_cost9(n, Np, Nu, weight, rel):
    rng = np.random.default_rng(1000 + 10 * n + Np + Nu)
    a, b = random_arx(rng, n)
    A, B, C = arx_to_observer_ss(a, b)
    y, u = arx_data(rng, a, b, 60)
    k, u_s = 50, 0.8
    kf = KalmanFilter(n)
    kf.set_model(A, B, C, noise_var=0.01)
    run_kf(kf, y, u, k)
    law = PredictiveLaw(A, B, C, horizon=Np, weight=weight, control_horizon=Nu, relative_weight=rel)
    f, G = stacked_by_recursion(a, b, y[: k + 1], u[:k], u_s, Np, Nu)
    R = weight * float(G[:, 0] @ G[:, 0]) if rel else weight
    assert law.R_eff == pytest.approx(R, rel=1e-10)
    # lstsq on the stacked problem [G; sqrt(R) I] u = [-f; 0]
    M = np.vstack([G, np.sqrt(R) * np.eye(Nu)])
    rhs = np.concatenate([-f, np.zeros(Nu)])
    u_ls = np.linalg.lstsq(M, rhs, rcond=None)[0]
    uc = law.control(kf.x, u_s)
    assert uc == pytest.approx(u_ls[0], rel=1e-8, abs=1e-10)
    np.testing.assert_allclose(law.control_sequence(kf.x, u_s), u_ls, rtol=1e-8, atol=1e-10)
    # numerical minimisation of the cost evaluated by recursion
    res = minimize(lambda v: cost9(a, b, y[: k + 1], u[:k], u_s, Np, R, v), np.zeros(Nu),
                   method="BFGS", options={"gtol": 1e-10})
    assert uc == pytest.approx(res.x[0], rel=1e-4, abs=1e-6)
    if Nu == 1:
        # eq. (10) with the free response including u_s
        g = G[:, 0]
        assert uc == pytest.approx(-(g @ f) / (g @ g + R), rel=1e-9, abs=1e-12)


def test_law_gains_and_zero_gain_model():
    rng = np.random.default_rng(3)
    a, b = random_arx(rng, 3)
    A, B, C = arx_to_observer_ss(a, b)
    law = PredictiveLaw(A, B, C, horizon=4, weight=0.05)
    x = rng.normal(size=3)
    assert law.control(x, 0.3) == pytest.approx(-(law.Kx @ x + law.ks * 0.3), rel=1e-14)
    zero = PredictiveLaw(A, np.zeros(3), C, horizon=4, weight=0.05)
    assert zero.control(x, 1.0) == 0.0
    with pytest.raises(ValueError, match="control_horizon"):
        PredictiveLaw(A, B, C, horizon=3, control_horizon=4)
    with pytest.raises(ValueError, match="weight must be >= 0"):
        PredictiveLaw(A, B, C, weight=-1.0)
    with pytest.raises(ValueError, match="finite"):
        law.control(np.array([np.nan, 0.0, 0.0]), 0.0)
    with pytest.raises(ValueError, match="finite"):
        law.control(x, np.inf)


def test_closed_loop_poles_match_python_control():
    rng = np.random.default_rng(21)
    seen = set()
    for trial in range(30):
        n = int(rng.integers(2, 9))
        a, b = random_arx(rng, n, radius=0.995)
        A, B, C = arx_to_observer_ss(a, b)
        Np = int(rng.choice([2, 4, 8]))
        law = PredictiveLaw(A, B, C, horizon=Np, weight=float(rng.choice([0.01, 0.05, 0.5])),
                            control_horizon=int(rng.integers(1, Np + 1)))
        plant = control.ss(A, B[:, None], np.eye(n), np.zeros((n, 1)), dt=True)
        cl = control.feedback(plant, law.Kx[None, :])        # u = -Kx x
        ref = np.sort_complex(control.poles(cl))
        np.testing.assert_allclose(np.sort_complex(law.closed_loop_poles()), ref, atol=1e-7)
        stable = bool(np.all(np.abs(ref) < 1.0))
        assert law.is_stable() == stable
        assert law.is_stable(margin=0.5) == bool(np.all(np.abs(ref) < 0.5))
        seen.add(stable)
    assert seen == {True, False}          # both outcomes were exercised


def test_minimum_variance_poles_are_b_zeros():
    # Np = 1, R = 0: the closed-loop poles are the zeros of B(z) (plus one at 0)
    a = np.real(np.poly([0.9 * np.exp(0.5j), 0.9 * np.exp(-0.5j), 0.3]))[1:]
    b = np.array([1.0, -2.5, 1.0])                        # zeros 2 and 0.5: non-minimum phase
    A, B, C = arx_to_observer_ss(a, b)
    law = PredictiveLaw(A, B, C, horizon=1, weight=0.0)
    expected = np.sort_complex(np.concatenate([np.roots(b), [0.0]]))
    np.testing.assert_allclose(np.sort_complex(law.closed_loop_poles()), expected, atol=1e-9)
    assert not law.is_stable()
