"""The supervisory adaptive controller (paper sections 2.2, 2.3 and 3.2).

Composition, one call of :meth:`SupervisoryAdaptiveController.step` per sample:

1. **Measurement mean** (eq. 11, or its exponentially weighted variant):
   ``M(t)`` from ``y`` alone; the modelling and the state estimation use
   ``y_c = y - M`` (``supervise_mean``).  With the mean-step detector
   (``mean_step_threshold``, see 7.) ``M = offset + mean(y - offset)``, the
   offset being the sum of the detected steps (0 without a step: eq. (11)
   exactly).
2. **Events and direction**: a change of ``direction`` or of ``u_ref`` is a
   move event (it opens the estimation window); a reversal of the travel
   direction (``DirectionChange``) is a known abrupt change.
3. **Reference rule**: an optional moving average of ``u_ref`` over
   ``shaping_samples`` samples (a step becomes a ramp: for a given motion
   delay, the constant acceleration is the one with the least rigid-body
   acceleration energy), then eq. (15)
   ``u_s(t) = u_s(t-1) + a_s (u_r(t) - u_s(t-1))``.
4. **Model in use**: order ``k`` accepted by the order selector (F-tests and
   the ``N_f`` rule), coefficients from the DDS identifier.  With
   ``increment_model`` the identifier models ``y`` on the input increments
   ``du(t) = u(t) - u(t-1)`` (the accelerometer sees no constant command:
   ``B(1) = 0``); the model ``A(q) y = B'(q) du`` is used for control as the
   plain ARX model ``A(q) y = B'(q) (1 - q^-1) u`` of order ``k + 1`` (``a``
   padded with a zero), so a constant correction has exactly no modelled
   effect and the law cannot drift.
5. **State estimate**: Kalman filter of :mod:`controller.predictive` (output
   noise form: ARX equation error on the first state, ``Q = s2 e1 e1^T``,
   ``R = 0``; ``s2`` from the identifier's loss, ``s2 = (1 - lambda) J_k``).
   Whenever the model in use changes the state is rebuilt exactly from the
   last ``n`` outputs and inputs (the filter of an exact ARX model is
   dead-beat); on an abrupt change ``P = kalman_reset * I`` (paper 3.2).
6. **Predictive law** (eq. 10, or GPC with ``control_horizon > 1``) with the
   reference ``u_s`` in the free response, weight absolute or relative to the
   model's gain; ``u = sat(u_s + u_c)`` in ``[u_min, u_max]``.
7. **Supervision**:

   * stuck measurement (``stuck_samples``, 0 = off): ``y(t) == y(t-1)``
     bit-exactly for ``stuck_samples`` consecutive samples (impossible for a
     sensor with noise) declares the measurement stuck.  Until ``y`` moves
     again and for a hold-off of ``n_max + 3`` samples after that (the
     history depth, so no frozen sample is left in the regressors or in the
     Kalman rebuild): estimation frozen (estimator saved, identifier not
     run), no change tests, the measurement mean not updated, the model in
     use held, the Kalman filter predicting only, ``u = u_s`` and
     ``mode = 0``.  At its end the Kalman state is rebuilt exactly from the
     history and ``mode = 1`` resumes at once if the held model was in
     control when the fault began (else the transient mode runs).
     Exposed as :attr:`SupervisoryAdaptiveController.measurement_stuck`.
     The samples of a communication step of several sample periods
     (:meth:`SupervisoryAdaptiveController.step_held`, inputs held by the
     master) are supervised the same way: held values are not measurements.
   * measurement-mean step (``mean_step_threshold``, 0 = off): the
     cumulative mean of eq. (11) cannot follow a step of the sensor bias
     (after 12 s it still lacks half of it).  *Quiet* samples are those at
     least ``mean_step_quiet`` samples after a move event (the vibration of
     the move has settled); ``Q`` is the mean of ``y`` over the quiet samples
     since the last step.  Each time the last ``mean_step_window`` samples
     are all quiet, their mean ``m_W`` is compared with ``Q``: a step is
     declared when ``|m_W - Q| > mean_step_threshold``.  Reaction: the
     offset of ``M`` takes the step ``m_W - Q`` (the samples since the last
     move event, which entered the mean with the step, are corrected by the
     same amount), the ``y_c`` history is shifted by it, ``Q = m_W``; the
     data of the estimation window since the last move event were off by
     the step, so the estimator of before that window (snapshot taken at the
     event) is restored and its model put in use, the Kalman covariance
     reset and the transient mode entered.  It covers a step between a move
     event and the quiet window after it (the scenario's case: the step 50
     ms into a move); one during a quiet window is found by the window after
     it.  Flagged in the step's ``abrupt_change`` output.
   * estimation runs only inside the estimation window after a move event
     (``estimation_window``; 0 = always) and while the data are identifiable
     (``supervise_identifiability``: information matrix positive definite and
     informative, :class:`controller.monitors.IdentifiabilityMonitor`).  When
     estimation stops, the estimator's information (factorisation, order
     sums, order rule) is saved; when it resumes, it is restored with
     regressors rebuilt from the controller's own data history, so the
     samples in between (closed-loop data without information) never enter
     the model.  Outside the window the identifier is not run at all; inside
     it, while frozen for lack of information, it runs as the excitation
     probe of the identifiability check.  The model in use is held.
   * abrupt changes (``supervise_change``): residual variance F-test (eqs.
     12-13), CUSUM (eq. 14) on the standardised residual of the highest
     order, and the ``direction`` input.  Reaction: Kalman covariance reset
     and the transient mode.
   * direction memory (``direction_memory``): for each travel direction the
     estimator (factorisation, order sums, order-rule state), the model in
     use and the residual statistics of the change detectors are kept; on a
     reversal those of the new direction are restored (if that direction was
     seen before), with the current data history.  A restored model that was
     in control before needs no transient; otherwise the transient mode runs.
   * transient mode (``supervise_transient``, ``mode = 0``): ``u = u_s`` only.
     Entered at start-up, on a detected abrupt change, on a reversal without
     a stored model (or with one that never was in control), when the
     stability check of a new model fails, and on divergence (the correction
     held at ``correction_limit`` for ``correction_run`` samples).  It ends
     when (a) at least ``transient_min_samples`` samples have passed, (b) the
     exponentially weighted energy (memory 32 samples) of the two-step
     prediction error ``y_c(t) - yhat(t|t-2)`` is below
     ``transient_error_ratio`` times that of ``y_c`` (on noise alone the
     ratio is above 1, so the test needs a model that predicts the
     vibration) or, when the transient began in mode 1, below
     ``transient_noise_ratio`` times the noise floor ``(1 + a_1^2) sigma^2``
     of an adequate model's two-step error ``e(t) - a_1 e(t-1)`` (``sigma^2``:
     the residual variance when the transient began; this ends the
     transient of a false alarm in a quiet phase, where the ratio test
     cannot pass), and (c) the closed loop of model and law is stable with
     margin ``stability_margin``; or after ``transient_max_samples`` samples
     if (c) holds.
   * stability check: each time the law is rebuilt, the eigenvalues of
     model + law (``PredictiveLaw.is_stable``); a failure sends the
     controller to mode 0 with ``u_c = 0`` until a model passes.
   * the model in use is renewed every ``model_interval`` samples while
     estimating (and at once on an order change or a move event); in between
     the Kalman filter runs on the held model.

Step outputs (dict keyed by the FMU output names, :data:`OUTPUT_NAMES`):

=================  =========================  ===============================
key                type / shape               meaning
=================  =========================  ===============================
``u``              float (V)                  command ``sat(u_s + u_c)``
``u_s``            float (V)                  reference after eq. (15)
``u_c``            float (V)                  control command (``u - u_s``)
``order``          int                        accepted model order in use
``order_test``     int                        order the F-tests indicate now
``a``              ndarray (n_max,)           ``a[i]`` = the contract's
                                              ``a[i+1]``, 0 beyond the order
``b``              ndarray (n_max,)           ``b[i]`` = ``b[i]`` (on ``du``
                                              with ``increment_model``)
``loss``           ndarray (n_max,)           ``loss[i]`` = windowed RSS
                                              ``R_{i+1}(t, N)`` (V^2)
``residual``       float (V)                  a-priori residual, order n_max
``y_pred2``        float (V)                  ``yhat(t+2|t)`` (mean included)
``noise_mean``     float (V)                  measurement mean (0 if off)
``identifiable``   bool                       identifiability holds
``estimating``     bool                       estimation running
``abrupt_change``  bool                       change detected / signalled
``variance_ratio`` float                      F-test statistic f (eq. 13)
``cusum_high``     float                      S_H (eq. 14, standardised)
``cusum_low``      float                      S_L (eq. 14, standardised)
``mode``           int                        0 transient, 1 adaptive
=================  =========================  ===============================

The arrays are fresh copies (safe to keep).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.change import Cusum, DirectionChange, ReferenceSmoother, VarianceChangeDetector
from controller.identification import DDSIdentifier, read_only
from controller.monitors import CumulativeMean, ExponentialMean, IdentifiabilityMonitor
from controller.order import OrderSelector
from controller.parameters import ControllerParameters
from controller.predictive import KalmanFilter, PredictiveLaw, arx_to_observer_ss

__all__ = ["SupervisoryAdaptiveController", "OUTPUT_NAMES", "ARRAY_OUTPUTS"]

#: Names of the entries of the dict returned by ``step`` (FMU outputs).
OUTPUT_NAMES: tuple[str, ...] = (
    "u", "u_s", "u_c", "order", "order_test", "a", "b", "loss", "residual",
    "y_pred2", "noise_mean", "identifiable", "estimating", "abrupt_change",
    "variance_ratio", "cusum_high", "cusum_low", "mode",
)
#: Outputs that are arrays of length ``n_max``.
ARRAY_OUTPUTS: tuple[str, ...] = ("a", "b", "loss")

_STATE_VERSION = "SupervisoryAdaptiveController-state-3"   # 3: + tr_floor, transient_noise_ratio
#: Memory (samples) of the energies of the transient-end test.
_TEST_MEMORY = 32.0
#: Samples of the residual standard deviation estimate used by the CUSUM scale.
_SCALE_MEMORY = 200.0


class SupervisoryAdaptiveController:
    """Supervisory adaptive vibration controller (see the module docstring).

    Parameters
    ----------
    params : ControllerParameters, optional
        Parameters; if omitted they are built from ``**parameters`` (the FMU
        parameter names).  If both are given, ``parameters`` override.

    Raises
    ------
    TypeError, ValueError
        Invalid parameters (the message names the parameter, the value and
        the allowed range).
    """

    def __init__(self, params: ControllerParameters | None = None, **parameters: Any) -> None:
        if params is None:
            params = ControllerParameters.from_mapping(parameters)
        elif parameters:
            params = params.replace(**parameters)
        if not isinstance(params, ControllerParameters):
            raise TypeError(f"params must be a ControllerParameters, got {type(params).__name__}")
        self.params = p = params
        self._n = p.n_max
        self._lam = p.forgetting
        self.ident = DDSIdentifier(p.n_max, p.forgetting, p.info_init)
        self.order_sel = OrderSelector(
            n_max=p.n_max, n_init=p.n_init, order_window=p.order_window,
            order_confidence=p.order_confidence,
            order_persistence=1)   # the F-test indication; acceptance rule below
        self.mean = (CumulativeMean() if p.noise_mean_forgetting >= 1.0
                     else ExponentialMean(p.noise_mean_forgetting))
        self.ident_mon = IdentifiabilityMonitor(info_init=p.info_init)
        self.var_det = VarianceChangeDetector(p.change_window_1, p.change_window_2, p.change_f_alpha)
        self.cusum = Cusum(p.cusum_delta, p.cusum_h)
        self.dir_change = DirectionChange()
        self.smoother = ReferenceSmoother(p.smoothing)
        nk = p.n_max + 1  # state dimension of the largest model in use
        self.kf = KalmanFilter(1, p_init=p.kalman_reset)
        self._law: PredictiveLaw | None = None
        # histories (newest last) of y_c and applied u, for the state rebuild
        self._hlen = nk + 2
        self._yh = [0.0] * self._hlen
        self._uh = [0.0] * self._hlen
        self._wh = [0.0] * self._hlen   # identifier inputs (du or u), newest last
        self._ident_stale = False       # identifier skipped samples (regressors out of date)
        self._t = -1
        self._u_prev = 0.0          # u(t-1) applied
        self._u_ref_prev = 0.0
        self._dir_prev = 0
        self._since_event = 10 ** 9  # samples since the last move event
        self._est_saved: dict[str, Any] | None = None   # estimator snapshot while frozen
        self._estimating = False
        self._identifiable = False
        self._mem: dict[str, dict[str, Any]] = {}      # per-direction memory ("+1", "-1")
        self._dir_key = ""           # direction whose data the estimator holds
        # model in use
        self._order = p.n_init
        self._acc_order = p.n_init   # order accepted by the order-change rule
        self._streak_dir = 0
        self._streak_count = 0
        self._streak_target = p.n_init
        self._a = read_only(np.zeros(p.n_max))   # replaced (not modified) on a model change
        self._b = read_only(np.zeros(p.n_max))
        self._model_ok = False       # the model in use passed the stability check
        self._model_validated = False  # the model in use has been in control (mode 1)
        # transient-mode bookkeeping
        self._mode = 0
        self._since_change = 0
        self._e2 = 0.0               # EW energy of the 2-step prediction error
        self._ey = 0.0               # EW energy of y_c
        self._pred = [0.0, 0.0]      # [yhat(t+1|t-1), yhat(t+2|t)] after a step
        self._res_var = 0.0          # EW variance of the residual (CUSUM scale)
        self._res_count = 0
        self._abrupt = False
        self._tr_floor = 0.0         # residual variance when the transient began (V^2)
        self._shape_buf = [0.0] * p.shaping_samples   # u_ref history of the pre-filter
        self._shape_pos = 0
        self._shape_sum = 0.0
        self._shape_count = 0
        self._since_model = 0        # samples since the model in use was renewed
        self._sat_run = 0            # consecutive samples with |u_c| at correction_limit
        self._noise_mean = 0.0
        self._residual = 0.0
        self._u_s = 0.0
        self._u_c = 0.0
        # stuck-measurement monitor (stuck_samples)
        self._y_raw_prev = 0.0       # y(t-1) as received (valid once _t >= 1)
        self._same_run = 0           # consecutive samples with y(t) == y(t-1) exactly
        self._stuck = False          # measurement declared stuck (incl. the hold-off after it)
        self._stuck_hold = 0         # samples of hold-off left after the measurement moved
        self._stuck_resume = False   # the model in use was in control when the fault began
        # measurement-mean step detector (mean_step_threshold)
        self._q_buf = [0.0] * p.mean_step_window   # last quiet samples of y (ring)
        self._q_pos = 0
        self._q_run = 0              # consecutive quiet samples (since the last event/restart)
        self._q_sum = 0.0            # running sum of _q_buf
        self._q_sq = 0.0             # running sum of squares of _q_buf
        self._q_level = 0.0          # mean of y over the quiet samples since the last restart
        self._q_count = 0
        self._mean_step = False      # a step was detected on this sample
        self._pre_event: dict[str, Any] | None = None   # estimator at the last move event
        self._mean_offset = 0.0      # sum of the detected mean steps (V)
        # True only inside step_held (never between calls, so not part of the state)
        self._held = False

    # ------------------------------------------------------------------ helpers
    def _estimator_state(self) -> dict[str, Any]:
        """Snapshot of the estimation (identifier + order selector), data history excluded."""
        return {"ident": self.ident.get_state(), "order": self.order_sel.get_state(),
                "accept": [self._acc_order, self._streak_dir, self._streak_count,
                           self._streak_target]}

    def _restore_estimator(self, snap: dict[str, Any]) -> None:
        """Restore an estimator snapshot with the regressors of the current data history.

        Called in a step before the identifier's update of that step: the
        regressor is ``phi = [z(t); .]`` and the last one ``[z(t-1); y(t-1)]``
        with ``z(t) = [y(t-1), w(t-1), ..., y(t-n), w(t-n)]`` (``w`` = the
        identifier's input, ``du`` or ``u``), built from the controller's own
        histories, so the identifier need not run while estimation is frozen.
        """
        n = self._n
        yh, wh = self._yh, self._wh
        phi = np.zeros(2 * n + 1)
        last = np.zeros(2 * n + 1)
        for i in range(n):
            phi[2 * i] = yh[-2 - i]        # y(t-1-i)
            phi[2 * i + 1] = wh[-1 - i]    # w(t-1-i)
            last[2 * i] = yh[-3 - i]       # y(t-2-i)
            last[2 * i + 1] = wh[-2 - i]   # w(t-2-i)
        last[2 * n] = yh[-2]               # y(t-1)
        st = dict(snap["ident"])
        st["phi"] = phi
        st["phi_last"] = last
        st["t"] = self._t - 1
        self.ident.set_state(st)
        self._ident_stale = False
        if "order" in snap:
            self.order_sel.set_state(snap["order"])
            (self._acc_order, self._streak_dir, self._streak_count,
             self._streak_target) = (int(v) for v in snap["accept"])

    def _set_model(self, order: int) -> None:
        """Take the identifier's estimate of ``order`` as the model in use."""
        a, b = self.ident.theta(order)
        self._set_model_coeffs(order, a, b)

    def _set_model_coeffs(self, order: int, a: np.ndarray, b: np.ndarray) -> None:
        """Make ARX(order) ``(a, b)`` the model in use; rebuild Kalman state and law."""
        p = self.params
        self._since_model = 0
        self._order = order
        # new read-only arrays (never modified in place): step() returns them
        # without a copy, and an output kept from an earlier step stays valid
        a_new = np.zeros(p.n_max)
        b_new = np.zeros(p.n_max)
        a_new[:order] = a
        b_new[:order] = b
        self._a, self._b = read_only(a_new), read_only(b_new)
        if p.increment_model:
            # A(q) y = B'(q) (1 - q^-1) u : order k + 1, a padded with 0
            a_u = np.concatenate((a, [0.0]))
            b_u = np.concatenate((b, [0.0])) - np.concatenate(([0.0], b))
        else:
            a_u, b_u = a, b
        A, B, C = arx_to_observer_ss(a_u, b_u)
        n = A.shape[0]
        s2 = max((1.0 - self._lam) * self.ident.loss(order), 1e-12)
        self.kf.set_model(A, B, C, noise_var=s2)
        self.kf.rebuild_from_history(self._yh[-n:], self._uh[-(n - 1):] if n > 1 else [0.0])
        try:
            law = PredictiveLaw(A, B, C, p.horizon, p.control_weight, p.control_horizon,
                                p.relative_weight)
            # the stability check belongs to the transient supervision: without it the
            # law is used whatever its closed-loop poles (the unsupervised baseline)
            ok = bool(law.g.any()) and (not p.supervise_transient
                                          or law.is_stable(p.stability_margin))
        except ValueError:
            law, ok = None, False
        self._law = law if ok else None
        self._model_ok = ok
        self._model_validated = False

    def _accept_order(self, k_test: int) -> None:
        """Order-change rule (section 2.3): accept a new order only after a run of
        consistent F-test indications, ``order_persistence`` samples for an increase,
        ``order_persistence_down`` for a decrease; the accepted order is the most
        conservative indication of the run (smallest increase, largest decrease)."""
        p = self.params
        k = self._acc_order
        if not p.supervise_order:
            self._acc_order = k_test
            return
        if k_test == k:
            self._streak_dir = 0
            self._streak_count = 0
            self._streak_target = k
            return
        d = 1 if k_test > k else -1
        if d == self._streak_dir:
            self._streak_count += 1
            self._streak_target = (min(self._streak_target, k_test) if d > 0
                                   else max(self._streak_target, k_test))
        else:
            self._streak_dir = d
            self._streak_count = 1
            self._streak_target = k_test
        need = p.order_persistence if d > 0 else p.order_persistence_down
        if self._streak_count >= need:
            self._acc_order = self._streak_target
            self._streak_dir = 0
            self._streak_count = 0

    def _enter_transient(self) -> None:
        if self.params.supervise_transient:
            if self._mode == 1:
                # the noise floor of the end test: the residual variance so far
                self._tr_floor = self._res_var
            self._mode = 0
            self._since_change = 0
            self._e2 = 0.0
            self._ey = 0.0

    def _update_stuck(self, y: float) -> bool:
        """Stuck-measurement monitor; returns True on the sample the supervision ends.

        Rule: the measurement is *stuck* once ``y(t) == y(t-1)`` (bit-exact) has
        held for ``stuck_samples`` consecutive samples (a sensor with noise
        never repeats a value; with a quantising converter choose
        ``stuck_samples`` above the longest run of equal codes at rest).  The
        supervision lasts while the run goes on and then for a hold-off of
        ``len(history)`` = ``n_max + 3`` samples after ``y`` moves again, so
        that no frozen sample is left in the regressors or in the data from
        which the Kalman state is rebuilt.  While it lasts: estimation frozen
        (estimator saved as for lack of information, the identifier not run),
        no change tests, the measurement mean not updated, the model in use
        held, the Kalman filter predicting only, ``u = u_s`` and ``mode = 0``.
        On its end the Kalman state is rebuilt from the history and the
        controller returns to ``mode = 1`` at once if the model in use was in
        control when the fault began (it is the same model), else it runs the
        transient mode.
        """
        p = self.params
        if self._held:
            # a sample of a communication step of several samples (step_held): the
            # inputs are held copies, not measurements; supervised as a stuck one
            self._y_raw_prev = y
            self._same_run = 0
            if not self._stuck:
                self._stuck = True
                self._stuck_resume = self._mode == 1 and self._model_validated
            self._stuck_hold = self._hlen
            return False
        if p.stuck_samples == 0 and not self._stuck:
            return False
        if self._t > 0 and y == self._y_raw_prev:
            self._same_run += 1
        else:
            self._same_run = 0
        self._y_raw_prev = y
        if p.stuck_samples and self._same_run >= p.stuck_samples:
            if not self._stuck:
                self._stuck = True
                self._stuck_resume = self._mode == 1 and self._model_validated
            self._stuck_hold = self._hlen
            return False
        if not self._stuck:
            return False
        self._stuck_hold -= 1
        if self._stuck_hold > 0:
            return False
        self._stuck = False
        if self._stuck_resume and self._model_ok:
            self._mode = 1
        else:
            self._enter_transient()
            if not self.params.supervise_transient:
                self._mode = 1
        return True

    def _mean_step_test(self, y: float, m: float, event: bool) -> float:
        """Step detector of the measurement mean; returns the (possibly restarted) mean."""
        p = self.params
        self._mean_step = False
        # quiet: at least mean_step_quiet samples after the last move event (the event
        # counter is updated later in the step; it counts samples since the event)
        if event or self._since_event + 1 < p.mean_step_quiet or self._t == 0:
            self._q_run = 0
            return m
        W = p.mean_step_window
        buf, pos = self._q_buf, self._q_pos
        if self._q_run == 0:
            self._q_sum = 0.0
            self._q_sq = 0.0
        old = buf[pos] if self._q_run >= W else 0.0
        self._q_sum += y - old
        self._q_sq += y * y - old * old
        buf[pos] = y
        self._q_pos = (pos + 1) % W
        self._q_run += 1
        if self._q_run < W:
            return m
        if self._q_run % W == 0:
            # re-sum exactly once per window so that rounding cannot accumulate
            self._q_sum = math.fsum(buf)
            self._q_sq = math.fsum(v * v for v in buf)
        mw = self._q_sum / W
        if self._q_count == 0:
            self._q_level, self._q_count = mw, W
            return m
        d = abs(mw - self._q_level)
        # standard error of the window mean from the window's own spread: a decaying
        # vibration (or an unannounced pulse) has a large spread, a bias step none
        var_w = max(self._q_sq / W - mw * mw, 0.0)
        if d > p.mean_step_threshold and d * d * W > p.mean_step_z ** 2 * var_w:
            self._mean_step = True
            step = mw - self._q_level
            # M = offset + mean of (y - offset): the offset takes the step; the samples
            # since the last move event (where the step lies) entered the mean with it
            self._mean_offset += step
            st = self.mean.get_state()
            k = max(int(st["k"]), 1)
            st["mean"] = st["mean"] - step * min(self._since_event + 1, k) / k
            self.mean.set_state(st)
            # the history (all inside the quiet window, after the step) on the new mean
            if p.supervise_mean:
                self._yh = [v - step for v in self._yh]
            self._q_level, self._q_count = mw, W
            self._q_run = 0
            return self._mean_offset + st["mean"]
        # quiet level: mean over the quiet windows since the last restart
        self._q_count += 1
        self._q_level += (y - self._q_level) / self._q_count
        return m

    @property
    def mean_offset(self) -> float:
        """Sum of the measurement-mean steps detected so far (V; see ``mean_step_threshold``)."""
        return float(self._mean_offset)

    @property
    def measurement_stuck(self) -> bool:
        """True while the stuck-measurement supervision is active (see ``stuck_samples``)."""
        return bool(self._stuck)

    # ------------------------------------------------------------------- step
    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        """Process one sample and return the command and all outputs.

        Parameters
        ----------
        y : float
            Measured vibration ``y(t)`` (V).
        u_ref : float
            Reference command ``u_ref(t)`` of the motion program (V).
        direction : int
            Direction of travel (+1, -1, 0 at rest).

        Returns
        -------
        dict
            See :data:`OUTPUT_NAMES` and the module docstring (shapes, units).
            ``u`` is applied over the next sample interval.  The arrays ``a``
            and ``b`` are read-only snapshots of the model in use (a new
            array when the model changes), ``loss`` a read-only snapshot of
            the window losses (a new array after each order-test update).

        Raises
        ------
        ValueError
            Non-finite ``y`` or ``u_ref``, or ``direction`` not in {-1, 0, 1}
            (the state is left unchanged).
        """
        # validate everything before touching the state (the FMU adapter skips a bad
        # sample on ValueError and relies on the state being unchanged)
        try:
            yf = float(y)
            uf = float(u_ref)
        except (TypeError, ValueError):
            raise ValueError(f"y and u_ref must be finite real numbers, got y={y!r}, "
                             f"u_ref={u_ref!r}") from None
        if not (math.isfinite(yf) and math.isfinite(uf)):
            raise ValueError(f"y and u_ref must be finite, got y={y!r}, u_ref={u_ref!r}")
        try:
            bad_dir = isinstance(direction, bool) or direction not in (-1, 0, 1)
        except TypeError:   # e.g. an array
            bad_dir = True
        if bad_dir:
            raise ValueError(f"direction must be -1, 0 or 1, got {direction!r}")
        p = self.params
        y = yf
        u_ref = uf
        direction = int(direction)
        self._t += 1

        # 0. stuck-measurement monitor: a real (noisy) sensor never repeats a value
        #    exactly; stuck_samples consecutive exact repeats declare it stuck
        released = self._update_stuck(y)
        stuck = self._stuck

        # a move event: the direction or the reference changed this sample
        event = direction != self._dir_prev or u_ref != self._u_ref_prev

        # 1. measurement mean (eq. 11); a stuck measurement is kept out of it
        self._mean_step = False
        off = self._mean_offset
        m = off + (self.mean.value if stuck else self.mean.update(y - off))
        if p.mean_step_threshold > 0.0 and not stuck:
            m = self._mean_step_test(y, m, event)
        if p.supervise_mean:
            self._noise_mean = m
            yc = y - m
        else:
            self._noise_mean = 0.0
            yc = y
        self._yh.append(yc)
        del self._yh[0]

        # 2. events, direction
        reversal = self.dir_change.update(direction)
        if event:
            self._since_event = 0
        else:
            self._since_event += 1
        self._dir_prev = direction
        self._u_ref_prev = u_ref
        abrupt = False
        restored = False
        if reversal and (p.direction_memory or p.supervise_change):
            new_key = str(direction)
            if p.direction_memory:
                # keep what was learned for the old direction, start from the new one's
                snap = self._est_saved if self._est_saved is not None else self._estimator_state()
                self._mem[self._dir_key] = {"est": snap, "a": self._a.copy(), "b": self._b.copy(),
                                            "order": self._order,
                                            "validated": self._model_validated,
                                            "var_det": self.var_det.get_state(),
                                            "cusum": self.cusum.get_state(),
                                            "res": [self._res_var, self._res_count]}
                if new_key in self._mem:
                    mem = self._mem[new_key]
                    if self._est_saved is not None:
                        self._est_saved = mem["est"]
                    else:
                        self._restore_estimator(mem["est"])
                    # the residual statistics of that direction (change detectors' reference)
                    self.var_det.set_state(mem["var_det"])
                    self.cusum.set_state(mem["cusum"])
                    self._res_var = float(mem["res"][0])
                    self._res_count = int(mem["res"][1])
                    restored = True
            self._dir_key = new_key
            if p.supervise_change:
                abrupt = True
        elif direction != 0 and self._dir_key == "":
            self._dir_key = str(direction)

        # 3. reference rule: moving-average pre-filter (shaping_samples), then eq. (15)
        L = p.shaping_samples
        if L > 1:
            buf = self._shape_buf
            pos = self._shape_pos
            self._shape_sum += u_ref - buf[pos]
            buf[pos] = u_ref
            self._shape_pos = (pos + 1) % L
            self._shape_count += 1
            if self._shape_count >= 4 * L:
                # re-sum exactly now and then so that rounding cannot accumulate
                self._shape_sum = math.fsum(buf)
                self._shape_count = 0
            u_r = self._shape_sum / L
        else:
            u_r = u_ref
        u_s = self.smoother.update(u_r)

        # 4a. estimation on/off: window after move events, identifiability
        if self._since_event == 0 and p.mean_step_threshold > 0.0:
            # the estimator before this move's estimation window (mean-step reaction)
            self._pre_event = (self._est_saved if self._est_saved is not None
                               else self._estimator_state())
        in_window = p.estimation_window == 0 or self._since_event < p.estimation_window
        if stuck:
            # a stuck measurement carries no information: estimation frozen, the
            # identifier not run (its regressors are rebuilt on resume)
            ident_ok = False
        elif not in_window:
            # outside the estimation window nothing is estimated: the identifier
            # and the identifiability check wait (regressors rebuilt on resume)
            ident_ok = False
        elif p.supervise_identifiability:
            self.ident_mon.update(self.ident.pivots[: 2 * self._order], self.ident.positive_definite)
            self._identifiable = self.ident_mon.identifiable
            ident_ok = self.ident_mon.estimating
        else:
            self._identifiable = self.ident.positive_definite
            ident_ok = True
        want = in_window and ident_ok
        if want and not self._estimating:
            if self._est_saved is not None:
                self._restore_estimator(self._est_saved)
                self._est_saved = None
            elif self._ident_stale:
                self._restore_estimator({"ident": self.ident.get_state()})
            self._estimating = True
        elif not want and self._estimating:
            self._est_saved = self._estimator_state()
            self._estimating = False

        # 4b. residual of the highest order (a priori, from the last update) and change tests
        res = float(self.ident.residual)
        self._residual = res
        if p.supervise_change and self._estimating:
            # standardised residual for the CUSUM: EW variance estimate
            self._res_count += 1
            g = max(1.0 / self._res_count, 1.0 / _SCALE_MEMORY)
            self._res_var += g * (res * res - self._res_var)
            if self._res_var > 0.0:
                self.cusum.set_scale(math.sqrt(self._res_var))
            f_alarm = self.var_det.update(res)
            c_alarm = self.cusum.update(res) if self._res_count > _SCALE_MEMORY else False
            if (f_alarm or c_alarm) and self._mode == 1:
                abrupt = True
        if self._mean_step:
            abrupt = True
        self._abrupt = abrupt

        # 4c. model in use
        if self._mean_step and self._pre_event is not None:
            # a step of the measurement mean since the quiet level before the last move
            # event: the data of that move's estimation window were off by the step.
            # Back to the estimator of before the window, its model in use, transient.
            snap = self._pre_event
            self.ident.set_state(dict(snap["ident"]))
            self._ident_stale = True
            self._est_saved = snap
            self._estimating = False
            self._set_model(int(snap["accept"][0]))
            self._enter_transient()
        elif restored:
            mem = self._mem[str(direction)]
            if self._estimating:
                self._set_model(self._acc_order)
            else:
                self._set_model_coeffs(int(mem["order"]), mem["a"][: mem["order"]],
                                       mem["b"][: mem["order"]])
            if mem["validated"] and self._model_ok:
                # a model that was in control before: no transient needed
                self._mode = 1
                self._model_validated = True
            else:
                self._enter_transient()
        else:
            if abrupt:
                self._enter_transient()
            if self._t == 0:
                self._set_model(self._acc_order)
            elif self._estimating:
                self._since_model += 1
                k_new = self._acc_order
                if (k_new != self._order or self._since_model >= p.model_interval
                        or self._since_event == 0):
                    self._set_model(k_new)
        if abrupt:
            # paper 3.2: P(s) = P_s * I on an abrupt change (after the model in use is
            # set: a new model's state rebuild sets P = 0)
            self.kf.reset_covariance(p.kalman_reset)

        # 5. state estimate x(t|t); while stuck the filter only predicts (x(t|t-1)),
        #    on the release it is rebuilt exactly from the (clean) history
        if released and self.kf.has_model:
            nk = self.kf.n
            self.kf.rebuild_from_history(self._yh[-nk:], self._uh[-(nk - 1):] if nk > 1 else [0.0])
        elif not stuck:
            self.kf.update(yc)
        x = self.kf.x

        # 6. predictive law
        law = self._law
        u_c = 0.0
        if (p.enable_control and law is not None and not stuck
                and (self._mode == 1 or not p.supervise_transient)):
            u_c = law.control(x, u_s)
            lim = p.correction_limit
            if abs(u_c) >= lim:
                u_c = lim if u_c > 0 else -lim
                self._sat_run += 1
            else:
                self._sat_run = 0
        u = min(max(u_s + u_c, p.u_min), p.u_max)
        u_c = u - u_s
        if self._sat_run >= p.correction_run and p.supervise_transient:
            # divergence: the correction stays at its bound; back to the transient mode
            self._sat_run = 0
            self._enter_transient()

        # two-step prediction yhat(t+2|t) with u(t+1) = u(t); energies of the transient test
        e2 = yc - self._pred[0]           # y(t) - yhat(t|t-2)
        y2 = self.kf.two_step(u)
        self._pred[0] = self._pred[1]
        self._pred[1] = y2
        g = 1.0 / _TEST_MEMORY
        self._e2 += g * (e2 * e2 - self._e2)
        self._ey += g * (yc * yc - self._ey)

        # 7. transient mode end test (not while the measurement is stuck)
        if stuck:
            self._mode = 0
        elif self._mode == 0:
            self._since_change += 1
            if not p.supervise_transient:
                self._mode = 1
            elif self._model_ok and self._since_change >= p.transient_min_samples:
                good = self._ey > 0.0 and self._e2 < p.transient_error_ratio * self._ey
                if not good and p.transient_noise_ratio > 0.0 and self._tr_floor > 0.0:
                    # on data near the noise floor the ratio test cannot pass; the
                    # model is adequate when its 2-step error e(t) - a_1 e(t-1) is
                    # at the noise level: E e2 = (1 + a_1^2) sigma^2
                    a1 = float(self._a[0])
                    good = self._e2 < p.transient_noise_ratio * (1.0 + a1 * a1) * self._tr_floor
                if good or (p.transient_max_samples and self._since_change >= p.transient_max_samples):
                    self._mode = 1
        elif not self._model_ok and p.supervise_transient:
            self._enter_transient()
        if self._mode == 1 and self._model_ok:
            self._model_validated = True

        # 8. estimation with the applied input
        du = u - self._u_prev
        w = du if p.increment_model else u
        if self._estimating:
            self.ident.update(yc, w)
            self.order_sel.update(self.ident.loss_increments)
            self._accept_order(self.order_sel.order_test)
        elif in_window and not stuck:
            # frozen for lack of information: the identifier keeps running as the
            # excitation probe of the identifiability check (its estimates are
            # discarded on resume)
            if self._ident_stale:
                self._restore_estimator({"ident": self.ident.get_state()})
            self.ident.update(yc, w)
        else:
            self._ident_stale = True
        self._wh.append(w)
        del self._wh[0]
        self.kf.predict(u)
        self._uh.append(u)
        del self._uh[0]
        self._u_prev = u
        self._u_s = u_s
        self._u_c = u_c

        return {
            "u": u, "u_s": u_s, "u_c": u_c,
            "order": self._order, "order_test": self.order_sel.order_test,
            "a": self._a, "b": self._b, "loss": self.order_sel.window_losses,
            "residual": res, "y_pred2": y2 + self._noise_mean, "noise_mean": self._noise_mean,
            "identifiable": bool(self._identifiable), "estimating": bool(self._estimating),
            "abrupt_change": bool(abrupt), "variance_ratio": float(self.var_det.statistic),
            "cusum_high": float(self.cusum.high), "cusum_low": float(self.cusum.low),
            "mode": int(self._mode),
        }

    def step_held(self, y: float, u_ref: float, direction: int, samples: int) -> dict[str, Any]:
        """Run ``samples`` samples with the inputs held (a coarse communication step).

        A master whose communication step is ``samples`` sample periods gives
        one value of each input per step, held over it.  Held values are not
        measurements: a held ``y`` is a copy of one sample of a signal that
        vibrates at 20-35 Hz, and the command the master applies is held over
        the step too, so an ARX model fitted to these data would not be a model
        of the plant.  Every sample of such a step is therefore supervised like
        a stuck measurement (see :meth:`_update_stuck`): nothing is estimated
        (identifier, order test, measurement mean and change tests are not
        fed), the model in use is held, the Kalman filter only predicts,
        ``u = u_s`` and ``mode = 0``.  The reference rule (shaping pre-filter
        and eq. (15)) runs at the sample rate, so the reference reaches the
        servo as with one-sample steps.  When one-sample steps resume,
        estimation and control come back after the stuck monitor's hold-off
        of ``n_max + 3`` samples (the history depth: no held value is left in
        the regressors or the Kalman rebuild).  ``samples = 1`` is exactly
        :meth:`step`.

        Parameters
        ----------
        y : float
            Measured vibration at the start of the step (V).
        u_ref : float
            Reference command of the motion program, held over the step (V).
        direction : int
            Direction of travel (+1, -1, 0 at rest), held over the step.
        samples : int
            Number of sample periods of the step, >= 1.

        Returns
        -------
        dict
            The outputs of the last sample of the step (as :meth:`step`).

        Raises
        ------
        ValueError
            ``samples`` not a positive integer, or inputs rejected by
            :meth:`step` (the state is left unchanged).
        """
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
        if samples == 1:
            return self.step(y, u_ref, direction)
        self._held = True
        try:
            out = self.step(y, u_ref, direction)   # validates before any change
            for _ in range(int(samples) - 1):
                out = self.step(y, u_ref, direction)
        finally:
            self._held = False
        return out

    # ------------------------------------------------------------------ state
    _SCALARS: tuple[str, ...] = (
        "_t", "_u_prev", "_u_ref_prev", "_dir_prev", "_since_event", "_estimating",
        "_identifiable", "_dir_key", "_order", "_model_ok", "_model_validated", "_mode",
        "_since_change", "_e2", "_ey", "_tr_floor", "_res_var", "_res_count", "_abrupt", "_sat_run", "_since_model", "_ident_stale", "_acc_order", "_streak_dir", "_streak_count",
        "_streak_target", "_shape_pos", "_shape_sum", "_shape_count",
        "_noise_mean", "_residual", "_u_s", "_u_c",
        "_y_raw_prev", "_same_run", "_stuck", "_stuck_hold", "_stuck_resume",
        "_q_pos", "_q_run", "_q_sum", "_q_sq", "_q_level", "_q_count", "_mean_step", "_mean_offset",
    )
    _PARTS: tuple[str, ...] = ("ident", "order_sel", "mean", "ident_mon", "var_det", "cusum",
                               "dir_change", "smoother", "kf")

    def get_state(self) -> dict[str, Any]:
        """Complete state: nested dict of copies (numpy arrays, floats, ints, bools, str, None).

        Restoring it with :meth:`set_state` (on any instance) continues
        bit-identically; the parameters are part of the state.
        """
        import copy

        st: dict[str, Any] = {"version": _STATE_VERSION, "params": self.params.as_dict()}
        for name in self._PARTS:
            st[name] = copy.deepcopy(getattr(self, name).get_state())
        for name in self._SCALARS:
            st[name[1:]] = getattr(self, name)
        st["yh"] = np.array(self._yh)
        st["uh"] = np.array(self._uh)
        st["wh"] = np.array(self._wh)
        st["pred"] = np.array(self._pred)
        st["shape_buf"] = np.array(self._shape_buf)
        st["a"] = self._a.copy()
        st["b"] = self._b.copy()
        st["est_saved"] = copy.deepcopy(self._est_saved)
        st["pre_event"] = copy.deepcopy(self._pre_event)
        st["q_buf"] = np.array(self._q_buf)
        st["mem"] = copy.deepcopy(self._mem)
        return st

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (parameters included).

        Raises
        ------
        ValueError
            Not a state of this controller (version or keys missing, wrong
            shapes); the instance is left unchanged in that case.
        """
        import copy

        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            raise ValueError(f"state must be a dict with version {_STATE_VERSION!r}, "
                             f"got {type(state).__name__} "
                             f"{state.get('version') if isinstance(state, dict) else ''!r}")
        missing = ({"params", "yh", "uh", "wh", "pred", "shape_buf", "a", "b", "est_saved", "mem",
                    "pre_event", "q_buf"}
                   | set(self._PARTS) | {n[1:] for n in self._SCALARS}) - set(state)
        if missing:
            raise ValueError(f"state is missing keys {sorted(missing)}")
        params = ControllerParameters.from_mapping(state["params"])
        new = SupervisoryAdaptiveController(params)
        for name in self._PARTS:
            getattr(new, name).set_state(copy.deepcopy(state[name]))
        for name in self._SCALARS:
            setattr(new, name, state[name[1:]])
        yh = np.asarray(state["yh"], dtype=float)
        uh = np.asarray(state["uh"], dtype=float)
        if yh.shape != (new._hlen,) or uh.shape != (new._hlen,):
            raise ValueError(f"state yh/uh must have shape ({new._hlen},), got {yh.shape}, {uh.shape}")
        new._yh = [float(v) for v in yh]
        new._uh = [float(v) for v in uh]
        wh = np.asarray(state["wh"], dtype=float)
        if wh.shape != (new._hlen,):
            raise ValueError(f"state wh must have shape ({new._hlen},), got {wh.shape}")
        new._wh = [float(v) for v in wh]
        new._pred = [float(v) for v in np.asarray(state["pred"], dtype=float)]
        sb = np.asarray(state["shape_buf"], dtype=float)
        if sb.shape != (params.shaping_samples,):
            raise ValueError(f"state shape_buf must have shape ({params.shaping_samples},), got {sb.shape}")
        new._shape_buf = [float(v) for v in sb]
        a = np.asarray(state["a"], dtype=float)
        b = np.asarray(state["b"], dtype=float)
        if a.shape != (params.n_max,) or b.shape != (params.n_max,):
            raise ValueError(f"state a/b must have shape ({params.n_max},), got {a.shape}, {b.shape}")
        new._a = read_only(a.copy())
        new._b = read_only(b.copy())
        new._est_saved = copy.deepcopy(state["est_saved"])
        new._pre_event = copy.deepcopy(state["pre_event"])
        qb = np.asarray(state["q_buf"], dtype=float)
        if qb.shape != (params.mean_step_window,):
            raise ValueError(f"state q_buf must have shape ({params.mean_step_window},), "
                             f"got {qb.shape}")
        new._q_buf = [float(v) for v in qb]
        new._mem = copy.deepcopy(state["mem"])
        # the law is a deterministic function of the model in use (kf.A, kf.B, kf.C)
        new._law = None
        if new._model_ok and new.kf.has_model:
            new._law = PredictiveLaw(new.kf.A, new.kf.B, new.kf.C, params.horizon,
                                     params.control_weight, params.control_horizon,
                                     params.relative_weight)
        self.__dict__.clear()
        self.__dict__.update(new.__dict__)
