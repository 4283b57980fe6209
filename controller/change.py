"""Abrupt-change detection and the supervisory reference rule (paper sections 2.3 and 3.2).

* :class:`VarianceChangeDetector` - recursive F-test on the residual variance, eqs. (12)-(13).
* :class:`Cusum` - two-sided CUSUM chart on the residual mean, eq. (14).
* :class:`DirectionChange` - a reversal of the X travel direction is a known abrupt change.
* :class:`ReferenceSmoother` - supervisory input rule, eq. (15).
* :func:`cusum_arl` / :func:`cusum_threshold` - Siegmund's average-run-length approximation,
  used to choose the CUSUM threshold ``h``.

All per-sample work is plain float arithmetic (O(1)); every ``update`` rejects a
non-finite input with ``ValueError`` and leaves the state unchanged.
"""

from __future__ import annotations

import math
from typing import Any

from scipy.optimize import brentq

from .validation import check_finite, check_int, check_real

__all__ = [
    "VarianceChangeDetector",
    "Cusum",
    "DirectionChange",
    "ReferenceSmoother",
    "cusum_arl",
    "cusum_threshold",
    "CUSUM_H_DEFAULT",
]


# ---------------------------------------------------------------------------
# Recursive F-test, eqs. (12)-(13)
# ---------------------------------------------------------------------------

class VarianceChangeDetector:
    """Recursive F-test for a jump in the residual variance, eqs. (12)-(13).

    Parameters
    ----------
    n1, n2 : int
        Window parameters ``N1``, ``N2`` (paper: 50, 50), each >= 1.
    f_alpha : float
        Threshold ``F_alpha`` (paper: 2.73), > 0.  Note that 2.73 is not the 99 %
        point of F(50, 50) (that is 1.95): under H0 an alarm has probability
        ``1 - F.cdf(2.73, 50, 50) = 2.7e-4`` per test, i.e. 2.73 is a stricter test.
        The paper's value is the default.
    var_floor : float
        Lower bound on ``S1^2`` in the ratio (V^2, > 0), so that ``f`` stays finite
        when the older window is exactly constant (e.g. zero residuals at start-up).
    recompute_every : int, optional
        Recompute the window sums exactly (``math.fsum``) every this many samples to
        stop round-off drift of the running sums; default ``n1 + n2 + 2``.  The sums
        are taken about a shift (the mean of both windows at the last recomputation),
        so a residual offset does not cancel the variances.

    Notes
    -----
    Window bounds as printed in (12)-(13): the older window is
    ``j = k-N1-N2-1 .. k-N2-1`` (``N1 + 1`` samples), the newer one
    ``j = k-N2 .. k`` (``N2 + 1`` samples).  The means divide by ``N1 + 1`` and
    ``N2 + 1`` and the variances by ``N1`` and ``N2``: these are the unbiased
    sample variances of ``N + 1`` samples, so the paper's bounds are consistent
    and, for i.i.d. Gaussian residuals, ``f = S2^2 / S1^2 ~ F(N2, N1)`` exactly.
    We keep them.  The test is one-sided (an increase of the variance), as in
    the paper.  Until ``N1 + N2 + 2`` residuals have been seen no test is made,
    ``statistic`` is 0 and :meth:`update` returns False.  The alarm is the
    paper's level rule ``f >= F_alpha``, evaluated every sample (overlapping
    windows, so consecutive tests are correlated and a real jump gives a run of
    alarms; the supervisor decides what a run means).
    """

    def __init__(self, n1: int = 50, n2: int = 50, f_alpha: float = 2.73, var_floor: float = 1e-20,
                 recompute_every: int | None = None) -> None:
        self.n1 = check_int("n1", n1, 1)
        self.n2 = check_int("n2", n2, 1)
        self.f_alpha = check_real("f_alpha", f_alpha, 0.0, lo_inclusive=False)
        self.var_floor = check_real("var_floor", var_floor, 0.0, lo_inclusive=False)
        self._len = self.n1 + self.n2 + 2
        self.recompute_every = (self._len if recompute_every is None
                                else check_int("recompute_every", recompute_every, 1))
        self.reset()

    def reset(self) -> None:
        """Forget all residuals."""
        self._buf = [0.0] * self._len   # ring buffer, _pos = index of the oldest sample
        self._pos = 0
        self._count = 0
        self._s1 = self._q1 = self._s2 = self._q2 = 0.0
        self._c = 0.0
        self._since = 0
        self.statistic = 0.0
        self.var1 = 0.0
        self.var2 = 0.0
        self.alarm = False

    @property
    def ready(self) -> bool:
        """True once both windows are full."""
        return self._count >= self._len

    def _recompute(self) -> None:
        L, m1 = self._len, self.n1 + 1
        w = [self._buf[(self._pos + i) % L] for i in range(L)]   # oldest first
        # sums are kept about a shift c (the current mean) against cancellation
        self._c = c = math.fsum(w) / L
        w = [v - c for v in w]
        w1, w2 = w[:m1], w[m1:]
        self._s1 = math.fsum(w1)
        self._q1 = math.fsum(v * v for v in w1)
        self._s2 = math.fsum(w2)
        self._q2 = math.fsum(v * v for v in w2)
        self._since = 0

    def update(self, e: float) -> bool:
        """Add residual ``e(k)``; return True if ``f >= F_alpha``.

        Parameters
        ----------
        e : float
            Residual of the highest-order model (V).
        """
        if not math.isfinite(e):
            raise ValueError(f"residual e must be finite, got {e}")
        e = float(e)
        L = self._len
        if self._count < L:
            self._buf[self._count] = e
            self._count += 1
            if self._count < L:
                return False
            self._pos = 0
            self._recompute()
        else:
            pos = self._pos
            c = self._c
            old = self._buf[pos] - c                              # leaves window 1
            mid = self._buf[(pos + self.n1 + 1) % L] - c          # window 2 -> window 1
            self._buf[pos] = e
            self._pos = (pos + 1) % L
            d = e - c
            self._s1 += mid - old
            self._q1 += mid * mid - old * old
            self._s2 += d - mid
            self._q2 += d * d - mid * mid
            self._since += 1
            if self._since >= self.recompute_every:
                self._recompute()
        m1, m2 = self.n1 + 1, self.n2 + 1
        # (12) mu = sum(eps) / (N + 1);  (13) S^2 = sum (eps - mu)^2 / N
        var1 = max((self._q1 - self._s1 * self._s1 / m1) / self.n1, 0.0)
        var2 = max((self._q2 - self._s2 * self._s2 / m2) / self.n2, 0.0)
        self.var1, self.var2 = var1, var2
        # f = S2^2 / S1^2 ~ F(N2, N1) under H0
        self.statistic = var2 / max(var1, self.var_floor)
        self.alarm = self.statistic >= self.f_alpha
        return self.alarm

    def get_state(self) -> dict[str, Any]:
        """Complete state (copies), for a bit-exact :meth:`set_state`."""
        return {"n1": self.n1, "n2": self.n2, "f_alpha": self.f_alpha, "var_floor": self.var_floor,
                "recompute_every": self.recompute_every, "buf": list(self._buf), "pos": self._pos,
                "count": self._count, "s1": self._s1, "q1": self._q1, "s2": self._s2, "q2": self._q2,
                "since": self._since, "c": self._c, "statistic": self.statistic, "var1": self.var1, "var2": self.var2,
                "alarm": self.alarm}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (parameters included)."""
        self.__init__(state["n1"], state["n2"], state["f_alpha"], state["var_floor"], state["recompute_every"])
        buf = [float(v) for v in state["buf"]]
        if len(buf) != self._len:
            raise ValueError(f"state buf must have length {self._len}, got {len(buf)}")
        self._buf = buf
        self._pos, self._count, self._since = int(state["pos"]), int(state["count"]), int(state["since"])
        self._s1, self._q1 = float(state["s1"]), float(state["q1"])
        self._s2, self._q2 = float(state["s2"]), float(state["q2"])
        self._c = float(state["c"])
        self.statistic, self.var1, self.var2 = float(state["statistic"]), float(state["var1"]), float(state["var2"])
        self.alarm = bool(state["alarm"])


# ---------------------------------------------------------------------------
# CUSUM, eq. (14)
# ---------------------------------------------------------------------------

def cusum_arl(h: float, delta: float, shift: float = 0.0) -> float:
    """Siegmund's approximation of the average run length of a one-sided CUSUM.

    For unit-variance Gaussian observations with mean ``shift`` and reference
    ``b = delta / 2``: ``ARL = (exp(-2 d h') + 2 d h' - 1) / (2 d^2)``,
    ``d = shift - b``, ``h' = h + 1.166`` (``ARL = h'^2`` for ``d = 0``).

    Parameters
    ----------
    h : float
        Threshold (residual standard deviations).
    delta : float
        Monitored shift ``Delta`` (residual standard deviations).
    shift : float
        Actual mean of the standardised residual.

    Returns
    -------
    float
        Average number of samples to an alarm of that side.
    """
    d = shift - delta / 2.0
    hp = h + 1.166
    if abs(d) < 1e-12:
        return hp * hp
    x = -2.0 * d * hp
    if x > 700.0:
        return math.inf
    return (math.exp(x) - x - 1.0) / (2.0 * d * d)


def cusum_threshold(arl0: float, delta: float) -> float:
    """Threshold ``h`` whose in-control one-sided ARL (:func:`cusum_arl`, shift 0) is ``arl0``."""
    if not arl0 > 1.0:
        raise ValueError(f"arl0 must be > 1, got {arl0}")
    if not delta > 0.0:
        raise ValueError(f"delta must be > 0, got {delta}")
    hi = 1.0
    while cusum_arl(hi, delta) < arl0:
        hi *= 2.0
    return brentq(lambda h: cusum_arl(h, delta) - arl0, 0.0, hi, xtol=1e-12)


#: Default CUSUM threshold for ``Delta = 0.1`` on a standardised residual: one-sided
#: in-control ARL ~ 3.2e4 samples by Siegmund's approximation (80 s at 400 Hz), the
#: two sides together ~ 1.6e4 samples (40 s) between false alarms; a mean shift of
#: one residual standard deviation is then detected in ~ 54 samples on average.
CUSUM_H_DEFAULT = 50.0


class Cusum:
    """Two-sided CUSUM chart on the residual mean, eq. (14).

    Parameters
    ----------
    delta : float
        Monitored shift ``Delta`` (> 0, paper: 0.1), reference ``b = Delta / 2``.
    h : float
        Threshold (> 0); default :data:`CUSUM_H_DEFAULT`.
    scale : float
        Residual scale ``sigma`` (> 0): the chart runs on ``e / scale``.  Default 1
        (raw residual, ``delta`` and ``h`` in V).  The default ``h`` is designed for a
        standardised residual (``scale`` = an estimate of the residual standard
        deviation, e.g. ``sqrt(VarianceChangeDetector.var1)`` or the identifier's
        windowed loss / window); update it with :meth:`set_scale`.

    Notes
    -----
    Alarm when ``S_H > h`` or ``S_L > h`` (the paper prints ``S_L < -h``, a misprint:
    ``S_L >= 0``).  After an alarm both sums restart from 0 (``high``/``low`` keep the
    values that raised it until the next update; ``alarm_high``/``alarm_low`` tell
    which side).
    """

    def __init__(self, delta: float = 0.1, h: float = CUSUM_H_DEFAULT, scale: float = 1.0) -> None:
        self.delta = check_real("delta", delta, 0.0, lo_inclusive=False)
        self.h = check_real("h", h, 0.0, lo_inclusive=False)
        self.b = self.delta / 2.0
        self.scale = 1.0
        self.set_scale(scale)
        self.reset()

    def set_scale(self, scale: float) -> None:
        """Set the residual standard deviation used to standardise (> 0)."""
        s = check_finite("scale", scale)
        if s <= 0.0:
            raise ValueError(f"scale must be > 0, got {scale}")
        self.scale = s

    def reset(self) -> None:
        """Both sums to zero."""
        self.high = 0.0
        self.low = 0.0
        self._sh = 0.0
        self._sl = 0.0
        self.alarm_high = False
        self.alarm_low = False

    def update(self, e: float) -> bool:
        """Add residual ``e(i)`` (V); return True on an alarm (then both sums restart)."""
        if not math.isfinite(e):
            raise ValueError(f"residual e must be finite, got {e}")
        z = float(e) / self.scale
        # (14) S_H(i) = max[0, e(i) - b + S_H(i-1)]
        sh = max(0.0, z - self.b + self._sh)
        # (14) S_L(i) = max[0, -e(i) - b + S_L(i-1)]
        sl = max(0.0, -z - self.b + self._sl)
        self.high, self.low = sh, sl
        self.alarm_high, self.alarm_low = sh > self.h, sl > self.h
        if self.alarm_high or self.alarm_low:
            self._sh = self._sl = 0.0
            return True
        self._sh, self._sl = sh, sl
        return False

    def get_state(self) -> dict[str, Any]:
        """Complete state, for a bit-exact :meth:`set_state`."""
        return {"delta": self.delta, "h": self.h, "scale": self.scale, "high": self.high, "low": self.low,
                "sh": self._sh, "sl": self._sl, "alarm_high": self.alarm_high, "alarm_low": self.alarm_low}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (parameters included)."""
        self.__init__(state["delta"], state["h"], state["scale"])
        self.high, self.low = float(state["high"]), float(state["low"])
        self._sh, self._sl = float(state["sh"]), float(state["sl"])
        self.alarm_high, self.alarm_low = bool(state["alarm_high"]), bool(state["alarm_low"])


# ---------------------------------------------------------------------------
# Direction reversal (section 3.2)
# ---------------------------------------------------------------------------

class DirectionChange:
    """Known abrupt change: a move opposite to the previous move.

    ``direction`` is +1, -1 or 0 (at rest).  A reversal (+1 then -1, or -1 then +1,
    with or without any number of 0 samples in between) is signalled on the first
    sample of the new move.  Starting from rest, or resuming in the same direction,
    is not a change.

    Attributes
    ----------
    current : int
        Last ``direction`` input.
    last_move : int
        Direction of the latest move (+1/-1), 0 before the first move.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the travel history."""
        self.current = 0
        self.last_move = 0
        self.alarm = False

    def update(self, direction: int) -> bool:
        """Add the ``direction`` input of this sample; return True on a reversal."""
        try:
            ok = direction in (-1, 0, 1) and not isinstance(direction, bool)
        except Exception:  # e.g. arrays
            ok = False
        if not ok:
            raise ValueError(f"direction must be -1, 0 or 1, got {direction!r}")
        d = int(direction)
        # a move opposite to the previous move is a known abrupt change
        self.alarm = d != 0 and self.last_move != 0 and d != self.last_move
        self.current = d
        if d != 0:
            self.last_move = d
        return self.alarm

    def get_state(self) -> dict[str, Any]:
        """Complete state."""
        return {"current": self.current, "last_move": self.last_move, "alarm": self.alarm}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`."""
        cur, last = int(state["current"]), int(state["last_move"])
        if cur not in (-1, 0, 1) or last not in (-1, 0, 1):
            raise ValueError(f"state current/last_move must be -1, 0 or 1, got {cur}, {last}")
        self.current, self.last_move, self.alarm = cur, last, bool(state["alarm"])


# ---------------------------------------------------------------------------
# Supervisory reference rule, eq. (15)
# ---------------------------------------------------------------------------

class ReferenceSmoother:
    """Supervisory input rule, eq. (15): first-order smoothing of the reference.

    Parameters
    ----------
    a_s : float
        Trade-off coefficient, ``0 < a_s <= 1`` (paper: 0.95; 1 = no smoothing).
        At 400 Hz, 0.95 reaches 95 % of a step in one sample, i.e. almost no smoothing.
    u0 : float
        Initial ``u_s(-1)`` (V).
    """

    def __init__(self, a_s: float = 0.95, u0: float = 0.0) -> None:
        self.a_s = check_real("a_s", a_s, 0.0, 1.0, lo_inclusive=False)
        self.u_s = check_finite("u0", u0)

    def reset(self, u0: float = 0.0) -> None:
        """``u_s = u0``."""
        self.u_s = check_finite("u0", u0)

    def update(self, u_ref: float) -> float:
        """Add ``u_ref(k)`` (V); return ``u_s(k)`` (V)."""
        if not math.isfinite(u_ref):
            raise ValueError(f"u_ref must be finite, got {u_ref}")
        # (15) u_s(k) = u_s(k-1) + a_s (u_ref(k) - u_s(k-1))
        self.u_s = self.u_s + self.a_s * (float(u_ref) - self.u_s)
        return self.u_s

    def get_state(self) -> dict[str, Any]:
        """Complete state (parameter included)."""
        return {"a_s": self.a_s, "u_s": self.u_s}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`."""
        self.__init__(state["a_s"], state["u_s"])
