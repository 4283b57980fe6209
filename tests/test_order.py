"""Tests of controller.order: the F-test against scipy, persistence, order recovery, the
robust boundary of the order rule against python-control and simulation, and the order on
the CMM plant against references of the order in the plant (Figs. 3 and 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from controller.identification import DDSIdentifier
from controller.order import (OrderParameters, OrderSelector, covers, cross_loop_poles,
                              loop_model)
from sac_fmu.testing.arx import B_OF, N_WINDOW, run_orders, simulate_switching_arx
from sac_fmu.testing.arx import arx_poly as _poly
from sac_fmu.testing.plant_order import (H, MOVE, MOVES, arx_losses,
                                         balanced_truncation_order, detection_level,
                                         plant_params, sampled_plant,
                                         visible_order)
from sac_fmu.testing.plant_order import lsim as _lsim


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


# ------------------------------------------------------------- robust boundary


def _stable_arx(rng, k, r=(0.5, 0.95)):
    """A random stable ARX(k, k-1): k poles (complex pairs, one real if k is odd)."""
    rad = rng.uniform(*r, size=k // 2)
    ang = rng.uniform(0.2, 2.5, size=k // 2)
    poles = np.concatenate([rad * np.exp(1j * ang), rad * np.exp(-1j * ang)])
    if k % 2:
        poles = np.append(poles, rng.uniform(-0.8, 0.8))
    return np.real(np.poly(poles))[1:], 0.1 * rng.normal(size=k)


def _control_loop_poles(plant, model, Kx):
    """Second implementation with python-control: the controller (dead-beat filter on the
    model's observer form + law) as a discrete system y -> u, in positive feedback."""
    control = pytest.importorskip("control")
    A, B = model
    n = A.shape[0]
    M = np.eye(n)
    M[0, 0] = 0.0
    e1 = np.zeros(n)
    e1[0] = 1.0
    Acl = A - np.outer(B, Kx)
    ctrl = control.ss(Acl @ M, (Acl @ e1)[:, None], -(Kx @ M)[None, :],
                      np.array([[-Kx[0]]]), dt=1)
    Ap, Bp, Cp = plant
    pl = control.ss(Ap, Bp[:, None], Cp[None, :], np.zeros((1, 1)), dt=1)
    return control.feedback(pl, ctrl, sign=+1).poles()


@pytest.mark.parametrize("k, j, inc", [(4, 4, True), (2, 6, True), (6, 3, False), (5, 8, True)])
def test_cross_loop_poles_against_python_control(k, j, inc):
    from controller.predictive import PredictiveLaw

    rng = np.random.default_rng(100 + k + j)
    model = loop_model(*_stable_arx(rng, k), inc)
    plant = loop_model(*_stable_arx(rng, j), inc)
    law = PredictiveLaw(*model, 20, 3.0, 5, True)
    got = np.sort_complex(cross_loop_poles(plant, model[:2], law.Kx))
    ref = np.sort_complex(_control_loop_poles(plant, model[:2], law.Kx))
    # compared as characteristic polynomials (the dead-beat zeros are multiple roots)
    np.testing.assert_allclose(np.poly(got).real, np.poly(ref).real, atol=1e-9)


def test_cross_loop_on_its_own_model_is_law_poles_plus_dead_beat_filter():
    """Analytic case: plant = model gives eig(A - B Kx) and n filter poles at 0."""
    from controller.predictive import PredictiveLaw

    rng = np.random.default_rng(7)
    model = loop_model(*_stable_arx(rng, 6), True)
    law = PredictiveLaw(*model, 20, 3.0, 5, True)
    n = model[0].shape[0]
    got = np.poly(cross_loop_poles(model, model[:2], law.Kx)).real
    ref = np.poly(np.concatenate([law.closed_loop_poles(), np.zeros(n)])).real
    np.testing.assert_allclose(got, ref, atol=1e-10)
    assert covers(model, model[:2], law.Kx, 0.995) == law.is_stable(0.995)


class _FixedEstimates:
    """Stands for the identifier: ``theta(k)`` returns a given model per order."""

    def __init__(self, models):
        self.models = models

    def theta(self, k):
        return self.models[k]


def _supervisor(models, **kw):
    from controller.estimation import OrderSupervisor
    from controller.parameters import ControllerParameters

    p = ControllerParameters(n_max=8, n_init=kw.pop("n_init", 8), order_window=60,
                             order_persistence_down=kw.pop("down", 3), **kw)
    sup = OrderSupervisor(p)
    sup.bind(lambda: _FixedEstimates(models))
    return sup, p


def _sim_energy(plant, model, Kx, T=4000, entry=None):
    """Second implementation: simulate the controller on ``model`` (dead-beat filter, law,
    time update) against ``plant`` after a unit input impulse (or an impulse entering the
    plant's state through ``entry``); sum of y^2 (inf if growing)."""
    Ap, Bp, Cp = plant
    A, B = model
    xp = (Bp if entry is None else entry).copy()   # the impulse: u(0) = 1, or x(0) = g
    x = np.zeros(A.shape[0])    # x(t|t-1)
    E = 0.0
    for _ in range(T):
        y = Cp @ xp
        E += y * y
        xf = x.copy()
        xf[0] = y                # dead-beat filter: x(t|t) = M x(t|t-1) + e_1 y
        u = -Kx @ xf
        xp = Ap @ xp + Bp * u
        x = A @ xf + B * u
        if not np.isfinite(E) or E > 1e12:
            return math.inf
    return E


def _suffices_direct(low, high, p):
    """The robust boundary computed directly (python-control poles, simulated energies)."""
    from controller.predictive import PredictiveLaw

    def ctrl(m):
        ss = loop_model(*m, p.increment_model)
        law = PredictiveLaw(*ss, p.horizon, p.control_weight, p.control_horizon,
                            p.relative_weight)
        return ss, law.Kx

    ss_low, K_low = ctrl(low)
    ss_high, K_high = ctrl(high)
    stable = all(np.abs(_control_loop_poles(ss, ss_low[:2], K_low)).max() < p.stability_margin
                 for ss in (ss_low, ss_high))
    if not stable:
        return False, None
    e_low = _sim_energy(ss_high, ss_low[:2], K_low)
    e_high = _sim_energy(ss_high, ss_high[:2], K_high)
    return e_low <= p.order_robust_ratio * e_high, e_low / e_high


def test_input_energy_against_simulation():
    from controller.order import input_energy
    from controller.predictive import PredictiveLaw

    rng = np.random.default_rng(11)
    for k, j in ((2, 6), (4, 4), (6, 3)):
        model = loop_model(*_stable_arx(rng, k), True)
        plant = loop_model(*_stable_arx(rng, j), True)
        law = PredictiveLaw(*model, 20, 3.0, 5, True)
        e = input_energy(plant, model[:2], law.Kx)
        assert e == pytest.approx(_sim_energy(plant, model[:2], law.Kx), rel=1e-8)
        # an impulse entering elsewhere (another disturbance input)
        g = rng.standard_normal(plant[0].shape[0])
        e = input_energy(plant, model[:2], law.Kx, entry=g)
        assert e == pytest.approx(_sim_energy(plant, model[:2], law.Kx, entry=g), rel=1e-8)


@pytest.mark.parametrize("seed", range(6))
def test_robust_boundary_decisions_against_direct_loops(seed):
    """Decrease admitted iff the lower controller suffices on the higher model; increase
    iff it does not (second implementation: python-control poles, simulated energies)."""
    rng = np.random.default_rng(seed)
    models = {k: _stable_arx(rng, k, r=(0.6, 0.99)) for k in (2, 3, 8)}
    sup, p = _supervisor(models)
    for low, high in ((2, 8), (3, 8)):
        ok, ratio = _suffices_direct(models[low], models[high], p)
        if ratio is not None and abs(ratio - p.order_robust_ratio) < 1e-6:
            continue  # on the boundary itself: rounding decides
        assert sup.low_suffices(low, high) == ok
        assert sup.admits(high, low) == ok
        assert sup.admits(low, high) == (not ok)


def test_robust_boundary_vetoes_and_keeps_the_order():
    """The persistence rule passes a decrease; the boundary refuses it when the simpler
    controller does not suffice, the order in use stays (a veto counted) and the next
    order window of indications is not counted."""
    rng = np.random.default_rng(3)
    found = {}
    for _ in range(300):
        models = {2: _stable_arx(rng, 2), 8: _stable_arx(rng, 8, r=(0.6, 0.99))}
        _, p = _supervisor(models)
        found.setdefault(_suffices_direct(models[2], models[8], p)[0], models)
        if len(found) == 2:
            break
    assert len(found) == 2
    for ok, models in found.items():
        sup, p = _supervisor(models)
        for _ in range(p.order_persistence_down + 1):
            sup.accept(2)
        assert sup.accepted == (2 if ok else 8)
        assert (sup.vetoes, sup.changes) == ((0, 1) if ok else (1, 0))
        if not ok:
            assert sup.holdoff == p.order_window
            for _ in range(p.order_window):
                sup.accept(2)
            assert sup.accepted == 8 and sup.streak_count == 0 and sup.holdoff == 0
        # without the boundary the same run of indications is accepted
        plain, _ = _supervisor(models, order_robust=False)
        for _ in range(p.order_persistence_down + 1):
            plain.accept(2)
        assert plain.accepted == 2


class _StubSelector:
    """An F-test that always indicates ``order`` (the gate is tested apart from the test)."""

    def __init__(self, order):
        self.order_test = order

    def update(self, increments):
        pass


def _gated(**kw):
    sup, p = _supervisor({}, order_robust=False, **kw)
    sup.selector = _StubSelector(2)
    return sup, p


def test_excitation_gate_opens_after_the_analytic_number_of_samples():
    """EW energy of a constant y_c = a (memory M = 32): E(m) = a^2 (1 - (1 - 1/M)^m) after
    m samples; the gate opens on the 80th consecutive sample with E > 10 sigma^2."""
    from controller import estimation as est

    a, s2 = 1.0, 0.05
    M, snr, run = est._EXCITED_MEMORY, est._EXCITED_SNR, est._EXCITED_RUN
    # first m with a^2 (1 - (1 - 1/M)^m) > snr s2
    m_star = math.floor(math.log(1.0 - snr * s2 / a ** 2) / math.log(1.0 - 1.0 / M)) + 1
    sup, _ = _gated()
    opened = None
    for m in range(1, 400):
        sup.observe(a, s2)
        assert sup.energy == pytest.approx(a * a * (1 - (1 - 1 / M) ** m), rel=1e-12)
        if sup.excited and opened is None:
            opened = m
    assert opened == m_star + run - 1
    # one sample back at the noise floor closes it again
    for _ in range(200):
        sup.observe(0.0, s2)
    assert not sup.excited and sup.excited_run == 0


def test_excitation_gate_counts_decreases_only_while_excited():
    sup, p = _gated()
    s2 = 0.01
    # at the noise floor (E = sigma^2): the indications of order 2 are no evidence
    for _ in range(3 * p.order_persistence_down + 100):
        sup.observe(math.sqrt(s2), s2)
        sup.update(np.zeros(8))
    assert sup.accepted == 8 and sup.changes == 0
    # well excited: after 80 samples the run of indications counts, the decrease after
    # order_persistence_down + 1 of them
    k = 0
    while sup.accepted == 8:
        sup.observe(1.0, s2)
        sup.update(np.zeros(8))
        k += 1
    assert sup.accepted == 2
    m_star = math.floor(math.log(1.0 - 10 * s2) / math.log(1.0 - 1 / 32)) + 1
    assert k == m_star + 80 - 1 + p.order_persistence_down
    # the gate off (or the rule unsupervised, or the paper preset): at once
    for kw in ({"order_excitation": False}, {"supervise_order": False}):
        plain, _ = _gated(**kw)
        for _ in range(p.order_persistence_down + 1):
            plain.observe(0.0, s2)
            plain.update(np.zeros(8))
        assert plain.accepted == 2, kw
    from controller.estimation import OrderSupervisor
    from controller.parameters import PRESETS
    assert not OrderSupervisor(PRESETS["paper"]).gate and OrderSupervisor(PRESETS["default"]).gate


def test_first_move_in_a_direction_starts_its_order_at_n_init():
    """The on-line rule: an order learnt on +X is not carried into the first -X move."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PRESETS, PlantParameters
    from scenarios.closed_loop import run_closed_loop
    from scenarios.motion import MotionProgram

    sup, p = _gated(order_excitation=False)
    for _ in range(p.order_persistence_down + 1):
        sup.update(np.zeros(8))
    assert sup.accepted == 2
    sup.new_direction()
    assert (sup.accepted, sup.streak_count, sup.holdoff) == (p.n_init, 0, 0)
    # in the controller, on the retracted arm (seed 1) the +X moves lower the order
    prog = MotionProgram.standard()
    c = SupervisoryAdaptiveController(ControllerParameters(order_persistence_down=60))
    r = run_closed_loop(PlantParameters(arm_extension=PRESETS["retracted"], seed=1), c, prog,
                        record=("order",))
    k = prog.events["start(-X)"]
    assert r["order"][:k].min() < 12 and r["order"][k] == 12


# ------------------------------------------------------------------ on the plant
#
# The paper claims (Fig. 3) more vibration modes in the band at the extended
# position, which the plant carries (tests below, against references for the
# order *in the plant*, independent of the controller: the sampled plant's
# visible modes, the balanced-truncation order, the batch ARX losses, in
# sac_fmu.testing.plant_order; ``benchmarks/order_vs_extension.py`` prints
# them for seeds 1-4).  It does not claim that the on-line F-test accepts a
# higher order extended (the one-step criterion ranks the arms the other way
# on this plant: the test on the ARX parameters below); Fig. 5 claims that at
# the extended position the on-line order settles and the two-step prediction
# is adequate: the last two tests.


def test_sampled_plant_is_the_plant_simulation():
    """The exact sampling with the fractional delay reproduces plant_models.simulate."""
    plant_models = pytest.importorskip("plant_models")
    u = MOVES[: 2 * MOVE]
    for e in (0.0, 1.0):
        for tau in (0.003, 0.0025):
            p = plant_params(e, noise_std=0.0, servo_delay=tau)
            y = plant_models.simulate(p, u, H, fixed_direction=+1)["y"]
            assert np.max(np.abs(_lsim(*sampled_plant(p), u) - y)) < 1e-12


def test_on_plant_extended_arm_has_more_visible_modes_than_retracted():
    """The plant carries the paper's premise (Fig. 3): more modes in the band extended.

    Figures (noise 2 mV, level 9.6 noise variances over 120 samples, ring-down
    energies in noise variances): visible poles 8 retracted (servo 7.2 Hz
    damped 70918, filter 449, drive 30.8 Hz 1566, arm 64.6 Hz 5705; the
    143-231 Hz arm modes 0.7 and below), 14 extended (servo 180972, filter
    1411, arm 14, 21.2, 26.5, 34.2 Hz 771586, 8556, 3354, 1144, drive 1566);
    balanced-truncation order within the noise 10 retracted, 15 extended.
    """
    pytest.importorskip("plant_models")
    ret, ext = plant_params(0.0), plant_params(1.0)
    v_ret, v_ext = visible_order(ret), visible_order(ext)
    b_ret, b_ext = balanced_truncation_order(ret), balanced_truncation_order(ext)
    # 4 of the retracted arm's modes are in the model, only the 64.6 Hz one is visible
    assert v_ext > v_ret
    assert b_ext > b_ret
    # the two references agree on the ranking at the mid arm too (in between or equal)
    mid = plant_params(0.5)
    assert v_ret <= visible_order(mid) <= v_ext


def test_on_plant_one_step_prediction_needs_fewer_arx_parameters_extended():
    """Why the paper-settings F-test ranks the arms the other way: its criterion.

    The F-test compares one-step prediction errors.  On the noise-free
    response of one move (batch least squares over the 120 samples after the
    step: the order window), ARX(k, k-1) leaves less than the detection level
    (9.6 noise variances) from k = 5 extended but only from k = 11 retracted
    (RSS / sigma^2 at k = 1..12, up-step: extended 23816 459 116 29 3.6 1.4 0.2 ...,
    retracted 7434 3614 1035 210 89 63 35 30 25 21 5.6 0.1): sampled at 400 Hz
    the extended arm's modes (14-35 Hz, omega h <= 0.54) make a smooth signal
    that a few taps extrapolate one step ahead within the noise, however many
    modes it holds; the retracted response is the sharp servo/filter pulse
    plus the 64.6 Hz ring-down (omega h = 1.0), which they do not.
    """
    plant_models = pytest.importorskip("plant_models")
    needed = {}
    for e in (0.0, 1.0):
        p = plant_params(e, noise_std=0.0)
        y = plant_models.simulate(p, MOVES[: 4 * MOVE], H)["y"]
        level = detection_level() * plant_params(e).noise_std ** 2
        ks = []
        for step in (2 * MOVE, 3 * MOVE):  # an up-step and a down-step
            rss = arx_losses(y, MOVES[: 4 * MOVE], step + np.arange(N_WINDOW), 16)
            ks.append(1 + int(np.argmax(rss < level)))
            assert rss[-1] < level  # ARX(16, 15) is exact (14 states + 2 delay samples)
        needed[e] = max(ks)
    assert needed[1.0] < needed[0.0]


def _batch_two_step_nrmse(y, u, k, mask):
    """Independent reference: a batch least-squares ARX(k, k-1) on u fitted on ``mask``,
    its two-step prediction of y(t+2) from the measured past (the applied u(t+1)); NRMSE."""
    n = len(y)
    t = np.arange(k + 1, n)
    X = np.column_stack([-y[t - i] for i in range(1, k + 1)] + [u[t - 1 - i] for i in range(k)])
    theta, *_ = np.linalg.lstsq(X[mask[t]], y[t][mask[t]], rcond=None)
    a, b = theta[:k], theta[k:]
    s = np.arange(k + 1, n - 2)
    Y = np.column_stack([y[s - i] for i in range(k)])          # y(s), ..., y(s-k+1)
    U = np.column_stack([u[s - i] for i in range(k)])
    y1 = -Y @ a + U @ b                                         # yhat(s+1|s)
    Y2 = np.column_stack([y1] + [Y[:, i] for i in range(k - 1)])
    U2 = np.column_stack([u[s + 1]] + [U[:, i] for i in range(k - 1)])
    e = y[s + 2] - (-Y2 @ a + U2 @ b)
    sel = mask[s + 2]
    return float(np.sqrt(np.mean(e[sel] ** 2) / np.mean(y[s + 2][sel] ** 2)))


def _fig5_run(preset):
    """Closed loop at the extended arm preset (seed 0), the motion program twice."""
    pytest.importorskip("plant_models")
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PRESETS, PlantParameters
    from scenarios.closed_loop import repeat_program, run_closed_loop
    from scenarios.motion import MotionProgram

    prog, _ = repeat_program(MotionProgram.standard(), 2)
    pp = PlantParameters(arm_extension=PRESETS["extended"], seed=0)
    r = run_closed_loop(pp, SupervisoryAdaptiveController(ControllerParameters.preset(preset)),
                        prog, record=("order", "y_pred2_arx", "estimating", "noise_mean"))
    n = len(r["y"])
    second = np.arange(n) >= n // 2
    yc = r["y"] - r["noise_mean"]
    # e(k+2) = y(k+2) - yhat(k+2|k) while estimating, second cycle
    mask = np.zeros(n, bool)
    mask[2:] = (second & (r["estimating"] > 0))[:-2]
    e = r["y"][2:] - r["y_pred2_arx"][:-2]
    rms = np.sqrt(np.mean(yc[mask] ** 2))
    order = r["order"].astype(int)
    vals, counts = np.unique(order[second], return_counts=True)
    k = int(vals[np.argmax(counts)])
    return {"changes": int(np.count_nonzero(np.diff(order[second]))), "order": order[second],
            "nrmse": float(np.sqrt(np.mean(e[mask[2:]] ** 2)) / rms),
            "trivial": float(np.sqrt(np.mean((r["y"][2:] - r["y"][:-2])[mask[2:]] ** 2)) / rms),
            "batch": _batch_two_step_nrmse(yc, r["u_applied"], k, mask), "mode_order": k}


def test_fig5_extended_order_settles_and_two_step_prediction_is_adequate():
    """The paper's Fig. 5 claim at the extended arm (Figs. 6/7: the two-step prediction),
    under the defaults: in the second motion cycle the order in use does not change, and
    the two-step forecast of the ARX model in use (``y_pred2_arx``) is within 10% of what
    a batch least-squares ARX of the same order fitted on the same samples achieves (an
    independent reference) and well below the trivial forecast y(t).

    Measured (seeds 0-1, 3 cycles, ``benchmarks/fig5_extended.py``): 0 changes in the
    second half, at order 12; NRMSE 0.146 / 0.144 against batch 0.141 / 0.139, trivial
    0.257 / 0.256.
    """
    d = _fig5_run("default")
    assert d["changes"] == 0
    assert d["nrmse"] <= 1.1 * d["batch"]
    assert d["nrmse"] < 0.75 * d["trivial"]


def test_fig5_extended_paper_preset_predicts_but_its_order_does_not_settle():
    """The ``paper`` preset at the extended arm: the two-step prediction is adequate
    (within 1.5x of the batch ARX of the most used order, a third of the trivial
    forecast's error), but the order does not settle: the F-test on the closed-loop data
    of every sample keeps switching among low orders (seeds 0-1, 3 cycles: 44 changes in
    the second half, orders 1-8, mostly 3; docs/paper-fidelity.md gives the cause).
    Asserted as measured, so a change of this behaviour is seen."""
    d = _fig5_run("paper")
    assert d["nrmse"] <= 1.5 * d["batch"]
    assert d["nrmse"] < 0.5 * d["trivial"]
    assert d["changes"] > 10 and d["mode_order"] <= 4


def test_order_rule_state_round_trip_mid_run():
    """The order rule's state (changes, vetoes, hold-off, streak) is exported: a controller
    restored mid-run continues bit-identically (the on-line rule, retracted arm: order
    changes and vetoes)."""
    pytest.importorskip("plant_models")
    from controller import SupervisoryAdaptiveController
    from plant_models import PRESETS, CMMPlant, PlantParameters
    from scenarios.motion import MotionProgram

    prog = MotionProgram.standard()
    plant = CMMPlant(PlantParameters(arm_extension=PRESETS["retracted"], seed=0))
    sac = SupervisoryAdaptiveController(order_persistence_down=30)
    twin = SupervisoryAdaptiveController(order_persistence_down=30)
    out = plant.outputs()
    n = len(prog.u_ref)
    for k in range(n):
        if k == n // 2:
            twin.set_state(sac.get_state())
        args = (out[0], float(prog.u_ref[k]), int(prog.direction[k]))
        o = sac.step(*args)
        if k >= n // 2:
            o2 = twin.step(*args)
            assert (o2["u"], o2["order"]) == (o["u"], o["order"])
        out = plant.step(o["u"], prog.sample_period)
    assert sac.order.changes + sac.order.vetoes > 0
    for name in ("accepted", "changes", "vetoes", "holdoff", "streak_count"):
        assert getattr(twin.order, name) == getattr(sac.order, name), name
    assert np.array_equal(twin.order.selector.window_losses, sac.order.selector.window_losses)
