"""Exact ZOH stepping of :class:`plant_models.CMMPlant` against continuous-time references.

References: ``control.forced_response`` of :func:`plant_models.linear_model`
on grids of 50 us and 25 us (Richardson-extrapolated), with the delayed, piecewise-constant
command built independently (its jumps at ``t_k + tau``), and ``scipy.linalg.expm``
for the affine-in-coupling property the plant relies on.
"""
from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg

from plant_models import CMMPlant, PlantParameters, continuous_matrices, linear_model

HF = 5e-5  # reference grid [s]; every step length and the delay are multiples of it


def _reference(params: PlantParameters, u: np.ndarray, hs: np.ndarray, direction: int,
               delay: float) -> np.ndarray:
    """Noiseless y (before bias) at the step end points: Richardson extrapolation
    (error O(HF^2) -> O(HF^4)) of :func:`_reference_on_grid` at HF and HF/2."""
    coarse = _reference_on_grid(params, u, hs, direction, delay, HF)
    fine = _reference_on_grid(params, u, hs, direction, delay, HF / 2)
    return (4.0 * fine - coarse) / 3.0


def _reference_on_grid(params: PlantParameters, u: np.ndarray, hs: np.ndarray, direction: int,
                       delay: float, hf: float) -> np.ndarray:
    """Noiseless y (before bias) at the step end points, from forced_response on grid ``hf``.

    The delayed command ``u_d(t) = u_k`` for ``t_k + delay <= t < t_{k+1} + delay``
    (0 before ``delay``) is sampled on the fine grid; at a jump the grid value
    is the mean of both sides, so forced_response's linear interpolation is
    centred on the jump (error O(HF^2)).
    """
    t_steps = np.concatenate(([0.0], np.cumsum(hs)))
    n_fine = int(round(t_steps[-1] / hf))
    T = np.arange(n_fine + 1) * hf
    idx_steps = np.rint(t_steps / hf).astype(int)
    assert np.allclose(idx_steps * hf, t_steps, atol=1e-12)
    d = int(round(delay / hf))
    assert abs(d * hf - delay) < 1e-12
    U = np.zeros(n_fine + 1)
    for k in range(len(u)):
        a = idx_steps[k] + d
        b = min(idx_steps[k + 1] + d, n_fine + 1)
        if a < n_fine + 1:
            U[a:b] = u[k]
    # centre the linear interpolation on every jump
    for k in range(len(u)):
        j = idx_steps[k] + d
        if 0 < j <= n_fine:
            left = u[k - 1] if k > 0 else 0.0
            U[j] = 0.5 * (left + u[k])
    sys = linear_model(params, direction=direction)
    resp = control.forced_response(sys, T, U)
    return np.asarray(resp.outputs)[idx_steps]


def _run_plant(params: PlantParameters, u: np.ndarray, hs: np.ndarray, direction: int) -> np.ndarray:
    plant = CMMPlant(params, fixed_direction=direction)
    ys = [plant.outputs().y]
    for uk, hk in zip(u, hs):
        ys.append(plant.step(float(uk), float(hk)).y)
    return np.array(ys) - params.sensor_bias


def _command(n: int, seed: int) -> np.ndarray:
    """A move (+-1 V steps) with a random correction on top, like closed loop."""
    rng = np.random.default_rng(seed)
    u = np.zeros(n)
    u[5: n // 2] = 1.0
    return u + 0.3 * rng.standard_normal(n)


@pytest.mark.parametrize("extension,direction", [(1.0, 1), (0.5, -1), (0.0, 1)])
def test_fixed_step_matches_forced_response(extension, direction):
    # delay 3 ms is not a multiple of the 2.5 ms step
    params = PlantParameters(arm_extension=extension, noise_std=0.0, servo_delay=0.003)
    n, h = 160, 0.0025
    u = _command(n, 1)
    hs = np.full(n, h)
    y = _run_plant(params, u, hs, direction)
    ref = _reference(params, u, hs, direction, params.servo_delay)
    scale = np.max(np.abs(ref))
    assert scale > 0.05
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-7 * scale)
    # the test can fail: a delay rounded to one step is far outside the tolerance
    wrong = _reference_on_grid(params, u, hs, direction, 0.0025, HF)
    assert np.max(np.abs(wrong - ref)) > 1e-2 * scale


def test_variable_steps_match_forced_response():
    params = PlantParameters(arm_extension=1.0, noise_std=0.0, servo_delay=0.0035)
    rng = np.random.default_rng(7)
    hs = rng.choice([0.001, 0.0015, 0.0025, 0.004, 0.00005], size=150)
    u = _command(hs.size, 2)
    for direction in (1, -1):
        y = _run_plant(params, u, hs, direction)
        ref = _reference(params, u, hs, direction, params.servo_delay)
        scale = np.max(np.abs(ref))
        np.testing.assert_allclose(y, ref, rtol=0, atol=1e-7 * scale)


def test_zero_delay_and_steps_shorter_than_delay():
    # steps of 0.1 ms: many commands are pending inside the delay at once
    for delay in (0.0, 0.0031):
        params = PlantParameters(arm_extension=0.5, noise_std=0.0, servo_delay=delay)
        hs = np.full(400, 0.0001)
        hs[200:] = 0.0009
        u = _command(hs.size, 3)
        y = _run_plant(params, u, hs, 1)
        ref = _reference(params, u, hs, 1, delay)
        np.testing.assert_allclose(y, ref, rtol=0, atol=1e-7 * np.max(np.abs(ref)))


def test_step_map_is_affine_in_drive_coupling():
    # the plant caches M(0), M(1) and uses M(c) = M(0) + c (M(1) - M(0))
    params = PlantParameters(arm_extension=0.7)
    h = 0.0025
    mats = {}
    for c in (0.0, 0.3, 1.0):
        A, B, _ = continuous_matrices(params, coupling=c)
        n = A.shape[0]
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = A
        aug[:n, n:] = B
        mats[c] = scipy.linalg.expm(aug * h)
    np.testing.assert_allclose(mats[0.3], mats[0.0] + 0.3 * (mats[1.0] - mats[0.0]),
                               rtol=0, atol=1e-12 * np.max(np.abs(mats[1.0])))


def test_velocity_dependent_coupling_converges_with_step():
    # nonlinear plant (coupling from the velocity) across a +X -> -X reversal:
    # the 2.5 ms run agrees with a 50x finer run at the common instants
    params = PlantParameters(arm_extension=1.0, noise_std=0.0)
    h = 0.0025
    u = np.r_[np.full(80, 1.0), np.full(80, -1.0), np.zeros(80)]
    coarse = CMMPlant(params)
    fine = CMMPlant(params)
    yc, yf = [], []
    for uk in u:
        yc.append(coarse.step(float(uk), h).y)
        for _ in range(50):
            out = fine.step(float(uk), h / 50)
        yf.append(out.y)
    yc, yf = np.array(yc), np.array(yf)
    scale = np.max(np.abs(yf - params.sensor_bias))
    assert np.max(np.abs(yc - yf)) < 2e-3 * scale
    # and it differs from a plant frozen in either direction (the switch matters)
    for d in (1, -1):
        frozen = CMMPlant(params, fixed_direction=d)
        yd = np.array([frozen.step(float(uk), h).y for uk in u])
        assert np.max(np.abs(yd - yf)) > 2e-2 * scale
