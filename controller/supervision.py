"""Supervisor parts: monitors, events, reference rule, change detection, transient mode, memory.

Each part is a :class:`controller.part.Part` with its own ``update`` and
state; :class:`controller.sac.SupervisoryAdaptiveController` calls them in
the order of the paper's steps.

:class:`StuckMonitor`
    a measurement that repeats bit-exactly (a sensor with noise never does).
:class:`MoveEvents`
    move events (a change of ``direction`` or ``u_ref``) and reversals of
    the travel direction.
:class:`MeasurementMean`
    the measurement mean, eq. (11) or exponentially weighted, plus the
    offset of the detected steps of the sensor bias.
:class:`MeanStepDetector`
    steps of the measurement mean (sensor bias) in quiet phases.
:class:`ReferenceRule`
    a moving-average pre-filter of ``u_ref``, then eq. (15).
:class:`ChangeDetection`
    the residual variance F-test (eqs. 12-13) and the CUSUM (eq. 14) on the
    standardised residual.
:class:`TransientSupervisor`
    the transient mode (``mode = 0``: ``u = u_s`` only), its end test and the
    divergence monitor of the correction.
:class:`DirectionMemory`
    the estimator, model and residual statistics of each travel direction.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.change import Cusum, DirectionChange, ReferenceSmoother, VarianceChangeDetector
from controller.estimation import Estimator
from controller.model import ModelInUse
from controller.monitors import CumulativeMean, ExponentialMean
from controller.parameters import ControllerParameters
from controller.part import Part

__all__ = ["StuckMonitor", "MoveEvents", "MeasurementMean", "MeanStepDetector", "ReferenceRule",
           "ChangeDetection", "TransientSupervisor", "DirectionMemory"]

#: Memory (samples) of the energies of the transient-end test.
TEST_MEMORY = 32.0
#: Samples of the residual standard deviation estimate used by the CUSUM scale.
SCALE_MEMORY = 200.0


class StuckMonitor(Part):
    """Stuck measurement: ``y(t) == y(t-1)`` bit-exactly for ``stuck_samples`` samples.

    A sensor with noise never repeats a value (with a quantising converter
    choose ``stuck_samples`` above the longest run of equal codes at rest).
    The supervision lasts while the run goes on and for a hold-off of
    ``hold`` samples (the history depth, ``n_max + 3``) after ``y`` moves
    again, so that no frozen sample is left in the regressors or in the data
    of the Kalman rebuild.  ``stuck_samples = 0`` turns it off.

    The samples of a communication step of several sample periods
    (:meth:`controller.sac.SupervisoryAdaptiveController.step_held`, inputs
    held by the master) are supervised the same way, whatever
    ``stuck_samples``: a held value is not a measurement.

    Attributes
    ----------
    stuck : bool
        The supervision is active (hold-off included).
    resume : bool
        The model in use was in control when the fault began.
    y_prev : float
        ``y(t-1)`` as received (V).
    same_run : int
        Consecutive exact repeats.
    hold : int
        Hold-off samples left.
    held : bool
        The current sample is a held copy of the inputs (set by ``step_held``
        for the duration of the call only, so not part of the state).
    """

    FIELDS = ("y_prev", "same_run", "stuck", "hold", "resume")

    def __init__(self, stuck_samples: int, hold: int) -> None:
        self.samples = stuck_samples
        self.hold_samples = hold
        self.y_prev = 0.0
        self.same_run = 0
        self.stuck = False
        self.hold = 0
        self.resume = False
        self.held = False

    def update(self, y: float, first: bool, in_control: bool) -> bool:
        """One measurement ``y`` (V); ``first``: the first sample; ``in_control``: the
        controller is in mode 1 with a validated model.  Returns True on the sample
        the supervision ends."""
        if self.held:
            # a held copy of the inputs (a communication step of several samples)
            self.y_prev = y
            self.same_run = 0
            if not self.stuck:
                self.stuck = True
                self.resume = in_control
            self.hold = self.hold_samples
            return False
        n = self.samples
        if n == 0 and not self.stuck:
            return False
        if not first and y == self.y_prev:
            self.same_run += 1
        else:
            self.same_run = 0
        self.y_prev = y
        if n and self.same_run >= n:
            if not self.stuck:
                self.stuck = True
                self.resume = in_control
            self.hold = self.hold_samples
            return False
        if not self.stuck:
            return False
        self.hold -= 1
        if self.hold > 0:
            return False
        self.stuck = False
        return True


class MoveEvents(Part):
    """Move events and travel-direction reversals.

    A move event is a change of ``direction`` or of ``u_ref`` (it opens the
    estimation window); a reversal (:class:`controller.change.DirectionChange`:
    a move opposite to the previous move) is a known abrupt change.

    Attributes
    ----------
    since : int
        Samples since the last move event (0 on the event's sample).
    count : int
        Move events since the cold start (the event's sample included).
    direction, u_ref : int, float
        The previous sample's inputs.
    reversals : DirectionChange
    """

    FIELDS = ("direction", "u_ref", "since", "count")
    BLOCKS = ("reversals",)

    def __init__(self) -> None:
        self.direction = 0
        self.u_ref = 0.0
        self.since = 10 ** 9
        self.count = 0
        self.reversals = DirectionChange()

    def update(self, u_ref: float, direction: int) -> tuple[bool, bool]:
        """This sample's ``u_ref`` (V) and ``direction``; returns ``(event, reversal)``."""
        event = direction != self.direction or u_ref != self.u_ref
        reversal = self.reversals.update(direction)
        self.since = 0 if event else self.since + 1
        self.count += event
        self.direction = direction
        self.u_ref = u_ref
        return event, reversal


class MeasurementMean(Part):
    """Measurement mean ``M(t)`` (eq. 11, or exponentially weighted) and ``y_c = y - M``.

    ``M = offset + mean(y - offset)``, the offset being the sum of the
    detected steps of the sensor bias (0 without a step: eq. (11) exactly).
    Without ``supervise_mean`` the mean is still estimated but not removed.

    Attributes
    ----------
    estimate : CumulativeMean or ExponentialMean
        Mean of ``y - offset``.
    offset : float
        Sum of the detected mean steps (V).
    value : float
        The ``noise_mean`` output (V; 0 without ``supervise_mean``).
    """

    FIELDS = ("offset", "value", "since_step")
    BLOCKS = ("estimate",)

    def __init__(self, p: ControllerParameters) -> None:
        self.estimate = (CumulativeMean() if p.noise_mean_forgetting >= 1.0
                         else ExponentialMean(p.noise_mean_forgetting))
        self.supervise = p.supervise_mean
        self.offset = 0.0
        self.value = 0.0
        self.since_step = 0       # samples in the mean since the last step took effect

    def update(self, y: float, stuck: bool) -> float:
        """``M(t)`` (V) after ``y`` (V); a stuck measurement is kept out of it."""
        off = self.offset
        if stuck:
            return off + self.estimate.value
        self.since_step += 1
        # (11) M(t) = M(t-1) + (y(t) - M(t-1)) / t
        return off + self.estimate.update(y - off)

    def _take(self, step: float, samples: int) -> float:
        """The offset takes ``step`` (V); the last ``samples`` samples of the mean, which
        entered it with the step, are corrected by it.  Returns the new ``M(t)`` (V)."""
        self.offset += step
        st = self.estimate.get_state()
        k = max(int(st["k"]), 1)
        st["mean"] = st["mean"] - step * min(samples, k) / k
        self.estimate.set_state(st)
        return self.offset + st["mean"]

    def correct(self, step: float, samples: int) -> float:
        """A detected step (V) of the mean: the offset takes it; the last ``samples``
        samples (since its onset, or since the last move event when the onset lies
        before the quiet run), which entered the mean with it, are corrected by the
        same amount.  Returns the new ``M(t)`` (V)."""
        self.since_step = samples
        return self._take(step, samples)

    def refine(self, change: float) -> float:
        """The size of the last step, refined by ``change`` (V): the offset and every
        sample of the mean since the step follow.  Returns the new ``M(t)`` (V)."""
        return self._take(change, self.since_step)

    def centre(self, y: float, m: float) -> float:
        """``y_c`` (V): ``y - M`` with ``supervise_mean``, else ``y``; sets :attr:`value`."""
        if self.supervise:
            self.value = m
            return y - m
        self.value = 0.0
        return y


#: Samples after a located onset left out of the step's first size estimate.
_ONSET_GUARD = 4


class MeanStepDetector(Part):
    """Step detector of the measurement mean (a step of the sensor bias).

    The cumulative mean of eq. (11) cannot follow a step of the sensor bias
    (after 12 s it still lacks half of it).  *Quiet* samples are those at
    least ``mean_step_quiet`` samples after a move event; ``level`` is the
    mean of ``y`` over the quiet samples since the last step.  Each time the
    last ``mean_step_window`` samples are all quiet, their mean ``m_W`` is
    compared with the level: a step is declared when ``|m_W - level| >
    mean_step_threshold`` and the difference exceeds ``mean_step_z`` standard
    errors of the window mean (from the window's own spread: a decaying
    vibration has a large spread, a bias step none).
    ``mean_step_threshold = 0`` turns it off.

    At a detection the step's onset is located in the window (the
    least-squares change point against the level, :meth:`_onset`): a step
    inside a quiet run is sized on the samples after its onset, and its age
    (:attr:`onset_age`) tells which samples carried it; when the whole first
    window of a quiet run is off, the onset lies before the run (in the move
    event's transient) and the step is ``m_W - level``.  A first size is
    off by up to about a millivolt on a vibrating measurement, which the
    cumulative mean would take many seconds to absorb: after a step the new
    level is the mean of every quiet sample since it, and each full window
    thereafter the change of that level since the last report is returned
    as :attr:`refinement` (V; 0 otherwise), which the measurement mean takes
    (:meth:`MeasurementMean.refine`).  A window's mean is compared with the
    level by a two-sample z test (the level's own standard error counts:
    after a step it rests on few samples).

    Attributes
    ----------
    buf : list of float
        The last quiet samples (ring, V).
    pos, run : int
        Ring position; consecutive quiet samples.
    total, squares : float
        Running sums of the ring and of its squares.
    level : float
        Quiet level (V).
    count : int
        Samples in the quiet level (0: no level yet).
    stepped : bool
        A step was detected: the level's changes are reported.
    reported : float
        The level when last reported (V).
    refinement : float
        This sample's refinement of the last step (V; 0 if none).
    onset_age : int
        With a detected step: the samples from its onset to now, this one
        included; 0 when the onset lies before the quiet run (in the move
        event's transient: since the event).
    """

    FIELDS = ("buf", "pos", "run", "total", "squares", "level", "count", "stepped", "reported",
              "refinement", "onset_age")

    def __init__(self, p: ControllerParameters) -> None:
        self.threshold = p.mean_step_threshold
        self.enabled = p.mean_step_threshold > 0.0
        self.window = p.mean_step_window
        self.quiet = p.mean_step_quiet
        self.z = p.mean_step_z
        self.buf = [0.0] * p.mean_step_window
        self.pos = 0
        self.run = 0
        self.total = 0.0
        self.squares = 0.0
        self.level = 0.0
        self.count = 0
        self.stepped = False
        self.reported = 0.0
        self.refinement = 0.0
        self.onset_age = 0

    def _onset(self, buf: list[float], oldest: int) -> tuple[float, int]:
        """The step in the window and its age: ``(mean since the onset - level, samples)``.

        The onset is the change point ``j`` of the window's samples ``x_i = y_i -
        level`` (oldest first) that maximises ``(sum_{i >= j} x_i)^2 / (W - j)``
        (least squares for a step from the level); it counts only if the samples
        before it are closer to the level than to the new mean, else the whole
        window is off (age ``W``).
        """
        W = self.window
        x = np.array([buf[(oldest + i) % W] for i in range(W)]) - self.level
        tail = np.cumsum(x[::-1])[::-1]              # sum_{i >= j} x_i
        count = W - np.arange(W)
        j = int(np.argmax(tail * tail / count))
        step = tail[j] / count[j]
        if j == 0 or abs(np.mean(x[:j])) >= 0.5 * abs(step):
            return float(tail[0] / W), W
        # the size from _ONSET_GUARD samples after the onset on: a change point a few
        # samples off would otherwise mix samples of the old level into it
        g = j + _ONSET_GUARD
        if W - g >= _ONSET_GUARD:
            step = tail[g] / count[g]
        return float(step), int(W - j)

    def update(self, y: float, event: bool, since_event: int, first: bool) -> float:
        """One measurement ``y`` (V); returns the detected step (V), 0 if none.

        :attr:`refinement` is set too (see the class docstring).
        """
        self.refinement = 0.0
        if not self.enabled:
            return 0.0
        if event or since_event < self.quiet or first:
            self.run = 0
            return 0.0
        W = self.window
        buf, pos = self.buf, self.pos
        if self.run == 0:
            self.total = 0.0
            self.squares = 0.0
        old = buf[pos] if self.run >= W else 0.0
        self.total += y - old
        self.squares += y * y - old * old
        buf[pos] = y
        self.pos = (pos + 1) % W
        self.run += 1
        if self.run < W:
            return 0.0
        if self.run % W == 0:
            # re-sum exactly once per window so that rounding cannot accumulate
            self.total = math.fsum(buf)
            self.squares = math.fsum(v * v for v in buf)
        mw = self.total / W
        if self.count == 0:
            self.level, self.count = mw, W
            return 0.0
        d = abs(mw - self.level)
        var_w = max(self.squares / W - mw * mw, 0.0)
        # a two-sample z test: the window's mean against the level's, whose standard error
        # counts too (after a step the level rests on the few samples since its onset)
        if d > self.threshold and d * d > self.z ** 2 * var_w * (1.0 / W + 1.0 / self.count):
            step, age = self._onset(buf, self.pos)
            if age == W and self.run == W:
                age = 0          # the whole first window is off: the onset is before it
            self.onset_age = age
            self.level, self.count = self.level + step, age or W
            self.run = 0
            self.stepped, self.reported = True, self.level
            return step
        # quiet level: mean over the quiet samples since the last restart (the first full
        # window of a quiet run joins it at once, each later sample as it comes)
        if self.run == W:
            self.count += W
            self.level += W * (mw - self.level) / self.count
        else:
            self.count += 1
            self.level += (y - self.level) / self.count
        if self.stepped and self.run % W == 0:
            # the step's size on every quiet sample since it, once a window
            self.refinement = self.level - self.reported
            self.reported = self.level
        return 0.0


class ReferenceRule(Part):
    """Reference rule: moving average of ``u_ref`` over ``shaping_samples``, then eq. (15).

    The moving average turns a step into a ramp (for a given motion delay,
    the constant acceleration has the least rigid-body acceleration energy);
    ``shaping_samples = 1`` is the paper's rule alone.

    Attributes
    ----------
    buf : list of float
        ``u_ref`` history of the moving average (ring, V).
    pos : int
    total : float
        Running sum of the ring (V).
    count : int
        Samples since the last exact re-summation.
    smoother : ReferenceSmoother
        Eq. (15).
    """

    FIELDS = ("buf", "pos", "total", "count")
    BLOCKS = ("smoother",)

    def __init__(self, p: ControllerParameters) -> None:
        self.length = p.shaping_samples
        self.buf = [0.0] * p.shaping_samples
        self.pos = 0
        self.total = 0.0
        self.count = 0
        self.smoother = ReferenceSmoother(p.smoothing)

    def update(self, u_ref: float) -> float:
        """``u_ref(t)`` (V); returns ``u_s(t)`` (V)."""
        L = self.length
        if L > 1:
            buf = self.buf
            pos = self.pos
            self.total += u_ref - buf[pos]
            buf[pos] = u_ref
            self.pos = (pos + 1) % L
            self.count += 1
            if self.count >= 4 * L:
                # re-sum exactly now and then so that rounding cannot accumulate
                self.total = math.fsum(buf)
                self.count = 0
            u_r = self.total / L
        else:
            u_r = u_ref
        # (15) u_s(t) = u_s(t-1) + a_s (u_r(t) - u_s(t-1))
        return self.smoother.update(u_r)


class ChangeDetection(Part):
    """Abrupt changes from the residual of the highest order (the paper, section 3.2).

    The variance F-test of eqs. (12)-(13) and the CUSUM of eq. (14) on the
    residual standardised by an exponentially weighted estimate of its
    standard deviation (memory :data:`SCALE_MEMORY` samples; the CUSUM
    alarms only once that many samples are in it).  Runs only with
    ``supervise_change`` and while estimating.

    Attributes
    ----------
    variance : VarianceChangeDetector
    cusum : Cusum
    res_var : float
        Residual variance estimate (V^2).
    res_count : int
        Residuals in it.
    """

    FIELDS = ("res_var", "res_count")
    BLOCKS = ("variance", "cusum")

    def __init__(self, p: ControllerParameters) -> None:
        self.supervise = p.supervise_change
        self.variance = VarianceChangeDetector(p.change_window_1, p.change_window_2,
                                               p.change_f_alpha)
        self.cusum = Cusum(p.cusum_delta, p.cusum_h)
        self.res_var = 0.0
        self.res_count = 0

    def update(self, residual: float, estimating: bool) -> bool:
        """One residual (V); returns True on an alarm of either test."""
        if not (self.supervise and estimating):
            return False
        self.res_count += 1
        g = max(1.0 / self.res_count, 1.0 / SCALE_MEMORY)
        self.res_var += g * (residual * residual - self.res_var)
        if self.res_var > 0.0:
            self.cusum.set_scale(math.sqrt(self.res_var))
        f_alarm = self.variance.update(residual)
        c_alarm = self.cusum.update(residual) if self.res_count > SCALE_MEMORY else False
        return f_alarm or c_alarm


class TransientSupervisor(Part):
    """Transient mode (``mode = 0``: ``u = u_s`` only) and its end test.

    Entered at start-up, on an abrupt change, on a reversal without a stored
    model that was in control, when the model's check fails, and on
    divergence (the correction held at ``correction_limit`` for
    ``correction_run`` samples).  It ends when (a) ``transient_min_samples``
    have passed, (b) the exponentially weighted energy (memory
    :data:`TEST_MEMORY` samples) of the two-step prediction error
    ``y_c(t) - yhat(t|t-2)`` is below ``transient_error_ratio`` times that of
    ``y_c`` or, for a transient that began in mode 1, below
    ``transient_noise_ratio`` times the noise floor ``(1 + a_1^2) sigma^2``
    of an adequate model's two-step error (``sigma^2``: the residual variance
    when the transient began), and (c) the model in use passed its check; or
    after ``transient_max_samples`` if (c) holds.  Without
    ``supervise_transient`` the mode is 1 throughout.

    Parameters
    ----------
    p : ControllerParameters
    change : ChangeDetection
        Its residual variance is the noise floor of a transient.

    Attributes
    ----------
    mode : int
        0 transient, 1 adaptive control.
    since_change : int
        Samples in the transient.
    e2, ey : float
        Energies of the two-step prediction error and of ``y_c`` (V^2).
    pred : list of float
        ``[yhat(t+1|t-1), yhat(t+2|t)]`` after a step (V).
    floor : float
        Residual variance when the transient began (V^2).
    sat_run : int
        Consecutive samples with the correction at its limit.
    """

    FIELDS = ("mode", "since_change", "e2", "ey", "pred", "floor", "sat_run")

    def __init__(self, p: ControllerParameters, change: ChangeDetection) -> None:
        self._p = p
        self.supervise = p.supervise_transient
        self._change = change
        self.mode = 0
        self.since_change = 0
        self.e2 = 0.0
        self.ey = 0.0
        self.pred = [0.0, 0.0]
        self.floor = 0.0
        self.sat_run = 0

    def enter(self) -> None:
        """Enter the transient mode (with ``supervise_transient``)."""
        if self.supervise:
            if self.mode == 1:
                # the noise floor of the end test: the residual variance so far
                self.floor = self._change.res_var
            self.mode = 0
            self.since_change = 0
            self.e2 = 0.0
            self.ey = 0.0

    def resume(self, in_control: bool) -> None:
        """Back to mode 1 if the model in use was in control, else the transient mode."""
        if in_control:
            self.mode = 1
        else:
            self.enter()

    def after_fault(self, in_control: bool) -> None:
        """The end of a stuck measurement: :meth:`resume`; without ``supervise_transient``
        mode 1 at once."""
        self.resume(in_control)
        if not in_control and not self.supervise:
            self.mode = 1

    def limit(self, u_c: float) -> float:
        """The correction bounded by ``correction_limit`` (V); counts the saturated run."""
        lim = self._p.correction_limit
        if abs(u_c) >= lim:
            self.sat_run += 1
            return lim if u_c > 0 else -lim
        self.sat_run = 0
        return u_c

    def update(self, stuck: bool, model: ModelInUse, yc: float, y2: float) -> None:
        """Divergence, the energies of the end test with ``y_c(t)`` and the new
        ``yhat(t+2|t)`` (V), the end test; a model in control becomes validated."""
        p = self._p
        if self.sat_run >= p.correction_run and self.supervise:
            # divergence: the correction held at its bound; back to the transient mode
            self.sat_run = 0
            self.enter()
        e2 = yc - self.pred[0]           # y(t) - yhat(t|t-2)
        self.pred[0] = self.pred[1]
        self.pred[1] = y2
        g = 1.0 / TEST_MEMORY
        self.e2 += g * (e2 * e2 - self.e2)
        self.ey += g * (yc * yc - self.ey)
        if stuck:
            self.mode = 0
        elif self.mode == 0:
            self.since_change += 1
            if not self.supervise:
                self.mode = 1
            elif model.ok and self.since_change >= p.transient_min_samples:
                good = self.ey > 0.0 and self.e2 < p.transient_error_ratio * self.ey
                if not good and p.transient_noise_ratio > 0.0 and self.floor > 0.0:
                    # on data near the noise floor the ratio test cannot pass; the
                    # model is adequate when its 2-step error e(t) - a_1 e(t-1) is
                    # at the noise level: E e2 = (1 + a_1^2) sigma^2
                    a1 = float(model.a[0])
                    good = self.e2 < p.transient_noise_ratio * (1.0 + a1 * a1) * self.floor
                if good or (p.transient_max_samples
                            and self.since_change >= p.transient_max_samples):
                    self.mode = 1
        elif not model.ok and self.supervise:
            self.enter()
        if self.mode == 1 and model.ok:
            model.validated = True


class DirectionMemory(Part):
    """What was learnt for each travel direction, restored on a reversal.

    For each direction (key ``"1"``, ``"-1"``) the estimator snapshot, the
    model in use (order, ``a``, ``b``, validated) and the residual statistics
    of the change detection are kept.  On a reversal those of the new
    direction are restored (if it was seen before), with the current data
    history.  Stored only with ``direction_memory``.

    Attributes
    ----------
    store : dict of str to dict
        Entry per direction.
    key : str
        Direction whose data the estimator holds (``""`` before the first move).
    """

    FIELDS = ("store", "key")

    def __init__(self, p: ControllerParameters, estimator: Estimator, model: ModelInUse,
                 change: ChangeDetection) -> None:
        self.enabled = p.direction_memory
        self._track = p.direction_memory or p.supervise_change
        self._estimator = estimator
        self._model = model
        self._change = change
        self.store: dict[str, dict[str, Any]] = {}
        self.key = ""

    def update(self, direction: int, reversal: bool) -> dict[str, Any] | None:
        """On a reversal: store the old direction, bring back the new one's estimator and
        residual statistics.  Returns the new direction's entry if one was restored."""
        if reversal and self._track:
            new_key = str(direction)
            entry = None
            if self.enabled:
                model = self._model
                self.store[self.key] = {
                    "est": self._estimator.current(), "a": model.a.copy(), "b": model.b.copy(),
                    "order": model.order, "validated": model.validated,
                    "change": self._change.get_state()}
                entry = self.store.get(new_key)
                if entry is not None:
                    self._estimator.switch_to(entry["est"])
                    # the residual statistics of that direction (change detectors' reference)
                    self._change.set_state(entry["change"])
            self.key = new_key
            return entry
        if direction != 0 and self.key == "":
            self.key = str(direction)
        return None

    def recall(self, entry: dict[str, Any], estimating: bool, accepted: int) -> bool:
        """The restored direction's model in use (the estimate if estimating, else the
        stored model); returns True if it was in control before (no transient needed)."""
        model = self._model
        if estimating:
            model.use_estimate(accepted)
        else:
            k = int(entry["order"])
            model.use(k, entry["a"][:k], entry["b"][:k])
        if entry["validated"] and model.ok:
            model.validated = True
            return True
        return False
