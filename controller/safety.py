"""Safety supervisor: the authority of the active correction (a project addition).

The adaptive law is designed on an estimate; on a plant it has not learned
well, its correction ``u_c`` can add vibration instead of removing it.  This
part scales the correction by an *authority* ``alpha`` in [0, 1]
(``u = sat(u_s + alpha u_c)``) and decides, every sample, whether the
correction hurts.

Hurt tests (any one trips the supervisor)
-----------------------------------------
* **limit**: the applied correction at its bound ``correction_limit`` on
  ``safety_limit_run`` consecutive samples (a law that fights its bound is
  not damping anything).
* **growth in a passive phase**: while the smoothed reference ``u_s`` is
  constant (it changes by less than ``_US_STILL`` = 1 nV per sample; at rest, or travelling at constant speed) the structure is
  passive: without a correction its vibration energy can only decay (or
  stay at a disturbance's level).  With block energies
  ``B_k = sum y_c^2`` over consecutive blocks of ``D = _LAG`` samples, at
  the end of each block (all ``M + 1 = _LAGS + 1`` blocks in the passive
  phase, the authority above 0, ``b = c D sigma^2`` a noise floor with
  ``c = _FLOOR`` and ``sigma^2`` the residual variance of the identifier)::

      G = B_k / (B_{k-M} + b) > g    and    max_j B_{k-j} / (B_{k-j-1} + b) < G^(3/4)

  counts as hurt (``g = safety_growth``): the energy grew by more than
  ``g`` within ``M D`` = 48 samples, *spread over the blocks*, which for a
  passive structure only the correction can do (an unstable loop of model
  + law on the real plant grows exponentially: a pole of modulus ``rho``
  multiplies the energy by ``rho^(2 M D)``, evenly).  A disturbance does
  not: an impulse (a probe touch) or the onset of a stationary vibration
  raises the energy in one jump (one block ratio carries all of ``G``).
* **creep in a passive phase**: a loop that is only slightly unstable (the
  law a little out of phase at a lightly damped mode) grows too slowly for
  the 48-sample test, and the energy it injects then rings for seconds
  (damping ratios down to 0.5%).  With pair energies ``P_j = B_{k-2j} +
  B_{k-2j-1}`` (24 samples, which smooths the ripple of ``y^2`` at the arm
  modes), once ``2 M_L + 2`` blocks are in the passive phase::

      G_L = P_0 / (P_{M_L} + 2b) > g_L    and    max_j P_j / (P_{j+1} + 2b) < G_L^(1/2)

  counts as hurt (``M_L = _LONG`` = 4 pairs = 96 samples, ``g_L =
  _LONG_GROWTH`` = 1.25: a pole of modulus 1.0012 at the vibration).  Below
  that, authority has to be earned: while ``G_L > 1`` (the passive vibration
  more energetic than 96 samples before) the authority is *held* (not
  raised) and the ceiling does not recover; both rise only while the
  vibration decays (or sits at the noise floor, which ``b`` covers).
  (Giving the authority back at its rise rate instead delayed the trip on
  family plant 3: stop(+X) 1.57x J_ff.)  A window holding a jump
  (a pair ratio above ``_JUMP`` = 2: the onset of a vibration, an impulse)
  does not count as growth.

Under a random disturbance: no authority
----------------------------------------
A structure left alone (zero authority) only rings down.  Under a random
disturbance (floor vibration driving a lightly damped mode) its envelope
wanders, and a rise from a trough is an even growth over blocks, which the
tests above cannot tell from a slowly unstable loop: they trip on it again
and again, and every floor or threshold raised to stop that also hid real
runaways (docs/defaults.md, "Why the authority is not earned under a
disturbance").  So when the supervisor sees the structure *left alone*
creep (the creep test's statistic and spread at zero authority, in a
passive phase), it knows that its tests cannot judge now and gives no
authority (*disturbed*) for ``_DISTURBED_MEMORY`` samples from the last
such creep.  The hold is released at zero authority (it is set by the
growth tests, which run only while the correction acts; it used to latch).

Reaction and return
-------------------
On a trip the authority falls linearly to 0 within ``safety_fall_samples``
samples and the supervisor is *tripped*; the authority allowed from then on
(the *ceiling*) is a tenth of the authority at which the correction hurt (a loop
of plant and scaled law is stable for a small enough authority: the plant
is passive), recovering linearly to 1 over ``_CEILING_RECOVERY`` samples
(10 s at 400 Hz) without a trip.  While tripped the controller re-identifies (the
estimation window is opened again) and runs its transient mode.  The
authority rises again, linearly over ``safety_rise_samples`` samples, only
once (a) a model estimated *after* the trip is in use, (b) the controller
is in its adaptive mode and (c) that model has shown predictive ability on
recent data: the EW energy (memory 32) of its two-step prediction error
``y_c(t) - yhat(t|t-2)`` is below ``safety_qualify_ratio`` times that of
``y_c``, while ``y_c`` carries a vibration well above the noise floor
(``E_y > _QUALIFY_FLOOR sigma^2``: on noise alone no model can show
anything).  Out of the adaptive mode (a transient) the authority falls to 0
too, so that after every transient it is earned again from 0.  The
supervisor starts tripped (cold start): no correction from
a model that has not shown its predictive ability yet, and none before the
``confirm_events``-th move event since the cold start (2 in the defaults:
the first move's model, estimated on one ramp under whatever disturbance
the machine stands in, predicts the vibration's own dynamics well but says
little of the input's gain at the mode, and the prediction test cannot tell;
on the 200 tuning plants under floor vibration its correction during the
first move was above 1.1x the feed-forward's power in 29 of 600 windows,
docs/defaults.md); and authority is
earned per travel direction: on a reversal into a direction without a model
that was in control there (the first -X move, say), the supervisor is back
in its cold-start state (:meth:`SafetySupervisor.new_direction`), so no
correction earned on +X is carried into it.
"""
from __future__ import annotations

from dataclasses import dataclass

from controller.part import Part

__all__ = ["SafetySettings", "SafetySupervisor"]

#: Block length D (samples) of the growth test.
_LAG = 12
#: Blocks M over which the growth is measured.
_LAGS = 4
#: Block pairs M_L of the creep test (a slow, sustained growth), and its ratio g_L.
_LONG = 4
_LONG_GROWTH = 1.25
#: Change of u_s per sample (V) below which the reference counts as constant.
_US_STILL = 1e-9
#: A pair ratio above this is a jump (an onset, an impulse), not a creep.
_JUMP = 2.0
#: Noise-floor multiple c added to the y-energy growth threshold.
_FLOOR = 4.0
#: Memory (samples) of the energies of the qualification test.
_Q_MEMORY = 32.0
#: y_c must carry this many times the noise variance to qualify a model.
_QUALIFY_FLOOR = 20.0
#: Fraction of the authority at a trip that becomes the ceiling.
_CEILING_FACTOR = 0.1
#: Samples for the authority ceiling to recover from 0 to 1 after a trip.
_CEILING_RECOVERY = 4000.0
#: Samples (5 s) without a rise of the authority after the structure, left alone, crept up.
_DISTURBED_MEMORY = 2000
#: Largest authority ever given (a gain margin on the plant of 1 / _MAX_AUTHORITY for
#: a loop of model and law that is stable at full authority).
_MAX_AUTHORITY = 0.5


@dataclass(frozen=True)
class SafetySettings:
    """Settings of :class:`SafetySupervisor` (validated by ``ControllerParameters``).

    Attributes
    ----------
    enabled : bool
        False: authority 1 always, no tests (the former behaviour).
    growth : float
        Energy growth ratio ``g`` (> 1) over ``_LAGS`` blocks of ``_LAG``
        samples, spread over the blocks, in a passive phase.
    limit_run : int
        Consecutive samples at the correction bound that count as hurt.
    fall_samples, rise_samples : int
        Samples for the authority to fall from 1 to 0 / rise from 0 to 1.
    qualify_ratio : float
        Largest 2-step prediction-error energy, relative to the energy of
        ``y_c``, of a model allowed to take authority back.
    confirm_events : int
        Move events since the cold start before a model may qualify (0 or 1:
        the first move's model, the controller has no model before a move; 2:
        a model whose estimation has seen two moves).
    """

    enabled: bool = True
    growth: float = 2.5
    limit_run: int = 2
    fall_samples: int = 4
    rise_samples: int = 100
    qualify_ratio: float = 0.25
    confirm_events: int = 0

    def __post_init__(self) -> None:
        if not self.growth > 1.0:
            raise ValueError(f"safety growth must be > 1, got {self.growth!r}")
        for name in ("limit_run", "fall_samples", "rise_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"safety {name} must be an integer >= 1, got {v!r}")
        v = self.confirm_events
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"safety confirm_events must be an integer >= 0, got {v!r}")
        if not 0.0 < self.qualify_ratio:
            raise ValueError(f"safety qualify_ratio must be > 0, got {self.qualify_ratio!r}")


class SafetySupervisor(Part):
    """Authority of the correction (see the module docstring).

    Parameters
    ----------
    settings : SafetySettings

    Attributes
    ----------
    alpha : float
        Authority of the next sample's correction, in [0, 1].
    ceiling : float
        Largest authority allowed now (cut on a trip, recovering).
    tripped, hurt : bool
        Waiting for a model that predicts; the correction hurt this sample.
    disturbed : int
        Samples left without a rise of the authority: the structure, left alone,
        crept up (a random disturbance, which the tests cannot judge).
    trips : int
        Number of trips so far.
    since_trip : int
        Samples since the last trip (the controller re-identifies after one).
    """

    FIELDS = ("alpha", "tripped", "trips", "renewed", "ey", "qe", "qy", "pos", "block",
              "passive", "limit_count", "us_prev", "hurt", "ceiling", "since_trip", "_ey_lag",
              "hold", "disturbed")

    def __init__(self, settings: SafetySettings) -> None:
        self.s = settings
        self.alpha = 0.0 if settings.enabled else 1.0
        self.tripped = bool(settings.enabled)   # cold start: nothing shown yet
        self.trips = 0
        self.renewed = False      # a model was estimated since the last trip
        self.ey = 0.0             # energy of y_c in the current block
        self.block = 0            # samples in the current block
        self.qe = 0.0             # EW energy of the 2-step prediction error (memory _Q_MEMORY)
        self.qy = 0.0             # EW energy of y_c (memory _Q_MEMORY)
        self._ey_lag = [0.0] * (2 * _LONG + 2)   # the last 2 _LONG + 2 block energies (ring)
        self.ceiling = _MAX_AUTHORITY   # largest authority allowed (cut on each trip)
        self.pos = 0
        self.passive = 0          # samples since u_s last changed
        self.limit_count = 0
        self.us_prev = 0.0
        self.hurt = False
        self.since_trip = 10 ** 9
        self.hold = False         # the energy grows in a passive phase: no rise
        self.disturbed = 0        # samples left without authority: a disturbance was seen

    def model_renewed(self) -> None:
        """Tell the supervisor that a newly estimated model is in use."""
        self.renewed = True

    def new_direction(self) -> None:
        """A reversal into a direction without a model that was in control there.

        The authority earned in the other direction does not carry over: the
        supervisor is back in its cold-start state (authority falling to 0,
        waiting for a model renewed since now that predicts), without a trip
        (the ceiling is kept).
        """
        if self.s.enabled:
            self.tripped = True
            self.renewed = False

    def _creep(self, floor: float) -> tuple[float, float]:
        """The creep statistic of the newest blocks: ``(G_L, max_j P_j / (P_{j+1} + 2b))``.

        Pair energies ``P_j = B_{k-2j} + B_{k-2j-1}`` (24 samples: less ripple of
        ``y^2`` at the arm modes), ``b = floor`` (V^2 per block).
        """
        ring, n, p0 = self._ey_lag, len(self._ey_lag), self.pos - 1
        pairs = [ring[(p0 - 2 * j) % n] + ring[(p0 - 2 * j - 1) % n] for j in range(_LONG + 1)]
        pr = [pairs[j] / (pairs[j + 1] + 2.0 * floor) for j in range(_LONG)]
        return pairs[0] / (pairs[_LONG] + 2.0 * floor), max(pr)

    def update(self, yc: float, e2: float, u_c: float, u_s: float, at_limit: bool,
               adaptive: bool, noise_var: float, moves: int = 0) -> float:
        """One sample; returns the authority for the next sample's correction.

        Parameters
        ----------
        yc : float
            Vibration with the measurement mean removed (V).
        e2 : float
            Two-step prediction error ``y_c(t) - yhat(t|t-2)`` of the model in use (V).
        u_c : float
            Correction of the law this sample (V, before the authority; not
            used by the tests, which judge ``y_c``).
        u_s : float
            Smoothed reference this sample (V).
        at_limit : bool
            ``|u_c|`` at ``correction_limit``.
        adaptive : bool
            The controller is in its adaptive mode (mode 1) with a model that
            passed the stability check.
        noise_var : float
            Noise variance estimate ``sigma^2`` (V^2; 0 if unknown).
        moves : int
            Move events since the cold start (a model qualifies only from
            ``confirm_events`` on).

        Returns
        -------
        float
            Authority ``alpha`` in [0, 1].
        """
        s = self.s
        if not s.enabled:
            return 1.0
        self.since_trip += 1
        self.disturbed = max(0, self.disturbed - 1)
        gq = 1.0 / _Q_MEMORY
        self.qe += gq * (e2 * e2 - self.qe)
        self.qy += gq * (yc * yc - self.qy)
        # u_s settles on a constant only geometrically (eq. 15: by a_s per sample,
        # exactly 0 only at underflow, ~250 samples after a stop): a change below
        # _US_STILL (V) is no change of the reference
        if abs(u_s - self.us_prev) > _US_STILL:
            self.passive = 0
        else:
            self.passive += 1
        self.us_prev = u_s
        self.ey += yc * yc
        self.block += 1
        done = self.block >= _LAG
        ring = self._ey_lag
        if done:
            ring[self.pos] = self.ey
            self.pos = (self.pos + 1) % len(ring)
            self.ey = 0.0
            self.block = 0
        self.limit_count = self.limit_count + 1 if at_limit else 0
        hurt = False
        # the tests' noise floor b = c D sigma^2 (V^2 per block), needed at block ends
        floor = _FLOOR * _LAG * max(noise_var, 0.0) + 1e-300 if done else 0.0
        if done and self.alpha > 0.0 and self.limit_count < s.limit_run:
            # the growth tests, at the end of a block (the limit test trips below)
            self.hold = False
            n = len(ring)
            p0 = self.pos - 1          # newest block
            ratios = [ring[(p0 - j) % n] / (ring[(p0 - j - 1) % n] + floor) for j in range(_LAGS)]
            if self.passive >= (_LAGS + 1) * _LAG:
                # (growth) G = B_k / (B_{k-M} + b) > g, spread: every block ratio < G^(3/4)
                total = ring[p0 % n] / (ring[(p0 - _LAGS) % n] + floor)
                hurt = total > s.growth and max(ratios) < total ** 0.75
            if not hurt and self.passive >= (2 * _LONG + 2) * _LAG:
                total, pr_max = self._creep(floor)
                # (creep) G_L = P_0 / (P_{M_L} + 2b) > g_L, spread: every pair ratio < G_L^(1/2)
                hurt = total > _LONG_GROWTH and pr_max < total ** 0.5
                # the energy above that of 96 samples ago, with no jump (an onset or an
                # impulse: a pair ratio above _JUMP) in between: the authority is held
                self.hold = total > 1.0 and pr_max < _JUMP
        if done and self.alpha == 0.0:
            # the growth tests run only while the correction acts: at zero authority
            # nothing they found can still hold the rise back (else the hold latches)
            self.hold = False
            if self.passive >= (2 * _LONG + 2) * _LAG:
                total, pr_max = self._creep(floor)
                # (disturbed) a creep while nothing acts: the structure left alone rises,
                # which only an outside random disturbance does; the growth tests cannot
                # tell that wander from a correction that hurts, so no authority for now
                if total > _LONG_GROWTH and pr_max < total ** 0.5:
                    self.disturbed = _DISTURBED_MEMORY
        if self.alpha > 0.0 and self.limit_count >= s.limit_run:
            hurt = True
        self.hurt = hurt
        if not self.hold:
            self.ceiling = min(_MAX_AUTHORITY, self.ceiling + 1.0 / _CEILING_RECOVERY)
        if hurt:
            if not self.tripped:
                # the loop hurt at this authority: come back at a tenth of it at most
                self.ceiling = _CEILING_FACTOR * self.alpha
            self.tripped = True
            self.renewed = False
            self.trips += 1
            self.since_trip = 0
        if self.tripped:
            if (self.renewed and adaptive and moves >= s.confirm_events
                    and self.qy > _QUALIFY_FLOOR * max(noise_var, 0.0)
                    and self.qe < s.qualify_ratio * self.qy):
                self.tripped = False
        if self.tripped or not adaptive:
            # (out of the adaptive mode the law is not applied: the authority is earned
            # again, from 0, when it comes back)
            self.alpha = max(0.0, self.alpha - 1.0 / s.fall_samples)
        elif not self.hold and not self.disturbed:
            self.alpha = min(self.ceiling, self.alpha + 1.0 / s.rise_samples)
        return self.alpha
