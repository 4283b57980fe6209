"""Supervisor part: the model in use, its Kalman filter and its predictive law.

:class:`ModelInUse` holds the ARX model the controller uses (order ``k``,
``a``, ``b``), the Kalman filter on its observer canonical form and the
receding-horizon law built on it (the paper, section 2.2, eqs. 9-10, or GPC
with ``control_horizon > 1``).  Whenever the model changes:

* with ``increment_model`` the identified ``A(q) y = B'(q) du`` is used as
  the plain ARX model ``A(q) y = B'(q) (1 - q^-1) u`` of order ``k + 1``
  (``a`` padded with a zero): a constant correction has no modelled effect;
* the Kalman state is rebuilt exactly from the last outputs and inputs of the
  data history (the filter of an exact ARX model is dead-beat), with the
  equation-error variance ``s2 = (1 - lambda) J_k`` from the identifier's loss;
* the law is rebuilt and checked: closed loop of model and law stable with
  ``stability_margin`` (only with ``supervise_transient`` and
  ``stability_check``) and a non-zero step response; a model that fails has no
  law (``ok`` False);
* the two-step forecast of the model on the measured past
  (:class:`controller.forecast.ArxForecaster`, the ``y_pred2_arx`` output) is
  set to it.
"""
from __future__ import annotations

import numpy as np

from controller.estimation import DataHistory, Estimator
from controller.forecast import ArxForecaster
from controller.identification import read_only
from controller.parameters import ControllerParameters
from controller.part import Part
from controller.predictive import KalmanFilter, PredictiveLaw, arx_to_observer_ss

__all__ = ["ModelInUse"]


class ModelInUse(Part):
    """The model in use, its Kalman filter and law (see the module docstring).

    Parameters
    ----------
    p : ControllerParameters
    history : DataHistory
        Outputs and inputs from which the Kalman state is rebuilt.
    estimator : Estimator
        Source of the estimates (``estimator.ident``).

    Attributes
    ----------
    order : int
        Order ``k`` of the model in use.
    a, b : ndarray, shape (n_max,)
        Its coefficients (0 beyond ``k``); read-only, replaced (never
        modified) on a model change.
    ok : bool
        It passed the check and has a law.
    validated : bool
        It has been in control (mode 1).
    since_renewal : int
        Samples since it was last renewed.
    kf : KalmanFilter
        State estimate on its observer form.
    law : PredictiveLaw or None
        The law (derived from the model: not part of the state).
    forecaster : ArxForecaster
        Two-step forecast of the model on u (derived from the model: not part
        of the state).
    """

    FIELDS = ("order", "a", "b", "ok", "validated", "since_renewal")
    BLOCKS = ("kf",)

    def __init__(self, p: ControllerParameters, history: DataHistory,
                 estimator: Estimator) -> None:
        self._p = p
        self._lam = p.forgetting
        self._history = history
        self._estimator = estimator
        self.order = p.n_init
        self.a = read_only(np.zeros(p.n_max))
        self.b = read_only(np.zeros(p.n_max))
        self.ok = False
        self.validated = False
        self.since_renewal = 0
        self.kf = KalmanFilter(1, p_init=p.kalman_reset)
        self.law: PredictiveLaw | None = None
        self.forecaster = ArxForecaster()

    def use_estimate(self, order: int) -> None:
        """Make the identifier's current ARX(order, order-1) estimate the model in use."""
        a, b = self._estimator.ident.theta(order)
        self.use(order, a, b)

    def use(self, order: int, a: np.ndarray, b: np.ndarray) -> None:
        """Make ARX(order) ``(a, b)`` (shapes (order,)) the model in use; rebuild filter and law."""
        p = self._p
        self.since_renewal = 0
        self.order = order
        a_new = np.zeros(p.n_max)
        b_new = np.zeros(p.n_max)
        a_new[:order] = a
        b_new[:order] = b
        self.a, self.b = read_only(a_new), read_only(b_new)
        if p.increment_model:
            # A(q) y = B'(q) (1 - q^-1) u : order k + 1, a padded with 0
            a_u = np.concatenate((a, [0.0]))
            b_u = np.concatenate((b, [0.0])) - np.concatenate(([0.0], b))
        else:
            a_u, b_u = a, b
        self.forecaster.set_model(a_u, b_u)
        A, B, C = arx_to_observer_ss(a_u, b_u)
        # s2 = (1 - lambda) J_k: the equation-error variance of the estimate
        s2 = max((1.0 - self._lam) * self._estimator.ident.loss(order), 1e-12)
        self.kf.set_model(A, B, C, noise_var=s2)
        self.rebuild_state()
        try:
            law = PredictiveLaw(A, B, C, p.horizon, p.control_weight, p.control_horizon,
                                p.relative_weight)
            # the stability check belongs to the transient supervision: without it the
            # law is used whatever its closed-loop poles (the unsupervised baseline)
            ok = bool(law.g.any()) and (not p.supervise_transient or not p.stability_check
                                          or law.is_stable(p.stability_margin))
        except ValueError:
            law, ok = None, False
        self.law = law if ok else None
        self.ok = ok
        self.validated = False

    def renew(self, accepted: int, first: bool, estimating: bool, event: bool) -> None:
        """Renew the model in use: at the first sample, and while estimating on an order
        change, a move event or every ``model_interval`` samples."""
        if first:
            self.use_estimate(accepted)
        elif estimating:
            self.since_renewal += 1
            if (accepted != self.order or self.since_renewal >= self._p.model_interval
                    or event):
                self.use_estimate(accepted)

    def forecast2(self, u: float) -> float:
        """``y_pred2_arx`` without the mean: ``yhat(t+2|t)`` of the model on the measured
        past (history up to ``y_c(t)``, ``u(t-1)``), ``u(t+1) = u(t) = u`` (V)."""
        h = self._history
        return self.forecaster.forecast(h.y, h.u, u)

    def rebuild_state(self) -> None:
        """Kalman state rebuilt exactly from the last outputs and inputs of the history."""
        n = self.kf.n
        h = self._history
        self.kf.rebuild_from_history(h.y[-n:], h.u[-(n - 1):] if n > 1 else [0.0])

    def _restored(self) -> None:
        # the law is a deterministic function of the model in use (kf.A, kf.B, kf.C)
        p = self._p
        self.law = None
        if self.kf.has_model:
            # the forecaster's model is the model in use on u, as use() sets it
            k = self.order
            a_k, b_k = self.a[:k], self.b[:k]
            if p.increment_model:
                a_k, b_k = (np.concatenate((a_k, [0.0])),
                            np.concatenate((b_k, [0.0])) - np.concatenate(([0.0], b_k)))
            self.forecaster.set_model(a_k, b_k)
        if self.ok and self.kf.has_model:
            self.law = PredictiveLaw(self.kf.A, self.kf.B, self.kf.C, p.horizon,
                                     p.control_weight, p.control_horizon, p.relative_weight)
