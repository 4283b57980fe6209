"""On-line model-order determination by windowed F-tests (paper Table 1 steps 7-9, section 2.3).

Every sample the identifier delivers the loss increments of all candidate
orders, ``d_k(t) = J_k(t) - lambda J_k(t-1)`` (Table 1 step 7, corrected: the
increment is ``lambda f_2k^2 / alpha`` , roughly the squared prediction error
of order k).  This module keeps their receding-window sums (step 8)::

    R_k(t, N) = sum_{s = t-N+1..t} d_k(s)      (N = order_window)

and tests whether a higher order j > i reduces the residual sum of squares
significantly (the paper, Table 1 step 9, with its misprint corrected: as printed
the statistic is never positive)::

    F_ij = [(R_i - R_j) / (2 (j - i))] / [R_j / (m - 2 j)]  ~  F(2(j-i), m - 2j)

with ``m`` the number of samples in the window (``min(t+1, N)``).  The paper's
time shifts ``R_i(t-i, N)``, ``R_j(t-j, N)`` and ``m = min(t-j, N)`` come from
its lagged lower orders; :class:`controller.identification.DDSIdentifier`
fits every order at the current sample (``theta_time(k) = t``), so all R_k
are taken at t.  The quantiles ``scipy.stats.f.ppf(confidence, 2(j-i), m-2j)``
are computed once for every (j-i, m, j) at construction.

Search (``order_test``), from the currently accepted order k:

* upwards: while ``F(k, k+1)`` or (a new vibration mode adds a complex pole
  pair, i.e. two orders) ``F(k, k+2)`` is significant, move to k+1 (preferred)
  or k+2;
* otherwise downwards: while ``F(k-2, k)`` or ``F(k-1, k)`` is *not*
  significant, move to k-2 (preferred) or k-1.

Supervision (section 2.3, N_f): a new order is accepted only after
``order_persistence`` consecutive tests that all indicate a change in the same
direction; the accepted order is then the most conservative one of those
tests (the smallest for an increase, the largest for a decrease).  No test is
made before ``min_samples`` samples are in the window (default: a full
window), so the order stays at ``n_init`` until then.

Robust boundary (the paper's Discussion, last point: change the order only
where the controller's robust boundary does not cover the mismatch): the
functions :func:`loop_model`, :func:`cross_loop_poles`, :func:`covers` and
:func:`input_energy` close the controller built on one ARX estimate around
another; :class:`controller.estimation.OrderSupervisor` uses them to make or
refuse the changes this selector indicates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from .identification import read_only
# at the top, not in loop_model: the FMU's bundled package cannot import lazily
# (fmu_src.fmi_base.import_bundled)
from .predictive import arx_to_observer_ss
from .validation import check_int, check_real, is_integer

__all__ = ["OrderParameters", "OrderSelector", "loop_model", "cross_loop_poles", "covers",
           "input_energy"]


@dataclass(frozen=True)
class OrderParameters:
    """Validated parameters of :class:`OrderSelector`.

    Parameters
    ----------
    n_max : int
        Highest candidate order, >= 1.
    n_init : int
        Starting (accepted) order, 1..n_max.
    order_window : int
        Receding-window length N of the residual sums (samples), >= 1.
    order_confidence : float
        Confidence level of the F-tests, in (0, 1).
    order_persistence : int
        N_f: consecutive consistent tests needed to accept a change, >= 1.
    min_samples : int or None
        Samples in the window before any test is made, 1..order_window;
        None means ``order_window`` (a full window).
    """

    n_max: int = 8
    n_init: int = 2
    order_window: int = 120
    order_confidence: float = 0.99
    order_persistence: int = 3
    min_samples: int | None = None

    def __post_init__(self) -> None:
        n_max = check_int("n_max", self.n_max, 1)
        object.__setattr__(self, "n_max", n_max)
        object.__setattr__(self, "n_init", check_int("n_init", self.n_init, 1, n_max))
        object.__setattr__(self, "order_window", check_int("order_window", self.order_window, 1))
        object.__setattr__(self, "order_persistence",
                           check_int("order_persistence", self.order_persistence, 1))
        object.__setattr__(self, "order_confidence",
                           check_real("order_confidence", self.order_confidence, 0.0, 1.0,
                                      lo_inclusive=False, hi_inclusive=False))
        if self.min_samples is not None:
            object.__setattr__(self, "min_samples",
                               check_int("min_samples", self.min_samples, 1, self.order_window))


class OrderSelector:
    """Windowed F-test order determination with persistence supervision.

    Parameters
    ----------
    params : OrderParameters, optional
        Parameters; keyword arguments are used to build one if omitted.
    **kwargs
        Fields of :class:`OrderParameters`.

    Notes
    -----
    Call :meth:`update` once per sample with the identifier's
    ``loss_increments`` (shape (n_max,), V^2).
    """

    def __init__(self, params: OrderParameters | None = None, **kwargs: Any) -> None:
        if params is None:
            params = OrderParameters(**kwargs)
        elif kwargs:
            raise TypeError("give either params or keyword arguments, not both")
        self.params = params
        n, N = params.n_max, params.order_window
        self._n, self._N = n, N
        self._min_m = N if params.min_samples is None else params.min_samples
        # quantile table q[d-1, m, j]: F(2d, m - 2j) at order_confidence, nan if df2 < 1
        q = np.full((2, N + 1, n + 1), np.nan)
        m = np.arange(N + 1)[:, None]
        j = np.arange(n + 1)[None, :]
        df2 = m - 2 * j
        ok = (df2 >= 1) & (j >= 1)
        for d in (1, 2):
            vals = stats.f.ppf(params.order_confidence, 2 * d, np.where(ok, df2, 1))
            q[d - 1] = np.where(ok, vals, np.nan)
        self._q = q
        # the same table as nested lists of Python floats (read per test in _search)
        self._q_rows = q.tolist()
        self._buf = np.zeros((N, n))
        # R is replaced (never modified in place) and read-only: window_losses
        # hands it out without a copy
        self._R = read_only(np.zeros(n))
        self._pos = 0
        self._m = 0
        self._order = params.n_init
        self._order_test = params.n_init
        self._streak_dir = 0
        self._streak_count = 0
        self._streak_target = params.n_init

    # ------------------------------------------------------------------ tests
    def f_statistic(self, i: int, j: int) -> float:
        """F statistic of order i against order j > i on the current window.

        Returns
        -------
        float
            ``[(R_i - R_j) / (2(j-i))] / [R_j / (m - 2j)]``; nan if ``m - 2j < 1``.
        """
        if not (is_integer(i) and is_integer(j) and 1 <= i < j <= self._n):
            raise ValueError(f"orders must satisfy 1 <= i < j <= {self._n}, got i={i!r}, j={j!r}")
        return self._f(i, j)

    def _f(self, i: int, j: int) -> float:
        df2 = self._m - 2 * j
        if df2 < 1:
            return math.nan
        Ri, Rj = self._R[i - 1], self._R[j - 1]
        num = (Ri - Rj) / (2 * (j - i))
        if Rj <= 0.0:
            return math.inf if num > 0.0 else 0.0
        # F_ij = [(R_i - R_j) / (2(j-i))] / [R_j / (m - 2j)]   (Table 1 step 9, corrected)
        return num / (Rj / df2)

    def _significant(self, i: int, j: int) -> bool | None:
        """True/False if testable, None if ``m - 2j < 1``."""
        f = self._f(i, j)
        if math.isnan(f):
            return None
        return bool(f > self._q[j - i - 1, self._m, j])

    def _search(self, k: int) -> int:
        # the tests of _significant on plain Python floats (same IEEE operations
        # as on numpy scalars, several times faster per test)
        n = self._n
        m = self._m
        R = self._R.tolist()
        q1, q2 = self._q_rows[0][m], self._q_rows[1][m]

        def sig(i: int, j: int) -> bool | None:
            df2 = m - 2 * j
            if df2 < 1:
                return None
            Ri, Rj = R[i - 1], R[j - 1]
            num = (Ri - Rj) / (2 * (j - i))
            if Rj <= 0.0:
                f = math.inf if num > 0.0 else 0.0
            else:
                # F_ij = [(R_i - R_j) / (2(j-i))] / [R_j / (m - 2j)]   (Table 1 step 9, corrected)
                f = num / (Rj / df2)
            if f != f:  # nan: untestable, as in _significant
                return None
            return f > (q1 if j - i == 1 else q2)[j]

        start = k
        while True:
            if k + 1 <= n and sig(k, k + 1):
                k += 1
            elif k + 2 <= n and sig(k, k + 2):
                k += 2
            else:
                break
        if k != start:
            return k
        while True:
            if k - 2 >= 1 and sig(k - 2, k) is False:
                k -= 2
            elif k - 1 >= 1 and sig(k - 1, k) is False:
                k -= 1
            else:
                break
        return k

    # ----------------------------------------------------------------- update
    def update(self, increments: Any) -> int:
        """Add one sample's loss increments and return the accepted order.

        Parameters
        ----------
        increments : array_like, shape (n_max,)
            ``d_k(t)`` of orders 1..n_max (V^2).

        Returns
        -------
        int
            Accepted order after this sample.

        Raises
        ------
        ValueError
            Wrong shape or non-finite values (state unchanged).
        """
        d = np.asarray(increments, dtype=float)
        if d.shape != (self._n,):
            raise ValueError(f"increments must have shape ({self._n},), got {d.shape}")
        # a sum is finite only if every term is (nan and inf propagate); the
        # element-wise test runs only when the sum is not (overflow or a bad value);
        # on Python floats (numpy's reduction costs more on a few elements)
        if not math.isfinite(sum(d.tolist())) and not np.isfinite(d).all():
            raise ValueError(f"increments must be finite, got {d!r}")
        N = self._N
        pos = self._pos
        # R_k(t, N) = R_k(t) - R_k(t - N)  (Table 1 step 8): running window sum
        R = self._R + (d - self._buf[pos])
        self._buf[pos] = d
        pos += 1
        if pos == N:
            pos = 0
            # re-sum exactly once per window so rounding cannot accumulate
            R = self._buf.sum(axis=0)
        self._R = read_only(R)
        self._pos = pos
        if self._m < N:
            self._m += 1
        if self._m < self._min_m:
            self._order_test = self._order
            return self._order
        k = self._order
        kt = self._search(k)
        self._order_test = kt
        if kt == k:
            self._streak_dir = 0
            self._streak_count = 0
            self._streak_target = k
            return k
        direction = 1 if kt > k else -1
        if direction == self._streak_dir:
            self._streak_count += 1
            self._streak_target = (
                min(self._streak_target, kt) if direction > 0 else max(self._streak_target, kt)
            )
        else:
            self._streak_dir = direction
            self._streak_count = 1
            self._streak_target = kt
        if self._streak_count >= self.params.order_persistence:
            self._order = self._streak_target
            self._streak_dir = 0
            self._streak_count = 0
        return self._order

    # ------------------------------------------------------------- accessors
    @property
    def order(self) -> int:
        """Accepted order."""
        return self._order

    @property
    def order_test(self) -> int:
        """Order indicated by this sample's F-tests."""
        return self._order_test

    @property
    def window_losses(self) -> NDArray[np.float64]:
        """``R_k(t, N)``, k = 1..n_max, shape (n_max,) (V^2): a read-only snapshot
        (a new array after each update)."""
        return self._R

    @property
    def samples_in_window(self) -> int:
        """m = min(t+1, N)."""
        return self._m

    def quantile(self, i: int, j: int) -> float:
        """Cached ``f.ppf(confidence, 2(j-i), m-2j)`` for the current m (nan if untestable)."""
        if not (is_integer(i) and is_integer(j) and 1 <= i < j <= self._n and j - i <= 2):
            raise ValueError(f"need 1 <= i < j <= {self._n} and j - i <= 2, got i={i!r}, j={j!r}")
        return float(self._q[j - i - 1, self._m, j])

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Complete state as a dict of copies."""
        return {
            "buf": self._buf.copy(),
            "R": self._R.copy(),
            "pos": self._pos,
            "m": self._m,
            "order": self._order,
            "order_test": self._order_test,
            "streak_dir": self._streak_dir,
            "streak_count": self._streak_count,
            "streak_target": self._streak_target,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (bit-exact)."""
        buf = np.asarray(state["buf"], dtype=float)
        R = np.asarray(state["R"], dtype=float)
        if buf.shape != self._buf.shape or R.shape != self._R.shape:
            raise ValueError(
                f"state arrays must have shapes {self._buf.shape} and {self._R.shape}, "
                f"got {buf.shape} and {R.shape}"
            )
        for key, lo, hi in (
            ("pos", 0, self._N - 1),
            ("m", 0, self._N),
            ("order", 1, self._n),
            ("order_test", 1, self._n),
            ("streak_target", 1, self._n),
            ("streak_dir", -1, 1),
            ("streak_count", 0, 10**18),
        ):
            v = int(state[key])
            if not lo <= v <= hi:
                raise ValueError(f"state[{key!r}] must be in {lo}..{hi}, got {v}")
        self._buf[...] = buf
        self._R = read_only(np.array(R, dtype=float))
        self._pos = int(state["pos"])
        self._m = int(state["m"])
        self._order = int(state["order"])
        self._order_test = int(state["order_test"])
        self._streak_dir = int(state["streak_dir"])
        self._streak_count = int(state["streak_count"])
        self._streak_target = int(state["streak_target"])


# ---------------------------------------------------------------- robust boundary
#
# The paper's Discussion (last point) advises changing the order only where the
# controller's robust boundary does not cover the mismatch between the model in
# use and the plant.  The functions below give that boundary a computable form:
# the closed loop of the *controller built on one model* (Kalman filter on its
# observer form + predictive law) with *another model* standing for the plant.


def loop_model(a: Any, b: Any, increment: bool) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                        NDArray[np.float64]]:
    """Observer-form state space on ``u`` of an identified ARX(k, k-1) model.

    Parameters
    ----------
    a, b : array_like, shape (k,)
        ``a_1..a_k`` and ``b_0..b_{k-1}`` as identified (on ``du`` if ``increment``).
    increment : bool
        The model was identified on ``du``: ``A(q) y = B'(q) (1 - q^-1) u``, order k + 1.

    Returns
    -------
    A, B, C : ndarray, shapes (n, n), (n,), (n,)
        :func:`controller.predictive.arx_to_observer_ss` of the model on ``u``
        (``n = k`` or ``k + 1``).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if increment:
        # A(q) y = B'(q) (1 - q^-1) u : a padded with 0, b_u = b - q^-1 b
        a = np.concatenate((a, [0.0]))
        b = np.concatenate((b, [0.0])) - np.concatenate(([0.0], b))
    return arx_to_observer_ss(a, b)


def cross_loop_poles(plant: tuple[Any, Any, Any], model: tuple[Any, Any], Kx: Any) -> NDArray[np.complex128]:
    """Closed-loop poles of the controller built on ``model`` acting on ``plant``.

    The controller is the one of :class:`controller.model.ModelInUse` in its
    steady state: the dead-beat Kalman filter of the model's observer form
    (``x(t|t) = M x(t|t-1) + e_1 y(t)``, ``M = I - e_1 e_1^T``), the law
    ``u(t) = -Kx x(t|t)`` (reference 0) and the time update
    ``x(t+1|t) = A x(t|t) + B u(t)``.  With the plant
    ``xp(t+1) = Ap xp + Bp u``, ``y = Cp xp`` the loop state ``[xp; x(t|t-1)]``
    evolves as::

        xp+ = (Ap - Bp Kx e_1 Cp) xp - Bp Kx M x
        x+  = (A - B Kx) (e_1 Cp xp + M x)

    When ``plant`` is ``model`` the poles are those of ``A - B Kx`` and n
    observer poles at 0 (separation, dead-beat filter).

    Parameters
    ----------
    plant : tuple (Ap, Bp, Cp)
        State space of the model standing for the plant, shapes (np, np), (np,), (np,).
    model : tuple (A, B)
        Observer form of the model the controller is built on, shapes (n, n), (n,)
        (``C = e_1``).
    Kx : array_like, shape (n,)
        State gain of the law (:attr:`controller.predictive.PredictiveLaw.Kx`).

    Returns
    -------
    ndarray of complex, shape (np + n,)
    """
    return np.linalg.eigvals(_cross_loop_matrix(plant, model, Kx))


def _cross_loop_matrix(plant: tuple[Any, Any, Any], model: tuple[Any, Any], Kx: Any) -> NDArray[np.float64]:
    """The loop matrix of :func:`cross_loop_poles`, state ``[xp; x(t|t-1)]``."""
    Ap, Bp, Cp = (np.asarray(v, dtype=float) for v in plant)
    A, B = (np.asarray(v, dtype=float) for v in model)
    K = np.asarray(Kx, dtype=float)
    n, m = A.shape[0], Ap.shape[0]
    if Ap.shape != (m, m) or Bp.shape != (m,) or Cp.shape != (m,):
        raise ValueError(f"plant must be (Ap, Bp, Cp) of shapes (m, m), (m,), (m,), got "
                         f"{Ap.shape}, {Bp.shape}, {Cp.shape}")
    if A.shape != (n, n) or B.shape != (n,) or K.shape != (n,):
        raise ValueError(f"model (A, B) and Kx must have shapes (n, n), (n,), (n,), got "
                         f"{A.shape}, {B.shape}, {K.shape}")
    M = np.eye(n)
    M[0, 0] = 0.0
    Acl = A - np.outer(B, K)
    big = np.zeros((m + n, m + n))
    # xp+ = (Ap - Bp Kx e_1 Cp) xp - Bp Kx M x
    big[:m, :m] = Ap - K[0] * np.outer(Bp, Cp)
    big[:m, m:] = -np.outer(Bp, K @ M)
    # x+ = (A - B Kx)(e_1 Cp xp + M x)
    big[m:, :m] = np.outer(Acl[:, 0], Cp)
    big[m:, m:] = Acl @ M
    return big


def covers(plant: tuple[Any, Any, Any], model: tuple[Any, Any], Kx: Any, margin: float) -> bool:
    """True if the controller on ``model`` keeps ``plant`` stable: every pole of
    :func:`cross_loop_poles` inside the circle of radius ``margin`` (the robust boundary)."""
    poles = cross_loop_poles(plant, model, Kx)
    return bool(np.all(np.isfinite(poles)) and np.abs(poles).max() < margin)


def input_energy(plant: tuple[Any, Any, Any], model: tuple[Any, Any], Kx: Any,
                 entry: Any = None) -> float:
    """Energy ``sum_t y(t)^2`` of the loop of :func:`cross_loop_poles` after a unit impulse
    at the plant's input (a disturbance the controller sees only through y; V^2 per V^2).

    ``E = b_w^T W_o b_w`` with the observability Gramian
    ``W_o = A_cl^T W_o A_cl + c^T c`` (``scipy.linalg.solve_discrete_lyapunov``),
    ``b_w = [g; 0]``, ``c = [Cp, 0]``; ``inf`` if the loop is not stable.

    Parameters
    ----------
    plant, model, Kx
        As :func:`cross_loop_poles`.
    entry : array_like, shape (np,), optional
        Where the impulse enters the plant's state, ``g`` (default ``Bp``: at its
        input; another vector for another disturbance input).

    Returns
    -------
    float
    """
    from scipy.linalg import solve_discrete_lyapunov

    Acl = _cross_loop_matrix(plant, model, Kx)
    if not np.all(np.isfinite(Acl)) or np.abs(np.linalg.eigvals(Acl)).max() >= 1.0:
        return math.inf
    Ap, Bp, Cp = (np.asarray(v, dtype=float) for v in plant)
    m = Ap.shape[0]
    c = np.zeros(Acl.shape[0])
    c[:m] = Cp
    bw = np.zeros(Acl.shape[0])
    bw[:m] = Bp if entry is None else np.asarray(entry, dtype=float)
    W = solve_discrete_lyapunov(Acl.T, np.outer(c, c))
    return float(bw @ W @ bw)
