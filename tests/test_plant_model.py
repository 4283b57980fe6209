"""Behaviour of the CMM plant against the paper's Figs. 3-4 and independent references.

References: the paper's peak frequencies (section 3.2, Figs. 3 and 4) and its
scale facts (1000 mV/g, B(1) ~ 0); ``numpy.random.default_rng(seed)`` for the
noise sequence; eigenvalues of the continuous matrices for the mode
frequencies; the ODE derivative ``A x + B u`` for state continuity.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import find_peaks, welch

from plant_models import (
    PRESETS,
    CMMPlant,
    PlantOutputs,
    PlantParameters,
    continuous_matrices,
    linear_model,
    simulate,
)

FS = 400.0
H = 1.0 / FS
ARM_PEAKS = (21.2, 26.5, 34.2)  # absent when retracted (Fig. 3)
DRIVE_PEAK = 30.8  # +X only (Fig. 4)
TOL_HZ = 0.7
EPS = np.finfo(float).eps  # rounding of x in (x(t+dt) - x(t)) / dt


def _moves(direction: int) -> np.ndarray:
    """Two moves: u = direction * 1 V for 1 s, then 0 for 2 s."""
    one = np.r_[np.full(400, float(direction)), np.zeros(800)]
    return np.r_[one, one]


@pytest.fixture(scope="module")
def spectra():
    """Welch PSD of y for (extension, direction), default noise, seeded."""
    out = {}
    for e in (0.0, 1.0):
        for d in (1, -1):
            r = simulate(PlantParameters(arm_extension=e, seed=3), _moves(d), H)
            f, p = welch(r["y"], fs=FS, nperseg=512)
            out[e, d] = (f, p)
    return out


def _peaks_near(f, p, f0, prominence_db=3.0):
    idx, _ = find_peaks(10.0 * np.log10(p), prominence=prominence_db)
    return [f[i] for i in idx if abs(f[i] - f0) <= TOL_HZ]


def _band_max(f, p, f0):
    band = np.abs(f - f0) <= TOL_HZ
    return p[band].max()


def test_extended_has_fig3_peaks(spectra):
    f, p = spectra[1.0, 1]
    for f0 in ARM_PEAKS + (DRIVE_PEAK,):
        assert _peaks_near(f, p, f0), f"no peak near {f0} Hz (extended, +X)"
    f, p = spectra[1.0, -1]
    for f0 in ARM_PEAKS:
        assert _peaks_near(f, p, f0), f"no peak near {f0} Hz (extended, -X)"


def test_retracted_has_no_arm_peaks(spectra):
    for d in (1, -1):
        f, p_ret = spectra[0.0, d]
        _, p_ext = spectra[1.0, d]
        for f0 in ARM_PEAKS:
            assert not _peaks_near(f, p_ret, f0, prominence_db=1.0), (f0, d)
            assert _band_max(f, p_ret, f0) < 0.2 * _band_max(f, p_ext, f0), (f0, d)


def test_drive_peak_only_moving_plus_x(spectra):
    for e in (1.0, 0.0):
        f, p_plus = spectra[e, 1]
        _, p_minus = spectra[e, -1]
        assert _peaks_near(f, p_plus, DRIVE_PEAK), e
        assert not _peaks_near(f, p_minus, DRIVE_PEAK, prominence_db=1.0), e
        assert _band_max(f, p_minus, DRIVE_PEAK) < 0.5 * _band_max(f, p_plus, DRIVE_PEAK)


def test_mode_frequencies_are_eigenvalues():
    # independent: eigenvalues of A vs the documented scaling f_ext (L_e / L)^p
    for e in PRESETS.values():
        p = PlantParameters(arm_extension=e)
        A, _, _ = continuous_matrices(p)
        lam = scipy.linalg.eigvals(A)
        wn = np.abs(lam[lam.imag > 0])
        zeta = -lam[lam.imag > 0].real / wn
        f_eig = np.sort(wn / (2 * math.pi))
        L = p.arm_length_retracted + e * (p.arm_length_extended - p.arm_length_retracted)
        f_doc = [fe * (p.arm_length_extended / L) ** k for fe, k in
                 zip(p.arm_mode_frequencies_extended, p.arm_mode_exponents)]
        expected = sorted(f_doc + [p.drive_mode_frequency, p.servo_frequency, p.filter_cutoff])
        np.testing.assert_allclose(f_eig, expected, rtol=1e-9)
        # light structural damping (CMM structures 0.01-0.03)
        structural = [z for z, fe in zip(zeta, wn / (2 * math.pi))
                      if abs(fe - p.servo_frequency) > 1e-6 and abs(fe - p.filter_cutoff) > 1e-6]
        assert all(0.01 <= z <= 0.03 for z in structural)


@pytest.mark.parametrize("e", list(PRESETS.values()))
def test_step_peak_scale(e):
    p = PlantParameters(arm_extension=e, noise_std=0.0)
    r = simulate(p, np.ones(800), H)
    peak = np.max(np.abs(r["y"] - p.sensor_bias))
    assert 0.1 <= peak <= 1.0
    # steady velocity K_v * 1 V (1000 mV/g sensitivity does not enter here)
    assert r["velocity"][-1] == pytest.approx(p.servo_gain, rel=1e-6)


def test_constant_command_gives_no_steady_acceleration():
    for d in (1, -1, 0):
        for e in PRESETS.values():
            sys = linear_model(PlantParameters(arm_extension=e), direction=d)
            dc = np.asarray(sys.dcgain()).item()
            assert abs(dc) < 1e-12
    p = PlantParameters(noise_std=0.0)
    r = simulate(p, np.ones(2400), H)
    peak = np.max(np.abs(r["y"] - p.sensor_bias))
    assert np.max(np.abs(r["y"][-40:] - p.sensor_bias)) < 1e-4 * peak
    # the position integrates the steady velocity
    np.testing.assert_allclose(np.diff(r["position"][-40:]), p.servo_gain * H, rtol=1e-6)


def test_same_seed_same_run_and_noise_independent_of_steps():
    u = _moves(1)[:600]
    a = simulate(PlantParameters(seed=11), u, H)
    b = simulate(PlantParameters(seed=11), u, H)
    c = simulate(PlantParameters(seed=12), u, H)
    assert np.array_equal(a["y"], b["y"])
    assert not np.array_equal(a["y"], c["y"])
    # output k carries the k-th normal of PCG64(seed), whatever the steps
    rng = np.random.default_rng(5)
    normals = rng.standard_normal(201)
    hs = np.random.default_rng(1).choice([0.001, 0.0025, 0.004], size=200)
    noisy = CMMPlant(PlantParameters(seed=5, noise_std=0.01, sensor_bias=0.0))
    clean = CMMPlant(PlantParameters(seed=5, noise_std=0.0, sensor_bias=0.0))
    diff = [noisy.outputs().y - clean.outputs().y]
    for k, hk in enumerate(hs):
        uk = 1.0 if k < 100 else 0.0
        diff.append(noisy.step(uk, float(hk)).y - clean.step(uk, float(hk)).y)
    np.testing.assert_allclose(diff, 0.01 * normals, rtol=0, atol=1e-15)


def _drive(plant, n, seed):
    rng = np.random.default_rng(seed)
    ys = []
    for k in range(n):
        u = (1.0 if (k // 150) % 2 == 0 else -1.0) + 0.2 * rng.standard_normal()
        h = float(rng.choice([0.0025, 0.001, 0.0037]))
        if k == n // 2:
            plant.set_arm_extension(0.5 + 0.4 * math.sin(k))
        ys.append(plant.step(u, h))
    return ys


def test_state_round_trip_bit_exact():
    p = PlantParameters(arm_extension=0.8, seed=4)
    plant = CMMPlant(p)
    _drive(plant, 237, 1)
    state = plant.get_state()
    for v in state.values():
        assert isinstance(v, (np.ndarray, float, int, str))
    ref = _drive(plant, 300, 2)
    ref_time, ref_state = plant.time, plant.get_state()
    # restore into a fresh plant with the same parameters; mutate the dict copy
    other = CMMPlant(p)
    other.set_state(state)
    state["x"][:] = 0.0  # get_state returned copies: the restored plant is unaffected
    got = _drive(other, 300, 2)
    assert got == ref
    assert other.time == ref_time
    s2 = other.get_state()
    for k, v in ref_state.items():
        if isinstance(v, np.ndarray):
            assert np.array_equal(v, s2[k]), k
        else:
            assert v == s2[k], k


def _derivative(plant, coupling, u_delayed, dt, coupling_rate=0.0):
    """ODE right-hand side A x + B u, and the tolerance of a difference quotient over dt.

    The tolerance bounds the truncation ``dt/2 |x''|`` by
    ``dt (|A| (|A| |x| + |B u|) + |dA/dc x| |dc/dt|)`` and adds the rounding
    of ``x`` divided by dt.
    """
    A, B, _ = continuous_matrices(plant.params, plant.arm_extension, coupling)
    A0, _, _ = continuous_matrices(plant.params, plant.arm_extension, 0.0)
    A1, _, _ = continuous_matrices(plant.params, plant.arm_extension, 1.0)
    x = plant.state_vector
    scale = np.abs(A) @ np.abs(x) + np.abs(B[:, 0] * u_delayed)
    tol = (1e-6 * scale + dt * (np.abs(A) @ scale + np.abs((A1 - A0) @ x) * abs(coupling_rate))
           + 8 * EPS * np.abs(x) / dt)
    return A @ x + B[:, 0] * u_delayed, tol


def test_state_continuous_on_direction_switch():
    # reverse +X -> -X; near the zero crossing of v, tiny steps follow the ODE
    p = PlantParameters(noise_std=0.0)
    plant = CMMPlant(p)
    for _ in range(200):
        plant.step(1.0, H)
    while plant.outputs().velocity > 0.0:
        plant.step(-1.0, 1e-4)
    assert plant.outputs().velocity > -5 * p.direction_velocity  # at the switch
    for _ in range(40):  # the delayed command is -1 V by now
        x0 = plant.state_vector
        v = plant.outputs().velocity
        c = 0.5 * (1 + math.tanh(v / p.direction_velocity))
        # dc/dt = c'(v) a_c
        rate = 0.5 / p.direction_velocity * (1 - math.tanh(v / p.direction_velocity) ** 2) * x0[2]
        dt = 1e-8
        expected, tol = _derivative(plant, c, -1.0, dt, rate)
        plant.step(-1.0, dt)
        dx = (plant.state_vector - x0) / dt
        assert np.all(np.abs(dx - expected) <= tol)
        plant.step(-1.0, 2e-4)


def test_state_continuous_on_extension_change():
    p = PlantParameters(noise_std=0.0, sensor_bias=0.0)
    plant = CMMPlant(p)
    for _ in range(100):
        plant.step(1.0, H)
    before = plant.get_state()
    y_before = plant.outputs().y
    plant.set_arm_extension(0.2)
    assert np.array_equal(plant.state_vector, before["x"])
    assert plant.outputs().y == y_before
    x0 = plant.state_vector
    expected, tol = _derivative(plant, 1.0, 1.0, 1e-8)
    plant.step(1.0, 1e-8)
    assert np.all(np.abs((plant.state_vector - x0) / 1e-8 - expected) <= tol)
    # and the new extension is used: it differs from the old one's derivative
    A_old, B_old, _ = continuous_matrices(p, 1.0, 1.0)
    assert not np.allclose(A_old @ x0 + B_old[:, 0], expected, rtol=1e-3)


def test_outputs_namedtuple_and_time():
    plant = CMMPlant(PlantParameters(sensor_bias=0.25, noise_std=0.0))
    out = plant.outputs()
    assert isinstance(out, PlantOutputs) and out == (0.25, 0.0, 0.0)
    assert plant.outputs() == out  # same sample, same noise
    plant.step(0.0, 0.001)
    plant.step(0.0, 0.0015)
    assert plant.time == pytest.approx(0.0025, abs=1e-18)


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda pl: pl.step(float("nan"), H), r"u must be finite, got nan"),
        (lambda pl: pl.step("x", H), r"u must be a real number, got 'x'"),
        (lambda pl: pl.step(1.0, 0.0), r"h must be finite and > 0 s, got 0.0"),
        (lambda pl: pl.step(1.0, -1e-3), r"h must be finite and > 0 s, got -0.001"),
        (lambda pl: pl.step(1.0, float("inf")), r"h must be finite and > 0 s, got inf"),
        (lambda pl: pl.set_arm_extension(1.5), r"arm_extension must be in \[0, 1\], got 1.5"),
        (lambda pl: pl.set_arm_extension(float("nan")), r"arm_extension must be finite, got nan"),
        (lambda pl: pl.set_state({"version": "other"}), r"state version must be"),
    ],
)
def test_bad_inputs_rejected(call, match):
    plant = CMMPlant(PlantParameters())
    with pytest.raises(ValueError, match=match):
        call(plant)
    assert plant.time == 0.0  # nothing happened


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(arm_extension=-0.1), r"arm_extension must be in \[0, 1\], got -0.1"),
        (dict(noise_std=-1.0), r"noise_std must be >= 0, got -1.0"),
        (dict(seed=-1), r"seed must be a non-negative int, got -1"),
        (dict(seed=1.5), r"seed must be a non-negative int, got 1.5"),
        (dict(servo_delay=-0.001), r"servo_delay must be >= 0 s, got -0.001"),
        (dict(arm_mode_damping=(0.02, 0.02)), r"arm_mode_damping must have 4 entries"),
        (dict(arm_mode_damping=(0.02, 0.02, 0.02, 1.5)), r"arm_mode_damping\[3\] must be in \(0, 1\), got 1.5"),
        (dict(arm_mode_participation=(0.5, 0.5, 0.5, 0.5)), r"sum to <= 1"),
        (dict(filter_cutoff=0.0), r"filter_cutoff must be > 0, got 0.0"),
    ],
)
def test_bad_parameters_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlantParameters(**kwargs)


def test_parameters_frozen():
    p = PlantParameters()
    with pytest.raises(Exception):
        p.noise_std = 1.0  # type: ignore[misc]
