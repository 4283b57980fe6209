"""Supervision monitors of the on-line modelling (paper section 2.3).

* :class:`CumulativeMean` -- the paper's measurement-mean estimate, eq. (11),
  ``M(k) = (k-1)/k M(k-1) + y(k)/k``.  It weighs all samples equally, so it
  cannot follow a drifting sensor bias: its lag behind a linear drift grows
  like half the elapsed time.
* :class:`ExponentialMean` -- the alternative
  ``M(k) = M(k-1) + g(k) (y(k) - M(k-1))``, ``g(k) = max(1/k, 1 - a)``: equal to
  eq. (11) for the first ``1/(1-a)`` samples (no start-up bias towards 0), an
  exponentially weighted mean with memory ``1/(1-a)`` samples afterwards; its
  lag behind a drift of slope s is ``s a / (1-a)`` (bounded).  The tests and
  ``benchmarks/bench_identifier.py`` compare both on a drifting bias.
* :class:`IdentifiabilityMonitor` -- the identifiability check: the
  information matrix of the model in use must be positive definite and
  informative enough (thresholds below); it tells the composer to freeze
  (immediately) and resume (after ``resume_after`` consecutive identifiable
  samples) the use of new estimates.

Identifiability thresholds
--------------------------
The monitor reads the Cholesky pivots ``p_j = diag(L)^2`` of the regressor
information matrix ``S_zz = S0 + sum lambda^(t-s) z z^T`` kept by
:class:`controller.identification.DDSIdentifier` (``ident.pivots``; the
pivots of order k are the first 2k).  ``p_j`` is the information in the
direction of regressor j not explained by the regressors before it, and
``1/p_j`` is a lower bound of the (normalised) variance of coefficient j.
The order-k model is *identifiable* when

1. the factorisation succeeded (``ident.positive_definite``), and
2. ``min_j p_j >= min_excitation / info_init``: in every direction the data
   carry at least ``min_excitation`` (default 100) times the prior information
   ``S0 = I / info_init``, i.e. the prior moves the estimate by less than
   ~1/min_excitation (1 %); below that the estimates drift towards the prior
   (zero), the "bursting" symptom of the paper; and
3. ``min_j p_j >= rcond_min * max_j p_j`` (default 1e-9): the pivot ratio
   estimates the reciprocal condition number; at 1e-9 the estimates keep
   about 7 significant digits (eps / rcond = 2e-7).

With the stabilised forgetting of the identifier, S never drops below S0, so
running the identifier through a period without excitation is numerically
safe; once the excitation stops, the pivots decay like ``lambda^t`` and
criterion 2 trips after about ``ln(p / threshold) / (1 - lambda)`` samples,
i.e. when the prior starts to matter.  Recommended use by the composer: keep
calling ``ident.update`` every sample (its information matrix is the
excitation probe), feed ``monitor.update(ident.pivots[:2k],
ident.positive_definite)``, and while ``monitor.estimating`` is False keep
using the model held at the freeze; when it turns True again take the
identifier's current estimates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .validation import check_finite, check_int, check_real

__all__ = [
    "CumulativeMean",
    "ExponentialMeanParameters",
    "ExponentialMean",
    "IdentifiabilityParameters",
    "IdentifiabilityMonitor",
]


class CumulativeMean:
    """Cumulative measurement mean, eq. (11) of the paper.

    Notes
    -----
    ``value`` is 0 before the first sample.
    """

    def __init__(self) -> None:
        self._k = 0
        self._m = 0.0

    def update(self, y: float) -> float:
        """Add ``y(k)`` (V) and return ``M(k)`` (V).

        Raises
        ------
        ValueError
            If ``y`` is not finite (state unchanged).
        """
        y = check_finite("y", y)
        k = self._k + 1
        # (11) M(k) = (k-1)/k M(k-1) + y(k)/k
        self._m = (k - 1) / k * self._m + y / k
        self._k = k
        return self._m

    @property
    def value(self) -> float:
        """Current mean estimate M(k) (V)."""
        return self._m

    @property
    def count(self) -> int:
        """Number of samples k."""
        return self._k

    def get_state(self) -> dict[str, Any]:
        """State as a dict (copies)."""
        return {"k": self._k, "mean": self._m}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`."""
        k = int(state["k"])
        m = check_finite("state['mean']", state["mean"])
        if k < 0:
            raise ValueError(f"state['k'] must be >= 0, got {k}")
        self._k, self._m = k, m


@dataclass(frozen=True)
class ExponentialMeanParameters:
    """Validated parameters of :class:`ExponentialMean`.

    Parameters
    ----------
    forgetting : float
        a in (0, 1): memory ``1/(1-a)`` samples (default 0.999: 2.5 s at 400 Hz).
    """

    forgetting: float = 0.999

    def __post_init__(self) -> None:
        object.__setattr__(self, "forgetting", check_real("forgetting", self.forgetting, 0.0, 1.0,
                                                          lo_inclusive=False,
                                                          hi_inclusive=False))


class ExponentialMean(CumulativeMean):
    """Exponentially weighted measurement mean with a cumulative start-up.

    Equal to eq. (11) while ``1/k > 1 - a``, then an exponential mean with
    memory ``1/(1-a)`` samples; ``value``, ``count`` and the state are those
    of :class:`CumulativeMean`.

    Parameters
    ----------
    forgetting : float, default 0.999
        a in (0, 1).
    """

    def __init__(self, forgetting: float = 0.999) -> None:
        super().__init__()
        self.params = ExponentialMeanParameters(forgetting=forgetting)
        self._g_min = 1.0 - self.params.forgetting

    def update(self, y: float) -> float:
        """Add ``y(k)`` (V) and return the mean estimate (V).

        Raises
        ------
        ValueError
            If ``y`` is not finite (state unchanged).
        """
        y = check_finite("y", y)
        k = self._k + 1
        # M(k) = M(k-1) + g(k) (y(k) - M(k-1)),  g(k) = max(1/k, 1-a)  (eq. (11) while 1/k > 1-a)
        g = max(1.0 / k, self._g_min)
        self._m = self._m + g * (y - self._m)
        self._k = k
        return self._m


@dataclass(frozen=True)
class IdentifiabilityParameters:
    """Validated parameters of :class:`IdentifiabilityMonitor`.

    Parameters
    ----------
    info_init : float
        The identifier's ``info_init`` (prior information I / info_init), > 0.
    min_excitation : float
        Required ratio of the smallest pivot to the prior information, >= 1
        (default 100).
    rcond_min : float
        Required ratio smallest / largest pivot, in [0, 1) (default 1e-9).
    resume_after : int
        Consecutive identifiable samples before estimation resumes, >= 1
        (default 10).
    min_pivot : float
        Absolute floor (V^2) on the smallest pivot, >= 0 (default 0): the
        data are identifiable only if the smallest pivot is at least
        ``max(min_excitation / info_init, min_pivot)``.  The controller's
        parameter ``identifiability_threshold``.
    """

    info_init: float = 1e6
    min_excitation: float = 100.0
    rcond_min: float = 1e-9
    resume_after: int = 10
    min_pivot: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "info_init", check_real("info_init", self.info_init, 0.0,
                                                         lo_inclusive=False))
        object.__setattr__(self, "min_excitation",
                           check_real("min_excitation", self.min_excitation, 1.0))
        object.__setattr__(self, "rcond_min", check_real("rcond_min", self.rcond_min, 0.0, 1.0,
                                                         hi_inclusive=False))
        object.__setattr__(self, "resume_after", check_int("resume_after", self.resume_after, 1))
        object.__setattr__(self, "min_pivot", check_real("min_pivot", self.min_pivot, 0.0))


class IdentifiabilityMonitor:
    """Identifiability check of the information matrix; freeze/resume decision.

    Parameters
    ----------
    params : IdentifiabilityParameters, optional
        Parameters; keyword arguments build one if omitted.
    **kwargs
        Fields of :class:`IdentifiabilityParameters`.
    """

    def __init__(self, params: IdentifiabilityParameters | None = None, **kwargs: Any) -> None:
        if params is None:
            params = IdentifiabilityParameters(**kwargs)
        elif kwargs:
            raise TypeError("give either params or keyword arguments, not both")
        self.params = params
        # the floor relative to the prior information 1/info_init, or the absolute one
        self._floor = max(params.min_excitation / params.info_init, params.min_pivot)
        self._identifiable = False
        self._estimating = True
        self._run = 0

    def check(self, pivots: Any, positive_definite: bool = True) -> bool:
        """Identifiability of one set of pivots, without changing the state.

        Parameters
        ----------
        pivots : array_like, shape (2k,)
            Cholesky pivots of the information matrix of the model in use (V^2).
        positive_definite : bool
            Whether the factorisation succeeded.

        Returns
        -------
        bool
        """
        p = np.asarray(pivots, dtype=float)
        if p.ndim != 1 or p.size == 0:
            raise ValueError(f"pivots must be a non-empty 1-D array, got shape {p.shape}")
        # plain Python floats: a few elements, where numpy's per-call overhead dominates
        vals = p.tolist()
        # a sum is finite only if every term is; the element test only when it is not
        if not math.isfinite(sum(vals)) and not all(map(math.isfinite, vals)):
            raise ValueError(f"pivots must be finite, got {p!r}")
        if not positive_definite:
            return False
        pmin = min(vals)
        return pmin >= self._floor and pmin >= self.params.rcond_min * max(vals)

    def update(self, pivots: Any, positive_definite: bool = True) -> bool:
        """Check this sample and update the freeze/resume decision.

        Returns
        -------
        bool
            ``estimating``: False from the first non-identifiable sample until
            ``resume_after`` consecutive identifiable samples.
        """
        ok = self.check(pivots, positive_definite)
        self._identifiable = ok
        if not ok:
            self._run = 0
            self._estimating = False
        else:
            self._run += 1
            if not self._estimating and self._run >= self.params.resume_after:
                self._estimating = True
        return self._estimating

    @property
    def identifiable(self) -> bool:
        """Result of the last check."""
        return self._identifiable

    @property
    def estimating(self) -> bool:
        """True while new estimates may be used (not frozen)."""
        return self._estimating

    def get_state(self) -> dict[str, Any]:
        """State as a dict."""
        return {"identifiable": self._identifiable, "estimating": self._estimating, "run": self._run}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`."""
        run = int(state["run"])
        if run < 0:
            raise ValueError(f"state['run'] must be >= 0, got {run}")
        self._identifiable = bool(state["identifiable"])
        self._estimating = bool(state["estimating"])
        self._run = run
