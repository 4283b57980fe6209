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

__all__ = ["LQGDesign", "FixedLQG", "discretise_with_delay", "tune_design"]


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
