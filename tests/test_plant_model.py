"""Behaviour of the CMM plant against the paper's Figs. 3-4 and independent references.

References: the paper's peak frequencies (section 3.2, Figs. 3 and 4) and its
scale facts (1000 mV/g, B(1) ~ 0); ``numpy.random.default_rng(seed)`` for the
noise sequence; eigenvalues of the continuous matrices for the mode
frequencies; the ODE derivative ``A x + B u`` for state continuity; for the
tip-mass cantilever (:mod:`plant_models.beam`) the uniform-beam values of the
literature (Blevins), the Rayleigh limit of a dominant tip mass and a
finite-element beam (Hermite elements, ``scipy.linalg.eigh``).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import find_peaks, welch

from plant_models import beam
from plant_models import (
    PRESETS,
    CMMPlant,
    PlantOutputs,
    PlantParameters,
    continuous_matrices,
    linear_model,
    simulate,
)
from plant_models.cmm_plant import direction_coupling, mean_direction_coupling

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
        (lambda pl: pl.set_arm_extension(float("nan")), r"arm_extension must be finite, in \[0, 1\], got nan"),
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
        (dict(noise_std=-1.0), r"noise_std must be in \[0, inf\), got -1.0"),
        (dict(seed=-1), r"seed must be an integer in \[0, 2147483647\], got -1"),
        (dict(seed=1.5), r"seed must be an integer in \[0, 2147483647\], got 1.5"),
        (dict(servo_delay=-0.001), r"servo_delay must be in \[0, inf\), got -0.001"),
        (dict(arm_mode_damping=(0.02, 0.02)), r"arm_mode_damping must have 4 entries"),
        (dict(arm_mode_damping=(0.02, 0.02, 0.02, 1.5)), r"arm_mode_damping\[4\] must be in \(0, 1\), got 1.5"),
        (dict(arm_mode_participation=(2.5, 0.1, 0.1, 0.1)),
         r"arm_mode_participation\[1\] must be in \[-2, 2\], got 2.5"),
        (dict(arm_mode_participation=(1.2, 0.1, float("nan"), 0.1)),
         r"arm_mode_participation\[3\] must be finite, in \[-2, 2\], got nan"),
        (dict(drive_mode_participation=-2.1), r"drive_mode_participation must be in \[-2, 2\], got -2.1"),
        (dict(arm_mode_damping=[0.02, 0.02, "x", 0.02]),
         r"arm_mode_damping\[3\] must be a real number, got 'x'"),
        (dict(arm_mode_damping=0.02), r"arm_mode_damping must be a sequence of real numbers"),
        (dict(noise_std=True), r"noise_std must be a real number, got True"),
        (dict(arm_length_retracted=1.5), r"arm_length_retracted must be <= arm_length_extended"),
        (dict(filter_cutoff=0.0), r"filter_cutoff must be in \(0, inf\), got 0.0"),
    ],
)
def test_bad_parameters_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlantParameters(**kwargs)


def test_parameters_frozen():
    p = PlantParameters()
    with pytest.raises(Exception):
        p.noise_std = 1.0  # type: ignore[misc]


# ---------------------------------------------------------------- tip-mass cantilever
def _fe_cantilever(mu: float, n_el: int = 60):
    """Independent reference: Hermite-cubic Euler-Bernoulli elements (EI = m = L = 1),
    clamped at 0, point mass ``mu`` at 1; returns beta_i = omega_i^(1/2) and the tip
    factors phi_i(1) Gamma_i of the mass-normalised modes."""
    le = 1.0 / n_el
    k = np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le ** 2, -6 * le, 2 * le ** 2],
                  [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le ** 2, -6 * le, 4 * le ** 2]]) / le ** 3
    m = le / 420.0 * np.array([[156, 22 * le, 54, -13 * le], [22 * le, 4 * le ** 2, 13 * le, -3 * le ** 2],
                               [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le ** 2, -22 * le, 4 * le ** 2]])
    nd = 2 * (n_el + 1)
    K = np.zeros((nd, nd))
    M = np.zeros((nd, nd))
    for j in range(n_el):
        K[2 * j: 2 * j + 4, 2 * j: 2 * j + 4] += k
        M[2 * j: 2 * j + 4, 2 * j: 2 * j + 4] += m
    M[-2, -2] += mu
    w2, V = scipy.linalg.eigh(K[2:, 2:], M[2:, 2:])
    rigid = np.zeros(nd - 2)
    rigid[0::2] = 1.0
    gamma = V.T @ M[2:, 2:] @ rigid
    return w2 ** 0.25, V[-2, :] * gamma


def test_uniform_cantilever_limits():
    # mu = 0: beta = 1.8751, 4.6941, 7.8548 (ratios 1 : 6.267 : 17.55), tip factors
    # 1.566, -0.867, 0.509, -0.364 (Blevins; alternating, only the infinite sum is 1)
    b, r = beam.cantilever_tip_mass_tip_factors(0.0, 4)
    np.testing.assert_allclose(b[:3], [1.8751041, 4.6940911, 7.8547574], rtol=1e-7)
    np.testing.assert_allclose((b[1:3] / b[0]) ** 2, [6.267, 17.55], rtol=1e-3)
    np.testing.assert_allclose(r, [1.566, -0.867, 0.509, -0.364], atol=1.5e-3)


def test_dominant_tip_mass_limit():
    # mu -> inf: one degree of freedom, tip factor -> 1, higher modes -> 0, and the
    # Rayleigh frequency beta_1^4 = 3 / (mu + 0.2357) (Blevins)
    for mu in (100.0, 1000.0):
        b, r = beam.cantilever_tip_mass_tip_factors(mu, 3)
        assert abs(r[0] - 1.0) < 1.0 / mu
        assert np.all(np.abs(r[1:]) < 1.0 / mu)
        assert b[0] ** 4 == pytest.approx(3.0 / (mu + 0.2357), rel=1e-3 / mu)


@pytest.mark.parametrize("mu", [0.3, 0.6, 2.0])
def test_tip_mass_cantilever_matches_finite_elements(mu):
    b, r = beam.cantilever_tip_mass_tip_factors(mu, 4)
    b_fe, r_fe = _fe_cantilever(mu)
    np.testing.assert_allclose(b, b_fe[:4], rtol=1e-6)
    np.testing.assert_allclose(r, r_fe[:4], rtol=1e-4, atol=1e-5)
    # the first mode's participation lies between the tip-mass and bare-beam limits
    assert 1.0 < r[0] < 1.566


def test_default_participation_and_exponent_come_from_the_beam():
    from plant_models.parameters import ARM_TIP_MASS_RATIO
    p = PlantParameters()
    _, r_fe = _fe_cantilever(ARM_TIP_MASS_RATIO)
    assert p.arm_mode_participation[0] == pytest.approx(r_fe[0], rel=1e-3)
    # fixed tip mass M = mu m L_e: f_1 ~ beta_1(mu(L))^2 / L^2 between the two overhangs
    L_r, L_e = p.arm_length_retracted, p.arm_length_extended
    b_e = _fe_cantilever(ARM_TIP_MASS_RATIO)[0][0]
    b_r = _fe_cantilever(ARM_TIP_MASS_RATIO * L_e / L_r)[0][0]
    f_ratio = (b_r / L_r) ** 2 / (b_e / L_e) ** 2
    f_model = PlantParameters(arm_extension=0.0).arm_mode_frequencies()[0] / p.arm_mode_frequencies()[0]
    assert f_model == pytest.approx(f_ratio, rel=1e-3)
    assert 1.5 < p.arm_mode_exponents[0] < 2.0


def test_negative_participation_is_a_valid_mode():
    # no sign or sum constraint: a mode with p < 0 is accepted and enters y with its sign
    base = PlantParameters(noise_std=0.0, sensor_bias=0.0)
    neg = PlantParameters(noise_std=0.0, sensor_bias=0.0,
                          arm_mode_participation=(1.1667, -0.16, 0.13, 0.11))
    zero = PlantParameters(noise_std=0.0, sensor_bias=0.0,
                           arm_mode_participation=(1.1667, 0.0, 0.13, 0.11))
    u = np.r_[np.ones(200), np.zeros(200)]
    y_b, y_n, y_0 = (simulate(q, u, H)["y"] for q in (base, neg, zero))
    # the output is linear in p_2: the mode-2 part flips sign
    np.testing.assert_allclose(y_n - y_0, -(y_b - y_0), rtol=0, atol=1e-12)
    assert np.max(np.abs(y_b - y_0)) > 1e-3


@pytest.mark.parametrize("v0, v1", [(-0.03, 0.05), (0.002, 0.0021), (0.3, 0.31), (-0.5, -0.2),
                                    (0.0, 1e-9), (-40.0, 40.0)])
def test_mean_direction_coupling_is_the_mean_of_c_along_a_linear_ramp(v0, v1):
    # reference: the mean of c(v) = (1 + tanh(v / v_d)) / 2 over a velocity that
    # goes linearly from v0 to v1, by adaptive quadrature
    from scipy.integrate import quad

    vd = 0.01
    ref = quad(lambda s: direction_coupling(v0 + s * (v1 - v0), vd), 0.0, 1.0,
               epsabs=1e-13, epsrel=1e-13, limit=200)[0]
    assert mean_direction_coupling(v0, v1, vd) == pytest.approx(ref, abs=1e-9)
