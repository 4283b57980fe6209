"""The supervisory adaptive controller (the paper, sections 2.2, 2.3 and 3.2).

:class:`SupervisoryAdaptiveController` composes the supervisor's parts; one
call of :meth:`~SupervisoryAdaptiveController.step` per sample runs them in
the order of the paper's steps:

0. :class:`~controller.supervision.StuckMonitor`: a measurement repeating
   bit-exactly freezes estimation, the mean and the model (``u = u_s``);
   so does every sample of a communication step of several sample periods
   (:meth:`~SupervisoryAdaptiveController.step_held`, inputs held).
   :class:`~controller.supervision.MoveEvents`: move events (they open the
   estimation window) and reversals (known abrupt changes).
1. :class:`~controller.supervision.MeasurementMean` (eq. 11) and
   :class:`~controller.supervision.MeanStepDetector`: ``y_c = y - M``, the
   mean restarted on a step of the sensor bias.
2. :class:`~controller.supervision.DirectionMemory`: on a reversal the
   estimator, model and residual statistics of the new direction.
3. :class:`~controller.supervision.ReferenceRule`: moving average, eq. (15).
4. :class:`~controller.estimation.Identifiability` and
   :class:`~controller.estimation.Estimator`: estimation on or off;
   :class:`~controller.supervision.ChangeDetection`: eqs. (12)-(14) on the
   residual; :class:`~controller.model.ModelInUse`: the model in use renewed
   (order accepted by :class:`~controller.estimation.OrderSupervisor`), the
   Kalman covariance reset on an abrupt change (section 3.2).
5. The Kalman filter of the model in use: ``x(t|t)``.
6. The predictive law (eq. 10, or GPC): ``u = sat(u_s + alpha u_law)``,
   ``alpha`` the authority of :class:`~controller.safety.SafetySupervisor`;
   with ``rest_control``, :class:`~controller.rest.RestControl`'s own
   correction replaces it while the command is constant and its model
   predicts a gain.
7. :class:`~controller.safety.SafetySupervisor`: does the correction hurt
   (a trip re-identifies and enters the transient mode)?
   :class:`~controller.supervision.TransientSupervisor`: divergence, the
   end test of the transient mode.
8. The identifier's update with the applied input, the order rule.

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
``y_pred2``        float (V)                  ``yhat(t+2|t)`` from the Kalman
                                              state (Fig. 7, mean included)
``y_pred2_arx``    float (V)                  ``yhat(t+2|t)`` from the ARX
                                              model in use on the measured
                                              past (Fig. 6, mean included;
                                              :mod:`controller.forecast`)
``noise_mean``     float (V)                  measurement mean (0 if off)
``identifiable``   bool                       identifiability holds
``estimating``     bool                       estimation running
``abrupt_change``  bool                       change detected / signalled
``variance_ratio`` float                      F-test statistic f (eq. 13)
``cusum_high``     float                      S_H (eq. 14, standardised)
``cusum_low``      float                      S_L (eq. 14, standardised)
``mode``           int                        0 transient, 1 adaptive
=================  =========================  ===============================

``a``, ``b`` and ``loss`` are read-only arrays that are replaced, never
modified: an output kept from an earlier step stays valid.
"""
from __future__ import annotations

import copy
from typing import Any

from controller.estimation import DataHistory, Estimator, Identifiability, OrderSupervisor
from controller.identification import DDSIdentifier
from controller.model import ModelInUse
from controller.parameters import ControllerParameters
from controller.part import Part
from controller.predictive import KalmanFilter
from controller.rest import RestControl
from controller.safety import SafetySettings, SafetySupervisor
from controller.validation import check_int, check_sample
from controller.supervision import (ChangeDetection, DirectionMemory, MeanStepDetector,
                                    MeasurementMean, MoveEvents, ReferenceRule, StuckMonitor,
                                    TransientSupervisor)

__all__ = ["SupervisoryAdaptiveController", "OUTPUT_NAMES", "ARRAY_OUTPUTS"]

#: Names of the entries of the dict returned by ``step`` (FMU outputs).
OUTPUT_NAMES: tuple[str, ...] = (
    "u", "u_s", "u_c", "order", "order_test", "a", "b", "loss", "residual",
    "y_pred2", "noise_mean", "identifiable", "estimating", "abrupt_change",
    "variance_ratio", "cusum_high", "cusum_low", "mode", "y_pred2_arx",
)
#: Outputs that are arrays of length ``n_max``.
ARRAY_OUTPUTS: tuple[str, ...] = ("a", "b", "loss")

# 4: the state is {part name: part state} (controller.part.Part)
# 5: the safety part keeps 9 block energies (the creep test) and its hold flag
# 6: the order rule's robust boundary (OrderSupervisor: changes, vetoes, holdoff)
# 7: the safety part counts the samples left without authority after a creep at zero authority (disturbed)
# 8: the order rule's excitation gate (OrderSupervisor: energy, excited_run)
# 9: the rest control (RestControl, with rest_control only)
# 10: the move events since the cold start counted once (MoveEvents.count), for the safety
#     part's confirm_events and the rest control's first use (RestControl.moves removed)
# 11: the bias step refined after its detection (MeanStepDetector: stepped, reported,
#     refinement; MeasurementMean: since_step)
# 12: the onset of a bias step (MeanStepDetector.onset_age) and the last sample the
#     identifier took (Estimator.last_fed)
_STATE_VERSION = "SupervisoryAdaptiveController-state-12"


class SupervisoryAdaptiveController:
    """Supervisory adaptive vibration controller (see the module docstring).

    Parameters
    ----------
    params : ControllerParameters, optional
        Parameters; if omitted they are built from ``**parameters`` (the FMU
        parameter names).  If both are given, ``parameters`` override.

    Attributes
    ----------
    params : ControllerParameters
    parts : dict of str to Part
        The supervisor's parts by name (also attributes of that name), in
        the order of construction; the state is assembled from them.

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
        self.parts: dict[str, Part] = {}
        add = self._add
        self.history = add("history", DataHistory(p.n_max))
        self.events = add("events", MoveEvents())
        self.stuck = add("stuck", StuckMonitor(p.stuck_samples, self.history.length))
        self.mean = add("mean", MeasurementMean(p))
        self.mean_step = add("mean_step", MeanStepDetector(p))
        self.reference = add("reference", ReferenceRule(p))
        self.order = add("order", OrderSupervisor(p))
        self.estimator = add("estimator", Estimator(p, self.history, self.order))
        self.identifiability = add("identifiability", Identifiability(p))
        self.change = add("change", ChangeDetection(p))
        self.model = add("model", ModelInUse(p, self.history, self.estimator))
        self.transient = add("transient", TransientSupervisor(p, self.change))
        self.memory = add("memory", DirectionMemory(p, self.estimator, self.model, self.change))
        self.safety = add("safety", SafetySupervisor(SafetySettings(
            enabled=p.safety, growth=p.safety_growth, limit_run=p.safety_limit_run,
            fall_samples=p.safety_fall_samples, rise_samples=p.safety_rise_samples,
            qualify_ratio=p.safety_qualify_ratio, confirm_events=p.safety_confirm_events)))
        if p.rest_control:
            self.rest = add("rest", RestControl(p))
        else:
            self.rest = None

    def _add(self, name: str, part: Part) -> Any:
        self.parts[name] = part
        return part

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
            ``u`` is applied over the next sample interval.

        Raises
        ------
        ValueError
            Non-finite ``y`` or ``u_ref``, or ``direction`` not in {-1, 0, 1}
            (the state is left unchanged).
        """
        # everything is checked before the state is touched (the FMU adapter skips a
        # bad sample on ValueError and relies on the state being unchanged)
        y, u_ref, direction = check_sample(y, u_ref, direction)
        p = self.params
        hist, est, model, tr = self.history, self.estimator, self.model, self.transient
        hist.t += 1
        first = hist.t == 0

        # 0. stuck measurement (held model, u = u_s); move events and reversals
        released = self.stuck.update(y, first, tr.mode == 1 and model.validated)
        stuck = self.stuck.stuck
        if released:
            tr.after_fault(self.stuck.resume and model.ok)
        event, reversal = self.events.update(u_ref, direction)
        since = self.events.since

        # 1. measurement mean (11), restarted on a step of the sensor bias; y_c = y - M
        m = self.mean.update(y, stuck)
        jump = 0.0 if stuck else self.mean_step.update(y, event, since, first)
        # the samples since the step's onset (0: it lies before the quiet run, in the
        # move event's transient: since the event) entered the mean with it
        age = self.mean_step.onset_age if jump else 0
        if jump:
            m = self.mean.correct(jump, age if age else since)
            if p.supervise_mean:
                hist.shift_y(jump)
        elif self.mean_step.refinement and not stuck:
            # the step's size refined on the quiet samples since it
            refined = self.mean_step.refinement
            m = self.mean.refine(refined)
            if p.supervise_mean:
                hist.shift_y(refined)
        yc = self.mean.centre(y, m)
        hist.push_y(yc)

        # 2. direction memory; a reversal is a known abrupt change (section 3.2)
        entry = self.memory.update(direction, reversal)
        abrupt = reversal and p.supervise_change

        # 3. reference rule: moving average, then (15) u_s(t) = u_s(t-1) + a_s (u_r - u_s(t-1))
        u_s = self.reference.update(u_ref)

        # 4a. estimation on/off: window after move events, identifiability
        if since == 0 and self.mean_step.enabled:
            est.mark_event()
        # (the window opens again after a trip of the safety supervisor: re-identify)
        in_window, estimate = self.identifiability.update(
            est.ident, model.order, min(since, self.safety.since_trip), stuck)
        if estimate != est.estimating:
            est.gate(estimate)

        # 4b. residual of the highest order (a priori) and the change tests (12)-(14)
        res = est.ident.residual
        if self.change.update(res, est.estimating) and tr.mode == 1:
            abrupt = True
        if jump:
            abrupt = True

        # 4c. model in use
        if jump and est.pre_event is not None and (not age or est.last_fed > hist.t - age):
            # this move's estimation data were off by the step (the identifier took samples
            # after its onset): the estimator of before the move
            model.use_estimate(est.back_to_pre_event())
            tr.enter()
        elif entry is not None:
            back = self.memory.recall(entry, est.estimating, self.order.accepted)
            tr.resume(back)
            if not back:
                # authority is earned per direction: none carried into this one
                self.safety.new_direction()
        else:
            if abrupt:
                tr.enter()
            if reversal:
                # the first move in this direction: no model shown here yet, and (with the
                # direction memory, which keeps an order rule per direction) its order is
                # learnt from its own data
                self.safety.new_direction()
                if p.direction_memory:
                    self.order.new_direction()
            model.renew(self.order.accepted, first, est.estimating, since == 0)
        if est.estimating and model.since_renewal == 0:
            self.safety.model_renewed()
        kf = model.kf
        if abrupt:
            # section 3.2: P = P_s I on an abrupt change (after a new model's rebuild)
            kf.reset_covariance(p.kalman_reset)

        # 5. state estimate x(t|t); while stuck the filter only predicts, and it is
        #    rebuilt from the (clean) history when the measurement moves again
        if released and kf.has_model:
            model.rebuild_state()
        elif not stuck:
            kf.update(yc)

        # 6. predictive law (10) on the reference u_s, u = sat(u_s + u_c); divergence
        #    with the authority alpha of the safety supervisor: u_c = alpha u_law
        u_c = 0.0
        u_law = 0.0
        law = model.law
        safety, change = self.safety, self.change
        if (p.enable_control and law is not None and not stuck
                and (tr.mode == 1 or not p.supervise_transient)):
            u_law = law.control(kf.x, u_s)
            u_c = tr.limit(safety.alpha * u_law)
        u = min(max(u_s + u_c, p.u_min), p.u_max)
        # the safety supervisor judges the model in use's own correction
        at_limit = abs(u - u_s) >= p.correction_limit
        rest = self.rest
        if rest is not None:
            # constant command: the rest law, where its model predicts a gain, replaces it
            u_rest = rest.control(yc, since, event, u_s, stuck, self.events.count)
            if u_rest is not None:
                u = min(max(u_s + u_rest, p.u_min), p.u_max)
        u_c = u - u_s

        # 7. two-step prediction yhat(t+2|t) with u(t+1) = u(t); divergence and the
        #    transient end test
        y2 = kf.two_step(u)
        y2_arx = model.forecast2(u)   # Fig. 6: the ARX model in use on the measured past
        if p.safety:
            # does the correction hurt? (the authority of the next sample; a trip
            # re-identifies and runs the transient mode)
            safety.update(yc, yc - tr.pred[0], u_law, u_s, at_limit,
                          tr.mode == 1 and model.ok, change.res_var, self.events.count)
            if safety.hurt:
                tr.enter()
        tr.update(stuck, model, yc, y2)

        # 8. estimation with the applied input (du with increment_model), order rule
        self.order.observe(yc, change.res_var)
        w = u - hist.u_prev if p.increment_model else u
        fed = est.update(yc, w, in_window and not stuck)
        if fed:
            self.order.update(est.ident.loss_increments)
        if rest is not None:
            rest.after(u, u_c, fed, stuck)
        hist.push_input(u, w)
        kf.predict(u)

        sel, noise_mean = self.order.selector, self.mean.value
        return {
            "u": u, "u_s": u_s, "u_c": u_c,
            "order": model.order, "order_test": sel.order_test,
            "a": model.a, "b": model.b, "loss": sel.window_losses,
            "residual": res, "y_pred2": y2 + noise_mean, "noise_mean": noise_mean,
            "identifiable": bool(self.identifiability.identifiable),
            "estimating": est.estimating, "abrupt_change": abrupt,
            "variance_ratio": change.variance.statistic,
            "cusum_high": change.cusum.high, "cusum_low": change.cusum.low, "mode": tr.mode,
            "y_pred2_arx": y2_arx + noise_mean,
        }

    def step_held(self, y: float, u_ref: float, direction: int, samples: int) -> dict[str, Any]:
        """Run ``samples`` samples with the inputs held (a coarse communication step).

        A master whose communication step is ``samples`` sample periods gives
        one value of each input per step, held over it.  Held values are not
        measurements: a held ``y`` is one sample of a signal that vibrates at
        20-35 Hz, and the master holds the command over the step too, so an
        ARX model fitted to these data would not be a model of the plant.
        Every sample of such a step is therefore supervised like a stuck
        measurement (:class:`~controller.supervision.StuckMonitor`): nothing
        is estimated (identifier, order test, measurement mean and change
        tests are not fed), the model in use is held, the Kalman filter only
        predicts, ``u = u_s`` and ``mode = 0``.  The reference rule (moving
        average and eq. 15) runs at the sample rate, so the reference reaches
        the servo as with one-sample steps.  When one-sample steps resume,
        estimation and control come back after the monitor's hold-off of
        ``n_max + 3`` samples (the history depth: no held value is left in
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
        TypeError, ValueError
            ``samples`` not an integer >= 1, or inputs rejected by
            :meth:`step` (the state is left unchanged).
        """
        samples = check_int("samples", samples, 1)
        if samples == 1:
            return self.step(y, u_ref, direction)
        y, u_ref, direction = check_sample(y, u_ref, direction)   # before any change
        stuck = self.stuck
        stuck.held = True
        try:
            for _ in range(samples):
                out = self.step(y, u_ref, direction)
        finally:
            stuck.held = False
        return out

    # ------------------------------------------------------------- accessors
    @property
    def ident(self) -> DDSIdentifier:
        """The DDS identifier of every ARX(k, k-1) model."""
        return self.estimator.ident

    @ident.setter
    def ident(self, value: DDSIdentifier) -> None:
        self.estimator.ident = value

    @property
    def kf(self) -> KalmanFilter:
        """The Kalman filter of the model in use."""
        return self.model.kf

    @property
    def mean_offset(self) -> float:
        """Sum of the measurement-mean steps detected so far (V; see ``mean_step_threshold``)."""
        return float(self.mean.offset)

    @property
    def measurement_stuck(self) -> bool:
        """True while the stuck-measurement supervision is active (see ``stuck_samples``)."""
        return bool(self.stuck.stuck)

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Complete state: ``{"version", "params", "parts": {part name: part state}}``.

        A nested dict of copies (numpy arrays, floats, ints, bools, str,
        None); restoring it with :meth:`set_state` (on any instance)
        continues bit-identically.
        """
        return {"version": _STATE_VERSION, "params": self.params.as_dict(),
                "parts": copy.deepcopy({name: part.get_state()
                                        for name, part in self.parts.items()})}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (parameters included).

        Raises
        ------
        ValueError
            Not a state of this controller (version, parameters or parts
            missing, a value of another kind or shape); the instance is left
            unchanged in that case.
        """
        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            raise ValueError(f"state must be a dict with version {_STATE_VERSION!r}, "
                             f"got {type(state).__name__} "
                             f"{state.get('version') if isinstance(state, dict) else ''!r}")
        missing = sorted({"params", "parts"} - set(state))
        if missing:
            raise ValueError(f"state is missing keys {missing}")
        new = SupervisoryAdaptiveController(ControllerParameters.from_mapping(state["params"]))
        parts = state["parts"]
        if not isinstance(parts, dict):
            raise ValueError(f"state['parts'] must be a dict, got {type(parts).__name__}")
        missing = sorted(set(new.parts) - set(parts))
        if missing:
            raise ValueError(f"state is missing parts {missing}")
        for name, part in new.parts.items():
            try:
                part.set_state(copy.deepcopy(parts[name]))
            except (KeyError, TypeError, IndexError) as exc:
                raise ValueError(f"state part {name!r} is not valid: {exc!r}") from None
        self.__dict__.clear()
        self.__dict__.update(new.__dict__)
