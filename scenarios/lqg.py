"""A fixed (non-adaptive) LQG vibration controller, the baseline of ``baselines``.

Designed once with python-control for one arm preset (the ``mid`` preset by
default) from the plant's linear model :func:`plant_models.linear_model`, and
then held fixed: it is what a conventional model-based design gives when the
arm extension changes and the design no longer matches.  It runs in the
co-simulation master in Python (:func:`fmu_src.master.closed_loop` accepts an
object with ``step(y, u_ref, direction)``), with the same exchange and timing
as the controller FMU: ``y(t_k)`` in, ``u(t_k)`` out, applied over
``[t_k, t_k + h)``.

Design model
------------
``linear_model(params, direction)`` (servo command to the noiseless filtered
accelerometer signal, position left out) discretised by zero-order hold with
the servo transport delay ``tau = d h + tau_f`` (``d`` whole samples and a
fraction ``tau_f``) taken exactly (Astrom & Wittenmark, *Computer-Controlled
Systems*, sec. 2.3)::

    x(k+1) = Phi x(k) + Gamma_0 u(k-d) + Gamma_1 u(k-d-1)
    Phi = e^{A h},  Gamma_0 = int_0^{h-tau_f} e^{As} ds B,
    Gamma_1 = e^{A (h-tau_f)} int_0^{tau_f} e^{As} ds B

(both integrals from ``control.c2d`` with ``zoh`` over the two sub-intervals),
with the delayed inputs as extra states: ``X = [x, u(k-1), ..., u(k-d-1)]``.

Control law (LQ servo about the reference)
------------------------------------------
``u = u_ref + u_c``.  For a constant reference the state settles at
``X_s = (I - A)^{-1} B u_ref``, where the acceleration is ``C X_s = 0`` (the
accelerometer sees no constant command).  With ``e = X - X_s(u_ref)`` the
deviation obeys ``e(k+1) = A e(k) + B u_c(k)``, ``y = C e`` between reference
changes, and ``u_c = -K e`` minimises ``sum y^2 + r u_c^2`` (``control.dlqr``
with ``Q = C^T C``).  ``r = control_weight * sum_i g_i^2``: the weight is
relative to the energy of the model's impulse response ``g_i = C A^i B``, as
the adaptive controller's ``relative_weight``.

State estimate (Kalman filter)
------------------------------
The state is augmented with the sensor bias ``b`` (a random walk).  Noise
model: a white input disturbance of standard deviation ``input_noise`` (V) on
the command (it excites the structure as the command does), a bias random
walk of standard deviation ``bias_noise`` (V per sample), white measurement
noise of the plant's ``noise_std``.  ``control.dlqe`` gives the stationary
a-priori covariance ``P``; the filter is used in its current (filtered) form,
``M = P C^T (C P C^T + R)^{-1}``, so ``u(t_k)`` uses ``y(t_k)``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from plant_models import PRESETS as ARM_PRESETS
from plant_models import PlantParameters, linear_model

__all__ = ["LQGDesign", "FixedLQG", "discretise_with_delay", "tune_design", "OracleDesign",
           "PlantOracle", "FeedForward", "coupling_model", "oracle_gains",
           "ORACLE_FLOOR_NOISE"]


@dataclass(frozen=True)
class LQGDesign:
    """Design parameters of the fixed LQG baseline.

    Attributes
    ----------
    arm_preset : str
        Arm preset the design is made for (``plant_models.PRESETS`` key).
    direction : int
        Direction of travel of the design model (+1: with the +X drive mode).
    control_weight : float
        Relative weight of ``u_c^2`` in the LQ cost (> 0; see module doc).
    input_noise : float
        Standard deviation of the input disturbance of the Kalman model (V, > 0).
    bias_noise : float
        Standard deviation of the bias random walk per sample (V, > 0).
    sample_period : float
        Sample period (s, > 0).
    u_min, u_max : float
        Saturation of the command (V).
    """

    arm_preset: str = "mid"
    direction: int = 1
    control_weight: float = 1.0
    input_noise: float = 0.02
    bias_noise: float = 1e-4
    sample_period: float = 0.0025
    u_min: float = -10.0
    u_max: float = 10.0

    def __post_init__(self) -> None:
        if self.arm_preset not in ARM_PRESETS:
            raise ValueError(f"arm_preset must be one of {sorted(ARM_PRESETS)}, "
                             f"got {self.arm_preset!r}")
        if self.direction not in (1, -1, 0) or isinstance(self.direction, bool):
            raise ValueError(f"direction must be +1, -1 or 0, got {self.direction!r}")
        for name in ("control_weight", "input_noise", "bias_noise", "sample_period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min must be < u_max, got u_min = {self.u_min}, "
                             f"u_max = {self.u_max}")


def discretise_with_delay(sys_c: control.StateSpace, h: float, tau: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``sys_c`` with an input transport delay.

    Parameters
    ----------
    sys_c : control.StateSpace
        Continuous SISO model, ``n`` states.
    h : float
        Sample period (s).
    tau : float
        Transport delay of the input (s, >= 0).

    Returns
    -------
    A : ndarray, shape (n + d + 1, n + d + 1)
    B : ndarray, shape (n + d + 1, 1)
    C : ndarray, shape (1, n + d + 1)
        Discrete model with state ``[x, u(k-1), ..., u(k-d-1)]``,
        ``d = floor(tau / h)``.
    """
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"h must be a finite sample period > 0 s, got {h!r}")
    if not (tau >= 0 and math.isfinite(tau)):
        raise ValueError(f"tau must be a finite delay >= 0 s, got {tau!r}")
    d = int(math.floor(tau / h + 1e-9))
    tau_f = max(0.0, tau - d * h)
    n = sys_c.nstates
    Ac = np.asarray(sys_c.A)
    phi = np.asarray(control.c2d(sys_c, h, "zoh").A)
    if tau_f <= 1e-12:
        g0 = np.asarray(control.c2d(sys_c, h, "zoh").B)
        g1 = np.zeros_like(g0)
    else:
        first = control.c2d(sys_c, h - tau_f, "zoh")
        g0 = np.asarray(first.B)
        g1 = np.asarray(first.A) @ np.asarray(control.c2d(sys_c, tau_f, "zoh").B)
    m = d + 1                      # stored inputs u(k-1) .. u(k-d-1)
    N = n + m
    A = np.zeros((N, N))
    B = np.zeros((N, 1))
    A[:n, :n] = phi
    # x(k+1) = Phi x + Gamma_0 u(k-d) + Gamma_1 u(k-d-1); u(k-d) is u(k) when d = 0
    if d == 0:
        B[:n] = g0
    else:
        A[:n, n + d - 1:n + d] += g0
    A[:n, n + d:n + d + 1] += g1
    # shift register: new u(k-1) = u(k), new u(k-j-1) = u(k-j)
    B[n, 0] = 1.0
    for j in range(1, m):
        A[n + j, n + j - 1] = 1.0
    C = np.zeros((1, N))
    C[:, :n] = np.asarray(sys_c.C)
    return A, B, C


class FixedLQG:
    """Fixed LQG controller with the ``step`` interface of the controller FMU.

    Parameters
    ----------
    design : LQGDesign, optional
        Design parameters (default ``LQGDesign()``: mid preset).
    plant : PlantParameters, optional
        Plant parameters of the design model (its ``arm_extension`` is
        replaced by the design preset's); default ``PlantParameters()``.

    Attributes
    ----------
    A, B, C : ndarray
        Discrete design model (see :func:`discretise_with_delay`).
    K : ndarray, shape (1, N)
        LQ gain.
    M : ndarray, shape (N + 1,)
        Kalman filter gain of the bias-augmented model.
    """

    def __init__(self, design: LQGDesign | None = None, plant: PlantParameters | None = None):
        self.design = LQGDesign() if design is None else design
        base = PlantParameters() if plant is None else plant
        pp = dataclasses.replace(base, arm_extension=ARM_PRESETS[self.design.arm_preset])
        self.plant = pp
        h = self.design.sample_period
        A, B, C = discretise_with_delay(linear_model(pp, self.design.direction), h,
                                        pp.servo_delay)
        self.A, self.B, self.C = A, B, C
        N = A.shape[0]
        # g_i = C A^i B: energy of the impulse response over 2 s
        g = []
        x = B[:, 0].copy()
        for _ in range(int(round(2.0 / h))):
            g.append(float(C[0] @ x))
            x = A @ x
        self.gain_energy = float(np.dot(g, g))
        r = self.design.control_weight * self.gain_energy
        # LQ servo on the deviation e = X - X_s: minimise sum y^2 + r u_c^2, y = C e
        self.K, _, self.closed_loop_poles = control.dlqr(A, B, C.T @ C, np.array([[r]]))
        self.K = np.asarray(self.K)
        # steady state per unit reference: X_s = (I - A)^{-1} B
        self.xs_gain = np.linalg.solve(np.eye(N) - A, B[:, 0])
        # Kalman filter on [X, b]: input disturbance through B, bias random walk
        Aa = np.zeros((N + 1, N + 1))
        Aa[:N, :N] = A
        Aa[N, N] = 1.0
        Ga = np.zeros((N + 1, 2))
        Ga[:N, 0] = B[:, 0]
        Ga[N, 1] = 1.0
        Ca = np.concatenate([C[0], [1.0]])[None, :]
        QN = np.diag([self.design.input_noise ** 2, self.design.bias_noise ** 2])
        RN = np.array([[pp.noise_std ** 2]])
        _, P, self.estimator_poles = control.dlqe(Aa, Ga, Ca, QN, RN)
        P = np.asarray(P)
        # current (filtered) form: M = P C^T (C P C^T + R)^-1
        self.M = (P @ Ca.T / float((Ca @ P @ Ca.T + RN)[0, 0]))[:, 0]
        self.Aa, self.Ca = Aa, Ca
        self.Ba = np.concatenate([B[:, 0], [0.0]])
        self.reset()

    def reset(self) -> None:
        """Zero state estimate (a-priori estimate of the first sample)."""
        self._xp = np.zeros(self.Aa.shape[0])

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        """One sample: measurement ``y(t_k)`` and reference in, command out.

        Parameters
        ----------
        y : float
            Measured vibration (V).
        u_ref : float
            Reference command (V).
        direction : int
            Ignored (the design is fixed).

        Returns
        -------
        dict
            ``u`` (V), ``u_s`` (= ``u_ref``), ``u_c`` (V), ``mode`` (1).
        """
        xp = self._xp
        # measurement update: x(k|k) = x(k|k-1) + M (y - C_a x(k|k-1))
        xf = xp + self.M * (y - float(self.Ca[0] @ xp))
        N = self.A.shape[0]
        # u_c = -K (X - X_s(u_ref))
        u_c = -float(self.K[0] @ (xf[:N] - self.xs_gain * u_ref))
        u = min(max(u_ref + u_c, self.design.u_min), self.design.u_max)
        # time update with the applied command
        self._xp = self.Aa @ xf + self.Ba * u
        return {"u": u, "u_s": u_ref, "u_c": u - u_ref, "mode": 1}


#: Grid of :func:`tune_design`: Kalman input-disturbance levels (V) and
#: relative LQ weights.
TUNE_INPUT_NOISE: tuple[float, ...] = (1e-3, 1e-2, 1e-1)
TUNE_CONTROL_WEIGHT: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)


def tune_design(program, arm_preset: str = "mid", seed: int = 0,
                max_motion_delay: float = 0.100,
                input_noise: tuple[float, ...] = TUNE_INPUT_NOISE,
                control_weight: tuple[float, ...] = TUNE_CONTROL_WEIGHT,
                plant: PlantParameters | None = None,
                tie_tolerance: float = 0.002) -> tuple[LQGDesign, list[dict]]:
    """The best fixed LQG for one arm preset, as its designer would tune it.

    Every ``(input_noise, control_weight)`` of the grid is run in closed loop
    with the Python plant model of ``arm_preset`` (the designer's exact model
    of that preset) over ``program``; among the designs whose largest motion
    delay is at most ``max_motion_delay`` and whose command never saturates,
    the one with the largest mean J improvement over the events is kept; at
    equal performance (within ``tie_tolerance``) the more conservative one
    (smallest Kalman input-disturbance level, i.e. slowest observer, then
    largest weight), since on the design preset J does not tell them apart.

    Parameters
    ----------
    program : scenarios.motion.MotionProgram
        Motion program (its ``events`` are measured).
    arm_preset : str
        Design preset.
    seed : int
        Plant noise seed of the tuning runs.
    max_motion_delay : float
        Largest allowed motion delay (s).
    input_noise, control_weight : tuple of float
        The grid.
    plant : PlantParameters, optional
        Plant parameters (``arm_extension`` replaced by the preset's).
    tie_tolerance : float
        Mean J improvements closer than this to the best count as equal.

    Returns
    -------
    design : LQGDesign
        The design kept.
    trials : list of dict
        ``input_noise``, ``control_weight``, ``J_improvement_mean``,
        ``motion_delay_max``, ``saturated`` of every grid point.

    Raises
    ------
    RuntimeError
        No grid point meets the constraints.
    """
    from scenarios.closed_loop import run_closed_loop, run_open_loop
    from scenarios.metrics import EVENT_NAMES, compare_runs

    base = PlantParameters() if plant is None else plant
    pp = dataclasses.replace(base, arm_extension=ARM_PRESETS[arm_preset], seed=int(seed))
    h = program.sample_period
    without = run_open_loop(pp, program)
    trials = []
    ok: list[tuple[float, LQGDesign]] = []
    for q in input_noise:
        for w in control_weight:
            design = LQGDesign(arm_preset=arm_preset, control_weight=w, input_noise=q,
                               sample_period=h)
            ctrl = FixedLQG(design, base)
            with_ = run_closed_loop(pp, ctrl, program, record=())
            m = compare_runs(without["y"], with_["y"], without["velocity"], with_["velocity"],
                             program.events, h)
            jm = float(np.mean([m[e]["J_improvement"] for e in EVENT_NAMES]))
            dm = float(np.nanmax([m[e]["motion_delay"] for e in EVENT_NAMES]))
            sat = bool(np.any((with_["u"] <= design.u_min) | (with_["u"] >= design.u_max)))
            trials.append({"input_noise": q, "control_weight": w, "J_improvement_mean": jm,
                           "motion_delay_max": dm, "saturated": sat})
            if np.isfinite(jm) and dm <= max_motion_delay and not sat:
                ok.append((jm, design))
    if not ok:
        raise RuntimeError(f"no LQG design of the grid meets motion delay <= "
                           f"{max_motion_delay} s without saturation at {arm_preset}")
    # at equal performance (within tie_tolerance) the more conservative design:
    # the smallest input-disturbance level (slowest observer), then the largest weight
    top = max(jm for jm, _ in ok)
    near = [d for jm, d in ok if jm >= top - tie_tolerance]
    best = min(near, key=lambda d: (d.input_noise, -d.control_weight))
    return best, trials


# ------------------------------------------------------------------ the plant oracle
#: Rms of the floor vibration per sample as white noise of the same in-band
#: level (m/s^2): 0.03 m/s^2 over 5-80 Hz is 0.03^2 / 75 (m/s^2)^2/Hz; white
#: noise over 0-200 Hz with that density has 0.03 sqrt(200 / 75) rms.
ORACLE_FLOOR_NOISE: float = 0.03 * math.sqrt(200.0 / 75.0)


@dataclass(frozen=True)
class OracleDesign:
    """Design parameters of the plant oracle (:class:`PlantOracle`).

    Attributes
    ----------
    control_weight : float
        Relative weight ``w`` of ``u_c^2`` in the LQ cost: ``r = w sum_i g_i^2``
        (``g_i`` the impulse response of the design model, summed to infinity
        by a Lyapunov equation); > 0.
    velocity_weight : float
        Relative weight ``w_v`` of the carriage velocity's deviation from
        the feed-forward's own motion, ``q_v = w_v (S w_s / g)^2`` (``S`` the
        accelerometer sensitivity, ``w_s`` the servo frequency: the signal a
        velocity error makes through the servo's acceleration); >= 0.  0:
        the plain LQ servo about the reference's steady state.
    input_noise : float
        Standard deviation of the white input disturbance on the command in
        the Kalman model (V, > 0): the model errors the oracle still has
        (drive coupling switched between designs, extension on a grid).
    floor_noise : float
        Standard deviation per sample of the base acceleration in the Kalman
        model (m/s^2, >= 0), entering through the plant's own disturbance
        input (:func:`plant_models.cmm_plant.disturbance_matrix`); default
        :data:`ORACLE_FLOOR_NOISE`, the floor vibration's in-band level.
    bias_noise : float
        Standard deviation of the sensor-bias random walk per sample (V, > 0).
    computation_delay : int
        Samples between the measurement and the command's application
        (1: the interface's exchange, ``y(t_k)`` in, ``u(t_k)`` applied over
        ``[t_k + h, t_k + 2h]``; 0: applied at once); >= 0.
    extension_step : float
        Grid of the arm extension the designs are made on (>= 0, <= 1): the
        plant's current extension rounded to it; 0 (default): the exact
        extension.  A grid of 0.01 (mode frequencies within 0.3% of the
        plant's) already destabilises the loop on some family plants: at the
        weights that perform, a lightly damped higher mode (half-power
        bandwidth 2 zeta = 1%) is controlled with a phase that such an error
        turns.
    sample_period : float
        Sample period (s, > 0).
    u_min, u_max : float
        Saturation of the command (V).
    """

    control_weight: float = 0.1
    velocity_weight: float = 0.0
    input_noise: float = 0.01
    floor_noise: float = ORACLE_FLOOR_NOISE
    bias_noise: float = 1e-4
    computation_delay: int = 1
    extension_step: float = 0.0
    sample_period: float = 0.0025
    u_min: float = -10.0
    u_max: float = 10.0

    def __post_init__(self) -> None:
        for name in ("control_weight", "input_noise", "bias_noise", "sample_period"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("floor_noise", "velocity_weight", "extension_step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.extension_step > 1:
            raise ValueError(f"extension_step must be in [0, 1], got {self.extension_step!r}")
        d = self.computation_delay
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ValueError(f"computation_delay must be an integer >= 0, got {d!r}")
        if not self.u_min < self.u_max:
            raise ValueError(f"u_min must be < u_max, got u_min = {self.u_min}, "
                             f"u_max = {self.u_max}")


def coupling_model(params: PlantParameters, extension: float, coupling: float
                   ) -> tuple[control.StateSpace, np.ndarray]:
    """Linear model at one extension and drive coupling, and its disturbance inputs.

    As :func:`plant_models.linear_model` (position left out, no delay), for
    any drive coupling ``c`` in [0, 1].

    Returns
    -------
    sys : control.StateSpace
        From the command (V) to the noiseless signal before bias (V); state
        ``[v, a_c, q_1, q_1', ..., z_{N/2}']``.
    Bd : ndarray, shape (n, 2)
        Continuous input matrix of ``base_acceleration`` (m/s^2) and
        ``probe_force`` (N), same state.
    """
    from plant_models.cmm_plant import continuous_matrices, disturbance_matrix

    A, B, C = continuous_matrices(params, extension, coupling)
    Bd = disturbance_matrix(params, extension, coupling)
    return control.ss(A[1:, 1:], B[1:], C[:, 1:], np.zeros((1, 1))), Bd[1:]


def oracle_gains(params: PlantParameters, design: OracleDesign, extension: float,
                 coupling: float) -> dict[str, Any]:
    """The oracle's design at one extension and coupling (see :class:`PlantOracle`).

    Returns
    -------
    dict
        ``A`` (N, N), ``B`` (N,), ``C`` (N,): the discrete model with the
        delays (:func:`discretise_with_delay`, ``tau = servo_delay +
        computation_delay h``); ``Aa``, ``Ba``, ``Ca``, ``M`` (N + 1): the
        bias-augmented Kalman model and its filtered-form gain; ``Kd``,
        ``Kz`` (N,): LQ gains on the deviation from the feed-forward's model
        trajectory and on that trajectory's distance from the steady state;
        ``xs`` (N,): steady state per volt of command; ``poles``: closed-loop
        poles of the regulator (``A - B K`` on ``delta``; the free ``z``
        adds the open-loop poles); ``gain_energy``: ``sum g_i^2`` (V^2/V^2).
    """
    import scipy.linalg

    h = design.sample_period
    sys_c, Bd = coupling_model(params, extension, coupling)
    A, B, C = discretise_with_delay(sys_c, h, params.servo_delay + design.computation_delay * h)
    N, n = A.shape[0], sys_c.nstates
    # floor vibration held over a sample: G_b = int_0^h e^{A s} ds B_d[:, 0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = np.asarray(sys_c.A)
    aug[:n, n] = Bd[:, 0]
    gb = np.zeros(N)
    gb[:n] = scipy.linalg.expm(aug * h)[:n, n]
    # sum_i g_i^2 = B' W B, W = A' W A + C' C
    W = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C)
    energy = float(B[:, 0] @ W @ B[:, 0])
    r = design.control_weight * energy
    # state [delta; z]: delta = X - X_ff (the correction's effect), z = X_ff - X_s(u_ff)
    # (the feed-forward's own transient); y = C (z + delta); v_delta = delta[0]
    # cost sum (C (z + delta))^2 + q_v v_delta^2 + r u_c^2
    Cz = np.hstack([C, C])
    Q = Cz.T @ Cz
    ws = 2.0 * math.pi * params.servo_frequency
    Q[0, 0] += design.velocity_weight * (params.accelerometer_sensitivity * ws
                                         / 9.80665) ** 2
    A2 = scipy.linalg.block_diag(A, A)
    B2 = np.vstack([B, np.zeros_like(B)])
    K, _, poles = control.dlqr(A2, B2, 0.5 * (Q + Q.T), np.array([[r]]))
    K = np.asarray(K)[0]
    xs = np.linalg.solve(np.eye(N) - A, B[:, 0])
    # Kalman filter on [X, b]: input disturbance through B, floor through G_b, bias walk
    Aa = np.zeros((N + 1, N + 1))
    Aa[:N, :N] = A
    Aa[N, N] = 1.0
    Ga = np.zeros((N + 1, 3))
    Ga[:N, 0] = B[:, 0]
    Ga[:N, 1] = gb
    Ga[N, 2] = 1.0
    Ca = np.concatenate([C[0], [1.0]])[None, :]
    QN = Ga @ np.diag([design.input_noise ** 2, design.floor_noise ** 2,
                       design.bias_noise ** 2]) @ Ga.T
    RN = np.array([[max(params.noise_std, 1e-9) ** 2]])
    # process noise G Q G^T, symmetrised (python-control checks symmetry exactly)
    _, P, _ = control.dlqe(Aa, np.eye(N + 1), Ca, 0.5 * (QN + QN.T), RN)
    P = np.asarray(P)
    M = (P @ Ca.T / float((Ca @ P @ Ca.T + RN)[0, 0]))[:, 0]
    return {"A": A, "B": B[:, 0], "C": C[0], "Aa": Aa, "Ba": np.concatenate([B[:, 0], [0.0]]),
            "Ca": Ca[0], "M": M, "Kd": K[:N], "Kz": K[N:], "xs": xs, "N": N,
            "poles": np.asarray(poles), "gain_energy": energy}


class PlantOracle:
    """LQG that knows the plant: designed on its true linear model, re-designed as it changes.

    At every sample the design model is the plant's own linear model
    (:func:`coupling_model`) at the plant's *current* arm extension (the
    schedule the plant runs, on the grid ``extension_step``) and at the drive
    coupling ``c(v_ff)`` of the feed-forward's own carriage velocity (snapped
    to 0, 1/2 or 1), with the exact servo delay, the anti-aliasing filter and every
    mode, plus the exchange's ``computation_delay`` samples.  Designs are
    cached per ``(extension, c)``; the state estimate is carried over (the
    state layout does not change).

    It rides on the controller's own feed-forward: ``u = u_ff + u_c`` with
    ``u_ff`` the controller's reference rule (moving average over
    ``shaping_samples``, eq. 15: :class:`controller.supervision.ReferenceRule`,
    what the controller FMU commands with ``enable_control = false``).  The
    oracle runs the design model under ``u_ff`` alone (``X_ff``, exact: no
    noise) beside its Kalman estimate ``X(k|k)`` of the plant (current form,
    bias state; the plant's true measurement noise, the floor vibration
    through the plant's base-acceleration input, a small input disturbance),
    and ``u_c = -K_d (X(k|k) - X_ff) - K_z (X_ff - X_s(u_ff))``, the LQ
    optimum (:func:`oracle_gains`) of ``sum y^2 + q_v (v - v_ff)^2 + r u_c^2``
    for a feed-forward held from now on.  With ``velocity_weight`` 0 this is
    the LQ servo of :class:`FixedLQG` (``u_c = -K (X - X_s)``).

    Parameters
    ----------
    plant : PlantParameters
        The plant (its true parameters).
    design : OracleDesign, optional
    extension : ndarray, shape (N,), optional
        Arm extension per sample, as the plant runs it (default: held at
        ``plant.arm_extension``).
    controller_params : ControllerParameters, optional
        Whose feed-forward to ride on (default: the controller defaults).
    """

    def __init__(self, plant: PlantParameters, design: OracleDesign | None = None,
                 extension: np.ndarray | None = None, controller_params: Any = None):
        from controller import ControllerParameters
        from controller.supervision import ReferenceRule

        self.plant = plant
        self.design = OracleDesign() if design is None else design
        self.extension = None if extension is None else [float(v) for v in extension]
        cp = ControllerParameters() if controller_params is None else controller_params
        self.reference = ReferenceRule(cp)
        self._designs: dict[tuple[float, float], dict[str, Any]] = {}
        self._k = 0
        self._xp: np.ndarray | None = None
        self._xff: np.ndarray | None = None

    @property
    def designs_made(self) -> int:
        """Number of designs computed so far."""
        return len(self._designs)

    def _design_at(self, extension: float, c: float) -> dict[str, Any]:
        step = self.design.extension_step
        e = extension if step == 0 else min(1.0, max(0.0, round(round(extension / step) * step,
                                                                 12)))
        key = (e, c)
        d = self._designs.get(key)
        if d is None:
            d = oracle_gains(self.plant, self.design, e, c)
            self._designs[key] = d
        return d

    def _coupling(self) -> float:
        """Drive coupling of the feed-forward's own velocity ``v_ff``, snapped to 0, 1/2, 1.

        ``c(v_ff)`` of the design model driven by the feed-forward alone (exact,
        no noise): 1 moving +X, 0 moving -X, 1/2 at rest.  Not the estimated
        velocity: at rest the correction moves the carriage by a few mm/s either
        way, where the plant's ``c(v)`` switches between 0 and 1 within each
        vibration period, and designs chosen from it would switch with it.
        """
        if self._xff is None:
            return 0.5
        from plant_models.cmm_plant import direction_coupling

        c = direction_coupling(float(self._xff[0]), self.plant.direction_velocity)
        return 0.0 if c < 1 / 3 else (1.0 if c > 2 / 3 else 0.5)

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        """One sample: ``y(t_k)`` and the reference in, ``u(t_k)`` out.

        Parameters
        ----------
        y : float
            Measured vibration (V).
        u_ref : float
            Reference command (V).
        direction : int
            Ignored (the oracle knows the coupling from its state).

        Returns
        -------
        dict
            ``u``, ``u_s`` (the feed-forward ``u_ff``), ``u_c`` (V), ``mode`` (1).
        """
        k = self._k
        e = self.plant.arm_extension if self.extension is None else \
            self.extension[min(k, len(self.extension) - 1)]
        d = self._design_at(e, self._coupling())
        N = d["N"]
        if self._xp is None:
            self._xp = np.zeros(N + 1)
            self._xff = np.zeros(N)
        xp = self._xp
        # x(k|k) = x(k|k-1) + M (y - C_a x(k|k-1))
        xf = xp + d["M"] * (y - float(d["Ca"] @ xp))
        u_ff = self.reference.update(u_ref)
        # u_c = -K_d (X - X_ff) - K_z (X_ff - X_s(u_ff))
        xff = self._xff
        u_c = -float(d["Kd"] @ (xf[:N] - xff)) - float(d["Kz"] @ (xff - d["xs"] * u_ff))
        u = min(max(u_ff + u_c, self.design.u_min), self.design.u_max)
        self._xp = d["Aa"] @ xf + d["Ba"] * u
        self._xff = d["A"] @ xff + d["B"] * u_ff
        self._k = k + 1
        return {"u": u, "u_s": u_ff, "u_c": u - u_ff, "mode": 1}


class FeedForward:
    """The controller's feed-forward alone, with the ``step`` interface.

    ``u = sat(u_s)``, ``u_s`` from the controller's reference rule
    (:class:`controller.supervision.ReferenceRule`): the same commands as the
    controller with ``enable_control = false`` (which adds nothing to
    ``u_s``), without its identification running alongside.

    Parameters
    ----------
    controller_params : ControllerParameters, optional
        Default: the controller defaults.
    """

    def __init__(self, controller_params: Any = None):
        from controller import ControllerParameters
        from controller.supervision import ReferenceRule

        self.params = ControllerParameters() if controller_params is None else controller_params
        self.reference = ReferenceRule(self.params)

    def step(self, y: float, u_ref: float, direction: int) -> dict[str, Any]:
        """One sample; returns ``u``, ``u_s``, ``u_c`` (0) and ``mode`` (0)."""
        u_s = self.reference.update(u_ref)
        u = min(max(u_s, self.params.u_min), self.params.u_max)
        return {"u": u, "u_s": u_s, "u_c": u - u_s, "mode": 0}
