"""Supervisor parts of the estimation: data history, order rule, identifiability, estimator.

The parts (each a :class:`controller.part.Part` with its own state) are

:class:`DataHistory`
    the controller's own record of the last ``n_max + 3`` samples of
    ``y_c``, the applied ``u`` and the identifier's input ``w``, and the
    sample counter;
:class:`OrderSupervisor`
    the F-test order indication (:class:`controller.order.OrderSelector`,
    the paper, Table 1 steps 8-9) and the order-change rule of section 2.3;
:class:`Identifiability`
    the estimation window after each move event and the identifiability
    check of the information matrix (:class:`controller.monitors.IdentifiabilityMonitor`);
:class:`Estimator`
    the DDS identifier of every ARX(k, k-1) model (section 2.1), started
    and stopped by the supervision: its information is saved when
    estimation stops and restored, with regressors rebuilt from the data
    history, when it resumes.

An *estimator snapshot* is the dict ``{"ident": identifier state, "order":
order supervisor state}``.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from controller.identification import DDSIdentifier
from controller.monitors import IdentifiabilityMonitor
from controller.order import OrderSelector, covers, input_energy, loop_model
from controller.parameters import ControllerParameters
from controller.predictive import PredictiveLaw
from controller.part import Part

__all__ = ["DataHistory", "OrderSupervisor", "Identifiability", "Estimator"]


class DataHistory(Part):
    """The last samples of ``y_c``, ``u`` and ``w`` (newest last) and the sample counter.

    Parameters
    ----------
    n_max : int
        Highest model order; the history holds ``n_max + 3`` samples (the
        Kalman state of the largest model in use, ``n_max + 1``, plus two).

    Attributes
    ----------
    t : int
        Index of the current sample (-1 before the first).
    y, u, w : list of float, length ``n_max + 3``
        ``y_c`` (V), applied ``u`` (V) and the identifier input ``w`` (V).
    u_prev : float
        ``u(t-1)`` applied (V).
    """

    FIELDS = ("t", "y", "u", "w", "u_prev")

    def __init__(self, n_max: int) -> None:
        self.length = n_max + 3
        self.t = -1
        self.y = [0.0] * self.length
        self.u = [0.0] * self.length
        self.w = [0.0] * self.length
        self.u_prev = 0.0

    def push_y(self, yc: float) -> None:
        """Append ``y_c(t)`` (V)."""
        self.y.append(yc)
        del self.y[0]

    def shift_y(self, step: float) -> None:
        """Subtract ``step`` (V) from every stored ``y_c`` (a new measurement mean)."""
        self.y = [v - step for v in self.y]

    def push_input(self, u: float, w: float) -> None:
        """Append the applied ``u(t)`` and the identifier input ``w(t)`` (V)."""
        self.w.append(w)
        del self.w[0]
        self.u.append(u)
        del self.u[0]
        self.u_prev = u

    def regressors(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The identifier's regressors of this sample, before its update.

        Returns
        -------
        phi : ndarray, shape (2n + 1,)
            ``[z(t); 0]`` with ``z(t) = [y(t-1), w(t-1), ..., y(t-n), w(t-n)]``.
        last : ndarray, shape (2n + 1,)
            ``[z(t-1); y(t-1)]``.
        """
        yh, wh = self.y, self.w
        phi = np.zeros(2 * n + 1)
        last = np.zeros(2 * n + 1)
        for i in range(n):
            phi[2 * i] = yh[-2 - i]        # y(t-1-i)
            phi[2 * i + 1] = wh[-1 - i]    # w(t-1-i)
            last[2 * i] = yh[-3 - i]       # y(t-2-i)
            last[2 * i + 1] = wh[-2 - i]   # w(t-2-i)
        last[2 * n] = yh[-2]               # y(t-1)
        return phi, last


#: Memory (samples) of the vibration energy of the order rule's excitation gate.
_EXCITED_MEMORY = 32.0
#: A decrease indication counts only while that energy is above this many sigma^2.
_EXCITED_SNR = 10.0
#: ... for this many consecutive samples (two thirds of the default order window N = 120).
_EXCITED_RUN = 80


class OrderSupervisor(Part):
    """F-test order indication and the order-change rule (the paper, section 2.3).

    The rule accepts a new order only when the run of consistent indications
    is greater than ``order_persistence`` (the paper's N_f: "greater than a
    pre-set threshold N_f") for an increase, than ``order_persistence_down``
    for a decrease; the accepted order is the most conservative indication
    of the run (smallest increase, largest decrease).  Without
    ``supervise_order`` every indication is accepted at once.

    Robust boundary (``order_robust``, the paper's Discussion, last point:
    change the order only where the controller's robust boundary does not
    cover the mismatch).  A change from the order in use ``k`` to ``j`` that
    passed the persistence rule is then made only if, on the identifier's
    current estimates of both orders (:func:`controller.order.covers`, the
    closed loop of the controller on one model with the other model as
    plant, every pole inside ``stability_margin``):

    * **decrease** ``j < k``: the controller built on ARX(j) *suffices* on
      ARX(k) (:meth:`low_suffices`: it keeps both stable and damps ARX(k)
      within ``order_robust_ratio`` of the controller built on ARX(k)):
      what order k models beyond j is covered by the simpler controller;
    * **increase** ``j > k``: the controller in use (on ARX(k)) does *not*
      suffice on ARX(j): the mismatch is outside its boundary.

    A change refused counts in :attr:`vetoes`, ends the run of indications,
    and the indications of the next ``order_window`` samples are not counted
    (:attr:`holdoff`: the estimates the boundary judged are still in the window).

    Excitation gate (a project addition).  An F-test can only find the modes
    the window's data carry: once the vibration has rung down to the noise
    floor, every order explains the window alike and the test indicates
    order 1-2, which says nothing of the modes the next move will excite.  A
    decrease indication (``order_excitation``) therefore counts only while
    the structure is *excited*: the exponentially weighted energy of ``y_c``
    (memory ``_EXCITED_MEMORY`` = 32 samples, :meth:`observe`) has been above
    ``_EXCITED_SNR`` = 10 times the residual variance ``sigma^2`` for the
    last ``_EXCITED_RUN`` = 80 samples (most of the F-test's window of 120
    carries the vibration); any other indication of a decrease ends the run
    of them, as an indication of the order in use does.  Increases are not
    gated (noise alone does not indicate one).  With a run of 1 or 20
    samples instead, the extended arm fell to order 4-5 at the onset of a
    move, and one minute of the long run's motion had 2.8x or 1.06x the J of
    the held order (``docs/algorithm.md``).

    Attributes
    ----------
    selector : OrderSelector
        Windowed F-tests of Table 1 steps 8-9 (its own persistence set to 1).
    accepted : int
        Order accepted by the rule.
    streak_dir, streak_count, streak_target : int
        Direction (+1, -1, 0), length and most conservative order of the
        current run of indications.
    changes, vetoes : int
        Order changes made, and changes refused by the robust boundary.
    holdoff : int
        Samples left in which indications are not counted (after a veto).
    energy : float
        EW energy of ``y_c`` (V^2, memory ``_EXCITED_MEMORY``).
    excited_run : int
        Consecutive samples with ``energy > _EXCITED_SNR sigma^2`` (or ``sigma^2``
        not known yet).
    """

    FIELDS = ("accepted", "streak_dir", "streak_count", "streak_target", "changes", "vetoes",
              "holdoff", "energy", "excited_run")
    BLOCKS = ("selector",)

    def __init__(self, p: ControllerParameters) -> None:
        self.selector = OrderSelector(
            n_max=p.n_max, n_init=p.n_init, order_window=p.order_window,
            order_confidence=p.order_confidence, order_persistence=1)
        self._p = p
        self.supervise = p.supervise_order
        self.persistence_up = p.order_persistence
        self.persistence_down = p.order_persistence_down
        self.gate = p.supervise_order and p.order_excitation
        self.accepted = p.n_init
        self.streak_dir = 0
        self.streak_count = 0
        self.streak_target = p.n_init
        self.changes = 0
        self.vetoes = 0
        self.holdoff = 0
        self.energy = 0.0
        self.excited_run = 0
        self._ident: Callable[[], DDSIdentifier] | None = None

    def bind(self, ident: Callable[[], DDSIdentifier]) -> None:
        """Give the rule access to the identifier's estimates (``ident()`` returns it)."""
        self._ident = ident

    def new_direction(self) -> None:
        """The first move in a travel direction (with the direction memory): its order is
        learnt from its own data, starting at ``n_init`` as at a cold start (inert while
        the order is held there)."""
        self.accepted = self._p.n_init
        self.streak_dir = 0
        self.streak_count = 0
        self.streak_target = self.accepted
        self.holdoff = 0

    def observe(self, yc: float, noise_var: float) -> None:
        """One sample of the vibration ``y_c`` (V) and the residual variance ``sigma^2``
        (V^2), for the excitation gate (every sample, estimating or not; nothing to do
        without the gate)."""
        if not self.gate:
            return
        # E(t) = E(t-1) + (y_c^2 - E(t-1)) / M,  M = _EXCITED_MEMORY
        self.energy += (yc * yc - self.energy) / _EXCITED_MEMORY
        above = noise_var <= 0.0 or self.energy > _EXCITED_SNR * noise_var
        self.excited_run = self.excited_run + 1 if above else 0

    @property
    def excited(self) -> bool:
        """The vibration has been well above the noise floor (``E > _EXCITED_SNR sigma^2``,
        or ``sigma^2`` not known yet) for the last ``_EXCITED_RUN`` samples."""
        return self.excited_run >= _EXCITED_RUN

    def update(self, loss_increments: Any) -> int:
        """One sample of the loss increments (V^2, shape (n_max,)); returns the accepted order."""
        self.selector.update(loss_increments)
        k_test = self.selector.order_test
        if self.gate and k_test < self.accepted and not self.excited:
            # the excitation gate: a window at the noise floor is no evidence for a decrease
            k_test = self.accepted
        self.accept(k_test)
        return self.accepted

    def accept(self, k_test: int) -> None:
        """Apply the order-change rule to one indication ``k_test``."""
        k = self.accepted
        if not self.supervise:
            self._change(k_test)
            return
        if self.holdoff > 0:
            # after a veto the indications of one order window are not counted
            self.holdoff -= 1
            k_test = k
        if k_test == k:
            self.streak_dir = 0
            self.streak_count = 0
            self.streak_target = k
            return
        d = 1 if k_test > k else -1
        if d == self.streak_dir:
            self.streak_count += 1
            self.streak_target = (min(self.streak_target, k_test) if d > 0
                                  else max(self.streak_target, k_test))
        else:
            self.streak_dir = d
            self.streak_count = 1
            self.streak_target = k_test
        need = self.persistence_up if d > 0 else self.persistence_down
        # section 2.3: accepted iff the run of consistent tests is GREATER than N_f
        if self.streak_count > need:
            target = self.streak_target
            self.streak_dir = 0
            self.streak_count = 0
            if self._p.order_robust and self._ident is not None and not self.admits(k, target):
                self.vetoes += 1
                self.streak_target = k
                self.holdoff = self._p.order_window
                return
            self._change(target)

    def _change(self, order: int) -> None:
        if order != self.accepted:
            self.changes += 1
        self.accepted = order

    def admits(self, k: int, j: int) -> bool:
        """The robust boundary's decision on a change from order ``k`` to ``j`` (see the class)."""
        low, high = min(k, j), max(k, j)
        suffices = self.low_suffices(low, high)
        # decrease: made iff the lower order's controller suffices on the higher model;
        # increase: made iff the controller in use (the lower order's) does not
        return suffices if j < k else not suffices

    def low_suffices(self, low: int, high: int) -> bool:
        """Whether the controller on ARX(low) covers ARX(high): on the identifier's current
        estimates, it keeps ARX(low) and ARX(high) stable within ``stability_margin``
        and the energy of ARX(high)'s response to an input impulse under it is within
        ``order_robust_ratio`` of that under the controller on ARX(high)
        (:func:`controller.order.input_energy`)."""
        p = self._p
        ident = self._ident()
        c_low = self._controller_on(ident, low)
        if c_low is None:
            return False
        ss_low, K_low = c_low
        ss_high = loop_model(*ident.theta(high), p.increment_model)
        if not (covers(ss_low, ss_low[:2], K_low, p.stability_margin)
                and covers(ss_high, ss_low[:2], K_low, p.stability_margin)):
            return False
        c_high = self._controller_on(ident, high)
        e_high = math.inf if c_high is None else input_energy(ss_high, c_high[0][:2], c_high[1])
        # E(law on ARX(low) | ARX(high)) <= ratio E(law on ARX(high) | ARX(high))
        return input_energy(ss_high, ss_low[:2], K_low) <= p.order_robust_ratio * e_high

    def _controller_on(self, ident: DDSIdentifier, order: int) -> tuple[tuple, Any] | None:
        """(observer form on u, law gain Kx) of the controller built on ARX(order), or None."""
        p = self._p
        ss = loop_model(*ident.theta(order), p.increment_model)
        try:
            law = PredictiveLaw(*ss, p.horizon, p.control_weight, p.control_horizon,
                                p.relative_weight)
        except ValueError:
            return None
        return (ss, law.Kx) if law.g.any() else None


class Identifiability(Part):
    """Estimation window after move events and the identifiability condition.

    Estimation runs only within ``estimation_window`` samples of a move
    event (0 = always) and, with ``supervise_identifiability``, while the
    information matrix of the model in use is informative (else while it is
    positive definite).

    Attributes
    ----------
    monitor : IdentifiabilityMonitor
        Pivot test and freeze/resume decision.
    identifiable : bool
        The condition at its last evaluation (the ``identifiable`` output).
    """

    FIELDS = ("identifiable",)
    BLOCKS = ("monitor",)

    def __init__(self, p: ControllerParameters) -> None:
        self.monitor = IdentifiabilityMonitor(info_init=p.info_init,
                                              min_pivot=p.identifiability_threshold)
        self.window = p.estimation_window
        self.supervise = p.supervise_identifiability
        self.identifiable = False

    def update(self, ident: DDSIdentifier, order: int, since_event: int,
               stuck: bool) -> tuple[bool, bool]:
        """Decide this sample.

        Parameters
        ----------
        ident : DDSIdentifier
            The identifier (pivots of its factorisation).
        order : int
            Order of the model in use (its ``2 order`` pivots are tested).
        since_event : int
            Samples since the last move event.
        stuck : bool
            The measurement is stuck (no estimation, the check waits).

        Returns
        -------
        in_window : bool
            Inside the estimation window.
        estimate : bool
            Estimation should run.
        """
        in_window = self.window == 0 or since_event < self.window
        if stuck or not in_window:
            # no information (stuck) or outside the window: the check waits
            return in_window, False
        if self.supervise:
            self.monitor.update(ident.pivots[: 2 * order], ident.positive_definite)
            self.identifiable = self.monitor.identifiable
            return in_window, self.monitor.estimating
        self.identifiable = ident.positive_definite
        return in_window, True


class Estimator(Part):
    """The DDS identifier, started, stopped and restored by the supervision.

    When estimation stops the estimator's information (identifier and order
    rule) is saved; when it resumes it is restored with regressors rebuilt
    from the :class:`DataHistory`, so the samples in between (closed-loop
    data without information) never enter the model.  Outside the
    estimation window the identifier is not run at all; inside it, while
    frozen for lack of information, it runs as the excitation probe of the
    identifiability check.

    Parameters
    ----------
    p : ControllerParameters
    history : DataHistory
        The controller's data history (regressors on restore).
    order : OrderSupervisor
        Saved and restored with the identifier.

    Attributes
    ----------
    ident : DDSIdentifier
    estimating : bool
        Estimation running.
    stale : bool
        The identifier skipped samples (its regressors are out of date).
    saved : dict or None
        Snapshot of the estimator while estimation is stopped.
    pre_event : dict or None
        Snapshot at the last move event (before that move's estimation window).
    last_fed : int
        Index of the last sample the identifier took (-1: none yet).
    """

    FIELDS = ("estimating", "stale", "saved", "pre_event", "last_fed")
    BLOCKS = ("ident",)

    def __init__(self, p: ControllerParameters, history: DataHistory,
                 order: OrderSupervisor) -> None:
        self.ident = DDSIdentifier(p.n_max, p.forgetting, p.info_init)
        self._n = p.n_max
        self._history = history
        self._order = order
        # the order rule's robust boundary reads the current estimates
        order.bind(lambda: self.ident)
        self.estimating = False
        self.stale = False
        self.saved: dict[str, Any] | None = None
        self.pre_event: dict[str, Any] | None = None
        self.last_fed = -1        # index of the last sample the identifier took

    def snapshot(self) -> dict[str, Any]:
        """The estimator now (identifier and order rule), data history excluded."""
        return {"ident": self.ident.get_state(), "order": self._order.get_state()}

    def current(self) -> dict[str, Any]:
        """The saved snapshot while stopped, else a snapshot of now."""
        return self.saved if self.saved is not None else self.snapshot()

    def restore(self, snap: dict[str, Any]) -> None:
        """Restore a snapshot with the regressors of the current data history.

        Called in a step before the identifier's update of that step (the
        regressors are those of :meth:`DataHistory.regressors`).  A snapshot
        without ``"order"`` restores the identifier only.
        """
        phi, last = self._history.regressors(self._n)
        st = dict(snap["ident"])
        st["phi"] = phi
        st["phi_last"] = last
        st["t"] = self._history.t - 1
        self.ident.set_state(st)
        self.stale = False
        if "order" in snap:
            self._order.set_state(snap["order"])

    def gate(self, estimate: bool) -> None:
        """Start (restore the saved information) or stop (save it) the estimation."""
        if estimate and not self.estimating:
            if self.saved is not None:
                self.restore(self.saved)
                self.saved = None
            elif self.stale:
                self.restore({"ident": self.ident.get_state()})
            self.estimating = True
        elif not estimate and self.estimating:
            self.saved = self.snapshot()
            self.estimating = False

    def switch_to(self, snap: dict[str, Any]) -> None:
        """Continue from ``snap`` (another direction's estimator): saved or restored now."""
        if self.saved is not None:
            self.saved = snap
        else:
            self.restore(snap)

    def mark_event(self) -> None:
        """Keep the estimator of before this move's estimation window."""
        self.pre_event = self.current()

    def back_to_pre_event(self) -> int:
        """Return to the estimator of the last move event (stopped); its accepted order."""
        snap = self.pre_event
        self.ident.set_state(dict(snap["ident"]))
        self.stale = True
        self.saved = snap
        self.estimating = False
        return int(snap["order"]["accepted"])

    def update(self, yc: float, w: float, probe: bool) -> bool:
        """The identifier's update with ``y_c(t)`` and the applied input ``w(t)`` (V).

        Parameters
        ----------
        probe : bool
            While stopped, run the identifier anyway (the excitation probe of
            the identifiability check, inside the estimation window).

        Returns
        -------
        bool
            The estimate was updated (the order rule takes its new losses).
        """
        if self.estimating:
            self.ident.update(yc, w)
            self.last_fed = self._history.t
            return True
        if probe:
            if self.stale:
                self.restore({"ident": self.ident.get_state()})
            self.ident.update(yc, w)
        else:
            self.stale = True
        return False
