"""CMM X-axis plant: velocity servo, arm and drive modes, accelerometer, filter.

Physical model (all parameters in :class:`plant_models.parameters.PlantParameters`)
-----------------------------------------------------------------------------------
Command ``u`` [V] -> transport delay ``tau`` -> 2nd-order closed velocity loop::

    v'' + 2 zeta_s w_s v' + w_s^2 v = w_s^2 K_v u(t - tau)      (carriage velocity v)
    x_c' = v,   a_c = v'                                         (position, acceleration)

The carriage acceleration ``a_c`` base-excites the structural modes. Each mode
``i`` has a modal coordinate ``q_i`` [m] (relative X displacement of the probe
per unit participation, Gamma_i normalised to 1)::

    q_i'' + 2 zeta_i w_i q_i' + w_i^2 q_i = -c_i (a_c + a_b) + b_i F

with ``c_i = 1`` for the arm modes and ``c_d = c(v) = (1 + tanh(v / v_d)) / 2``
for the drive (belt/guide) mode: the drive mode is always there (its state is
continuous), but the drive force couples into it only when the carriage moves
+X (paper, section 3, Fig. 4). Two structural disturbances enter, both held
over a step like the command (inputs ``base_acceleration`` and
``probe_force`` of :meth:`CMMPlant.step`):

* ``a_b`` [m/s^2], floor vibration as X acceleration of the machine base. The
  carriage is held to the base in X by its drive, so its motion relative to
  the base is the servo's (``velocity`` and ``position`` are relative, as the
  tachometer and the scale measure them) and its absolute acceleration is
  ``a_c + a_b``: the floor excites the structure exactly as the carriage's own
  acceleration does, through the same participation (the drive's own
  compliance is the drive mode; the servo's rejection of the carriage's
  inertial load is not modelled).
* ``F`` [N], a force along X at the probe tip (a probe touch). It drives the
  arm modes through their effective modal mass ``m_eff,i``:
  ``b_i = p_i / m_eff,i`` (``b_d = 0``: the reaction reaches the carriage,
  which the drive holds).

The accelerometer at the probe measures the *absolute* X acceleration of the
probe, rigid-body carriage acceleration plus the modal accelerations::

    a_p = a_c + a_b + sum_i p_i q_i''
        = (a_c + a_b) (1 - sum_i p_i c_i) - sum_i p_i (2 zeta_i w_i q_i' + w_i^2 q_i)
          + sum_i p_i b_i F

i.e. ``a_p(s) = (a_c + a_b)(s) [1 - sum_i p_i c_i s^2 / (s^2 + 2 zeta_i w_i s + w_i^2)]
+ F(s) sum_i (p_i^2 / m_eff,i) s^2 / (s^2 + 2 zeta_i w_i s + w_i^2)``:
the quasi-static part of each mode cancels, so at low frequency the probe
follows the carriage (and a constant floor acceleration is measured as it is),
and a constant command gives no steady acceleration (B(1) = 0).
``p_i = phi_i(probe) Gamma_i`` is the mode's tip factor
(:mod:`plant_models.beam`): it can have either sign, and a truncated set of
modes obeys no sum rule (only the sum over all modes is 1); the first bending
mode's is 1.167 (tip-mass cantilever).

The anti-aliasing filter of order ``N`` (even) is a cascade of ``N / 2``
second-order sections with the poles of :func:`scipy.signal.butter` or
:func:`scipy.signal.bessel` (``norm="mag"``) scaled to the cut-off ``w_f``;
section ``j`` with normalised coefficients ``(a_1j, a_2j)`` (pole pair of
``s^2 + a_1j s + a_2j``), input ``z_{j-1}`` (``z_0 = a_p``), unit d.c. gain::

    z_j'' + a_1j w_f z_j' + a_2j w_f^2 z_j = a_2j w_f^2 z_{j-1}
    y = S z_{N/2} / g + bias + noise_k               (S = 1 V/g, g = 9.80665 m/s^2)

(the default, 2nd-order Butterworth: ``a_1 = sqrt(2)``, ``a_2 = 1``).

The arm mode frequencies follow the cantilever scaling
``f_i(e) = f_i,ext (L_e / L(e))^p_i`` with the overhang ``L(e)`` linear in the
extension ``e``; retracting moves the arm modes far above the 50 Hz filter,
where the servo barely excites them and the filter attenuates them.

State vector (length ``3 + 2 n_modes + 2 + N``)::

    [x_c, v, a_c, q_1, q_1', ..., q_n, q_n', q_d, q_d', z_1, z_1', ..., z_{N/2}, z_{N/2}']

Discretisation
--------------
Over a step ``[t, t + h]`` the command is held (zero-order hold) and the
delayed command ``u(t - tau)`` is piecewise constant with break points where
earlier commands arrive. The step is integrated exactly, piece by piece, with
the matrix exponential of the augmented system ``[[A, B], [0, 0]]``
(``scipy.linalg.expm``). The drive coupling ``c`` is evaluated from the
carriage velocity and held over the step: the servo is upstream of the modes,
so the velocity at the end of the step is known exactly before ``c`` is
chosen (the disturbances do not act on the servo), and ``c`` is the exact mean of ``c(v(t))`` over the step for a
velocity linear in time between its two end values (the only approximation;
it is exact whenever ``c`` is saturated at 0 or 1, i.e. for ``|v| > 20 v_d``). Every path through ``A(c)`` contains at most
one ``c``-dependent edge (servo -> drive mode, servo -> filter), so the exact
step map is *affine in c*: ``M(c) = M(0) + c (M(1) - M(0))``; ``M(0)`` and
``M(1) - M(0)`` are cached, stacked (one matrix-vector product per step),
per (step length, extension, break-point offsets), so a fixed-step run
computes matrix exponentials only in its first steps (about 6 us per step
afterwards); a variable step or a continuously changing extension computes
them again (about 0.1-0.3 ms per step). Break points within 1e-12 s of the
step ends are snapped to them (a timing error below 1 ps). The disturbances
are held over the whole step (no delay); their step map
``G(c) = int_0^h exp(A(c) s) ds B_d(c)`` is affine in ``c`` for the same reason,
cached per (step length, extension), and applied only when a disturbance is
non-zero (a run without disturbances takes exactly the same operations).

Noise: one standard normal is drawn per output sample, in order, from a PCG64
generator seeded with ``seed``, so output ``k`` has the same noise whatever
the step sizes.
"""
from __future__ import annotations

import math
from collections import OrderedDict, namedtuple
from typing import Dict, Optional, Sequence, Tuple, Union

import functools

import control
import numpy as np
import scipy.linalg
import scipy.signal

from .parameters import STANDARD_GRAVITY, PlantParameters, check_extension
from .validation import check_real

__all__ = [
    "CMMPlant",
    "PlantOutputs",
    "continuous_matrices",
    "linear_model",
    "simulate",
    "direction_coupling",
    "mean_direction_coupling",
    "disturbance_matrix",
    "filter_sections",
    "DISTURBANCES",
]

#: Names of the disturbance inputs, in the column order of :func:`disturbance_matrix`:
#: floor vibration as X acceleration of the machine base [m/s^2], force along X
#: at the probe tip [N].
DISTURBANCES: Tuple[str, str] = ("base_acceleration", "probe_force")

#: Outputs at one instant: ``y`` [V] measured accelerometer signal (filtered,
#: with bias and this sample's noise), ``velocity`` [m/s] and ``position`` [m]
#: of the X carriage.
PlantOutputs = namedtuple("PlantOutputs", ["y", "velocity", "position"])

#: Break points closer than this to a step boundary [s] are snapped to it.
_SNAP = 1e-12
#: Maximum number of cached step maps (variable-step runs evict the oldest).
_CACHE_SIZE = 512
_STATE_VERSION = "CMMPlant-state-1"


def direction_coupling(velocity: float, direction_velocity: float) -> float:
    """Coupling of the drive mode to the drive, ``c(v) = (1 + tanh(v / v_d)) / 2``.

    Parameters
    ----------
    velocity : float
        Carriage velocity v [m/s].
    direction_velocity : float
        Velocity scale v_d [m/s] of the smooth switch.

    Returns
    -------
    float
        c in [0, 1]: 1 moving +X, 0 moving -X, 1/2 at rest.
    """
    return 0.5 * (1.0 + math.tanh(velocity / direction_velocity))


def mean_direction_coupling(v0: float, v1: float, direction_velocity: float) -> float:
    """Mean of ``c(v)`` over a step in which ``v`` goes linearly from ``v0`` to ``v1``.

    ``mean c = 1/2 + v_d [log cosh(v1/v_d) - log cosh(v0/v_d)] / (2 (v1 - v0))``
    (exact integral of the tanh switch along a linear velocity ramp).

    Parameters
    ----------
    v0, v1 : float
        Carriage velocity [m/s] at the start and at the end of the step.
    direction_velocity : float
        Velocity scale v_d [m/s].

    Returns
    -------
    float
        Mean coupling in [0, 1].
    """
    a0 = v0 / direction_velocity
    a1 = v1 / direction_velocity
    if abs(a1 - a0) < 1e-6:
        return direction_coupling(0.5 * (v0 + v1), direction_velocity)
    # log cosh a = |a| + log1p(exp(-2|a|)) - log 2 (overflow-free); the log 2 cancels
    b0, b1 = abs(a0), abs(a1)
    dlc = b1 - b0 + math.log1p(math.exp(-2.0 * b1)) - math.log1p(math.exp(-2.0 * b0))
    c = 0.5 + 0.5 * dlc / (a1 - a0)
    return min(1.0, max(0.0, c))


def _state_size(params: PlantParameters) -> int:
    return 3 + 2 * len(params.arm_mode_frequencies_extended) + 2 + params.filter_order


@functools.lru_cache(maxsize=32)
def filter_sections(order: int, kind: str) -> Tuple[Tuple[float, float], ...]:
    """Second-order sections of the anti-aliasing low-pass, normalised to 1 rad/s.

    Parameters
    ----------
    order : int
        Even filter order ``N`` (2..8).
    kind : {"butterworth", "bessel"}
        Design: :func:`scipy.signal.butter` or :func:`scipy.signal.bessel`
        with ``norm="mag"`` (-3 dB at the cut-off), analog.

    Returns
    -------
    tuple of (a1, a2), length N / 2
        Each section's denominator ``s^2 + a1 s + a2`` (one conjugate pole
        pair ``p``: ``a1 = -2 Re p``, ``a2 = |p|^2``), lowest Q first.
    """
    if isinstance(order, bool) or not isinstance(order, int) or order < 2 or order % 2:
        raise ValueError(f"filter order must be an even integer >= 2, got {order!r}")
    if kind == "butterworth":
        _, poles, _ = scipy.signal.butter(order, 1.0, analog=True, output="zpk")
    elif kind == "bessel":
        _, poles, _ = scipy.signal.bessel(order, 1.0, analog=True, norm="mag", output="zpk")
    else:
        raise ValueError(f"filter type must be 'butterworth' or 'bessel', got {kind!r}")
    upper = [p for p in poles if p.imag > 0.0]
    if len(upper) != order // 2:
        raise ValueError(f"{kind} filter of order {order}: expected {order // 2} pole pairs")
    sections = [(float(-2.0 * p.real), float(p.real * p.real + p.imag * p.imag)) for p in upper]
    # lowest Q = sqrt(a2) / a1 first
    sections.sort(key=lambda s: math.sqrt(s[1]) / s[0])
    return tuple(sections)


def continuous_matrices(
    params: PlantParameters, extension: Optional[float] = None, coupling: float = 1.0
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time matrices of the full plant (position included), no delay.

    Parameters
    ----------
    params : PlantParameters
        Physical parameters.
    extension : float, optional
        Arm extension in [0, 1]; default ``params.arm_extension``.
    coupling : float
        Drive-mode coupling c in [0, 1] (1 = moving +X, 0 = moving -X).

    Returns
    -------
    A : ndarray, shape (n, n)
        State matrix, state as in the module docstring.
    B : ndarray, shape (n, 1)
        Input matrix from the (delayed) command [V].
    C : ndarray, shape (1, n)
        Output matrix to the noiseless measured signal before bias [V].
    """
    e = params.arm_extension if extension is None else check_extension(extension)
    c = float(coupling)
    if not 0.0 <= c <= 1.0:
        raise ValueError(f"coupling must be in [0, 1], got {coupling!r}")
    n = _state_size(params)
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    C = np.zeros((1, n))
    ws = 2.0 * math.pi * params.servo_frequency
    zs = params.servo_damping
    # x_c' = v ; v' = a_c
    A[0, 1] = 1.0
    A[1, 2] = 1.0
    # a_c' = w_s^2 (K_v u(t - tau) - v) - 2 zeta_s w_s a_c
    A[2, 1] = -ws * ws
    A[2, 2] = -2.0 * zs * ws
    B[2, 0] = ws * ws * params.servo_gain
    freqs = list(params.arm_mode_frequencies(e)) + [params.drive_mode_frequency]
    damps = list(params.arm_mode_damping) + [params.drive_mode_damping]
    parts = list(params.arm_mode_participation) + [params.drive_mode_participation]
    coups = [1.0] * len(params.arm_mode_frequencies_extended) + [c]
    i_f = n - params.filter_order  # first filter section
    wf = 2.0 * math.pi * params.filter_cutoff
    # probe acceleration a_p = a_c (1 - sum p_i c_i) - sum p_i (2 zeta_i w_i q_i' + w_i^2 q_i)
    probe = np.zeros(n)
    probe[2] = 1.0 - sum(p * ci for p, ci in zip(parts, coups))
    for k, (f, z, p, ci) in enumerate(zip(freqs, damps, parts, coups)):
        iq = 3 + 2 * k
        w = 2.0 * math.pi * f
        # q_i'' = -c_i a_c - 2 zeta_i w_i q_i' - w_i^2 q_i
        A[iq, iq + 1] = 1.0
        A[iq + 1, iq] = -w * w
        A[iq + 1, iq + 1] = -2.0 * z * w
        A[iq + 1, 2] = -ci
        probe[iq] = -p * w * w
        probe[iq + 1] = -2.0 * p * z * w
    # z_j'' = a_2j w_f^2 (z_{j-1} - z_j) - a_1j w_f z_j'   (z_0 = a_p; Butterworth
    # order 2: a_1 = sqrt(2), a_2 = 1)
    for j, (a1, a2) in enumerate(filter_sections(params.filter_order, params.filter_type)):
        iz = i_f + 2 * j
        g = wf * wf * a2
        A[iz, iz + 1] = 1.0
        if j == 0:
            A[iz + 1, :] = g * probe
        else:
            A[iz + 1, iz - 2] = g
        A[iz + 1, iz] -= g
        A[iz + 1, iz + 1] -= a1 * wf
    # y = S z_{N/2} / g
    C[0, n - 2] = params.accelerometer_sensitivity / STANDARD_GRAVITY
    return A, B, C


def disturbance_matrix(
    params: PlantParameters, extension: Optional[float] = None, coupling: float = 1.0
) -> np.ndarray:
    """Continuous-time input matrix of the structural disturbances.

    Parameters
    ----------
    params : PlantParameters
        Physical parameters.
    extension : float, optional
        Arm extension in [0, 1]; default ``params.arm_extension``.
    coupling : float
        Drive-mode coupling c in [0, 1].

    Returns
    -------
    ndarray, shape (n, 2)
        Columns in the order of :data:`DISTURBANCES`: base acceleration
        ``a_b`` [m/s^2] (it enters wherever the carriage acceleration excites
        the structure: the column of ``a_c`` in ``A`` without the servo rows)
        and probe force ``F`` [N] (``p_i / m_eff,i`` into each arm mode, and
        their sum through ``a_p`` into the filter); state as in the module
        docstring.
    """
    A, _, _ = continuous_matrices(params, extension, coupling)
    n = A.shape[0]
    Bd = np.zeros((n, 2))
    # a_b: q_i'' gets -c_i a_b, the filter input a_p gets (1 - sum p_i c_i) a_b
    Bd[3:, 0] = A[3:, 2]
    # F: q_i'' gets p_i F / m_eff,i (arm modes); a_p gets sum p_i^2 F / m_eff,i
    i_f = n - params.filter_order
    a1, a2 = filter_sections(params.filter_order, params.filter_type)[0]
    wf = 2.0 * math.pi * params.filter_cutoff
    to_probe = 0.0
    for k, (p, m) in enumerate(zip(params.arm_mode_participation,
                                   params.arm_mode_effective_mass)):
        b = p / m
        Bd[3 + 2 * k + 1, 1] = b
        to_probe += p * b
    Bd[i_f + 1, 1] = wf * wf * a2 * to_probe
    return Bd


def linear_model(params: PlantParameters, direction: int = +1, *,
                 disturbances: bool = False) -> control.StateSpace:
    """Continuous-time LTI model from the servo command (and the disturbances) to the signal.

    The transport delay ``params.servo_delay`` is *not* included (apply it
    separately, e.g. by shifting the input or with ``control.pade``); the
    carriage position (an unobservable integrator) is left out, so the state
    is ``[v, a_c, q_1, q_1', ..., q_d, q_d', z_1, z_1', ..., z_{N/2}, z_{N/2}']``.

    Parameters
    ----------
    params : PlantParameters
        Physical parameters (``arm_extension`` is used).
    direction : {+1, -1, 0}
        Direction of travel: drive coupling c = 1 (+X), 0 (-X), 1/2 (at rest).
    disturbances : bool
        Also the inputs ``base_acceleration`` [m/s^2] and ``probe_force`` [N]
        (:func:`disturbance_matrix`), after ``u``.

    Returns
    -------
    control.StateSpace
        Model from ``u`` [V] (and ``base_acceleration``, ``probe_force``:
        3 inputs) to ``y`` [V] before bias and noise.
    """
    if direction not in (1, -1, 0) or isinstance(direction, bool):
        raise ValueError(f"direction must be +1, -1 or 0, got {direction!r}")
    c = {1: 1.0, -1: 0.0, 0: 0.5}[int(direction)]
    A, B, C = continuous_matrices(params, coupling=c)
    if disturbances:
        B = np.hstack((B, disturbance_matrix(params, coupling=c)))
    return control.ss(A[1:, 1:], B[1:], C[:, 1:], np.zeros((1, B.shape[1])))


class CMMPlant:
    """Simulated CMM X axis with its horizontal arm (see the module docstring).

    Parameters
    ----------
    params : PlantParameters
        Physical parameters; the plant starts at rest at time 0 with the
        extension ``params.arm_extension``.
    fixed_direction : {None, +1, -1, 0}, optional
        ``None`` (default): the drive coupling follows the carriage velocity,
        ``c(v) = (1 + tanh(v / v_d)) / 2``. Otherwise the coupling is frozen
        at 1, 0 or 1/2 and the plant is exactly the linear model
        :func:`linear_model` (``direction``) plus delay, bias and noise
        (used by the discretisation tests).
    """

    def __init__(self, params: PlantParameters, *, fixed_direction: Optional[int] = None) -> None:
        if not isinstance(params, PlantParameters):
            raise ValueError(f"params must be a PlantParameters, got {type(params).__name__}")
        if fixed_direction is not None and (
            isinstance(fixed_direction, bool) or fixed_direction not in (1, -1, 0)
        ):
            raise ValueError(f"fixed_direction must be None, +1, -1 or 0, got {fixed_direction!r}")
        self._p = params
        self._fixed_c = None if fixed_direction is None else {1: 1.0, -1: 0.0, 0: 0.5}[fixed_direction]
        self._n = _state_size(params)
        self._iz = self._n - 2
        self._gain = params.accelerometer_sensitivity / STANDARD_GRAVITY
        self._tau = float(params.servo_delay)
        self._e = float(params.arm_extension)
        self._x = np.zeros(self._n)
        self._t = 0.0
        self._k = 0  # index of the current output sample
        self._u_eff = 0.0  # delayed command acting now
        self._pend_off: list = []  # time [s] from now until each pending command acts
        self._pend_u: list = []
        self._rng = np.random.Generator(np.random.PCG64(params.seed))
        self._noise = params.noise_std * self._rng.standard_normal()
        self._cache: "OrderedDict[tuple, tuple]" = OrderedDict()
        self._dist_cache: "OrderedDict[tuple, np.ndarray]" = OrderedDict()

    # ------------------------------------------------------------------ properties
    @property
    def params(self) -> PlantParameters:
        """The plant's parameters (``arm_extension`` there is the initial one)."""
        return self._p

    @property
    def time(self) -> float:
        """Current time [s]."""
        return self._t

    @property
    def arm_extension(self) -> float:
        """Current arm extension in [0, 1]."""
        return self._e

    @property
    def state_vector(self) -> np.ndarray:
        """Copy of the continuous state, shape (n,), layout as in the module docstring."""
        return self._x.copy()

    # ------------------------------------------------------------------ API
    def outputs(self) -> PlantOutputs:
        """Outputs at the current time (this sample's noise included).

        Returns
        -------
        PlantOutputs
            ``y`` [V], ``velocity`` [m/s], ``position`` [m].
        """
        x = self._x
        return PlantOutputs(
            float(self._gain * x[self._iz] + self._p.sensor_bias + self._noise),
            float(x[1]),
            float(x[0]),
        )

    def set_arm_extension(self, e: float) -> None:
        """Change the arm extension (between steps; the state is kept, continuous).

        Parameters
        ----------
        e : float
            New extension in [0, 1].
        """
        self._e = check_extension(e)

    def step(self, u: float, h: float, *, base_acceleration: float = 0.0,
             probe_force: float = 0.0) -> PlantOutputs:
        """Advance by ``h`` with ``u`` and the disturbances held over ``[t, t + h]``.

        Parameters
        ----------
        u : float
            Servo command [V], finite (acts after the servo delay).
        h : float
            Step length [s], finite and > 0.
        base_acceleration : float
            Floor vibration: X acceleration of the machine base [m/s^2],
            finite, held over the step (no delay).
        probe_force : float
            Force along X at the probe tip [N], finite, held over the step.

        Returns
        -------
        PlantOutputs
            Outputs at ``t + h`` (with the next noise sample).
        """
        if type(u) is not float or not math.isfinite(u):
            u = check_real("u", u)
        if type(h) is not float:
            h = check_real("h", h)
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"h must be finite and > 0 s, got {h!r}")
        disturbed = base_acceleration != 0.0 or probe_force != 0.0
        if disturbed:
            d = np.array([check_real("base_acceleration", base_acceleration),
                          check_real("probe_force", probe_force)])
        # the command arrives at the servo after the transport delay
        self._pend_off.append(self._tau)
        self._pend_u.append(u)
        u_now = self._u_eff
        offsets = []
        uvec = [u_now]
        keep_off = []
        keep_u = []
        hs = h - _SNAP
        for off, uu in zip(self._pend_off, self._pend_u):
            if off <= _SNAP:  # pending offsets are increasing: these act from the start
                uvec[0] = uu
            elif off < hs:
                offsets.append(off)
                uvec.append(uu)
            else:
                keep_off.append(off - h)
                keep_u.append(uu)
        self._pend_off = keep_off
        self._pend_u = keep_u
        self._u_eff = uvec[-1]
        key = (h, self._e, tuple(offsets))
        maps = self._cache.get(key)
        if maps is None:
            maps = self._build_maps(h, tuple(offsets))
            self._cache[key] = maps
            if len(self._cache) > _CACHE_SIZE:
                self._cache.popitem(last=False)
        n = self._n
        x = self._x
        z = np.concatenate((x, uvec))
        # x(t+h) = M(c) z = M_0 z + c (M_1 - M_0) z: both products in one
        w = maps @ z
        if disturbed:
            # the held disturbances' exact response over the step (not the servo rows)
            w = w + self._disturbance_maps(h) @ d
        c = self._fixed_c
        if c is None:
            # the servo rows (x_c, v, a_c) do not depend on c: exact v at t + h
            # (on Python floats: numpy scalars make the same IEEE operations slower)
            c = mean_direction_coupling(float(x[1]), float(w[1]), self._p.direction_velocity)
        if c == 0.0:
            x = w[:n]
        else:
            x = w[:n] + c * w[n:]
        self._x = x
        self._t += h
        self._k += 1
        self._noise = self._p.noise_std * self._rng.standard_normal()
        return PlantOutputs(
            self._gain * float(x[self._iz]) + self._p.sensor_bias + self._noise,
            float(x[1]),
            float(x[0]),
        )

    # ------------------------------------------------------------------ internals
    def _build_maps(self, h: float, offsets: Tuple[float, ...]) -> np.ndarray:
        """Exact step maps ``x+ = M(c) [x; u_0..u_m]``, ``M(c) = M_0 + c (M_1 - M_0)``.

        Returns ``[M_0; M_1 - M_0]`` stacked, shape (2n, n + m + 1): ``M_0``
        at c = 0 and ``M_1`` at c = 1 (exact: the map is affine in c, see the
        module docstring).
        """
        bounds = (0.0,) + offsets + (h,)
        out = []
        n = self._n
        for c in (0.0, 1.0):
            A, B, _ = continuous_matrices(self._p, self._e, c)
            aug = np.zeros((n + 1, n + 1))
            aug[:n, :n] = A
            aug[:n, n:] = B
            M = np.eye(n)
            G = np.zeros((n, 0))
            for a, b in zip(bounds[:-1], bounds[1:]):
                E = scipy.linalg.expm(aug * (b - a))
                Phi, Gam = E[:n, :n], E[:n, n:]
                M = Phi @ M
                G = np.hstack((Phi @ G, Gam))
            out.append(np.hstack((M, G)))
        return np.vstack((out[0], out[1] - out[0]))

    def _disturbance_maps(self, h: float) -> np.ndarray:
        """``[G_0; G_1 - G_0]``, shape (2n, 2): ``x+ += G(c) d`` for held disturbances ``d``.

        ``G(c) = int_0^h exp(A(c) s) ds B_d(c)`` (from the expm of the augmented
        system), affine in c as the step map is.
        """
        key = (h, self._e)
        G = self._dist_cache.get(key)
        if G is not None:
            return G
        n = self._n
        out = []
        for c in (0.0, 1.0):
            A, _, _ = continuous_matrices(self._p, self._e, c)
            aug = np.zeros((n + 2, n + 2))
            aug[:n, :n] = A
            aug[:n, n:] = disturbance_matrix(self._p, self._e, c)
            G = scipy.linalg.expm(aug * h)[:n, n:]
            # no path from the disturbances to the servo (x_c, v, a_c): exactly 0
            # (expm's scaling and squaring leaves ~1e-17 there)
            G[:3] = 0.0
            out.append(G)
        G = np.vstack((out[0], out[1] - out[0]))
        self._dist_cache[key] = G
        if len(self._dist_cache) > _CACHE_SIZE:
            self._dist_cache.popitem(last=False)
        return G

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """Complete state (bit-exact restore with :meth:`set_state`).

        Returns
        -------
        dict
            Only numpy arrays (copies), floats, ints and strings; the PCG64
            generator state is stored as hex strings.
        """
        bg = self._rng.bit_generator.state
        return {
            "version": _STATE_VERSION,
            "n_states": int(self._n),
            "time": float(self._t),
            "sample": int(self._k),
            "arm_extension": float(self._e),
            "x": self._x.copy(),
            "u_effective": float(self._u_eff),
            "pending_offsets": np.array(self._pend_off, dtype=float),
            "pending_u": np.array(self._pend_u, dtype=float),
            "noise": float(self._noise),
            "rng_state": format(bg["state"]["state"], "x"),
            "rng_inc": format(bg["state"]["inc"], "x"),
            "rng_has_uint32": int(bg["has_uint32"]),
            "rng_uinteger": int(bg["uinteger"]),
        }

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (of a plant with the same parameters).

        Parameters
        ----------
        state : dict
            As returned by :meth:`get_state`.
        """
        if not isinstance(state, dict):
            raise ValueError(f"state must be a dict from get_state, got {type(state).__name__}")
        if state.get("version") != _STATE_VERSION:
            raise ValueError(
                f"state version must be {_STATE_VERSION!r}, got {state.get('version')!r}"
            )
        missing = {"time", "sample", "arm_extension", "x", "u_effective", "pending_offsets",
                   "pending_u", "noise", "rng_state", "rng_inc", "rng_has_uint32",
                   "rng_uinteger", "n_states"} - set(state)
        if missing:
            raise ValueError(f"state is missing keys {sorted(missing)}")
        if state["n_states"] != self._n:
            raise ValueError(f"state n_states must be {self._n}, got {state['n_states']!r}")
        x = np.array(state["x"], dtype=float)
        if x.shape != (self._n,) or not np.all(np.isfinite(x)):
            raise ValueError(f"state x must be {self._n} finite floats, got shape {x.shape}")
        off = np.array(state["pending_offsets"], dtype=float).ravel()
        pu = np.array(state["pending_u"], dtype=float).ravel()
        if off.shape != pu.shape:
            raise ValueError(
                f"state pending_offsets and pending_u must have equal lengths, got {off.size} and {pu.size}"
            )
        e = check_extension(state["arm_extension"])
        rng = np.random.Generator(np.random.PCG64())
        rng.bit_generator.state = {
            "bit_generator": "PCG64",
            "state": {"state": int(state["rng_state"], 16), "inc": int(state["rng_inc"], 16)},
            "has_uint32": int(state["rng_has_uint32"]),
            "uinteger": int(state["rng_uinteger"]),
        }
        self._x = x
        self._t = float(state["time"])
        self._k = int(state["sample"])
        self._e = e
        self._u_eff = float(state["u_effective"])
        self._pend_off = [float(v) for v in off]
        self._pend_u = [float(v) for v in pu]
        self._noise = float(state["noise"])
        self._rng = rng


def simulate(
    params: PlantParameters,
    u_sequence: Sequence[float],
    h: Union[float, Sequence[float]],
    *,
    fixed_direction: Optional[int] = None,
    base_acceleration: Optional[Sequence[float]] = None,
    probe_force: Optional[Sequence[float]] = None,
) -> Dict[str, np.ndarray]:
    """Open-loop run: apply ``u_sequence[k]`` over ``[t_k, t_k + h_k]``.

    Sampling convention (as the controller's): ``y[k]`` is measured at
    ``t_k``, *before* ``u[k]`` is applied.

    Parameters
    ----------
    params : PlantParameters
        Physical parameters.
    u_sequence : sequence of float, shape (N,)
        Commands [V].
    h : float or sequence of float, shape (N,)
        Step length(s) [s].
    fixed_direction : {None, +1, -1, 0}
        See :class:`CMMPlant`.
    base_acceleration, probe_force : sequence of float, shape (N,), optional
        Disturbances [m/s^2], [N] held over each step (default 0).

    Returns
    -------
    dict of ndarray, each shape (N,)
        ``t`` [s], ``u`` [V], ``y`` [V], ``velocity`` [m/s], ``position`` [m]
        at ``t_k``.
    """
    u = np.asarray(u_sequence, dtype=float).ravel()
    hs = np.broadcast_to(np.asarray(h, dtype=float), u.shape)
    plant = CMMPlant(params, fixed_direction=fixed_direction)
    n = u.size
    t = np.empty(n)
    y = np.empty(n)
    v = np.empty(n)
    x = np.empty(n)
    out = plant.outputs()
    hl = [float(s) for s in hs]
    ul = [float(s) for s in u]
    dist = []
    for name, seq in zip(DISTURBANCES, (base_acceleration, probe_force)):
        arr = np.zeros(n) if seq is None else np.asarray(seq, dtype=float).ravel()
        if arr.shape != (n,):
            raise ValueError(f"{name} must have {n} values (one per command), got {arr.size}")
        dist.append([float(s) for s in arr])
    ab, fp = dist
    for k in range(n):
        t[k] = plant.time
        y[k], v[k], x[k] = out
        out = plant.step(ul[k], hl[k], base_acceleration=ab[k], probe_force=fp[k])
    return {"t": t, "u": u.copy(), "y": y, "velocity": v, "position": x}
