"""Tests of controller.change against independent references.

* F-test: the statistic against a batch computation (numpy var on slices) at every
  sample; its null distribution against scipy.stats.f (KS test and binomial bounds on
  independent replicates, and the marginal alarm rate on one long overlapping stream
  with a variance bound from the window length); detection delay bounded with the F
  distribution of the post-change ratio.
* CUSUM: the sums against a vectorised second implementation; Siegmund's ARL against
  Monte Carlo; the class's alarm rate and detection delay against Siegmund's ARL.
* Direction and smoother: against a direct definition and scipy.signal.lfilter.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.signal import lfilter

from controller.change import (
    CUSUM_H_DEFAULT,
    Cusum,
    DirectionChange,
    ReferenceSmoother,
    VarianceChangeDetector,
    cusum_arl,
    cusum_threshold,
)


# --------------------------------------------------------------------------- F-test

def batch_f(e, k, n1, n2):
    """Eqs. (12)-(13) by slicing: windows of N1+1 and N2+1 samples, variances over N1, N2."""
    w1 = e[k - n1 - n2 - 1: k - n2]
    w2 = e[k - n2: k + 1]
    assert len(w1) == n1 + 1 and len(w2) == n2 + 1
    return np.var(w2, ddof=1) / np.var(w1, ddof=1)


@pytest.mark.parametrize("n1,n2,offset", [(7, 5, 0.0), (50, 50, 0.0), (20, 30, 1e3)])
def test_f_statistic_matches_batch(n1, n2, offset):
    rng = np.random.default_rng(n1 * 100 + n2)
    T = 1500
    sd = np.where(np.arange(T) < 700, 1.0, 2.5)
    e = offset + sd * rng.normal(size=T)
    det = VarianceChangeDetector(n1, n2, f_alpha=2.0)
    L = n1 + n2 + 2
    for k in range(T):
        alarm = det.update(e[k])
        if k < L - 1:
            assert not alarm and det.statistic == 0.0 and not det.ready
        else:
            ref = batch_f(e, k, n1, n2)
            assert det.statistic == pytest.approx(ref, rel=1e-9)
            assert alarm == (ref >= 2.0)


def test_f_null_distribution_replicates():
    # independent replicates of the first test: f ~ F(N2, N1) exactly under H0
    rng = np.random.default_rng(5)
    M, n1, n2 = 1500, 50, 50
    data = rng.normal(size=(M, n1 + n2 + 2))
    f95 = stats.f.ppf(0.95, n2, n1)
    stat, alarms95, alarms_paper = [], 0, 0
    for row in data:
        det = VarianceChangeDetector(n1, n2)           # paper threshold 2.73
        det95 = VarianceChangeDetector(n1, n2, f_alpha=f95)
        for v in row:
            a = det.update(v)
            a95 = det95.update(v)
        stat.append(det.statistic)
        alarms_paper += a
        alarms95 += a95
    assert stats.kstest(stat, stats.f(n2, n1).cdf).pvalue > 1e-3
    # alarm counts are Binomial(M, p): two-sided 1e-6 bounds
    p95 = 0.05
    assert stats.binom.ppf(1e-6, M, p95) <= alarms95 <= stats.binom.ppf(1 - 1e-6, M, p95)
    p_paper = stats.f.sf(2.73, n2, n1)                  # 2.7e-4: stricter than 99 %
    assert alarms_paper <= stats.binom.ppf(1 - 1e-6, M, p_paper)


def test_f_false_alarm_rate_overlapping_windows():
    # On one long i.i.d. stream every test is marginally F(N2, N1), so the expected alarm
    # fraction is 1 - F.cdf(F_alpha).  Tests more than L = N1+N2+2 samples apart use
    # disjoint data (independent), so Var(fraction) <= p(1-p)(2L-1)/T; assert 5 sd.
    rng = np.random.default_rng(6)
    n1 = n2 = 10
    L, T = n1 + n2 + 2, 60000
    f_alpha = stats.f.ppf(0.95, n2, n1)
    det = VarianceChangeDetector(n1, n2, f_alpha=f_alpha)
    e = rng.normal(size=T)
    alarms = sum(det.update(v) for v in e)
    n_tests = T - L + 1
    p = stats.f.sf(f_alpha, n2, n1)
    sd = np.sqrt(p * (1 - p) * (2 * L - 1) / n_tests)
    assert abs(alarms / n_tests - p) < 5 * sd


def test_f_detection_delay_bounded():
    # variance x9 (sd 1 -> 3) at k0.  At k0 + N2 window 2 is all post-change and window 1
    # all pre-change: f/9 ~ F(N2, N1), so P(no alarm by then) <= F.cdf(2.73/9) ~ 3e-5.
    rng = np.random.default_rng(7)
    n1 = n2 = 50
    k0, R = 250, 40
    p_miss = stats.f.cdf(2.73 / 9.0, n2, n1)
    assert p_miss < 1e-4
    delays, early = [], 0
    for _ in range(R):
        e = np.concatenate([rng.normal(size=k0), 3.0 * rng.normal(size=n2 + 10)])
        det = VarianceChangeDetector()
        first = None
        for k, v in enumerate(e):
            if det.update(v):
                if k < k0:
                    early += 1
                    det.reset()                        # count the false alarm, restart
                    continue
                first = k
                break
        assert first is not None and first - k0 <= n2
        delays.append(first - k0)
    # union bound for pre-change false alarms: at most (k0 - L + 1) tests per replicate
    p_early = min(1.0, (k0 - 101) * stats.f.sf(2.73, n2, n1))
    assert early <= stats.binom.ppf(1 - 1e-6, R, p_early)
    assert min(delays) >= 0


def test_f_state_round_trip_and_validation():
    rng = np.random.default_rng(8)
    e = rng.normal(size=400)
    for split in (30, 250):          # before the windows are full, and after recomputations
        a = VarianceChangeDetector(20, 15, recompute_every=17)
        for v in e[:split]:
            a.update(v)
        b = VarianceChangeDetector()
        b.set_state(a.get_state())
        for v in e[split:]:
            assert a.update(v) == b.update(v)
            assert a.statistic == b.statistic      # bit-exact
        assert a.get_state() == b.get_state()
    before = a.get_state()
    with pytest.raises(ValueError, match="residual e must be finite, got nan"):
        a.update(float("nan"))
    assert a.get_state() == before
    with pytest.raises(ValueError, match="n1 must be an integer >= 1"):
        VarianceChangeDetector(n1=0)
    with pytest.raises(ValueError, match="f_alpha must be > 0"):
        VarianceChangeDetector(f_alpha=-1.0)


def test_f_constant_residual_stays_finite():
    det = VarianceChangeDetector(5, 5)
    for _ in range(20):
        det.update(0.0)
    assert det.statistic == 0.0 and not det.alarm
    det.update(1.0)                                     # old window constant: floor used
    assert np.isfinite(det.statistic) and det.alarm


# --------------------------------------------------------------------------- CUSUM

def cusum_reference(z, b, h):
    """Vectorised eq. (14) over replicates (rows), restart after an alarm; returns sums, alarms."""
    M, T = z.shape
    sh = np.zeros(M)
    sl = np.zeros(M)
    SH, SL, AL = np.empty((M, T)), np.empty((M, T)), np.zeros((M, T), bool)
    for t in range(T):
        sh = np.maximum(0.0, z[:, t] - b + sh)
        sl = np.maximum(0.0, -z[:, t] - b + sl)
        SH[:, t], SL[:, t] = sh, sl
        al = (sh > h) | (sl > h)
        AL[:, t] = al
        sh = np.where(al, 0.0, sh)
        sl = np.where(al, 0.0, sl)
    return SH, SL, AL


def test_cusum_matches_vectorised_reference():
    rng = np.random.default_rng(9)
    sigma = 0.02
    e = sigma * (rng.normal(size=(4, 3000)) + 0.3 * np.sign(rng.normal(size=(4, 1))))
    SH, SL, AL = cusum_reference(e / sigma, 0.25, 6.0)
    assert AL.sum() > 5                                # alarms and restarts are exercised
    for r in range(4):
        c = Cusum(delta=0.5, h=6.0, scale=sigma)
        for t in range(e.shape[1]):
            assert c.update(e[r, t]) == AL[r, t]
            assert c.high == pytest.approx(SH[r, t], rel=1e-12, abs=1e-12)
            assert c.low == pytest.approx(SL[r, t], rel=1e-12, abs=1e-12)
            assert c.alarm_high == (SH[r, t] > 6.0) and c.alarm_low == (SL[r, t] > 6.0)


def test_siegmund_arl_against_monte_carlo():
    # one-sided in-control run length, delta = 1 (b = 0.5), h = 4: Monte Carlo of eq. (14)
    rng = np.random.default_rng(10)
    M, T, b, h = 3000, 4000, 0.5, 4.0
    z = rng.normal(size=(M, T))
    sh = np.zeros(M)
    rl = np.full(M, -1)
    for t in range(T):
        sh = np.maximum(0.0, z[:, t] - b + sh)
        hit = (sh > h) & (rl < 0)
        rl[hit] = t + 1
    assert np.all(rl > 0)                              # all runs ended inside T
    arl = cusum_arl(h, 1.0)
    se = rl.std() / np.sqrt(M)
    # Siegmund's approximation is good to a few % here; allow 4 % + 4 standard errors
    assert abs(rl.mean() - arl) < 0.04 * arl + 4 * se
    assert cusum_arl(cusum_threshold(1234.0, 0.3), 0.3) == pytest.approx(1234.0, rel=1e-9)


def test_cusum_false_alarm_rate_of_class():
    # two-sided chart with restarts: alarms form a renewal process with rate
    # 1/ARL_H + 1/ARL_L (Siegmund, both sides equal); T / ARL2 ~ 1200 alarms
    rng = np.random.default_rng(11)
    c = Cusum(delta=1.0, h=4.0)
    T = 200_000
    alarms = sum(c.update(v) for v in rng.normal(size=T).tolist())
    expected = T * 2.0 / cusum_arl(4.0, 1.0)
    assert abs(alarms - expected) < 0.08 * expected


def test_cusum_default_h_and_detection_delay():
    # default h = 50 for delta = 0.1 (standardised): in-control one-sided ARL >= 3e4
    assert cusum_arl(CUSUM_H_DEFAULT, 0.1) > 3.0e4
    assert cusum_threshold(3.2e4, 0.1) == pytest.approx(CUSUM_H_DEFAULT, abs=0.1)
    rng = np.random.default_rng(12)
    for shift, side in ((1.0, "high"), (-1.0, "low")):
        delays = []
        for _ in range(200):
            c = Cusum(scale=0.5)                       # residual sd 0.5 V, standardised
            t = 0
            while not c.update(0.5 * (shift + rng.normal())):
                t += 1
            assert getattr(c, f"alarm_{side}")
            assert c.get_state()["sh"] == 0.0 and c.get_state()["sl"] == 0.0   # restarted
            delays.append(t + 1)
        # Siegmund's ARL for the shifted mean (d = 0.95): ~53 samples
        assert np.mean(delays) == pytest.approx(cusum_arl(CUSUM_H_DEFAULT, 0.1, abs(shift)), rel=0.05)


def test_cusum_state_and_validation():
    rng = np.random.default_rng(13)
    e = rng.normal(0.2, 1.0, size=500)
    a = Cusum(delta=0.5, h=5.0, scale=1.5)
    for v in e[:200]:
        a.update(v)
    b = Cusum()
    b.set_state(a.get_state())
    for v in e[200:]:
        assert a.update(v) == b.update(v)
        assert (a.high, a.low) == (b.high, b.low)
    before = a.get_state()
    with pytest.raises(ValueError, match="residual e must be finite, got inf"):
        a.update(float("inf"))
    assert a.get_state() == before
    with pytest.raises(ValueError, match="h must be > 0, got 0"):
        Cusum(h=0.0)
    with pytest.raises(ValueError, match="scale must be > 0"):
        a.set_scale(-1.0)


# --------------------------------------------------------------------------- direction

def reversal_reference(d):
    out, last = [], 0
    for v in d:
        out.append(v != 0 and last != 0 and v != last)
        if v != 0:
            last = v
    return out


def test_direction_change_against_definition():
    rng = np.random.default_rng(14)
    d = np.repeat(rng.choice([-1, 0, 1], size=300), rng.integers(1, 5, size=300)).tolist()
    det = DirectionChange()
    got = []
    for i, v in enumerate(d):
        got.append(det.update(v))
        assert det.current == v
    assert got == reversal_reference(d)
    assert sum(got) > 10
    det2 = DirectionChange()
    assert [det2.update(v) for v in [0, 1, 1, 0, 0, -1, -1, 0, -1, 1, 0, 1]] == \
        [False, False, False, False, False, True, False, False, False, True, False, False]
    assert det2.last_move == 1
    st = det2.get_state()
    det3 = DirectionChange()
    det3.set_state(st)
    assert det3.update(-1) and det3.get_state() == {"current": -1, "last_move": -1, "alarm": True}
    for bad in (2, 0.5, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="direction must be -1, 0 or 1"):
            det3.update(bad)
    assert det3.get_state() == {"current": -1, "last_move": -1, "alarm": True}


# --------------------------------------------------------------------------- smoother

def test_reference_smoother_against_lfilter():
    rng = np.random.default_rng(15)
    u_ref = np.repeat(rng.normal(size=20), 15)
    for a_s in (0.95, 0.2, 1.0):
        sm = ReferenceSmoother(a_s)
        got = np.array([sm.update(v) for v in u_ref])
        # u_s(k) - (1 - a_s) u_s(k-1) = a_s u_ref(k)
        ref = lfilter([a_s], [1.0, -(1.0 - a_s)], u_ref)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)
    sm = ReferenceSmoother(0.3, u0=2.0)
    sm.update(1.0)
    sm2 = ReferenceSmoother()
    sm2.set_state(sm.get_state())
    assert [sm.update(v) for v in u_ref[:50]] == [sm2.update(v) for v in u_ref[:50]]
    with pytest.raises(ValueError, match="u_ref must be finite"):
        sm.update(float("nan"))
    assert sm.get_state() == sm2.get_state()
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="a_s must be"):
            ReferenceSmoother(bad)
