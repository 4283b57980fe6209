"""Predictive-control building blocks (paper section 2.2): ARX state space, Kalman filter, control law.

Conventions
-----------
ARX model (eq. 1), order ``n`` with one sample of delay::

    y(t) = -sum_{i=1}^{n} a_i y(t-i) + sum_{i=0}^{n-1} b_i u(t-1-i) + v(t),   v ~ white, var s2

Observer canonical form (eq. 7), built by :func:`arx_to_observer_ss`::

    A = [[-a_1, 1, 0, ..., 0],
         [-a_2, 0, 1, ..., 0],
         ...
         [-a_n, 0, 0, ..., 0]],   B = [b_0, ..., b_{n-1}]^T,   C = [1, 0, ..., 0]

The ARX noise can be put on this (A, B, C) in two equivalent ways:

* innovations form: ``x(t+1) = A x(t) + B u(t) + K_a v(t)``, ``y(t) = C x(t) + v(t)``,
  ``K_a = -a``; here ``x_1(t) = y(t) - v(t)`` is the one-step predictor.
* output form (used here): ``xi(t) = x(t) + e_1 v(t)``, which gives
  ``xi(t+1) = A xi(t) + B u(t) + e_1 v(t+1)``, ``y(t) = C xi(t)`` exactly
  (because ``A e_1 = -a = K_a``).  So ``Q = s2 e_1 e_1^T``, ``R = 0``, no cross
  covariance, and ``xi_1(t) = y(t)``.

Why the output form: the paper's predictor (8), ``Yhat(k+i|k) = C A^i Xhat(k) + ...``,
propagates the *filtered* estimate ``Xhat(k) = X(k|k)`` with zero future noise.  In
the innovations form the noise ``v(k)`` of the current sample also enters
``x(k+1)`` (cross covariance ``S = s2 K_a``), so eq. (8) on ``x(k|k)`` would miss
the term ``K_a e(k)`` - i.e. the controller would ignore the latest excitation of
the vibration modes.  In the output form the future process noise ``e_1 v(k+i)``
is independent of the data up to ``k``, eq. (8) is exactly the optimal
predictor, and for an exact ARX model the filter is dead-beat: after ``n``
samples ``P(k|k) = 0`` and ``x(k|k)`` is the exact state, which can also be
rebuilt directly from the last ``n`` outputs and ``n-1`` inputs
(:meth:`KalmanFilter.rebuild_from_history`).  The gain is then independent of
``s2`` (with ``R = 0`` only the ratio of covariances matters), so ``noise_var``
only scales ``P``.  An optional extra white sensor noise ``meas_var`` (``R``)
can be added; it makes the filter a general (non dead-beat) Kalman filter.

Timing of one sample ``k`` (what the supervisory controller does)::

    kf.update(y[k])                   # x = x(k|k), P = P(k|k)
    u_c = law.control(kf.x, u_s[k])   # eq. (10) / GPC on the filtered state
    u = saturate(u_s[k] + u_c)
    kf.predict(u)                     # x = x(k+1|k) with the input actually applied

Control law cost (eq. 9 as used here)::

    J = sum_{i=1}^{Np} yhat(k+i|k)^2 + R sum_{j=0}^{Nu-1} u_c(k+j)^2

with total future input ``u(k+j) = u_s + u_c(k+j)``, ``u_s`` held at its current
value over the horizon, ``u_c(k+j) = 0`` for ``j >= Nu``.  The paper's eq. (9)
puts ``R U^2(k)`` inside the sum over ``i``, which would give ``Np*R`` in the
denominator of (10); eq. (10) as printed has ``R``.  We follow eq. (10): ``R``
weights each move once.  To reproduce the literal eq. (9), pass
``weight = Np * R``.  The factor 1/2 and the expectation do not change the
minimiser.
"""

from __future__ import annotations

import math
from itertools import accumulate
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.lapack import dgeev as _dgeev, dposv as _dposv

from .identification import read_only
from .validation import (check_finite, check_horizons, check_int, check_real,
                         check_state_space, finite_vector)

__all__ = [
    "arx_to_observer_ss",
    "predict_outputs",
    "two_step_prediction",
    "prediction_matrices",
    "KalmanFilter",
    "PredictiveLaw",
]

FloatArray = NDArray[np.float64]


def arx_to_observer_ss(a: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Observer canonical state space of an ARX(n, n-1) model (eq. 1 -> eq. 7).

    Parameters
    ----------
    a : array_like, shape (n,)
        AR coefficients ``a_1..a_n`` (eq. 1 sign convention: ``y(t) = -sum a_i y(t-i) + ...``).
    b : array_like, shape (n,)
        Input coefficients ``b_0..b_{n-1}`` of ``u(t-1-i)``.

    Returns
    -------
    A : ndarray, shape (n, n)
        First column ``-a``, ones on the superdiagonal.
    B : ndarray, shape (n,)
        ``b``.
    C : ndarray, shape (n,)
        ``[1, 0, ..., 0]``.
    """
    a = finite_vector("a", a)
    n = a.shape[0]
    if n < 1:
        raise ValueError("a must have length n >= 1, got 0")
    b = finite_vector("b", b, n)
    A = np.zeros((n, n))
    A[:, 0] = -a
    A.ravel()[1 :: n + 1] = 1.0  # the superdiagonal
    C = np.zeros(n)
    C[0] = 1.0
    return A, b, C


def predict_outputs(A: ArrayLike, B: ArrayLike, C: ArrayLike, x: ArrayLike, u_future: ArrayLike) -> FloatArray:
    """Noise-free output predictions ``yhat(k+i|k)``, i = 1..Np (eq. 8 with given future inputs).

    Parameters
    ----------
    A, B, C : array_like, shapes (n, n), (n,), (n,)
        State-space model.
    x : array_like, shape (n,)
        State estimate ``x(k|k)``.
    u_future : array_like, shape (Np,)
        Inputs ``u(k), ..., u(k+Np-1)`` (V).

    Returns
    -------
    yhat : ndarray, shape (Np,)
        ``yhat[i-1] = C x(k+i|k)`` with ``x(k+j+1|k) = A x(k+j|k) + B u(k+j)``.
    """
    A, B, C = check_state_space(A, B, C)
    xk = finite_vector("x", x, A.shape[0])
    u = finite_vector("u_future", np.ravel(u_future))
    out = np.empty(u.shape[0])
    for j, uj in enumerate(u):
        # (8) X(k+j+1|k) = A X(k+j|k) + B U(k+j)
        xk = A @ xk + B * uj
        out[j] = C @ xk
    return out


def two_step_prediction(A: ArrayLike, B: ArrayLike, C: ArrayLike, x_hat: ArrayLike, u_now: float,
                        u_next: float) -> float:
    """Two-step-ahead output prediction ``yhat(k+2|k)`` (the ``y_pred2`` output).

    Parameters
    ----------
    A, B, C : array_like, shapes (n, n), (n,), (n,)
        State-space model.
    x_hat : array_like, shape (n,)
        Filtered state ``x(k|k)``.
    u_now, u_next : float
        Inputs ``u(k)`` and ``u(k+1)`` (V).

    Returns
    -------
    float
        ``C A^2 x + C A B u_now + C B u_next``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).ravel()
    C = np.asarray(C, dtype=float).ravel()
    x = np.asarray(x_hat, dtype=float)
    # (8) Yhat(k+2|k) = C A^2 X(k) + C A B U(k) + C B U(k+1)
    x1 = A @ x + B * u_now
    y2 = float(C @ (A @ x1 + B * u_next))
    if not math.isfinite(y2):
        raise ValueError(f"x_hat, u_now, u_next must be finite, got x_hat={x.tolist()}, u_now={u_now}, "
                         f"u_next={u_next}")
    return y2


def prediction_matrices(A: ArrayLike, B: ArrayLike, C: ArrayLike, horizon: int,
                        control_horizon: int = 1) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Stacked prediction matrices of ``yhat = Phi x + Gamma u_s + G u_c``.

    Parameters
    ----------
    A, B, C : array_like, shapes (n, n), (n,), (n,)
        State-space model.
    horizon : int
        ``Np >= 1``.
    control_horizon : int
        ``Nu``, ``1 <= Nu <= Np``.

    Returns
    -------
    Phi : ndarray, shape (Np, n)
        Rows ``C A^i``, i = 1..Np.
    Gamma : ndarray, shape (Np,)
        ``sum_{m=1}^{i} g_m``: response to ``u_s`` held constant.
    G : ndarray, shape (Np, Nu)
        ``G[i-1, j] = g_{i-j}`` for ``i > j`` (0 otherwise), ``g_m = C A^(m-1) B``.
    """
    A, B, C = check_state_space(A, B, C)
    Np, Nu = check_horizons(horizon, control_horizon)
    return _prediction_matrices(A, B, C, Np, Nu)


def _prediction_matrices(A: FloatArray, B: FloatArray, C: FloatArray, Np: int,
                         Nu: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = A.shape[0]
    rows = np.empty((Np + 1, n))  # rows[i] = C A^i
    rows[0] = C
    for i in range(Np):
        np.dot(rows[i], A, out=rows[i + 1])
    Phi = rows[1:]
    g = rows[:Np] @ B  # g_i = C A^(i-1) B, i = 1..Np
    Gamma = np.array(list(accumulate(g.tolist())))  # partial sums (a cumsum, cheaper here)
    G = np.zeros((Np, Nu))
    for j in range(Nu):
        G[j:, j] = g[: Np - j]
    return Phi, Gamma, G


class KalmanFilter:
    """Kalman filter for the ARX state-space model (output noise form, see module docstring).

    Parameters
    ----------
    n : int
        State dimension (model order), ``n >= 1``.
    p_init : float
        Initial covariance ``P = p_init * I`` (> 0).

    Attributes
    ----------
    x : ndarray, shape (n,)
        State estimate: ``x(k|k)`` after :meth:`update`, ``x(k+1|k)`` after :meth:`predict`.
    P : ndarray, shape (n, n)
        Its error covariance (V^2).
    innovation : float
        Last innovation ``y(k) - C x(k|k-1)`` (V).
    innovation_var : float
        Its predicted variance ``C P(k|k-1) C^T + R`` (V^2).

    Notes
    -----
    Model: ``x(k+1) = A x(k) + B u(k) + w(k)``, ``y(k) = C x(k) + r(k)``, with
    ``Q = noise_var * e_1 e_1^T`` (the ARX equation error entering the output state)
    and ``R = meas_var`` (default 0: the ARX model has no separate sensor noise).

    With ``R = 0`` and ``C = e_1`` the filter is dead-beat: ``P(k|k)`` becomes exactly
    zero after ``n`` samples and ``P(k+1|k) = Q``.  That structure is detected
    exactly and then handled without matrix products (same numbers as the general
    recursion), so a step costs ~3 us instead of ~11 us at n = 8; the general path
    runs for ``n`` samples after :meth:`reset_covariance` or with ``meas_var > 0``.
    """

    def __init__(self, n: int, p_init: float = 1.0) -> None:
        n = check_int("n", n, 1)
        self._p_init = check_real("p_init", p_init, 0.0, lo_inclusive=False)
        self._alloc(n)
        self.A = np.zeros((self.n, self.n))
        self.B = np.zeros(self.n)
        self.C = np.zeros(self.n)
        self.C[0] = 1.0
        self.Q = np.zeros((self.n, self.n))
        self.R = 0.0
        self.noise_var = 0.0
        self.meas_var = 0.0
        self.has_model = False

    def _alloc(self, n: int) -> None:
        self.n = n
        self.x = np.zeros(n)
        self.P = self._p_init * np.eye(n)
        self.innovation = 0.0
        self.innovation_var = 0.0
        self._tmp = np.empty((n, n))
        # read-only P matrices of the dead-beat path, shared instead of reallocated
        # every sample (P is always replaced, never modified in place)
        self._P0 = read_only(np.zeros((n, n)))
        self._Pq = self._P0
        self._c_is_e1 = False
        self._c2 = np.zeros(n)
        self._d2 = 0.0
        self._classify_P()

    def _classify_P(self) -> None:
        # Exact structure flags of P for the dead-beat fast path (no approximation):
        # _p_zero: P == 0; _p_e1: P == P[0,0] e_1 e_1^T (and C = e_1).
        P = self.P
        nnz = np.count_nonzero(P)
        self._p_zero = nnz == 0
        self._p_e1 = self._c_is_e1 and nnz == 1 and P[0, 0] != 0.0

    def set_model(self, A: ArrayLike, B: ArrayLike, C: ArrayLike, noise_var: float = 1.0,
                  meas_var: float = 0.0) -> None:
        """Set the model (call when the identified model changes).

        Parameters
        ----------
        A, B, C : array_like, shapes (n, n), (n,), (n,)
            Model, usually from :func:`arx_to_observer_ss`.
        noise_var : float
            ARX equation-error variance ``s2`` (V^2, > 0): ``Q = s2 e_1 e_1^T``.
        meas_var : float
            Extra white sensor-noise variance ``R`` (V^2, >= 0).

        Notes
        -----
        If ``n`` differs from the current dimension, the filter is re-dimensioned and
        ``x = 0``, ``P = p_init I``; otherwise ``x`` and ``P`` are kept (their
        coordinates change meaning with the coefficients, so after a model change
        call :meth:`rebuild_from_history`).
        """
        A, B, C = check_state_space(A, B, C)
        noise_var = check_real("noise_var", noise_var, 0.0, lo_inclusive=False)
        meas_var = check_real("meas_var", meas_var, 0.0)
        n = A.shape[0]
        if n != self.n:
            self._alloc(n)
        self.A, self.B, self.C = A, B, C
        self._AT = np.ascontiguousarray(A.T)
        self.noise_var = noise_var
        self.meas_var = meas_var
        Q = np.zeros((n, n))
        Q[0, 0] = noise_var
        self.Q = Q
        self._Pq = read_only(Q.copy())
        self.R = meas_var
        self._c_is_e1 = bool(C[0] == 1.0 and np.count_nonzero(C) == 1)
        # (8) Yhat(k+2|k) = C A^2 X(k) + (C A B + C B) U(k), the input held: two_step()
        CA = C @ A
        self._c2 = CA @ A
        self._d2 = float(CA @ B) + float(C @ B)
        self._q00 = noise_var
        self.has_model = True
        self._classify_P()

    def reset_covariance(self, p_s: float) -> None:
        """``P = p_s * I`` (paper 3.2, on an abrupt change); ``p_s > 0``."""
        p_s = check_real("p_s", p_s, 0.0, lo_inclusive=False)
        self.P = p_s * np.eye(self.n)
        self._classify_P()

    def _require_model(self) -> None:
        if not self.has_model:
            raise RuntimeError("KalmanFilter.set_model must be called before filtering")

    def update(self, y: float) -> float:
        """Measurement update with ``y(k)``: ``x(k|k-1) -> x(k|k)``.

        Parameters
        ----------
        y : float
            Measured output (V).

        Returns
        -------
        float
            The innovation ``y(k) - C x(k|k-1)`` (V).
        """
        if not self.has_model:
            self._require_model()
        if not math.isfinite(y):
            raise ValueError(f"y must be finite, got {y}")
        y = float(y)
        P = self.P
        if self._p_e1:
            # fast path, P = p00 e_1 e_1^T: the same operations as below on the nonzero entries
            p00 = float(P[0, 0])
            x0 = float(self.x[0])
            e = y - x0
            s = p00 + self.R
            self.innovation = e
            self.innovation_var = s
            if s <= 0.0:
                return e
            kk = p00 / s
            x = self.x.copy()
            x[0] = x0 + kk * e
            self.x = x
            p_new = p00 - kk * p00
            if p_new == 0.0:
                self.P = self._P0
                self._p_zero, self._p_e1 = True, False
            else:
                P = np.zeros((self.n, self.n))
                P[0, 0] = p_new
                self.P = P
            return e
        if self._c_is_e1:
            pc = P[:, 0].copy()
            e = y - float(self.x[0])
            s = float(pc[0]) + self.R
        else:
            pc = P @ self.C
            e = y - float(self.C @ self.x)
            s = float(self.C @ pc) + self.R
        self.innovation = e
        self.innovation_var = s
        if s <= 0.0:
            return e  # nothing uncertain in the measured direction: no correction
        k = pc / s
        # x(k|k) = x(k|k-1) + K e,  P(k|k) = P - K (P C^T)^T
        self.x = self.x + k * e
        P = P - np.outer(k, pc)
        self.P = 0.5 * (P + P.T)
        self._classify_P()
        return e

    def predict(self, u: float) -> None:
        """Time update with the applied input ``u(k)``: ``x(k|k) -> x(k+1|k)``.

        Parameters
        ----------
        u : float
            Input actually applied at sample ``k`` (V).
        """
        if not self.has_model:
            self._require_model()
        if not math.isfinite(u):
            raise ValueError(f"u must be finite, got {u}")
        # (7) X(k+1) = A X(k) + B U(k);  P = A P A^T + Q
        self.x = self.A @ self.x + self.B * float(u)
        if self._p_zero:
            # A 0 A^T + Q = Q exactly (dead-beat steady state)
            self.P = self._Pq
            self._p_zero, self._p_e1 = False, self._c_is_e1
            return
        np.dot(self.A, self.P, out=self._tmp)
        P = self._tmp @ self._AT
        P[0, 0] += self._q00
        self.P = P
        self._p_zero = self._p_e1 = False

    def two_step(self, u: float) -> float:
        """Two-step prediction ``yhat(k+2|k)`` from ``x = x(k|k)``, ``u(k+1) = u(k) = u``.

        ``C A^2 x + (C A B + C B) u`` with the row ``C A^2`` and the scalar
        precomputed by :meth:`set_model` (the same quantity as
        :func:`two_step_prediction` with ``u_now = u_next = u``).

        Parameters
        ----------
        u : float
            Input applied at ``k`` and held at ``k + 1`` (V).
        """
        return float(self._c2 @ self.x) + self._d2 * u

    def step(self, y: float, u_prev: float) -> float:
        """Combined step: :meth:`predict` with ``u(k-1)``, then :meth:`update` with ``y(k)``."""
        if not (math.isfinite(y) and math.isfinite(u_prev)):
            raise ValueError(f"y and u_prev must be finite, got y={y}, u_prev={u_prev}")
        self.predict(u_prev)
        return self.update(y)

    def rebuild_from_history(self, y_hist: ArrayLike, u_hist: ArrayLike, p_reset: float | None = None) -> None:
        """Exact (dead-beat) state ``x(k|k)`` of the ARX model from past data.

        Replaces :meth:`update` at sample ``k`` (follow it with :meth:`predict`).

        Parameters
        ----------
        y_hist : array_like, shape (>= n,)
            Outputs, oldest first, ending with ``y(k)``; the last ``n`` are used.
        u_hist : array_like, shape (>= n-1,)
            Applied inputs, oldest first, ending with ``u(k-1)``; the last ``n-1`` are used.
        p_reset : float, optional
            ``P = p_reset * I`` if given, else ``P = 0`` (exact state of an exact model).

        Notes
        -----
        Only valid for the observer canonical form of :func:`arx_to_observer_ss`:
        ``x_1(k) = y(k)`` and, for j = 2..n,
        ``x_j(k) = sum_{i=j}^{n} (-a_i y(k+j-1-i) + b_{i-1} u(k+j-1-i))``.
        """
        self._require_model()
        n = self.n
        y = finite_vector("y_hist", np.ravel(y_hist))
        u = finite_vector("u_hist", np.ravel(u_hist))
        if y.shape[0] < n:
            raise ValueError(f"y_hist must hold at least n={n} samples, got {y.shape[0]}")
        if u.shape[0] < n - 1:
            raise ValueError(f"u_hist must hold at least n-1={n - 1} samples, got {u.shape[0]}")
        if p_reset is not None:
            p_reset = check_real("p_reset", p_reset, 0.0)
        x = np.empty(n)
        x[0] = y[-1]
        if n > 1:
            # x_j(k) = sum_{m=1}^{n+1-j} (-a_{m+j-1} y(k-m) + b_{m+j-2} u(k-m)), j = 2..n
            yw = y[-2:-n - 1:-1] if y.shape[0] > n else y[-2::-1]      # y(k-1), ..., y(k-n+1)
            uw = u[:-n:-1] if u.shape[0] >= n else u[::-1]            # u(k-1), ..., u(k-n+1)
            x[1:] = (np.correlate(self.A[1:, 0], yw, "full")[n - 2:]
                     + np.correlate(self.B[1:], uw, "full")[n - 2:])
        self.x = x
        if p_reset is None:
            self.P = self._P0
            self._p_zero, self._p_e1 = True, False
        else:
            self.P = p_reset * np.eye(n)
            self._classify_P()

    def get_state(self) -> dict[str, Any]:
        """Complete state (copies), for a bit-exact :meth:`set_state`."""
        return {
            "n": self.n, "p_init": self._p_init, "x": self.x.copy(), "P": self.P.copy(),
            "A": self.A.copy(), "B": self.B.copy(), "C": self.C.copy(),
            "noise_var": self.noise_var, "meas_var": self.meas_var, "has_model": self.has_model,
            "innovation": self.innovation, "innovation_var": self.innovation_var,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (arrays copied)."""
        n = int(state["n"])
        x = np.array(state["x"], dtype=float, copy=True)
        P = np.array(state["P"], dtype=float, copy=True)
        if x.shape != (n,) or P.shape != (n, n):
            raise ValueError(f"state x/P must have shapes ({n},), ({n}, {n}), got {x.shape}, {P.shape}")
        self._p_init = float(state["p_init"])
        self._alloc(n)
        if state["has_model"]:
            self.set_model(state["A"], state["B"], state["C"], state["noise_var"], state["meas_var"])
        else:
            self.has_model = False
        self.x, self.P = x, P
        self._classify_P()
        self.innovation = float(state["innovation"])
        self.innovation_var = float(state["innovation_var"])


class PredictiveLaw:
    """Receding-horizon predictive control law (eq. 9-10), gains precomputed.

    Parameters
    ----------
    A, B, C : array_like, shapes (n, n), (n,), (n,)
        Model (observer canonical form of the identified ARX model).
    horizon : int
        Prediction horizon ``Np`` (paper: 4).
    weight : float
        Control weight ``R >= 0`` (paper: 0.05), or its relative value, see ``relative_weight``.
    control_horizon : int
        ``Nu``: number of free moves ``u_c(k..k+Nu-1)``, later moves zero.
        ``Nu = 1`` is the paper's single-move law (10); ``Nu > 1`` is unconstrained
        GPC with the first move applied.
    relative_weight : bool
        If True, ``R = weight * sum_{i=1}^{Np} g_i^2`` (``g_i = C A^(i-1) B``), so the
        same setting gives the same trade-off whatever the model's gain (the
        identified gain scales with the sensor and servo units); with ``Nu = 1``
        the law becomes ``u_c = -(g.f) / ((1 + weight) g.g)``.

    Attributes
    ----------
    Kx : ndarray, shape (n,)
        State gain.
    ks : float
        Gain on ``u_s``.
    R_eff : float
        The weight actually used.
    g : ndarray, shape (Np,)
        Markov parameters ``g_i``.

    Notes
    -----
    ``yhat = Phi x + Gamma u_s + G u_c`` (:func:`prediction_matrices`); the minimiser
    of ``|yhat|^2 + R |u_c|^2`` is ``u_c = -(G^T G + R I)^-1 G^T (Phi x + Gamma u_s)``;
    for ``Nu = 1`` this is eq. (10) with the free response including ``u_s``:
    ``u_c = -sum g_i f_i / (sum g_i^2 + R)``.  If the model has no input gain
    (``G = 0``) the law is ``u_c = 0``.
    """

    def __init__(self, A: ArrayLike, B: ArrayLike, C: ArrayLike, horizon: int = 4, weight: float = 0.05,
                 control_horizon: int = 1, relative_weight: bool = False) -> None:
        A, B, C = check_state_space(A, B, C)
        Np, Nu = check_horizons(horizon, control_horizon)
        weight = check_real("weight", weight, 0.0)
        self.A, self.B, self.C = A, B, C
        self.horizon, self.control_horizon = Np, Nu
        self.weight, self.relative_weight = weight, bool(relative_weight)
        Phi, Gamma, G = _prediction_matrices(A, B, C, Np, Nu)
        self.Phi, self.Gamma, self.G = Phi, Gamma, G
        self.g = G[:, 0].copy()
        gg = float(self.g @ self.g)
        self.R_eff = weight * gg if relative_weight else weight
        n = A.shape[0]
        if gg == 0.0:
            self.Kx = np.zeros(n)
            self.ks = 0.0
        elif Nu == 1:
            den = gg + self.R_eff
            # (10) U(k) = -{sum g_i^2 + R}^-1 {sum g_i f_i},  f = Phi x + Gamma u_s
            self.Kx = (self.g @ Phi) / den
            self.ks = float(self.g @ Gamma) / den
        else:
            M = G.T @ G + self.R_eff * np.eye(Nu)
            if self.R_eff == 0.0 and np.linalg.cond(M) > 1e14:
                raise ValueError(f"weight must make G^T G + R I invertible, got R={self.R_eff} (singular)")
            # (10) U(k) = -{sum g_i^T g_i + R}^-1 {sum g_i^T f_i}; first row for Nu > 1
            # M is symmetric positive definite: Cholesky (LAPACK dposv), LU if that fails
            _, sol, info = _dposv(M, G.T)
            first = sol[0] if info == 0 else np.linalg.solve(M, G.T)[0]
            self.Kx = first @ Phi
            self.ks = float(first @ Gamma)

    def control(self, x_hat: ArrayLike, u_s: float) -> float:
        """Control move ``u_c(k) = -(Kx @ x_hat + ks * u_s)`` (V).

        Parameters
        ----------
        x_hat : array_like, shape (n,)
            Filtered state ``x(k|k)``.
        u_s : float
            Current supervisory reference (eq. 15), held over the horizon (V).
        """
        u_c = -(float(self.Kx @ x_hat) + self.ks * u_s)
        if not math.isfinite(u_c):
            raise ValueError(f"x_hat and u_s must be finite, got x_hat={np.asarray(x_hat).tolist()}, u_s={u_s}")
        return u_c

    def control_sequence(self, x_hat: ArrayLike, u_s: float) -> FloatArray:
        """All ``Nu`` optimal moves (for analysis; the law applies the first)."""
        x = finite_vector("x_hat", x_hat, self.A.shape[0])
        u_s = check_finite("u_s", u_s)
        f = self.Phi @ x + self.Gamma * u_s
        if not np.any(self.G):
            return np.zeros(self.control_horizon)
        M = self.G.T @ self.G + self.R_eff * np.eye(self.control_horizon)
        return -np.linalg.solve(M, self.G.T @ f)

    def closed_loop_poles(self) -> NDArray[np.complex128]:
        """Eigenvalues of ``A - B Kx`` (model with the law as state feedback, ``u_s = 0``)."""
        M = self.A - self.B[:, None] * self.Kx[None, :]
        # LAPACK dgeev directly (about half the overhead of numpy.linalg.eigvals at n = 8)
        wr, wi, _, _, info = _dgeev(M, compute_vl=0, compute_vr=0)
        if info != 0:  # pragma: no cover - LAPACK failure, use numpy's driver
            return np.linalg.eigvals(M)
        return wr + 1j * wi

    def is_stable(self, margin: float = 1.0) -> bool:
        """True if all closed-loop poles satisfy ``|p| < margin`` (``margin > 0``)."""
        margin = check_real("margin", margin, 0.0, lo_inclusive=False)
        return bool(np.abs(self.closed_loop_poles()).max() < margin)
