"""On-line DDS identification of every ARX(k, k-1), k = 1..n_max, from one factorisation.

This is the on-line dynamic-data-system (DDS) modelling of the paper, section 2.1,
Table 1 and Appendix A (augmented UD identification, AUDI), evaluated with a
Cholesky factorisation of the *information* matrix instead of Bierman's scalar
UD loops, and with the regressor ordered newest-first so that every order is
fitted at the current sample.

Model (eq. 1), all orders k = 1..n_max::

    y(t) = -sum_{i=1..k} a_i y(t-i) + sum_{i=0..k-1} b_i u(t-1-i) + v(t)

Regressor and information matrix
--------------------------------
At sample t the identifier builds (length 2n+1, n = n_max)::

    phi(t) = [z(t); y(t)],   z(t) = [y(t-1), u(t-1), y(t-2), u(t-2), ..., y(t-n), u(t-n)]

(samples before 0 are zero) and keeps the information matrix (the inverse of
the paper's M(t), Appendix A)::

    S(t) = lambda S(t-1) + (1 - lambda) S0 + phi(t) phi(t)^T,   S(-1) = S0 = I / info_init

The first 2k entries of z(t) are exactly the regressors of ARX(k, k-1), so the
leading 2k x 2k block of S_zz and the first 2k entries of s_zy are the normal
equations of order k.  With the lower Cholesky factor of the whole matrix::

    S = [[L, 0], [w^T, d]] [[L, 0], [w^T, d]]^T,   S_zz = L L^T,  w = L^-1 s_zy,

and because the Cholesky factor of a leading block is the leading block of the
factor, every order is read off at once:

* loss   ``J_k = s_yy - ||w[:2k]||^2 = d^2 + sum_{i >= 2k} w_i^2`` (the second,
  sum-of-positive-terms form is the one evaluated: no cancellation);
* estimate ``theta_k = L[:2k, :2k]^-T w[:2k]`` (one triangular solve with the
  full L and w padded by zeros, evaluated only for the orders asked for);
* a-priori residuals of all orders with the previous factor:
  ``q = L(t-1)^-1 z(t)``, ``yhat_k = sum_{i < 2k} q_i w_i(t-1)``, ``e_k = y(t) - yhat_k``;
* pivots ``diag(L)^2``: the conditional (Schur-complement) information of each
  regressor given the ones before it; the pivots of order k are the first 2k.

Equivalence with the paper's UD factorisation
---------------------------------------------
Table 1 keeps ``M(t) = S(t)^-1 = U D U^T`` with U unit upper triangular.  That
is the LDL^T factorisation of S: ``S = U^-T D^-1 U^-1``, i.e. ``L_unit = U^-T``
and ``D_S = D^-1``; our Cholesky factor is ``L_unit D_S^{1/2}``.  Column j of U
(row j of ``L_unit^-1``) is ``[-beta_j; 1; 0...]``, the least-squares fit of
element j of phi on the elements before it, and ``D_jj = 1 / J_j`` its inverse
loss (the paper's Remark 2 says D holds J_k: it holds 1/J_k).  In the paper's
oldest-first ordering ``[y(t-n), u(t-n), ..., y(t-1), u(t-1), y(t)]`` column 2k
fits ``y(t-n+k)``: ARX(k, k-1) with data up to sample ``t-n+k`` (lower orders lag
by n-k samples; the odd columns are the by-products theta*).  Our ordering puts
y(t) last and the newest regressors first, so the same nested least-squares
problems are solved for the *current* sample: ``theta_time(k) = t`` for every k.
Both are the exponentially weighted batch least-squares solution; only the
evaluation differs (one LAPACK ``dpotrf`` per sample, O(n^3/3) flops but a
handful of Python calls, instead of O(n^2) scalar Python loops).

Misprints of Table 1 (checked against weighted batch least squares), for anyone
comparing with a literal Bierman implementation: step 2 ``U(0) = 0`` must be
``U(0) = I, D(0) = rho I`` (here ``S0 = I / rho``, rho = ``info_init``); step 6
must use the *old* ``U_ij(t-1)`` in ``s_i += U_ij s_j``; step 4's ``eps_j`` is
Bierman's gain factor ``-f_j / alpha_{j-1}``, not a residual (the a-priori
residual of order k is ``f_2k``, exposed here as :attr:`DDSIdentifier.residuals_prior`);
step 7's increment ``lambda f^2 / alpha_{j-1}`` equals ``J(t) - lambda J(t-1)``
(exposed as :attr:`DDSIdentifier.loss_increments`).

Positive definiteness over long runs ("stabilised forgetting")
--------------------------------------------------------------
With pure forgetting ``S = lambda S + phi phi^T`` and no excitation (zero
input, or constant input) S decays like ``lambda^t`` in the unexcited
directions: after 10^6 samples at lambda = 0.99, ``0.99^1e6 = 1e-4365``
underflows and S becomes singular (the covariance "bursts").  The remedy
chosen here is to forget *towards the prior* instead of towards zero::

    S(t) = lambda S(t-1) + (1 - lambda) S0 + phi(t) phi(t)^T

which, with ``S(-1) = S0``, is exactly ``S(t) = S0 + sum_s lambda^(t-s) phi(s) phi(s)^T``.
Why this remedy: (i) S >= S0 = I/info_init for ever, so the factorisation
exists and no pivot falls below 1/info_init whatever the data (checked over
10^6 updates with zero and with constant input in
``benchmarks/bench_identifier.py``); (ii) it is a known, constant ridge term,
so every estimate is *exactly* the weighted batch ridge solution
``argmin sum_s lambda^(t-s) (y(s) - z_k(s)^T theta)^2 + ||theta||^2 / info_init``
and ``J_k`` is that minimum plus ``1 / info_init`` (the prior on the y(t)
direction); it vanishes as ``info_init`` grows, so it does not spoil batch
equality on informative data (the tests check both the exact ridge form and
plain ``lstsq``); (iii) it costs one diagonal update per sample.  A floor that
switches forgetting off would make the estimate depend on the history of the
switch, and could not be compared with a closed-form batch solution.  The
floor is absolute in units of the data information (V^2): choose
``info_init`` such that ``1 / info_init`` is well above ``eps * ||S||``
(``eps = 2.2e-16``), e.g. the default 1e6 for signals up to ~10^3 V.  Should
the factorisation nevertheless fail (only with non-finite or astronomically
large data), the previous factor and estimates are kept and
:attr:`DDSIdentifier.positive_definite` is False.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas as _blas
from scipy.linalg import lapack as _lapack

from controller.validation import check_finite, check_int, check_real, is_integer

__all__ = ["DDSParameters", "DDSIdentifier", "check_finite", "read_only"]

_dpotrf = _lapack.dpotrf
_dtrtrs = _lapack.dtrtrs
_dsyr = _blas.dsyr


def read_only(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` itself, made read-only: an array handed out or shared without a copy."""
    a.flags.writeable = False
    return a


def _readonly_view(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """A read-only view of ``a`` (the caller cannot write into the identifier)."""
    return read_only(a.view())


@dataclass(frozen=True)
class DDSParameters:
    """Validated parameters of :class:`DDSIdentifier`.

    Parameters
    ----------
    n_max : int
        Highest candidate order (ARX(n_max, n_max-1)), >= 1.
    forgetting : float
        Forgetting factor lambda in (0, 1].
    info_init : float
        rho of Table 1 step 2 (``D(0) = rho I``): the prior information is
        ``S0 = I / info_init``; finite, > 0.
    """

    n_max: int = 8
    forgetting: float = 0.99
    info_init: float = 1e6

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_max", check_int("n_max", self.n_max, 1))
        object.__setattr__(self, "forgetting", check_real("forgetting", self.forgetting, 0.0, 1.0,
                                                          lo_inclusive=False))
        object.__setattr__(self, "info_init", check_real("info_init", self.info_init, 0.0,
                                                         lo_inclusive=False))


class DDSIdentifier:
    """On-line least squares of every ARX(k, k-1), k = 1..n_max, from one factorisation.

    Parameters
    ----------
    n_max : int, default 8
        Highest candidate order.
    forgetting : float, default 0.99
        Forgetting factor lambda in (0, 1].
    info_init : float, default 1e6
        Prior ``S0 = I / info_init`` (the paper's ``D(0) = rho I``, rho = info_init).

    Notes
    -----
    Call :meth:`update` once per sample with ``y(t)`` (measured at sample t)
    and ``u(t)`` (applied at sample t).  After the call, :meth:`theta`,
    :meth:`loss` and the attributes below refer to sample t.  See the module
    docstring for the algorithm, the equivalence with the paper's UD form and
    the stabilised forgetting.

    Attributes (read-only views, overwritten by the next update; copy to keep)

    residuals_prior : ndarray, shape (n_max,)
        A-priori residuals ``y(t) - z_k(t)^T theta_k(t-1)`` of orders 1..n_max (V).
    loss_increments : ndarray, shape (n_max,)
        ``d_k(t) = J_k(t) - lambda J_k(t-1)`` (V^2), Table 1 step 7.
    losses : ndarray, shape (n_max,)
        ``J_k(t)`` of orders 1..n_max (V^2).
    pivots : ndarray, shape (2 n_max,)
        Cholesky pivots ``diag(L)^2`` of the regressor information ``S_zz``
        (V^2); those of order k are the first 2k (computed on access).
    """

    def __init__(self, n_max: int = 8, forgetting: float = 0.99, info_init: float = 1e6) -> None:
        self.params = DDSParameters(n_max=n_max, forgetting=forgetting, info_init=info_init)
        n = self.params.n_max
        self._n = n
        self._p = p = 2 * n + 1
        self._lam = self.params.forgetting
        self._s0 = 1.0 / self.params.info_init
        # (1 - lambda) S0 added to the diagonal every sample (stabilised forgetting)
        self._ridge_step = (1.0 - self._lam) * self._s0
        # information matrix S (Fortran order; only its lower triangle is used)
        self._S = np.asfortranarray(np.eye(p) * self._s0)
        self._S_diag = self._S.reshape(-1, order="F")[:: p + 1]
        # Cholesky factor of S (lower triangle; upper triangle is scratch)
        self._C = np.asfortranarray(np.eye(p) * math.sqrt(self._s0))
        self._C_spare = np.asfortranarray(np.zeros((p, p)))
        self._phi = np.zeros(p)  # [z(t+1); (y(t+1) written at the next update)]
        self._phi_last = np.zeros(p)  # phi(t) = [z(t); y(t)] of the last update
        self._t = -1  # index of the newest sample added
        self._theta_t = -1  # index of the newest sample in the estimates
        self._losses = np.full(n, self._s0)
        self._incr = np.zeros(n)
        self._eprior = np.zeros(n)
        self._pd = True
        self._theta_cache: dict[int, NDArray[np.float64]] = {}
        self._rhs = np.zeros(p)
        # 0/1 matrices of the per-order partial sums (one product each: a cumsum
        # costs twice as much on these short vectors):
        # _sum_pred[k-1, i] = 1 for i < 2k, _sum_loss[k-1, i] = 1 for i >= 2k
        # (i = 0..2n; the last column of _sum_pred, for the y entry, is 0)
        k = np.arange(1, n + 1)[:, None]
        self._sum_pred = (np.arange(p)[None, :] < 2 * k).astype(float)
        self._sum_loss = (np.arange(p)[None, :] >= 2 * k).astype(float)

    # ------------------------------------------------------------------ update
    def update(self, y: float, u: float) -> None:
        """Add the equation of sample t: ``y`` measured at t, then ``u`` applied at t.

        Parameters
        ----------
        y : float
            Output ``y(t)`` (V).
        u : float
            Input ``u(t)`` (V); it enters the regressor from sample t+1 on.

        Raises
        ------
        ValueError
            If ``y`` or ``u`` is not finite (the state is left unchanged).
        """
        try:
            finite = math.isfinite(y) and math.isfinite(u)
        except TypeError:
            finite = False
        if not finite:
            y = check_finite("y", y)
            u = check_finite("u", u)
        phi = self._phi
        p = self._p
        n2 = p - 1
        C = self._C
        phi[n2] = y
        # a-priori residuals with the previous factor: q = L(t-1)^-1 z(t),
        # yhat_k = sum_{i<2k} q_i w_i(t-1)   (paper: f = U^T(t-1) phi(t), f_2k)
        q, _ = _dtrtrs(C, phi, lower=1)
        yhat = self._sum_pred @ (q * C[n2])
        np.subtract(y, yhat, out=self._eprior)
        # S(t) = lambda S(t-1) + (1 - lambda) S0 + phi(t) phi(t)^T  (stabilised forgetting)
        S = self._S
        S *= self._lam
        self._S_diag += self._ridge_step
        _dsyr(1.0, phi, lower=1, a=S, overwrite_a=1)
        # S = L_full L_full^T, L_full = [[L, 0], [w^T, d]]  (into the spare buffer)
        Cn = self._C_spare
        np.copyto(Cn, S)
        _, info = _dpotrf(Cn, lower=1, clean=0, overwrite_a=1)
        self._t += 1
        self._theta_cache.clear()
        if info != 0:
            # not positive definite in floating point: keep the previous factor
            # and estimates (the new equation is in S but not in the estimates);
            # the sample adds nothing to the losses
            self._pd = False
            self._incr[:] = 0.0
        else:
            self._pd = True
            self._theta_t = self._t
            self._C, self._C_spare = Cn, C
            # J_k = d^2 + sum_{i >= 2k} w_i^2 ,  k = 1..n   (last row [w; d] of the factor)
            J = self._sum_loss @ np.square(Cn[n2])
            # d_k(t) = J_k(t) - lambda J_k(t-1)  (Table 1 step 7, corrected)
            np.subtract(J, self._lam * self._losses, out=self._incr)
            self._losses[:] = J
        # z(t+1) = [y(t), u(t), y(t-1), u(t-1), ...]; phi(t) is kept as _phi_last
        nxt = self._phi_last
        nxt[2:n2] = phi[: n2 - 2]
        nxt[0] = y
        nxt[1] = u
        self._phi, self._phi_last = nxt, phi

    # --------------------------------------------------------------- queries
    @property
    def n_max(self) -> int:
        """Highest candidate order."""
        return self._n

    @property
    def forgetting(self) -> float:
        """Forgetting factor lambda."""
        return self._lam

    @property
    def info_init(self) -> float:
        """rho: the prior information is I / info_init."""
        return self.params.info_init

    @property
    def t(self) -> int:
        """Index (0-based) of the newest sample added; -1 before the first update."""
        return self._t

    def _check_order(self, k: Any) -> int:
        if not (is_integer(k) and 1 <= k <= self._n):
            raise ValueError(f"order k must be an integer in 1..{self._n}, got {k!r}")
        return int(k)

    def theta_vector(self, k: int) -> NDArray[np.float64]:
        """Estimate of order k in regressor order ``[-a_1, b_0, -a_2, b_1, ..., -a_k, b_{k-1}]``.

        Parameters
        ----------
        k : int
            Order, 1..n_max.

        Returns
        -------
        ndarray, shape (2k,)
            ``theta_k = L[:2k,:2k]^-T w[:2k]`` (a copy).
        """
        return self._theta(self._check_order(k)).copy()

    def _theta(self, k: int) -> NDArray[np.float64]:
        """Cached estimate of order k (no copy; k already checked)."""
        th = self._theta_cache.get(k)
        if th is None:
            n2 = self._p - 1
            C = self._C
            rhs = self._rhs
            rhs[:] = 0.0
            rhs[: 2 * k] = C[n2, : 2 * k]
            # theta_k = L_k^-T w_k ; the zero padding keeps entries >= 2k zero
            # L_full^T x = [w_k; 0; 0] gives x = [L_k^-T w_k; 0]
            x, _ = _dtrtrs(C, rhs, lower=1, trans=1)
            th = x[: 2 * k]  # x is a fresh array owned by the cache
            self._theta_cache[k] = th
        return th

    def theta(self, k: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """ARX(k, k-1) estimate at sample :meth:`theta_time`.

        Parameters
        ----------
        k : int
            Order, 1..n_max.

        Returns
        -------
        a : ndarray, shape (k,)
            ``a_1..a_k`` (dimensionless).
        b : ndarray, shape (k,)
            ``b_0..b_{k-1}`` (V/V).
        """
        th = self._theta(self._check_order(k))
        return -th[0::2], th[1::2].copy()

    def theta_all(self) -> NDArray[np.float64]:
        """All estimates at once, rows = orders 1..n_max, regressor order, zero-padded.

        Returns
        -------
        ndarray, shape (n_max, 2 n_max)
        """
        out = np.zeros((self._n, 2 * self._n))
        for k in range(1, self._n + 1):
            out[k - 1, : 2 * k] = self.theta_vector(k)
        return out

    def theta_time(self, k: int) -> int:
        """Index (0-based) of the newest sample whose equation is in the estimate of order k.

        With the newest-first regressor every order is fitted at the current
        sample, so this is the index of the last update (-1 before any), unless
        the last factorisation failed (then the last good one).
        """
        self._check_order(k)
        return self._theta_t

    def loss(self, k: int) -> float:
        """Exponentially weighted residual sum of squares ``J_k`` of order k (V^2).

        Includes the prior: ``J_k = min_theta [sum_s lambda^(t-s) e_k(s)^2 +
        ||theta||^2 / info_init] + 1 / info_init``.
        """
        k = self._check_order(k)
        return float(self._losses[k - 1])

    @property
    def losses(self) -> NDArray[np.float64]:
        """``J_k(t)``, k = 1..n_max, shape (n_max,) (V^2); read-only view."""
        return _readonly_view(self._losses)

    @property
    def loss_increments(self) -> NDArray[np.float64]:
        """``d_k(t) = J_k(t) - lambda J_k(t-1)``, shape (n_max,) (V^2); read-only view."""
        return _readonly_view(self._incr)

    @property
    def residuals_prior(self) -> NDArray[np.float64]:
        """A-priori residuals ``y(t) - z_k(t)^T theta_k(t-1)``, shape (n_max,) (V); read-only view."""
        return _readonly_view(self._eprior)

    @property
    def residual(self) -> float:
        """A-priori residual of the highest order (V): the paper's ``eps(t) = eps_nmax(t)``."""
        return float(self._eprior[-1])

    def residuals_posterior(self) -> NDArray[np.float64]:
        """A-posteriori residuals ``y(t) - z_k(t)^T theta_k(t)``, shape (n_max,) (V)."""
        n2 = self._p - 1
        C = self._C
        phi = self._phi_last
        q, _ = _dtrtrs(C, phi, lower=1)
        return phi[n2] - self._sum_pred @ (q * C[n2])

    @property
    def pivots(self) -> NDArray[np.float64]:
        """Cholesky pivots ``diag(L)^2`` of ``S_zz`` (V^2), shape (2 n_max,), a new array."""
        return np.square(self._C.diagonal()[: self._p - 1])

    def min_pivot(self, k: int | None = None) -> float:
        """Smallest pivot of the information matrix of order k (all orders if None) (V^2)."""
        m = 2 * self._n if k is None else 2 * self._check_order(k)
        d = float(self._C.diagonal()[:m].min())  # dpotrf gives a positive diagonal
        return d * d

    @property
    def positive_definite(self) -> bool:
        """False if the last factorisation failed (estimates then held from before)."""
        return self._pd

    @property
    def information(self) -> NDArray[np.float64]:
        """The information matrix S(t), shape (2n+1, 2n+1), symmetric copy."""
        L = np.tril(self._S)
        return L + np.tril(L, -1).T

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Complete state as a dict of copies (arrays, floats, ints, bools)."""
        return {
            "n_max": self._n,
            "forgetting": self._lam,
            "info_init": self.params.info_init,
            "t": self._t,
            "theta_t": self._theta_t,
            "S": np.array(self._S, order="F"),
            "C": np.array(self._C, order="F"),
            "phi": self._phi.copy(),
            "phi_last": self._phi_last.copy(),
            "losses": self._losses.copy(),
            "loss_increments": self._incr.copy(),
            "residuals_prior": self._eprior.copy(),
            "positive_definite": bool(self._pd),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (bit-exact continuation).

        Raises
        ------
        ValueError
            If the state belongs to an identifier with other parameters or has
            wrong shapes.
        """
        for key in ("n_max", "forgetting", "info_init"):
            if key not in state:
                raise ValueError(f"state is missing {key!r}")
        if (int(state["n_max"]), float(state["forgetting"]), float(state["info_init"])) != (
            self._n,
            self._lam,
            self.params.info_init,
        ):
            raise ValueError(
                "state parameters (n_max, forgetting, info_init) = "
                f"({state['n_max']}, {state['forgetting']}, {state['info_init']}) do not match "
                f"this identifier ({self._n}, {self._lam}, {self.params.info_init})"
            )
        p, n = self._p, self._n
        shapes = {
            "S": (p, p),
            "C": (p, p),
            "phi": (p,),
            "phi_last": (p,),
            "losses": (n,),
            "loss_increments": (n,),
            "residuals_prior": (n,),
        }
        arrays = {}
        for key, shape in shapes.items():
            a = np.asarray(state[key], dtype=float)
            if a.shape != shape:
                raise ValueError(f"state[{key!r}] must have shape {shape}, got {a.shape}")
            arrays[key] = a
        self._S[...] = arrays["S"]
        self._C[...] = arrays["C"]
        self._phi[:] = arrays["phi"]
        self._phi_last[:] = arrays["phi_last"]
        self._losses[:] = arrays["losses"]
        self._incr[:] = arrays["loss_increments"]
        self._eprior[:] = arrays["residuals_prior"]
        self._t = int(state["t"])
        self._theta_t = int(state["theta_t"])
        self._pd = bool(state["positive_definite"])
        self._theta_cache.clear()
