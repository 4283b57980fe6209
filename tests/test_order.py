"""Tests of controller.order.OrderSelector: F-test against scipy, persistence, order recovery."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from controller.identification import DDSIdentifier
from controller.order import OrderParameters, OrderSelector

N_WINDOW = 120


def _poly(order: int) -> np.ndarray:
    """A(q) with order/2 lightly damped complex pole pairs (radius 0.9)."""
    freqs = [0.35, 1.0, 1.8, 2.5]
    poles = []
    for i in range(order // 2):
        poles += [0.9 * np.exp(1j * freqs[i]), 0.9 * np.exp(-1j * freqs[i])]
    return np.real(np.poly(poles))


def simulate_switching_arx(models, switch_times, T, seed, noise=0.1):
    """ARX recursion y(t) = -sum a_i y(t-i) + sum b_i u(t-1-i) + v(t), model changing at switch_times."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(T)
    v = noise * rng.standard_normal(T)
    y = np.zeros(T)
    seg = 0
    for t in range(T):
        while seg + 1 < len(models) and t >= switch_times[seg]:
            seg += 1
        a, b = models[seg]
        acc = v[t]
        for i in range(1, len(a)):
            if t - i >= 0:
                acc -= a[i] * y[t - i]
        for i in range(len(b)):
            if t - 1 - i >= 0:
                acc += b[i] * u[t - 1 - i]
        y[t] = acc
    return y, u


def run_orders(y, u, n_max=8, **kwargs):
    ident = DDSIdentifier(n_max=n_max, forgetting=0.99, info_init=1e6)
    sel = OrderSelector(n_max=n_max, order_window=N_WINDOW, **kwargs)
    acc = np.empty(len(y), dtype=int)
    for t in range(len(y)):
        ident.update(y[t], u[t])
        acc[t] = sel.update(ident.loss_increments)
    return acc


B_OF = {2: [1.0, 0.5], 4: [1.0, 0.5, -0.4, 0.3], 6: [1.0, 0.5, -0.4, 0.3, 0.2, -0.2]}


@pytest.mark.parametrize("true_order", [2, 4, 6])
def test_order_recovery_on_simulated_arx(true_order):
    T = 2500
    y, u = simulate_switching_arx([(_poly(true_order), B_OF[true_order])], [], T, seed=10 + true_order)
    acc = run_orders(y, u, n_init=2)
    settle = 2 * N_WINDOW
    wrong = np.mean(acc[settle:] != true_order)
    assert acc[-1] == true_order
    assert wrong < 0.05


def test_order_follows_switch_from_2_to_4_within_one_window():
    T, sw = 3000, 1500
    models = [(_poly(2), B_OF[2]), (_poly(4), B_OF[4])]
    for seed in (0, 1, 3):
        y, u = simulate_switching_arx(models, [sw], T, seed=seed)
        acc = run_orders(y, u, n_init=2)
        assert np.mean(acc[N_WINDOW:sw] != 2) < 0.05
        # the new mode is detected (accepted order >= 4) within one window
        assert np.any(acc[sw : sw + N_WINDOW] >= 4)
        # and, once the transient has left the windows, the order is the true one
        assert np.mean(acc[sw + 4 * N_WINDOW :] != 4) < 0.1


def _window_sums(increments: np.ndarray, t: int, N: int) -> np.ndarray:
    return increments[max(0, t - N + 1) : t + 1].sum(axis=0)


def test_f_statistic_and_quantiles_against_direct_computation():
    rng = np.random.default_rng(3)
    n, N, T = 5, 40, 130
    inc = rng.uniform(0.5, 1.5, size=(T, n)) * np.linspace(2.0, 1.0, n)
    sel = OrderSelector(n_max=n, order_window=N, order_confidence=0.95, min_samples=15)
    for t in range(T):
        sel.update(inc[t])
        R = _window_sums(inc, t, N)
        np.testing.assert_allclose(sel.window_losses, R, rtol=1e-12)
        m = min(t + 1, N)
        assert sel.samples_in_window == m
        for i in range(1, n):
            for j in range(i + 1, min(i + 2, n) + 1):
                df2 = m - 2 * j
                if df2 < 1:
                    assert math.isnan(sel.f_statistic(i, j))
                    continue
                F = ((R[i - 1] - R[j - 1]) / (2 * (j - i))) / (R[j - 1] / df2)
                assert sel.f_statistic(i, j) == pytest.approx(F, rel=1e-10)
                assert sel.quantile(i, j) == pytest.approx(stats.f.ppf(0.95, 2 * (j - i), df2), rel=1e-12)


def test_persistence_delays_acceptance_exactly():
    """Synthetic increments: orders >= 4 fit perfectly; acceptance after N_f consecutive tests."""
    n, N = 6, 30
    for nf in (1, 3, 5):
        sel = OrderSelector(n_max=n, n_init=2, order_window=N, order_persistence=nf)
        inc = np.array([10.0, 10.0, 10.0, 1.0, 1.0, 1.0])
        history = []
        for t in range(N + 10):
            history.append((sel.update(inc), sel.order_test))
        orders = [h[0] for h in history]
        tests = [h[1] for h in history]
        # no tests before the window is full
        assert all(o == 2 for o in orders[: N - 1])
        assert tests[N - 1] == 4  # F(2,4) significant, F(4,5), F(4,6) not
        first = orders.index(4)
        assert first == N - 1 + nf - 1
        assert all(o == 4 for o in orders[first:])


def test_downward_change_and_inconsistent_tests_reset_the_streak():
    n, N = 6, 20
    sel = OrderSelector(n_max=n, n_init=6, order_window=N, order_persistence=3)
    flat = np.ones(n)
    for _ in range(N - 1):
        sel.update(flat)
    assert sel.order == 6
    # all orders equally good: the test points down to 1 (k-2 steps preferred)
    sel.update(flat)
    assert sel.order_test == 1 and sel.order == 6
    sel.update(flat)
    state = sel.get_state()
    sel.update(flat)
    assert sel.order == 1
    # restoring the state replays the same decision (bit-exact state)
    other = OrderSelector(n_max=n, n_init=6, order_window=N, order_persistence=3)
    other.set_state(state)
    other.update(flat)
    assert other.order == 1
    assert np.array_equal(other.window_losses, sel.window_losses)


def test_state_round_trip_is_bit_exact_on_arx_data():
    y, u = simulate_switching_arx([(_poly(4), B_OF[4])], [], 900, seed=5)
    ident = DDSIdentifier(n_max=6)
    a = OrderSelector(n_max=6, order_window=50)
    for t in range(400):
        ident.update(y[t], u[t])
        a.update(ident.loss_increments)
    b = OrderSelector(n_max=6, order_window=50)
    b.set_state(a.get_state())
    for t in range(400, 900):
        ident.update(y[t], u[t])
        d = ident.loss_increments.copy()
        assert a.update(d) == b.update(d)
        assert a.order_test == b.order_test
    assert np.array_equal(a.window_losses, b.window_losses)


@pytest.mark.parametrize(
    "kwargs, err, match",
    [
        ({"n_init": 0}, ValueError, "n_init"),
        ({"n_init": 9}, ValueError, "n_init"),
        ({"order_window": 0}, ValueError, "order_window"),
        ({"order_confidence": 1.0}, ValueError, r"order_confidence must be in \(0, 1\), got 1.0"),
        ({"order_persistence": 0}, ValueError, "order_persistence"),
        ({"min_samples": 500}, ValueError, "min_samples"),
        ({"n_max": 2.0}, TypeError, "n_max"),
    ],
)
def test_parameter_validation(kwargs, err, match):
    with pytest.raises(err, match=match):
        OrderParameters(**kwargs)


def test_non_finite_or_misshaped_increments_rejected_without_state_change():
    sel = OrderSelector(n_max=3, order_window=10)
    for _ in range(5):
        sel.update(np.ones(3))
    before = sel.get_state()
    with pytest.raises(ValueError, match="finite"):
        sel.update([1.0, math.nan, 1.0])
    with pytest.raises(ValueError, match="shape"):
        sel.update(np.ones(4))
    after = sel.get_state()
    for key in before:
        assert np.array_equal(np.asarray(before[key]), np.asarray(after[key])), key


@pytest.mark.xfail(
    strict=True,
    reason="paper Fig. 3 suggests more modes (a higher order) with the arm extended; on the "
    "project's CMMPlant (first bending participation 1.167 from the tip-mass cantilever, "
    "plant_models.beam) with the motion program's moves (u = 1 V for 1 s, 0 for 1 s, "
    "noise_std 2 mV, bias 0) the F-test accepts a LOWER order extended than retracted, for "
    "every seed tried (1-4): mean accepted order after the first move, n_max = 8: retracted "
    "7.1-7.8, mid 4.7-5.1, extended 4.5-4.9 (median 8 / 4-5 / 3-4); n_max = 16: retracted "
    "10.9-12.5, mid 5.4-7.3, extended 5.3-5.7 (median 10-11 / 4-5 / 3-4). With a 0.2 V PRBS "
    "dither on a 1 V move (seed 1): 7.97 retracted, 7.96 extended. The accepted order is the "
    "number of ARX parameters the sampled servo + delay + filter (+ modes) response needs at "
    "the given SNR: extended, one lightly damped 14 Hz mode dominates and a low order fits it; "
    "retracted, the short servo/filter pulse with a fractional delay needs many. Reported to "
    "the lead.",
)
def test_on_plant_extended_arm_gives_higher_order_than_retracted():
    plant_models = pytest.importorskip("plant_models")
    # the motion program's moves as the controller sees them: 1 V for 1 s, 0 for 1 s
    u = np.tile(np.r_[np.ones(400), np.zeros(400)], 6)
    mean_order = {}
    for e in (0.0, 1.0):
        params = plant_models.PlantParameters(arm_extension=e, seed=1, sensor_bias=0.0)
        y = plant_models.simulate(params, u, 0.0025)["y"]
        acc = run_orders(y, u, n_init=2)
        mean_order[e] = acc[800:].mean()
    assert mean_order[1.0] > mean_order[0.0]
