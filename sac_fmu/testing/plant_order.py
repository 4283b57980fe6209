"""References for the model order *in the plant*, independent of the controller.

The helpers give two references for the order of the CMM plant seen by an
ARX model (paper section 2.3, Fig. 3: more vibration modes in the band with
the arm extended): the exact sampled plant's modes whose ring-down after a
move is visible above the noise (:func:`visible_order`), and the
balanced-truncation order whose step response is within the noise
(:func:`balanced_truncation_order`); and the batch least-squares losses of
ARX(k, k-1) on a set of equations (:func:`arx_losses`, the criterion the
on-line F-test approximates). Shared by ``tests/test_order.py`` and
``benchmarks/order_vs_extension.py`` (which prints them for seeds 1-4).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats

from sac_fmu.testing.arx import N_WINDOW

__all__ = ["H", "MOVE", "MOVES", "TRANSIENT", "N_WINDOW", "plant_params", "transient_mask",
           "sampled_plant", "lsim", "detection_level", "visible_order",
           "balanced_truncation_order", "arx_losses"]

H = 0.0025  # sample period [s] (400 Hz, paper section 3.3)
MOVE = 400  # samples per move and per rest (1 s)
#: the motion program's moves as the controller sees them: 1 V for 1 s, 0 for 1 s (6 cycles)
MOVES = np.tile(np.r_[np.ones(MOVE), np.zeros(MOVE)], 6)
#: samples after each command step that count as its transient (0.4 s)
TRANSIENT = 160


def plant_params(extension: float, seed: int = 1, **kwargs):
    """Plant parameters of these tests: defaults (noise 2 mV), no sensor bias."""
    import plant_models

    return plant_models.PlantParameters(arm_extension=extension, seed=seed, sensor_bias=0.0, **kwargs)


def transient_mask(T: int, skip: int = 2 * MOVE, length: int = TRANSIENT) -> np.ndarray:
    """Samples t >= skip within ``length`` samples after a step of MOVES, shape (T,) bool."""
    t = np.arange(T)
    return (t >= skip) & (t % MOVE < length)


def sampled_plant(params, h: float = H) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold sampling of the plant moving +X, fractional delay included.

    With the servo delay ``tau = d h + delta`` (0 <= delta < h), over
    ``[k h, (k+1) h]`` the servo sees ``u(k-d-1)`` for ``delta`` and then
    ``u(k-d)``::

        x(k+1) = Phi x(k) + Gamma_0 u(k-d) + Gamma_1 u(k-d-1),
        Phi = e^(A h), Gamma_0 = int_0^(h-delta) e^(A s) B ds,
        Gamma_1 = e^(A (h-delta)) int_0^delta e^(A s) B ds

    (matrix exponentials of the augmented ``[[A, B], [0, 0]]``).

    Returns
    -------
    A, B, C : ndarray, shapes (m, m), (m, 1), (1, m)
        State ``[x(k); u(k-1); ...; u(k-d-1)]``, ``m = n + d + 1``,
        ``y(k) = C x(k)`` [V] (no bias, no noise), input u(k) [V].
    """
    import scipy.linalg

    import plant_models

    G = plant_models.linear_model(params, +1)
    A, B, C = (np.asarray(M, dtype=float) for M in (G.A, G.B, G.C))
    n = A.shape[0]
    tau = float(params.servo_delay)
    d = int(math.floor(tau / h + 1e-9))
    delta = tau - d * h

    def zoh(T: float) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = A * T
        M[:n, n:] = B * T
        E = scipy.linalg.expm(M)
        return E[:n, :n], E[:n, n:]

    Phi, _ = zoh(h)
    Pa, Gam0 = zoh(h - delta)
    _, Gd = zoh(delta)
    Gam1 = Pa @ Gd
    m = n + d + 1
    Ad = np.zeros((m, m))
    Bd = np.zeros((m, 1))
    Cd = np.zeros((1, m))
    Ad[:n, :n] = Phi
    # u(k-j) is state n + j - 1 (j = 1..d+1); u(k) enters through B
    if d == 0:
        Bd[:n] += Gam0
    else:
        Ad[:n, n + d - 1 : n + d] += Gam0
    Ad[:n, n + d : n + d + 1] += Gam1
    Bd[n, 0] = 1.0
    for j in range(1, d + 1):
        Ad[n + j, n + j - 1] = 1.0
    Cd[0, :n] = C
    return Ad, Bd, Cd


def lsim(A: np.ndarray, B: np.ndarray, C: np.ndarray, u: np.ndarray) -> np.ndarray:
    """y(k) = C x(k), x(k+1) = A x(k) + B u(k), x(0) = 0; shape (len(u),)."""
    x = np.zeros(A.shape[0])
    y = np.empty(len(u))
    b, c = B[:, 0], C[0]
    for k, uk in enumerate(u):
        y[k] = c @ x
        x = A @ x + b * uk
    return y


def detection_level(n_max: int = 8, window: int = N_WINDOW, confidence: float = 0.99) -> float:
    """Energy [noise variances] a pole pair must remove from a window's RSS to pass F(k, k+2).

    ``2 F_confidence(2, N - 2 n_max)`` (the F-test of k against k + 2 with the
    residual at the noise level): 9.6 for N = 120, n_max = 8, 99 %.
    """
    return 2.0 * float(stats.f.ppf(confidence, 2, window - 2 * n_max))


def visible_order(params, window: int = N_WINDOW, level: float | None = None) -> int:
    """Poles of the sampled plant whose ring-down after a 1 V step is visible above the noise.

    The step's deviation from the steady state decays as ``Phi^k`` once the
    delayed command has arrived (k >= d + 1); it is split into the modes of
    ``Phi`` (distinct eigenvalues), and a mode counts (2 poles for a complex
    pair) if its energy over the first ``window`` samples is above ``level``
    noise variances (default :func:`detection_level`).
    """
    import scipy.linalg

    level = detection_level(window=window) if level is None else level
    A, B, C = sampled_plant(params)
    n = A.shape[0] - int(math.floor(params.servo_delay / H + 1e-9)) - 1
    x = np.zeros(A.shape[0])
    for _ in range(A.shape[0] - n):
        x = A @ x + B[:, 0]
    xss = np.linalg.solve(np.eye(A.shape[0]) - A, B[:, 0])
    lam, V = scipy.linalg.eig(A[:n, :n])
    coef = (C[0, :n] @ V) * np.linalg.solve(V, (x - xss)[:n])
    k = np.arange(window)
    count = 0
    for i in range(n):
        if lam[i].imag < 0.0:
            continue  # the conjugate is counted with its partner
        pair = abs(lam[i].imag) > 1e-12
        sig = coef[i] * lam[i] ** k
        sig = 2.0 * sig.real if pair else sig.real
        if np.sum(sig**2) > level * params.noise_std**2:
            count += 2 if pair else 1
    return count


def balanced_truncation_order(params, window: int = N_WINDOW, level: float | None = None) -> int:
    """Smallest balanced-truncation order whose 1 V step response is within the noise.

    Square-root balanced truncation of :func:`sampled_plant` (gramians from
    ``scipy.linalg.solve_discrete_lyapunov``); the order r is accepted when,
    after both steps of one cycle of MOVES (up and down), the error energy of
    the reduced model over the first ``window`` samples is below ``level``
    noise variances (default :func:`detection_level`).  Written out because
    python-control 0.10's ``hsvd`` is not implemented in discrete time and its
    ``balred`` needs slycot, which is not a dependency of the project.
    """
    import scipy.linalg

    level = detection_level(window=window) if level is None else level
    A, B, C = sampled_plant(params)
    Wc = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
    Wo = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C)

    def factor(W: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh((W + W.T) / 2.0)
        return V * np.sqrt(np.clip(w, 0.0, None))

    Lc, Lo = factor(Wc), factor(Wo)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    u = MOVES[: 2 * MOVE]
    y = lsim(A, B, C, u)
    windows = np.r_[np.arange(window), MOVE + np.arange(window)]
    for r in range(1, A.shape[0] + 1):
        S = np.diag(s[:r] ** -0.5)
        T, Ti = Lc @ Vt[:r].T @ S, S @ U[:, :r].T @ Lo.T
        e = y - lsim(Ti @ A @ T, Ti @ B, C @ T, u)
        if max(np.sum(e[windows[:window]] ** 2), np.sum(e[windows[window:]] ** 2)) < (
            level * params.noise_std**2
        ):
            return r
    return A.shape[0]


def arx_losses(y: np.ndarray, w: np.ndarray, idx: np.ndarray, k_max: int) -> np.ndarray:
    """Batch least-squares RSS of ARX(k, k-1), k = 1..k_max, over the equations ``idx``.

    ``y(t) = -sum_{i=1..k} a_i y(t-i) + sum_{i=0..k-1} b_i w(t-1-i)`` (the
    identifier's model, eq. 1), regressors from the whole record
    (``idx >= k_max``); ``numpy.linalg.lstsq``.  Returns shape (k_max,) [V^2].
    """
    rss = np.empty(k_max)
    for k in range(1, k_max + 1):
        X = np.column_stack([c for i in range(1, k + 1) for c in (y[idx - i], w[idx - i])])
        th, *_ = np.linalg.lstsq(X, y[idx], rcond=None)
        rss[k - 1] = np.sum((y[idx] - X @ th) ** 2)
    return rss
