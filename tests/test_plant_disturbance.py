"""Structural disturbances and the anti-aliasing filter of :class:`plant_models.CMMPlant`.

References, each independent of the plant's own stepping:

* ``scipy.signal.lsim`` with a zero-order hold (exact for piecewise-constant
  inputs) of :func:`plant_models.linear_model` on a 50 us grid, with the
  delayed command and the held disturbances built independently;
* the transfer functions written out from the physics (the probe's absolute
  acceleration under base acceleration and under a tip force, modes as
  second-order terms) times the filter designed by ``scipy.signal.butter`` /
  ``scipy.signal.bessel``, against the frequency response of the model;
* static limits: a constant floor acceleration is measured as it is, a
  constant probe force gives no steady acceleration.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from plant_models import (
    STANDARD_GRAVITY,
    CMMPlant,
    PlantParameters,
    linear_model,
    simulate,
)

HF = 5e-5  # reference grid [s]; step lengths and the delay are multiples of it
H = 0.0025


def _quiet(**kw) -> PlantParameters:
    return PlantParameters(noise_std=0.0, sensor_bias=0.0, **kw)


def _lsim_reference(params: PlantParameters, u, ab, fp, hs, direction: int) -> np.ndarray:
    """Noiseless y at the step end points from scipy.signal.lsim (ZOH) on grid HF."""
    t_steps = np.concatenate(([0.0], np.cumsum(hs)))
    idx = np.rint(t_steps / HF).astype(int)
    assert np.allclose(idx * HF, t_steps, atol=1e-12)
    d = int(round(params.servo_delay / HF))
    assert abs(d * HF - params.servo_delay) < 1e-12
    n_fine = idx[-1]
    U = np.zeros((n_fine + 1, 3))
    for k in range(len(u)):
        a, b = idx[k], idx[k + 1]
        U[a:b, 1] = ab[k]  # disturbances: held over the step, no delay
        U[a:b, 2] = fp[k]
        a, b = min(a + d, n_fine + 1), min(b + d, n_fine + 1)
        U[a:b, 0] = u[k]  # command: after the servo delay
    sys = linear_model(params, direction=direction, disturbances=True)
    T = np.arange(n_fine + 1) * HF
    _, y, _ = scipy.signal.lsim((sys.A, sys.B, sys.C, sys.D), U, T, interp=False)
    return np.asarray(y)[idx]


def _run(params: PlantParameters, u, ab, fp, hs, direction: int) -> np.ndarray:
    plant = CMMPlant(params, fixed_direction=direction)
    ys = [plant.outputs().y]
    for k in range(len(u)):
        ys.append(plant.step(float(u[k]), float(hs[k]), base_acceleration=float(ab[k]),
                             probe_force=float(fp[k])).y)
    return np.array(ys)


def _inputs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    u = np.zeros(n)
    u[5: n // 2] = 1.0
    u += 0.2 * rng.standard_normal(n)
    ab = 0.3 * rng.standard_normal(n)  # broadband floor vibration [m/s^2]
    fp = np.zeros(n)
    fp[n // 3: n // 3 + 2] = 20.0  # a probe touch: 20 N for 5 ms [N]
    fp[2 * n // 3:] = 2.0 * rng.standard_normal(n - 2 * n // 3)
    return u, ab, fp


@pytest.mark.parametrize("extension,direction,order,kind", [
    (1.0, 1, 2, "butterworth"), (0.5, -1, 4, "bessel"), (0.0, 0, 8, "butterworth")])
def test_disturbances_match_zoh_reference(extension, direction, order, kind):
    p = _quiet(arm_extension=extension, filter_order=order, filter_type=kind)
    n = 240
    u, ab, fp = _inputs(n, seed=order)
    hs = np.full(n, H)
    got = _run(p, u, ab, fp, hs, direction)
    ref = _lsim_reference(p, u, ab, fp, hs, direction)
    scale = np.max(np.abs(ref))
    assert scale > 0.05
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * scale)
    # the disturbances do move the output (against the command alone)
    alone = _lsim_reference(p, u, 0 * ab, 0 * fp, hs, direction)
    assert np.max(np.abs(ref - alone)) > 0.1 * scale


def test_disturbances_with_variable_steps_match_zoh_reference():
    p = _quiet(arm_extension=0.8)
    n = 160
    u, ab, fp = _inputs(n, seed=5)
    hs = np.resize([0.001, 0.0025, 0.004, 0.0005], n)
    got = _run(p, u, ab, fp, hs, 1)
    ref = _lsim_reference(p, u, ab, fp, hs, 1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.max(np.abs(ref)))


def _filter_response(p: PlantParameters, w: np.ndarray) -> np.ndarray:
    wf = 2.0 * math.pi * p.filter_cutoff
    if p.filter_type == "butterworth":
        b, a = scipy.signal.butter(p.filter_order, wf, analog=True)
    else:
        b, a = scipy.signal.bessel(p.filter_order, wf, analog=True, norm="mag")
    return scipy.signal.freqs(b, a, worN=w)[1]


@pytest.mark.parametrize("order,kind,direction", [
    (2, "butterworth", 1), (4, "butterworth", -1), (6, "bessel", 1), (8, "bessel", 0)])
def test_transfer_functions_from_the_physics(order, kind, direction):
    p = _quiet(arm_extension=0.7, filter_order=order, filter_type=kind)
    f = np.linspace(1.0, 200.0, 400)
    w = 2.0 * math.pi * f
    s = 1j * w
    c = {1: 1.0, -1: 0.0, 0: 0.5}[direction]
    freqs = list(p.arm_mode_frequencies()) + [p.drive_mode_frequency]
    damps = list(p.arm_mode_damping) + [p.drive_mode_damping]
    parts = list(p.arm_mode_participation) + [p.drive_mode_participation]
    coup = [1.0] * len(p.arm_mode_participation) + [c]
    modes = [s**2 / (s**2 + 2 * z * (2 * math.pi * fi) * s + (2 * math.pi * fi) ** 2)
             for fi, z in zip(freqs, damps)]
    # base acceleration: the probe follows the base, minus each mode's relative motion
    probe_ab = 1.0 - sum(pi * ci * m for pi, ci, m in zip(parts, coup, modes))
    # tip force: each arm mode's point inertance at the probe, p_i^2 / m_eff,i
    probe_f = sum(pi**2 / mi * m for pi, mi, m in
                  zip(p.arm_mode_participation, p.arm_mode_effective_mass, modes))
    gain = p.accelerometer_sensitivity / STANDARD_GRAVITY
    hf = _filter_response(p, w)
    resp = linear_model(p, direction=direction, disturbances=True).frequency_response(w)
    H = np.asarray(resp.frdata)  # shape (outputs, inputs, frequencies)
    np.testing.assert_allclose(H[0, 1], gain * hf * probe_ab, rtol=1e-8)
    np.testing.assert_allclose(H[0, 2], gain * hf * probe_f, rtol=1e-8)
    # the filter: -3 dB at the cut-off (both designs), with the plant's own sections
    bare = _quiet(filter_order=order, filter_type=kind, arm_mode_participation=(0.0,) * 4,
                  drive_mode_participation=0.0)
    h_cut = linear_model(bare, disturbances=True).frequency_response(
        [2 * math.pi * p.filter_cutoff]).frdata[0, 1, 0]
    assert abs(h_cut) / gain == pytest.approx(1.0 / math.sqrt(2.0), rel=1e-9)


def test_steeper_filter_attenuates_more_at_nyquist():
    w = [2 * math.pi * 200.0]
    atten = {}
    for order in (2, 4, 6, 8):
        bare = _quiet(filter_order=order, arm_mode_participation=(0.0,) * 4,
                      drive_mode_participation=0.0)
        g = abs(linear_model(bare, disturbances=True).frequency_response(w).frdata[0, 1, 0])
        atten[order] = 20 * math.log10(g * STANDARD_GRAVITY)
    # Butterworth: -10 log10(1 + (200/50)^(2N)) dB
    for order, db in atten.items():
        assert db == pytest.approx(-10 * math.log10(1 + 4.0 ** (2 * order)), abs=1e-6)


def test_constant_floor_acceleration_is_measured_and_constant_force_is_not():
    p = _quiet(arm_extension=1.0)
    n = 3200  # 8 s: the slowest mode (14 Hz, zeta 0.02) has decayed by e^-14
    r = simulate(p, np.zeros(n), H, base_acceleration=np.full(n, 0.5))
    assert r["y"][-1] == pytest.approx(0.5 / STANDARD_GRAVITY, rel=1e-5)
    # velocity and position are relative to the base: the servo does not move
    assert np.max(np.abs(r["velocity"])) < 1e-12 and np.max(np.abs(r["position"])) < 1e-12
    r = simulate(p, np.zeros(n), H, probe_force=np.full(n, 10.0))
    assert abs(r["y"][-1]) < 1e-6 and np.max(np.abs(r["y"])) > 0.05


def test_bad_disturbance_values_rejected_and_state_unchanged():
    plant = CMMPlant(PlantParameters())
    plant.step(0.5, H)
    before = plant.get_state()
    for kw, match in ((dict(base_acceleration=math.nan), "base_acceleration must be finite"),
                      (dict(probe_force=math.inf), "probe_force must be finite"),
                      (dict(probe_force="1"), "probe_force must be a real number"),
                      (dict(base_acceleration=None), "base_acceleration must be a real number")):
        with pytest.raises(ValueError, match=match):
            plant.step(0.5, H, **kw)
    after = plant.get_state()
    assert after["time"] == before["time"] and np.array_equal(after["x"], before["x"])


@pytest.mark.parametrize("kwargs,match", [
    (dict(filter_order=3), r"filter_order must be one of \[2, 4, 6, 8\], got 3"),
    (dict(filter_order=10), r"filter_order must be one of \[2, 4, 6, 8\], got 10"),
    (dict(filter_order=True), r"filter_order must be an integer in \{2, 4, 6, 8\}, got True"),
    (dict(filter_order=4.0), r"filter_order must be an integer in \{2, 4, 6, 8\}, got 4.0"),
    (dict(filter_type="chebyshev"), r"filter_type must be one of \['butterworth', 'bessel'\]"),
    (dict(arm_mode_effective_mass=(7.5, 0.0, 0.2, 0.1)),
     r"arm_mode_effective_mass\[2\] must be in \(0, 1000\], got 0.0"),
    (dict(arm_mode_effective_mass=(7.5, 0.2, 0.1)), "must have 4 entries"),
])
def test_bad_filter_and_mass_parameters_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlantParameters(**kwargs)


def test_state_round_trip_with_a_steeper_filter():
    p = PlantParameters(filter_order=6, filter_type="bessel", seed=4)
    a, b = CMMPlant(p), CMMPlant(p)
    u, ab, fp = _inputs(200, seed=1)
    for k in range(100):
        a.step(float(u[k]), H, base_acceleration=float(ab[k]), probe_force=float(fp[k]))
    b.set_state(a.get_state())
    ya = [a.step(float(u[k]), H, base_acceleration=float(ab[k]), probe_force=float(fp[k])).y
          for k in range(100, 200)]
    yb = [b.step(float(u[k]), H, base_acceleration=float(ab[k]), probe_force=float(fp[k])).y
          for k in range(100, 200)]
    assert ya == yb
    with pytest.raises(ValueError, match="n_states"):
        CMMPlant(PlantParameters()).set_state(a.get_state())
