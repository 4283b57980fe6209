"""Tests of controller.monitors: eq. (11) mean, exponential mean, identifiability freeze/resume."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from controller.identification import DDSIdentifier
from controller.monitors import (
    CumulativeMean,
    ExponentialMean,
    ExponentialMeanParameters,
    IdentifiabilityMonitor,
    IdentifiabilityParameters,
)


def test_cumulative_mean_equals_numpy_mean():
    rng = np.random.default_rng(0)
    y = 0.3 + rng.standard_normal(1000)
    m = CumulativeMean()
    for k, yk in enumerate(y, start=1):
        out = m.update(yk)
        if k in (1, 2, 17, 1000):
            assert out == pytest.approx(np.mean(y[:k]), rel=1e-12, abs=1e-15)
    assert m.count == 1000


def test_exponential_mean_is_weighted_mean_and_matches_eq11_at_start():
    a = 0.98
    rng = np.random.default_rng(1)
    y = rng.standard_normal(400)
    em, cm = ExponentialMean(forgetting=a), CumulativeMean()
    n_start = int(1 / (1 - a))  # 1/k > 1-a for k < 50
    for k, yk in enumerate(y, start=1):
        e, c = em.update(yk), cm.update(yk)
        if k < n_start:
            assert e == pytest.approx(c, rel=1e-12, abs=1e-15)
    # after the start-up: sum of weights w_s with the explicit recursion for the weights
    w = np.zeros(len(y))
    for k in range(1, len(y) + 1):
        g = max(1.0 / k, 1 - a)
        w[: k - 1] *= 1 - g
        w[k - 1] = g
    assert w.sum() == pytest.approx(1.0, rel=1e-12)
    assert em.value == pytest.approx(float(w @ y), rel=1e-10)
    # and the weights are exponential (ratio a) over the recent past
    np.testing.assert_allclose(w[-10:-1] / w[-9:], a, rtol=1e-12)


def test_exponential_mean_follows_a_drifting_bias_better_than_eq11():
    """Bias drifting 0 -> 0.5 V over 20 s at 400 Hz plus noise: RMS tracking error."""
    rng = np.random.default_rng(2)
    T = 8000
    bias = np.linspace(0.0, 0.5, T)
    y = bias + 0.01 * rng.standard_normal(T)
    em, cm = ExponentialMean(forgetting=0.995), CumulativeMean()
    e_err, c_err = [], []
    for k in range(T):
        e_err.append(em.update(y[k]) - bias[k])
        c_err.append(cm.update(y[k]) - bias[k])
    rms_e = np.sqrt(np.mean(np.square(e_err[T // 2 :])))
    rms_c = np.sqrt(np.mean(np.square(c_err[T // 2 :])))
    slope = 0.5 / T
    # analytic lags: cumulative mean lags by about slope*k/2, the EW mean by slope*a/(1-a)
    assert abs(np.mean(c_err[-500:])) == pytest.approx(slope * (T - 250) / 2, rel=0.05)
    assert abs(np.mean(e_err[-500:])) == pytest.approx(slope * 0.995 / 0.005, rel=0.1)
    assert rms_e < 0.3 * rms_c


def _arx_data(T, seed):
    rng = np.random.default_rng(seed)
    a = np.real(np.poly([0.9 * np.exp(0.4j), 0.9 * np.exp(-0.4j)]))
    u = rng.standard_normal(T)
    y = lfilter([0.0, 0.8, 0.4], a, u) + 0.01 * rng.standard_normal(T)
    return y, u, a


def test_identifiability_freezes_without_excitation_and_resumes():
    lam, info_init = 0.99, 1e6
    T1, T2, T3 = 1000, 3000, 600
    y, u, a_true = _arx_data(T1 + T2 + T3, seed=3)
    u[T1 : T1 + T2] = 0.0
    y[T1 : T1 + T2] = 0.0  # excitation stops: zero input and zero output
    ident = DDSIdentifier(n_max=4, forgetting=lam, info_init=info_init)
    mon = IdentifiabilityMonitor(info_init=info_init, resume_after=10)
    estimating, identifiable = [], []
    held = None
    for t in range(len(y)):
        ident.update(y[t], u[t])
        est = mon.update(ident.pivots[:4], ident.positive_definite)
        estimating.append(est)
        identifiable.append(mon.identifiable)
        if est:
            held = ident.theta(2)
        # independent reference of the criterion: eigenvalues of the batch information
    estimating = np.array(estimating)
    identifiable = np.array(identifiable)
    assert estimating[200:T1].all()
    # freeze: the prior I/info_init becomes >= 1 % of the data information (pivots decay
    # like lambda^t from their level p0 at T1): predicted at ln(p0 info_init / 100) / -ln(lambda)
    stop = T1 + int(np.argmax(~estimating[T1:]))
    assert T1 < stop < T1 + T2
    assert estimating[T1 + T2 - 100 : T1 + T2].sum() == 0
    # resume after the excitation returns, after resume_after identifiable samples
    restart = T1 + T2 + int(np.argmax(estimating[T1 + T2 :]))
    assert estimating[restart:].all()
    first_ok = T1 + T2 + int(np.argmax(identifiable[T1 + T2 :]))
    assert restart == first_ok + 9
    # the model held at the freeze is still the true one, the running estimate
    # had decayed towards the prior (zero) in the frozen period
    assert held is not None
    np.testing.assert_allclose(-held[0][:2], -a_true[1:], atol=0.05)


def test_identifiability_threshold_agrees_with_batch_information():
    """The monitor's decision equals the criterion evaluated on the explicit batch information."""
    lam, info_init = 0.97, 1e4
    y, u, _ = _arx_data(900, seed=4)
    u[300:600] = 1.0  # constant input: not persistently exciting
    y[300:600] = 0.0
    ident = DDSIdentifier(n_max=2, forgetting=lam, info_init=info_init)
    mon = IdentifiabilityMonitor(info_init=info_init, min_excitation=100.0, rcond_min=1e-9)
    Z = np.zeros((900, 4))
    for i in (1, 2):
        Z[i:, 2 * (i - 1)] = y[:-i]
        Z[i:, 2 * (i - 1) + 1] = u[:-i]
    decisions = []
    for t in range(900):
        ident.update(y[t], u[t])
        ok = mon.check(ident.pivots, ident.positive_definite)
        if t % 50 == 49:
            w = lam ** (t - np.arange(t + 1))
            S = (Z[: t + 1] * w[:, None]).T @ Z[: t + 1] + np.eye(4) / info_init
            piv = np.diag(np.linalg.cholesky(S)) ** 2
            ref = piv.min() >= 100.0 / info_init and piv.min() >= 1e-9 * piv.max()
            assert ok == ref
            decisions.append(ok)
    assert True in decisions and False in decisions


def test_state_round_trips():
    rng = np.random.default_rng(5)
    y = rng.standard_normal(300)
    for cls in (CumulativeMean, lambda: ExponentialMean(0.99)):
        a = cls()
        for v in y[:150]:
            a.update(v)
        b = cls()
        b.set_state(a.get_state())
        for v in y[150:]:
            assert a.update(v) == b.update(v)
    m = IdentifiabilityMonitor(resume_after=3)
    m.update([1e-9, 1.0])
    m.update([1.0, 1.0])
    n = IdentifiabilityMonitor(resume_after=3)
    n.set_state(m.get_state())
    for piv in ([1.0, 1.0], [1.0, 1.0], [1e-9, 1.0], [1.0, 2.0]):
        assert m.update(piv) == n.update(piv)
        assert m.identifiable == n.identifiable


def test_validation_and_non_finite_rejection():
    with pytest.raises(ValueError, match=r"forgetting must be in \(0, 1\), got 1.0"):
        ExponentialMeanParameters(forgetting=1.0)
    with pytest.raises(ValueError, match="min_excitation"):
        IdentifiabilityParameters(min_excitation=0.5)
    with pytest.raises(ValueError, match="rcond_min"):
        IdentifiabilityParameters(rcond_min=1.0)
    with pytest.raises(ValueError, match="info_init"):
        IdentifiabilityParameters(info_init=0.0)
    with pytest.raises(TypeError, match="resume_after"):
        IdentifiabilityParameters(resume_after=2.5)
    for m in (CumulativeMean(), ExponentialMean()):
        m.update(1.0)
        before = m.get_state()
        with pytest.raises(ValueError, match="y must be a finite"):
            m.update(math.nan)
        assert m.get_state() == before
    mon = IdentifiabilityMonitor()
    with pytest.raises(ValueError, match="pivots"):
        mon.update([1.0, math.inf])
    assert mon.get_state() == IdentifiabilityMonitor().get_state()


def test_move_events_count_every_start_and_stop():
    # the standard program: start and stop of +X and of -X per cycle, two cycles;
    # count is the number of steps of u_ref or direction seen so far
    from controller.supervision import MoveEvents
    from scenarios.closed_loop import repeat_program
    from scenarios.motion import MotionProgram

    base = MotionProgram.standard()
    prog, _ = repeat_program(base, 2)
    ev = MoveEvents()
    counts, flags = [], []
    for u, d in zip(prog.u_ref, prog.direction):
        event, _ = ev.update(float(u), int(d))
        counts.append(ev.count)
        flags.append(event)
    assert counts[-1] == 2 * len(base.events) == 8
    assert counts == list(np.cumsum(flags))
    k = base.events["stop(+X)"]
    assert counts[k - 1] == 1 and counts[k] == 2
