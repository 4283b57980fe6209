"""Euler-Bernoulli cantilever with a tip mass: frequencies and probe tip factors.

The horizontal arm of the CMM is modelled, for its first bending mode, as a
uniform Euler-Bernoulli cantilever of overhang ``L``, mass per length ``m``
and bending stiffness ``EI``, clamped in its bearing on the carriage and
carrying the probe head as a point mass ``M`` at its free end (rotary inertia
neglected). The tip-mass ratio is ``mu = M / (m L)``.

Frequency equation (Blevins, *Formulas for natural frequency and mode
shape*, table 8-1 case 4; Laura et al. 1974), with ``beta = lambda L``::

    1 + cos(beta) cosh(beta) + mu beta [cos(beta) sinh(beta) - sin(beta) cosh(beta)] = 0
    omega = beta^2 sqrt(EI / (m L^4))

Mode shape (clamped at ``xi = x / L = 0``, zero moment at ``xi = 1``)::

    phi(xi) = cosh(beta xi) - cos(beta xi) - sigma [sinh(beta xi) - sin(beta xi)]
    sigma   = (cosh(beta) + cos(beta)) / (sinh(beta) + sin(beta))

Base excitation (carriage acceleration ``a_c`` in the bending plane): the
modal coordinates obey ``q_i'' + w_i^2 q_i = -Gamma_i a_c`` with the
participation ``Gamma_i = (int_0^1 phi_i dxi + mu phi_i(1)) / N_i`` and the
mass norm ``N_i = int_0^1 phi_i^2 dxi + mu phi_i(1)^2``. The absolute
acceleration at the tip is
``a_p(s) = a_c(s) [1 - sum_i r_i s^2 / (s^2 + w_i^2)]`` with the *tip factor*
``r_i = phi_i(1) Gamma_i`` (independent of the normalisation of ``phi_i``).
The tip factors alternate in sign and only their infinite sum is 1 (the
modes are complete for a rigid unit displacement). Limits: ``mu = 0`` (uniform
beam) ``beta_i = 1.8751, 4.6941, 7.8548`` (frequency ratios 1 : 6.267 :
17.55) and ``r_i = 1.566, -0.867, 0.509, -0.364``; ``mu -> inf`` (single
degree of freedom) ``r_1 -> 1``, ``r_{i>1} -> 0`` and
``beta_1^4 -> 3 / (mu + 0.2357)`` (Rayleigh, Blevins).
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np
import scipy.integrate
import scipy.optimize

__all__ = [
    "characteristic",
    "cantilever_tip_mass_eigenvalues",
    "cantilever_tip_mass_tip_factors",
    "cantilever_tip_mass_modal_masses",
    "length_exponent",
]


def _check(mu: float, n_modes: int) -> Tuple[float, int]:
    try:
        m = float(mu)
    except (TypeError, ValueError):
        raise ValueError(f"mu must be a real number, got {mu!r}") from None
    if not (math.isfinite(m) and m >= 0.0):
        raise ValueError(f"mu must be finite and >= 0, got {mu!r}")
    if isinstance(n_modes, bool) or not isinstance(n_modes, int) or not 1 <= n_modes <= 12:
        raise ValueError(f"n_modes must be an int in [1, 12], got {n_modes!r}")
    return m, n_modes


def characteristic(beta: np.ndarray, mu: float) -> np.ndarray:
    """Frequency equation divided by ``cosh(beta)`` (no overflow), shape as ``beta``.

    ``g(beta) = 1/cosh(beta) + cos(beta) + mu beta [cos(beta) tanh(beta) - sin(beta)]``;
    its positive roots are the eigenvalues ``beta_i = lambda_i L``.
    """
    b = np.asarray(beta, dtype=float)
    # (1 + cos b cosh b + mu b (cos b sinh b - sin b cosh b)) / cosh b
    return 1.0 / np.cosh(b) + np.cos(b) + mu * b * (np.cos(b) * np.tanh(b) - np.sin(b))


def cantilever_tip_mass_eigenvalues(mu: float, n_modes: int = 4) -> np.ndarray:
    """First ``n_modes`` roots ``beta_i`` of the tip-mass cantilever frequency equation.

    Parameters
    ----------
    mu : float
        Tip-mass ratio ``M / (m L)`` >= 0.
    n_modes : int
        Number of modes, 1..12.

    Returns
    -------
    ndarray, shape (n_modes,)
        ``beta_i = lambda_i L`` (dimensionless), increasing;
        ``omega_i = beta_i^2 sqrt(EI / (m L^4))``.
    """
    mu, n_modes = _check(mu, n_modes)
    # root i lies in ((i - 1) pi, i pi) for every mu >= 0 (it falls from
    # (i - 1/2) pi at mu = 0 towards (i - 1) pi as mu -> inf); scan finely
    grid = np.linspace(1e-6, (n_modes + 0.5) * math.pi, 40000 * n_modes)
    g = characteristic(grid, mu)
    sign = np.nonzero(np.signbit(g[:-1]) != np.signbit(g[1:]))[0]
    roots = [scipy.optimize.brentq(lambda b: float(characteristic(b, mu)), grid[k], grid[k + 1],
                                   xtol=1e-14, rtol=1e-14) for k in sign[:n_modes]]
    if len(roots) < n_modes:
        raise ValueError(f"found only {len(roots)} roots for mu = {mu!r}, expected {n_modes}")
    return np.array(roots)


def _shape(xi: np.ndarray, beta: float) -> np.ndarray:
    """Mode shape phi(xi), evaluated without cancellation of cosh/sinh."""
    # sigma = (cosh b + cos b) / (sinh b + sin b);  cosh x - sigma sinh x
    #   = (1 - sigma)/2 e^x + (1 + sigma)/2 e^-x, with
    # 1 - sigma = (sin b - cos b - e^-b) / (sinh b + sin b)
    eb = math.exp(-beta)
    den = 0.5 * (1.0 - eb * eb) + eb * math.sin(beta)  # (sinh b + sin b) e^-b
    one_minus_sigma = (math.sin(beta) - math.cos(beta) - eb) * eb / den
    sigma = 1.0 - one_minus_sigma
    x = beta * np.asarray(xi, dtype=float)
    hyper = 0.5 * one_minus_sigma * np.exp(x) + 0.5 * (1.0 + sigma) * np.exp(-x)
    return hyper - np.cos(x) + sigma * np.sin(x)


def cantilever_tip_mass_tip_factors(mu: float, n_modes: int = 4) -> Tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and tip factors ``r_i = phi_i(L) Gamma_i`` of the tip-mass cantilever.

    Parameters
    ----------
    mu : float
        Tip-mass ratio ``M / (m L)`` >= 0.
    n_modes : int
        Number of modes, 1..12.

    Returns
    -------
    beta : ndarray, shape (n_modes,)
        Eigenvalues ``lambda_i L``.
    tip_factor : ndarray, shape (n_modes,)
        ``r_i = phi_i(1) (int phi_i + mu phi_i(1)) / (int phi_i^2 + mu phi_i(1)^2)``
        (dimensionless): the participation of mode ``i`` in the absolute tip
        acceleration under base acceleration.
    """
    beta = cantilever_tip_mass_eigenvalues(mu, n_modes)
    r = np.empty(n_modes)
    for i, b in enumerate(beta):
        tip = float(_shape(1.0, b))
        pts = list(np.linspace(0.0, 1.0, 2 * (i + 2))[1:-1])
        m1 = scipy.integrate.quad(lambda s: float(_shape(s, b)), 0.0, 1.0, points=pts,
                                  epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        m2 = scipy.integrate.quad(lambda s: float(_shape(s, b)) ** 2, 0.0, 1.0, points=pts,
                                  epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        # r_i = phi_i(1) Gamma_i,  Gamma_i = (int phi + mu phi(1)) / (int phi^2 + mu phi(1)^2)
        r[i] = tip * (m1 + mu * tip) / (m2 + mu * tip * tip)
    return beta, r


def length_exponent(tip_mass: float, mass_per_length: float, length_short: float,
                    length_long: float) -> float:
    """Effective exponent ``p`` of ``f_1 ~ L^-p`` between two overhangs, fixed tip mass.

    With ``M`` fixed, ``mu(L) = M / (m L)`` changes with the overhang, so
    ``f_1(L) ~ beta_1(mu(L))^2 / L^2``; ``p = ln(f_1(L_s) / f_1(L_l)) / ln(L_l / L_s)``
    lies between 1.5 (tip mass dominant) and 2 (uniform beam).

    Parameters
    ----------
    tip_mass : float
        ``M`` [kg], >= 0.
    mass_per_length : float
        ``m`` [kg/m], > 0.
    length_short, length_long : float
        Overhangs [m], ``0 < length_short < length_long``.

    Returns
    -------
    float
        Exponent ``p`` (dimensionless).
    """
    if not (mass_per_length > 0.0 and 0.0 < length_short < length_long and tip_mass >= 0.0):
        raise ValueError(
            "need tip_mass >= 0, mass_per_length > 0 and 0 < length_short < length_long, got "
            f"{tip_mass!r}, {mass_per_length!r}, {length_short!r}, {length_long!r}"
        )
    b_s = cantilever_tip_mass_eigenvalues(tip_mass / (mass_per_length * length_short), 1)[0]
    b_l = cantilever_tip_mass_eigenvalues(tip_mass / (mass_per_length * length_long), 1)[0]
    # f ~ beta^2 / L^2
    ratio = (b_s / length_short) ** 2 / (b_l / length_long) ** 2
    return math.log(ratio) / math.log(length_long / length_short)


def cantilever_tip_mass_modal_masses(mu: float, n_modes: int = 4) -> Tuple[np.ndarray, np.ndarray]:
    """Effective modal masses and probe-point modal masses of the tip-mass cantilever.

    For mode ``i`` with mass norm ``N_i`` (see the module docstring, in units of
    the beam mass ``m L``) and participation ``Gamma_i``:

    * effective modal mass ``m_eff,i = Gamma_i^2 N_i`` (the mass that moves
      with mode ``i`` under base acceleration; summed over all modes it is the
      total mass ``1 + mu``);
    * point modal mass at the tip ``M_i = N_i / phi_i(1)^2`` (the mass a force
      at the tip sees in mode ``i``: the tip's modal acceleration is
      ``F / M_i`` per unit force at high frequency).

    The two are related by the tip factor: ``m_eff,i = r_i^2 M_i``.

    Parameters
    ----------
    mu : float
        Tip-mass ratio ``M / (m L)`` >= 0.
    n_modes : int
        Number of modes, 1..12.

    Returns
    -------
    effective_mass : ndarray, shape (n_modes,)
        ``m_eff,i / (m L)`` (dimensionless).
    point_mass : ndarray, shape (n_modes,)
        ``M_i / (m L)`` (dimensionless).
    """
    beta = cantilever_tip_mass_eigenvalues(mu, n_modes)
    eff = np.empty(n_modes)
    point = np.empty(n_modes)
    for i, b in enumerate(beta):
        tip = float(_shape(1.0, b))
        pts = list(np.linspace(0.0, 1.0, 2 * (i + 2))[1:-1])
        m1 = scipy.integrate.quad(lambda s: float(_shape(s, b)), 0.0, 1.0, points=pts,
                                  epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        m2 = scipy.integrate.quad(lambda s: float(_shape(s, b)) ** 2, 0.0, 1.0, points=pts,
                                  epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        norm = m2 + mu * tip * tip
        # m_eff = Gamma^2 N = (int phi + mu phi(1))^2 / N ;  M = N / phi(1)^2
        eff[i] = (m1 + mu * tip) ** 2 / norm
        point[i] = norm / (tip * tip)
    return eff, point
