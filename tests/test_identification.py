"""Tests of controller.identification.DDSIdentifier against weighted batch least squares."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from controller.identification import DDSIdentifier, DDSParameters


def _regressors(y: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
    """Rows z_k(s) = [y(s-1), u(s-1), ..., y(s-k), u(s-k)], zeros before sample 0."""
    T = len(y)
    H = np.zeros((T, 2 * k))
    for i in range(1, k + 1):
        H[i:, 2 * (i - 1)] = y[:-i]
        H[i:, 2 * (i - 1) + 1] = u[:-i]
    return H


def _batch(y, u, k, lam, t, ridge):
    """Weighted batch LS (numpy lstsq) of order k over samples 0..t, optional exact ridge."""
    H = _regressors(y[: t + 1], u[: t + 1], k)
    w = np.sqrt(lam ** (t - np.arange(t + 1)))
    A, b = H * w[:, None], y[: t + 1] * w
    if ridge > 0:
        A = np.vstack([A, math.sqrt(ridge) * np.eye(2 * k)])
        b = np.concatenate([b, np.zeros(2 * k)])
    th, *_ = np.linalg.lstsq(A, b, rcond=None)
    J = float(np.sum((b - A @ th) ** 2)) + ridge
    return th, J


def _data(seed: int, T: int):
    rng = np.random.default_rng(seed)
    a = np.real(np.poly([0.9 * np.exp(0.5j), 0.9 * np.exp(-0.5j), 0.7]))
    u = rng.standard_normal(T)
    y = lfilter([0.0, 1.0, 0.5, -0.3], a, u) + 0.2 * rng.standard_normal(T)
    return y, u


@pytest.mark.parametrize("lam", [1.0, 0.99, 0.95])
def test_every_order_equals_weighted_batch_least_squares(lam):
    n, T = 6, 300
    y, u = _data(1, T)
    info_init = 1e6
    ident = DDSIdentifier(n_max=n, forgetting=lam, info_init=info_init)
    for t in range(T):
        ident.update(y[t], u[t])
        if t in (40, T - 1):
            for k in range(1, n + 1):
                assert ident.theta_time(k) == t
                tt = ident.theta_time(k)
                # exact: the stabilised-forgetting prior is the ridge I/info_init
                th, J = _batch(y, u, k, lam, tt, 1.0 / info_init)
                a, b = ident.theta(k)
                np.testing.assert_allclose(-a, th[0::2], rtol=1e-8, atol=1e-8 * np.abs(th).max())
                np.testing.assert_allclose(b, th[1::2], rtol=1e-8, atol=1e-8 * np.abs(th).max())
                assert ident.loss(k) == pytest.approx(J, rel=1e-8)
                # plain batch least squares (no prior): equal up to the prior's effect,
                # J0 <= J <= J0 + (1 + ||theta0||^2) / info_init
                th0, J0 = _batch(y, u, k, lam, tt, 0.0)
                bound = (1.0 + th0 @ th0) / info_init
                assert J0 * (1 - 1e-10) <= ident.loss(k) <= J0 * (1 + 1e-10) + bound


@pytest.mark.parametrize("lam", [1.0, 0.99, 0.95])
def test_plain_lstsq_to_1e8_with_weak_prior(lam):
    """With info_init large the estimate equals plain weighted lstsq (no prior) to 1e-8."""
    n, T = 6, 250
    y, u = _data(2, T)
    ident = DDSIdentifier(n_max=n, forgetting=lam, info_init=1e12)
    for t in range(T):
        ident.update(y[t], u[t])
    for k in range(1, n + 1):
        th0, J0 = _batch(y, u, k, lam, T - 1, 0.0)
        np.testing.assert_allclose(ident.theta_vector(k), th0, rtol=1e-8, atol=1e-8 * np.abs(th0).max())
        assert ident.loss(k) == pytest.approx(J0, rel=1e-8)


def test_residuals_and_increments_against_definitions():
    n, T, lam = 4, 200, 0.97
    y, u = _data(3, T)
    ident = DDSIdentifier(n_max=n, forgetting=lam, info_init=1e6)
    prev_theta = np.zeros((n, 2 * n))
    prev_J = np.full(n, 1e-6)
    for t in range(T):
        ident.update(y[t], u[t])
        z = np.zeros(2 * n)
        for i in range(1, n + 1):
            if t - i >= 0:
                z[2 * (i - 1)] = y[t - i]
                z[2 * (i - 1) + 1] = u[t - i]
        pred_prior = prev_theta @ z
        np.testing.assert_allclose(ident.residuals_prior, y[t] - pred_prior, rtol=1e-9, atol=1e-9)
        assert ident.residual == pytest.approx(y[t] - pred_prior[-1], rel=1e-9, abs=1e-9)
        theta_now = ident.theta_all()
        np.testing.assert_allclose(ident.residuals_posterior(), y[t] - theta_now @ z, rtol=1e-9, atol=1e-9)
        J = np.array([ident.loss(k) for k in range(1, n + 1)])
        np.testing.assert_allclose(ident.loss_increments, J - lam * prev_J, rtol=1e-9, atol=1e-12)
        assert np.all(ident.loss_increments > -1e-12)
        prev_theta, prev_J = theta_now, J


def test_pivots_are_cholesky_pivots_of_batch_information():
    n, T, lam = 3, 120, 0.98
    y, u = _data(4, T)
    ident = DDSIdentifier(n_max=n, forgetting=lam, info_init=1e3)
    for t in range(T):
        ident.update(y[t], u[t])
    H = _regressors(y, u, n)
    w = lam ** (T - 1 - np.arange(T))
    Szz = (H * w[:, None]).T @ H + np.eye(2 * n) / 1e3
    L = np.linalg.cholesky(Szz)
    np.testing.assert_allclose(ident.pivots, np.diag(L) ** 2, rtol=1e-10)
    assert ident.min_pivot(2) == pytest.approx(np.min(np.diag(np.linalg.cholesky(Szz[:4, :4])) ** 2), rel=1e-10)
    full = ident.information
    np.testing.assert_allclose(full[: 2 * n, : 2 * n], Szz, rtol=1e-10, atol=1e-12)


def test_before_any_update_prior_values():
    ident = DDSIdentifier(n_max=3)
    assert ident.theta_time(1) == -1
    a, b = ident.theta(3)
    assert np.all(a == 0) and np.all(b == 0) and a.shape == (3,) and b.shape == (3,)
    assert ident.loss(2) == pytest.approx(1e-6)


@pytest.mark.parametrize("kind", ["zero", "constant"])
def test_positive_definite_over_long_run_without_excitation(kind):
    """2e4 updates without excitation: S stays >= S0 (the 1e6 run is in the benchmark)."""
    lam, info_init = 0.95, 1e6
    ident = DDSIdentifier(n_max=8, forgetting=lam, info_init=info_init)
    rng = np.random.default_rng(5)
    for t in range(200):  # informative start
        ident.update(rng.standard_normal(), rng.standard_normal())
    theta_before = ident.theta_vector(2)
    for t in range(20000):
        if kind == "zero":
            ident.update(0.0, 0.0)
        else:
            ident.update(0.5, 1.0)
    assert ident.positive_definite
    # every pivot is bounded below by the prior information 1/info_init (up to rounding)
    assert ident.min_pivot() >= (1.0 / info_init) * (1 - 1e-6)
    S = ident.information
    assert np.linalg.eigvalsh(S).min() >= (1.0 / info_init) * (1 - 1e-6)
    if kind == "zero":
        # no data left: S -> S0 and the estimates -> the prior (0)
        np.testing.assert_allclose(S, np.eye(17) / info_init, rtol=1e-6, atol=1e-15)
        assert np.abs(ident.theta_vector(2)).max() < 1e-12 < np.abs(theta_before).max()
    else:
        # constant data: the ridge solution of the stationary batch problem
        z = np.tile([0.5, 1.0], 8)
        phi = np.append(z, 0.5)
        S_ref = np.eye(17) / info_init + np.outer(phi, phi) / (1 - lam)
        np.testing.assert_allclose(S, S_ref, rtol=1e-9, atol=1e-12)
        th = np.linalg.solve(S_ref[:4, :4], S_ref[:4, 16])
        np.testing.assert_allclose(ident.theta_vector(2), th, rtol=1e-6)


def test_state_round_trip_is_bit_exact():
    y, u = _data(6, 400)
    a = DDSIdentifier(n_max=5, forgetting=0.98, info_init=1e4)
    for t in range(200):
        a.update(y[t], u[t])
    state = a.get_state()
    b = DDSIdentifier(n_max=5, forgetting=0.98, info_init=1e4)
    b.set_state(state)
    # the state is a copy: updating a does not change it
    a.update(y[200], u[200])
    c = DDSIdentifier(n_max=5, forgetting=0.98, info_init=1e4)
    c.set_state(state)
    b.update(y[200], u[200])
    c.update(y[200], u[200])
    for t in range(201, 400):
        a.update(y[t], u[t])
        b.update(y[t], u[t])
    for k in range(1, 6):
        assert np.array_equal(a.theta_vector(k), b.theta_vector(k))
        assert a.loss(k) == b.loss(k)
    assert np.array_equal(a.residuals_prior, b.residuals_prior)
    assert np.array_equal(a.loss_increments, b.loss_increments)
    assert c.t == 200
    with pytest.raises(ValueError, match="do not match"):
        DDSIdentifier(n_max=4, forgetting=0.98, info_init=1e4).set_state(state)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_max": 0}, "n_max"),
        ({"forgetting": 1.2}, r"forgetting must be in \(0, 1\], got 1.2"),
        ({"forgetting": 0.0}, "forgetting"),
        ({"info_init": -1.0}, "info_init"),
        ({"info_init": math.inf}, "info_init"),
    ],
)
def test_parameter_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DDSIdentifier(**kwargs)
    with pytest.raises(TypeError):
        DDSParameters(n_max=2.5)


def test_non_finite_input_rejected_without_state_change():
    y, u = _data(7, 50)
    ident = DDSIdentifier(n_max=3)
    for t in range(50):
        ident.update(y[t], u[t])
    before = ident.get_state()
    for bad_y, bad_u, name in (
        (math.nan, 0.0, "y"),
        (0.0, math.inf, "u"),
        (-math.inf, 1.0, "y"),
        ("abc", 1.0, "y"),
        (0.0, None, "u"),
    ):
        with pytest.raises(ValueError, match=name):
            ident.update(bad_y, bad_u)
    after = ident.get_state()
    for key, val in before.items():
        assert np.array_equal(np.asarray(val), np.asarray(after[key])), key
    with pytest.raises(ValueError, match="order k"):
        ident.theta(4)
    with pytest.raises(ValueError, match="order k"):
        ident.loss(0)


def test_n_max_one_and_failed_factorisation_keeps_estimates(monkeypatch):
    import controller.identification as ident_mod

    y, u = _data(8, 120)
    ident = DDSIdentifier(n_max=1, forgetting=0.98, info_init=1e6)
    for t in range(100):
        ident.update(y[t], u[t])
    th, J = _batch(y, u, 1, 0.98, 99, 1e-6)
    np.testing.assert_allclose(ident.theta_vector(1), th, rtol=1e-8)
    assert ident.loss(1) == pytest.approx(J, rel=1e-8)
    # a factorisation that reports failure: estimates, losses and theta_time are held
    before = (ident.theta_vector(1), ident.loss(1), ident.theta_time(1))

    def failing(a, **kw):
        return a, 1

    monkeypatch.setattr(ident_mod, "_dpotrf", failing)
    ident.update(y[100], u[100])
    assert not ident.positive_definite
    assert np.array_equal(ident.theta_vector(1), before[0])
    assert ident.loss(1) == before[1] and ident.theta_time(1) == before[2] == 99
    assert ident.t == 100
    assert np.all(ident.loss_increments == 0.0)
