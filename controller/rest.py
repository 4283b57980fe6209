"""Supervisor part: control of the vibration a disturbance drives while the command is constant.

The model in use (:class:`controller.model.ModelInUse`) is identified by
equation-error least squares on the few hundred samples after each move
event.  Under floor vibration that estimate is biased: the equation error
``A(q) y - B(q) du`` is the floor's response, coloured, and at the arm's
first mode the estimate has a fraction of the plant's gain and tens of
degrees of phase error (``benchmarks/caution_disturbance.py``).  Where the
command is constant, the floor vibration itself excites the structure.
:class:`RestControl` (``rest_control``) builds a second model from two
fits kept apart, in the spirit of a prediction-error method with the noise
model taken from the data at rest:

``A(q)`` from the constant-command data
    An AR(n) fit (``n = n_max``) of ``y_c`` over the samples whose last
    ``N + 1`` input increments are all zero (open loop, the command
    constant: at rest or at constant speed), with a constant term and
    forgetting ``REST_FORGETTING``: ``y(t) = -sum a_i y(t-i) + c + e(t)``.
    ``A`` whitens the disturbed output, and a lightly damped mode's peak
    dominates the fit (on 6 of 7 family plants traced its peak was within
    0.25 Hz of the first mode; on one 0.75-2.6 Hz above it).
``B(q)`` with ``A`` fixed
    Least squares of ``A(q) y(t)`` on ``du(t-1..t-N)`` (``N = REST_NB`` = 32
    taps: ``B`` also carries the plant's poles that ``A`` does not hold)
    over every excited sample (a move, or a correction in closed loop),
    forgetting ``REST_B_FORGETTING``.  With ``A`` the whitening filter of the
    disturbance the regression's residual is white, so the fit has no
    equation-error bias, in open loop or in closed loop; the correction's
    own data, at the mode, sharpen it.

Both fits are moment matrices (``R_ar``, ``R_zz``, ``R_zv``, ``R_vv``),
filled in batches of ``REST_BATCH`` samples (one matrix product each) and
solved when the model is renewed: ``estimation_window`` samples after
each move event and every ``REST_RENEW`` samples after that, while the
correction is off.  The law is the controller's own receding-horizon law
(:class:`controller.predictive.PredictiveLaw`) on that model, applied as a
difference equation on the last outputs and inputs (the dead-beat state
of an exact ARX model).  It is used only where the model itself predicts
that it helps and the input gain at the mode is known:

* ``ratio = var y / var y_d`` (:func:`predicted_ratio`, exact stationary
  variances): the disturbed output ``y_d`` with the AR spectrum
  ``1 / |A(e^{jw})|^2``, closed by the model and the law at authority
  ``REST_AUTHORITY``, must be below ``rest_gate``;
* the relative standard error of ``B(e^{jw})`` at the mode (the AR
  model's least damped pole) must be below ``REST_SPREAD``;
* the model's response to an impulse at its input (a knock), loop over
  open, must not gain energy (below ``REST_IMPULSE``);
* the first use waits for ``REST_MOVES`` move events (two ramps of data).

The correction fades in over ``safety_rise_samples`` and out over
``safety_fall_samples``; it stops at every move event (the model in use
and its safety supervisor take over).  Guards: a run of
``safety_limit_run`` samples at ``correction_limit``, or a vibration power
under the correction (``REST_GUARD_MEMORY`` samples) above ``REST_GUARD``
times the open-loop power of the AR data, withdraws it for
``REST_LOCKOUT`` samples and until the next move's estimation data.  A
one-step prediction error of the model above ``REST_BURST`` sigma (a probe
touch) takes the authority to 0 at once for ``REST_PAUSE`` samples.

What it does and where it fails, through the FMUs on the 200 family plants
of ``campaigns/disturbance.toml``: ``docs/defaults.md``.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_lyapunov

from controller.identification import read_only
from controller.order import input_energy
from controller.parameters import ControllerParameters
from controller.part import Part
from controller.predictive import KalmanFilter, PredictiveLaw, arx_to_observer_ss

__all__ = ["RestControl", "predicted_ratio", "REST_AUTHORITY", "REST_FORGETTING"]

#: Authority of the rest law (a gain margin of 2 on a law that is stable at full authority).
REST_AUTHORITY = 0.5
#: Largest relative standard error of the input gain at the mode for the correction to be used.
REST_SPREAD = 0.5
#: Largest energy ratio, loop over open, of the model's response to an impulse at its input.
REST_IMPULSE = 1.0
#: A one-step prediction error above this many sigma of the AR fit is an impulsive disturbance ...
REST_BURST = 6.0
#: ... and pauses the correction for this many samples.
REST_PAUSE = 40
#: Move events (ramps, the input gains' data) before the correction is first used.
REST_MOVES = 2
#: Taps of the input gains B(q) (A(q) has n_max): B absorbs the plant's poles that A,
#: an AR fit to the disturbed output, does not hold.
REST_NB = 32
#: Forgetting of the AR moments of the constant-command data (memory 2000 samples, 5 s at 400 Hz).
REST_FORGETTING = 0.9995
#: Forgetting of the input-gain moments, per excited sample (memory 500 of them; 0.9995, a
#: memory of 2000, had the correction act on more windows but raised the windows above the
#: bound on the 200 disturbance plants from 61 to 73, worst 5.03x).
REST_B_FORGETTING = 0.998
#: Samples of AR data (equivalent, after forgetting) before a model is built.
_MIN_AR = 400.0
#: The guard: power under the correction over this memory (samples) ...
REST_GUARD_MEMORY = 400.0
#: ... above this multiple of the open-loop power withdraws the correction (a gross
#: growth: the floor's own level wanders by 2x and more between seconds) ...
REST_GUARD = 4.0
#: ... (tested once the correction has been on this many samples) ...
_GUARD_AFTER = 400
#: ... and locks it out for this many samples.
REST_LOCKOUT = 2000
#: The fits' data are taken in batches of this many samples (one matrix product each).
REST_BATCH = 32
#: While the correction is off, the model is renewed this many samples after each move
#: event (``estimation_window``) and then every ``REST_RENEW`` samples.
REST_RENEW = 800


def predicted_ratio(a: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64],
                    Kx: NDArray[np.float64], alpha: float) -> float:
    """Vibration power with the correction over that without, as the model predicts it.

    The disturbed output is ``y = y_d + G u`` with ``A_d(q) y_d = e`` (``e``
    white), ``G`` the model and ``u`` the controller of
    :func:`controller.order.cross_loop_poles` (its dead-beat filter, law
    ``alpha Kx``).  Both powers are exact stationary variances
    (:func:`controller.order.input_energy`: the energy of the loop's response
    to an impulse of ``e`` is the variance per unit variance of ``e``).

    Parameters
    ----------
    a : ndarray, shape (n,)
        AR coefficients ``a_1..a_n`` of the disturbed output, ``A_d(q) y_d = e``.
    A, B : ndarray, shapes (m, m), (m,)
        Observer form of the model (``C = e_1``) on ``u``.
    Kx : ndarray, shape (m,)
        The law's state gain.
    alpha : float
        Authority on the law.

    Returns
    -------
    float
        ``var y / var y_d`` (``inf`` if the loop or ``1 / A_d`` is not stable).
    """
    n, m = len(a), A.shape[0]
    # y_d in observer form, driven by e(t-1) (a delay does not change the spectrum)
    Ad, Bd, Cd = arx_to_observer_ss(a, np.eye(n)[0])
    if not np.all(np.isfinite(Ad)) or np.abs(np.linalg.eigvals(Ad)).max() >= 1.0:
        return math.inf
    # var y_d = Bd^T W Bd,  W = Ad^T W Ad + Cd^T Cd
    open_var = float(Bd @ solve_discrete_lyapunov(Ad.T, np.outer(Cd, Cd)) @ Bd)
    # the plant seen by the controller: [model; y_d], y = C x_m + C_d x_d
    Ap = np.zeros((m + n, m + n))
    Ap[:m, :m] = A
    Ap[m:, m:] = Ad
    Bp = np.r_[B, np.zeros(n)]
    Cp = np.r_[np.eye(m)[0], Cd]
    closed = input_energy((Ap, Bp, Cp), (A, B), alpha * np.asarray(Kx), np.r_[np.zeros(m), Bd])
    return closed / open_var if open_var > 0.0 else math.inf


class RestControl(Part):
    """The model, law and authority of the constant-command control (module docstring).

    Parameters
    ----------
    p : ControllerParameters
        ``n_max`` is the AR order ``n``; the input gains have ``N = REST_NB`` taps.

    Attributes
    ----------
    yr, ur, wr : ndarray, shapes (2 (N + 2),), (2 (N + 1),), (2 (N + 1),)
        Ring buffers of ``y_c``, applied ``u`` and ``du`` (V), each value
        written twice; ``pos_y``, ``pos_u`` their next positions.  The
        properties :attr:`y`, :attr:`u`, :attr:`w` are the last values,
        oldest first.
    zb, vb : ndarray, shapes (REST_BATCH, n + 1), (REST_BATCH, N)
        The samples not yet in the moments: ``z = [y(t), ..., y(t-n)]`` and
        ``v = [du(t-1), ..., du(t-N)]``; ``kind`` 1 excited (``v != 0``: a
        move, or a correction in closed loop), 2 constant command
        (``du(t-1..t-N-1) = 0``); ``pending`` rows are used.
    kind : ndarray of int, shape (REST_BATCH,)
    pending : int
    R_ar : ndarray, shape (n + 2, n + 2)
        Moments of ``[z, 1]`` over the constant-command samples (forgetting
        ``REST_FORGETTING``).
    R_zz, R_zv, R_vv : ndarray, shapes (n + 1, n + 1), (n + 1, N), (N, N)
        Moments of ``z`` and ``v`` over the excited samples (forgetting
        ``REST_B_FORGETTING``).
    count, count_b : float
        Equivalent numbers of samples in ``R_ar`` and in the ``v`` moments.
    a : ndarray, shape (n,)
    b : ndarray, shape (N,)
        The model ``A(q) y = B(q) du`` (``b[0]`` on ``du(t-1)``); read-only.
    ratio, spread, impulse : float
        Predicted power ratio (:func:`predicted_ratio`), relative standard
        error of the input gain at the mode, and the energy ratio of the
        model's response to an impulse at its input, loop over open (inf
        without a model).
    active : bool
        The correction is on (its authority rising or at ``REST_AUTHORITY``).
    alpha : float
        Authority in ``[0, REST_AUTHORITY]``.
    lockout : int
        Samples left before the correction may come back after the guard.
    failed : bool
        The guard withdrew the correction: it comes back only after the next
        move's estimation data.
    p_act : float
        Power of ``y_c`` under the correction (V^2).
    active_samples, limit_run : int
        Samples with the correction on; consecutive samples at the limit.
    """

    FIELDS = ("yr", "ur", "wr", "pos_y", "pos_u", "zb", "vb", "kind", "pending", "R_ar", "R_zz", "R_zv", "R_vv",
              "count", "count_b", "a", "b", "ratio", "spread", "impulse", "s2", "c", "pause", "active", "alpha",
              "lockout", "failed", "p_act", "active_samples", "limit_run")

    def __init__(self, p: ControllerParameters) -> None:
        self._p = p
        n, N = p.n_max, REST_NB
        self.n, self.N = n, N
        # ring buffers written twice (at i and i + L): the last L values are always the
        # contiguous view [pos, pos + L), oldest first
        self.yr = np.zeros(2 * (N + 2))
        self.ur = np.zeros(2 * (N + 1))
        self.wr = np.zeros(2 * (N + 1))
        self.pos_y = 0
        self.pos_u = 0
        self.zb = np.zeros((REST_BATCH, n + 1))
        self.vb = np.zeros((REST_BATCH, N))
        self.kind = np.zeros(REST_BATCH, dtype=np.int64)
        self.pending = 0
        self.R_ar = np.zeros((n + 2, n + 2))
        self.R_zz = np.zeros((n + 1, n + 1))
        self.R_zv = np.zeros((n + 1, N))
        self.R_vv = np.zeros((N, N))
        self.count = 0.0
        self.count_b = 0.0
        self.a = read_only(np.zeros(n))
        self.b = read_only(np.zeros(N))
        self.ratio = math.inf
        self.spread = math.inf
        self.impulse = math.inf
        self.s2 = 0.0
        self.c = 0.0
        self.pause = 0
        self.active = False
        self.alpha = 0.0
        self.lockout = 0
        self.failed = False
        self.p_act = 0.0
        self.active_samples = 0
        self.limit_run = 0
        self._law: tuple[np.ndarray, np.ndarray, float] | None = None

    # -------------------------------------------------------------- data
    @property
    def y(self) -> NDArray[np.float64]:
        """The last ``N + 2`` values of ``y_c`` (V), oldest first (a view)."""
        return self.yr[self.pos_y:self.pos_y + self.N + 2]

    @property
    def u(self) -> NDArray[np.float64]:
        """The last ``N + 1`` applied ``u`` (V), oldest first (a view)."""
        return self.ur[self.pos_u:self.pos_u + self.N + 1]

    @property
    def w(self) -> NDArray[np.float64]:
        """The last ``N + 1`` increments ``du`` (V), oldest first (a view)."""
        return self.wr[self.pos_u:self.pos_u + self.N + 1]

    def _take(self) -> None:
        """This sample's row of the fits (``y_c(t)`` in ``y``, ``du(t)`` not yet in ``w``)."""
        w = self.w
        v = w[-1:-self.N - 1:-1]                      # du(t-1), ..., du(t-N)
        if v.any():
            kind = 1
        elif w[0] == 0.0:
            kind = 2
        else:
            return
        i = self.pending
        self.zb[i] = self.y[-1:-self.n - 2:-1]        # y(t), y(t-1), ..., y(t-n)
        self.vb[i] = v
        self.kind[i] = kind
        self.pending = i + 1
        if self.pending == REST_BATCH:
            self._flush()

    def _flush(self) -> None:
        """The pending rows into the moments (the same sums as one update per sample)."""
        m = self.pending
        if not m:
            return
        kind = self.kind[:m]
        ex = kind == 1
        k = int(ex.sum())
        if k:
            lam = REST_B_FORGETTING
            # R = lam^k R + sum_i lam^(k-1-i) z_i z_i^T (and z v^T, v v^T)
            wt = lam ** np.arange(k - 1, -1, -1.0)
            Z, V = self.zb[:m][ex], self.vb[:m][ex]
            Zw, Vw = Z * wt[:, None], V * wt[:, None]
            f = lam ** k
            self.R_zz = f * self.R_zz + Zw.T @ Z
            self.R_zv = f * self.R_zv + Zw.T @ V
            self.R_vv = f * self.R_vv + Vw.T @ V
            self.count_b = f * self.count_b + float(wt.sum())
        if k < m:
            lam = REST_FORGETTING
            X = np.hstack((self.zb[:m][~ex], np.ones((m - k, 1))))
            wt = lam ** np.arange(m - k - 1, -1, -1.0)
            f = lam ** (m - k)
            self.R_ar = f * self.R_ar + (X * wt[:, None]).T @ X
            self.count = f * self.count + float(wt.sum())
        self.pending = 0

    def renew(self) -> bool:
        """Solve the two fits, build the law and its predicted ratio.

        Returns
        -------
        bool
            A model with a law results.
        """
        self._flush()
        n, N = self.n, self.N
        self._law = None
        self.ratio = self.spread = self.impulse = math.inf
        if self.count < _MIN_AR or self.count_b < 2 * N:
            return False
        R = self.R_ar
        lags = np.r_[1:n + 1, n + 1]                  # y(t-1..t-n) and the constant
        try:
            # y(t) = -sum a_i y(t-i) + c:  R_ll [-a; c] = R_l0
            sol = np.linalg.solve(R[np.ix_(lags, lags)], R[lags, 0])
            a = -sol[:n]
            # residual mean square of the AR fit: (R_00 - sol^T R_l0) / count
            self.s2 = max(float(R[0, 0] - sol @ R[lags, 0]) / self.count, 0.0)
            self.c = float(sol[n])
            # A(q) y(t) = sum_j b_j du(t-1-j):  R_vv b = R_zv^T [1; a]
            b = np.linalg.solve(self.R_vv, self.R_zv.T @ np.r_[1.0, a])
        except np.linalg.LinAlgError:
            return False
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or not b.any():
            return False
        self.a, self.b = read_only(a), read_only(b)
        self.spread = self._spread()
        self._build()
        return self._law is not None

    def _spread(self) -> float:
        """Relative standard error of ``B(e^{jw})`` at the AR model's least damped pole.

        ``var B(e^{jw}) = sigma^2 phi^H R_vv^-1 phi``, ``phi = [e^{-jw}, ..., e^{-jNw}]``,
        ``sigma^2`` the residual mean square of the B fit.
        """
        a, b, N = self.a, self.b, self.N
        # the mode: the root of z^n + a_1 z^(n-1) + ... + a_n nearest the unit circle
        roots = np.roots(np.r_[1.0, a])
        roots = roots[roots.imag > 0.0]
        if not len(roots):
            return math.inf
        wm = float(np.angle(roots[np.argmax(np.abs(roots))]))
        phi = np.exp(-1j * wm * np.arange(1, N + 1))
        Bm = phi @ b
        c = np.r_[1.0, a]
        # RSS = c^T R_zz c - b^T R_vv b (at the least-squares b)
        rss = max(float(c @ self.R_zz @ c - b @ self.R_vv @ b), 0.0)
        s2 = rss / max(self.count_b - N, 1.0)
        var = s2 * float(np.real(np.conj(phi) @ np.linalg.solve(self.R_vv, phi)))
        if not math.isfinite(var) or var < 0.0:
            return math.inf
        return math.sqrt(var) / max(abs(Bm), 1e-300)

    def model(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Observer form ``(A, B, C)`` on ``u`` of the model, order ``N + 1``."""
        a = np.zeros(self.N)
        a[:self.n] = self.a
        b = self.b
        # A(q) y = B(q) (1 - q^-1) u : order N + 1, a padded with 0
        a_u = np.concatenate((a, [0.0]))
        b_u = np.concatenate((b, [0.0])) - np.concatenate(([0.0], b))
        return arx_to_observer_ss(a_u, b_u)

    def _build(self) -> None:
        p = self._p
        A, B, C = self.model()
        try:
            law = PredictiveLaw(A, B, C, p.horizon, p.control_weight, p.control_horizon,
                                p.relative_weight)
        except ValueError:
            return
        if not law.g.any():
            return
        # the law on the dead-beat state as a difference equation:
        # x(t|t) = My [y(t-m+1..t)] + Mu [u(t-m+1..t-1)], u_law = -(Kx x + ks u_s)
        m = A.shape[0]
        kf = KalmanFilter(1)
        kf.set_model(A, B, C, noise_var=1.0)
        eye_y, eye_u = np.eye(m), np.eye(m - 1)
        gy = np.empty(m)
        gu = np.empty(m - 1)
        for i in range(m):
            kf.rebuild_from_history(eye_y[i], np.zeros(m - 1))
            gy[i] = law.Kx @ kf.x
        for i in range(m - 1):
            kf.rebuild_from_history(np.zeros(m), eye_u[i])
            gu[i] = law.Kx @ kf.x
        self._law = (gy, gu, law.ks)
        self.ratio = predicted_ratio(np.asarray(self.a), A, B, law.Kx, REST_AUTHORITY)
        # an impulse at the input (a probe touch, a knock): the loop's energy over the model's own
        # E = b^T W b, W = A^T W A + C^T C
        open_e = float(B @ solve_discrete_lyapunov(A.T, np.outer(C, C)) @ B)
        self.impulse = (input_energy((A, B, C), (A, B), REST_AUTHORITY * law.Kx) / open_e
                        if open_e > 0.0 else math.inf)

    def law_output(self, u_s: float) -> float:
        """``u_law = -(Kx x(t|t) + ks u_s)`` of the model's law on the stored history (V)."""
        assert self._law is not None
        gy, gu, ks = self._law
        m = len(gy)
        return -(float(gy @ self.y[-m:]) + float(gu @ self.u[-(m - 1):]) + ks * u_s)

    # ----------------------------------------------------------- control
    def control(self, yc: float, since_event: int, event: bool, u_s: float,
                stuck: bool, moves: int = 0) -> float | None:
        """The correction of this sample, or None when the rest law is not in control.

        Parameters
        ----------
        yc : float
            ``y_c(t)`` (V).
        since_event : int
            Samples since the last move event.
        event : bool
            A move starts or stops at this sample.
        u_s : float
            Reference after eq. (15) (V).
        stuck : bool
            The measurement is stuck or held.
        moves : int
            Move events since the cold start (the correction needs ``REST_MOVES``).

        Returns
        -------
        float or None
            ``u_c`` (V), within ``correction_limit``, while the authority is above 0.
        """
        p = self._p
        L = self.N + 2
        i = self.pos_y
        self.yr[i] = self.yr[i + L] = yc
        self.pos_y = (i + 1) % L
        if self.lockout:
            self.lockout -= 1
        if stuck or not p.enable_control:
            self._stop(at_once=True)
            return None
        late = since_event - p.estimation_window
        if event:
            self._stop()
        elif (not self.active and self.alpha == 0.0 and late >= 0 and late % REST_RENEW == 0
              and not self.lockout and not self.failed and moves >= REST_MOVES
              and self.renew() and self.ratio < p.rest_gate and self.spread < REST_SPREAD
              and self.impulse < REST_IMPULSE):
            self.active = True
            self.active_samples = 0
            self.limit_run = 0
            self.p_act = self.p_open
        if self.active and self.alpha > 0.0:
            # an impulsive disturbance (a probe touch, a knock): its one-step prediction error
            # e(t) = y(t) + sum a_i y(t-i) - sum b_j du(t-1-j) - c is many sigma; the correction
            # pauses while its transient lasts (the model knows the floor's modes, not all)
            n = self.n
            y, w = self.y, self.w
            e = (y[-1] + float(np.dot(self.a, y[-2:-n - 2:-1])) - float(np.dot(self.b, w[-1:-self.N - 1:-1]))
                 - self.c)
            if e * e > REST_BURST * REST_BURST * self.s2:
                # at once: the law's answer to the impulse itself would be the harm
                self.pause = REST_PAUSE
                self.alpha = 0.0
        if self.pause:
            self.pause -= 1
        # the authority rises over the rise samples to the rest authority, falls over the fall samples
        if self.active and not self.pause:
            self.alpha = min(REST_AUTHORITY, self.alpha + REST_AUTHORITY / p.safety_rise_samples)
        else:
            self.alpha = max(0.0, self.alpha - REST_AUTHORITY / p.safety_fall_samples)
        if self.alpha == 0.0 or self._law is None:
            return None
        u_c = self.alpha * self.law_output(u_s)
        return max(-p.correction_limit, min(p.correction_limit, u_c))

    @property
    def p_open(self) -> float:
        """Mean square of ``y_c`` over the AR data (V^2)."""
        return float(self.R_ar[0, 0] / self.count) if self.count else 0.0

    def after(self, u: float, u_c: float, identifier_fed: bool, stuck: bool) -> None:
        """The sample's end: the guard on the realised effect, the fits' data, ``u(t)``, ``du(t)``.

        Parameters
        ----------
        u : float
            Applied ``u(t)`` (V).
        u_c : float
            The correction applied (V).
        identifier_fed : bool
            The identifier took this sample (an estimation window): a failed
            correction may come back on the model that follows.
        stuck : bool
            The measurement is stuck or held (no data taken).
        """
        if identifier_fed:
            self.failed = False
        if self.active:
            p = self._p
            yc = self.y[-1]
            self.active_samples += 1
            # EW power under the correction: p_act += (y_c^2 - p_act) / memory
            self.p_act += (yc * yc - self.p_act) / REST_GUARD_MEMORY
            self.limit_run = self.limit_run + 1 if abs(u_c) >= p.correction_limit else 0
            if (self.limit_run >= p.safety_limit_run
                    or (self.active_samples >= _GUARD_AFTER
                        and self.p_act > REST_GUARD * self.p_open)):
                self._stop()
                self.lockout = REST_LOCKOUT
                self.failed = True
        if not stuck:
            self._take()
        # du(t) = u(t) - u(t-1)
        L = self.N + 1
        i = self.pos_u
        self.wr[i] = self.wr[i + L] = u - self.ur[i + L - 1]
        self.ur[i] = self.ur[i + L] = u
        self.pos_u = (i + 1) % L

    def _stop(self, at_once: bool = False) -> None:
        self.active = False
        if at_once:
            self.alpha = 0.0

    def _restored(self) -> None:
        self._law = None
        if self.b.any():
            self._build()
