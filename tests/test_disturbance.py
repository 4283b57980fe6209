"""Tests of the disturbance scenario (scenarios/disturbance.py): its inputs and windows,
the FMU run against the Python harness, and ``[disturbance]`` campaigns."""
import math

import numpy as np
import pytest
import scipy.signal

from scenarios.disturbance import (FLOOR_BAND, FLOOR_RMS, TOUCH_FORCE, floor_vibration, program,
                                   probe_touches, window_powers, windows)


def test_floor_vibration_level_band_and_seed():
    h = 0.0025
    a = floor_vibration(40000, h, seed=3)
    assert abs(np.sqrt(np.mean(a * a)) - FLOOR_RMS) < 1e-12
    assert np.array_equal(a, floor_vibration(40000, h, seed=3))
    assert not np.array_equal(a, floor_vibration(40000, h, seed=4))
    # independent reference: Welch spectrum; >= 95% of the power inside the band
    f, pxx = scipy.signal.welch(a, fs=1 / h, nperseg=1024)
    inside = (f >= FLOOR_BAND[0] * 0.8) & (f <= FLOOR_BAND[1] * 1.25)
    assert pxx[inside].sum() / pxx.sum() > 0.95


def test_probe_touches_one_per_segment_and_windows_inside_segments():
    prog = program(short=True)
    f = probe_touches(prog)
    assert np.count_nonzero(f) == 1 + len(prog.events)
    assert set(f[f != 0]) == {TOUCH_FORCE}
    wins = windows(prog)
    ev = sorted(prog.events.values())
    for _, a, b in wins:
        assert b - a == 400
        # a window never straddles an event and starts 1 s after one
        assert not any(a < k < b for k in ev)
        assert min(a - k for k in ev if k <= a) >= 400


def test_window_power_is_the_variance():
    y = np.concatenate([np.full(400, 3.0), np.sin(np.arange(400))])
    p = window_powers(y, [("a", 0, 400), ("b", 400, 800)])
    assert p[0] == 0.0
    assert abs(p[1] - np.var(np.sin(np.arange(400)))) < 1e-15


def test_run_disturbance_short_through_the_fmus_equals_the_python_harness(sac_dist, tmp_path):
    """`sac-fmu run disturbance --short`: the FMU co-simulation (plant FMU with its
    disturbance inputs, controller FMU) gives the Python harness's window powers."""
    import csv

    from controller import ControllerParameters
    from plant_models import PRESETS, PlantParameters
    from plant_models.family import draw_family_plant
    from sac_fmu.cli import main
    from scenarios.disturbance import FAMILY_PLANTS_SHORT, run_plant

    assert main(["run", "disturbance", "--short", "--dist", str(sac_dist),
                 "--results", str(tmp_path)]) == 0
    out = tmp_path / "disturbance-short"
    for name in ("windows.csv", "summary.md", "disturbance.png", "windows.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(out / "windows.csv")))
    i = FAMILY_PLANTS_SHORT[0]
    refs = {"mid": run_plant(PlantParameters(arm_extension=PRESETS["mid"]),
                             ControllerParameters(), seed=0, short=True),
            f"family {i}": run_plant(draw_family_plant(i).plant_parameters(seed=i),
                                     ControllerParameters(), seed=i, short=True)}
    for plant, ref in refs.items():
        got = [r for r in rows if r["plant"] == plant]
        assert [r["window"] for r in got] == ref["windows"]
        for key in ("P_ff", "P_fb"):
            np.testing.assert_allclose([float(r[key]) for r in got], ref[key], rtol=1e-12)
        for r in got:
            p_ff, p_fb = float(r["P_ff"]), float(r["P_fb"])
            assert abs(float(r["reduction"]) - (1 - p_fb / p_ff)) < 1e-12
            assert r["bound_ok"] == str(int(p_fb <= 1.1 * p_ff))
            assert float(r["P_oracle"]) > 0
    summary = (out / "summary.md").read_text()
    assert "| mid |" in summary and f"| family {i} |" in summary


DIST_SPEC = """
[campaign]
name = "dist-tiny"
plant_fmu = "CMMPlant.fmu"
cycles = 1
seeds = [2]
plants = 1
family_seed = 3
timeout = 300

[motion]
speed = 1.0
move = 2.1
rest = 2.1
lead = 0.05

[disturbance]
floor_rms = 0.02
touch_force = 4.0
{extra}

[controller]
preset = "default"

[plant]
arm_extension = {{ dist = "uniform", low = 0.3, high = 1.0, drift = {{ dist = "uniform", low = -0.3, high = 0.3 }} }}
servo_frequency = {{ dist = "uniform", low = 10.0, high = 16.0 }}
"""


def test_disturbance_campaign_rows_against_the_python_harness(sac_dist, tmp_path):
    """`[disturbance]` campaign: per-window powers of ff and with-control runs through the
    FMUs equal the Python plant and controller under the same disturbance inputs."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PlantParameters
    from sac_fmu.campaign import prepare, run_campaign
    from scenarios.closed_loop import run_closed_loop
    from scenarios.motion import MotionProgram

    spec = tmp_path / "d.toml"
    spec.write_text(DIST_SPEC.format(extra=""))
    res = run_campaign(spec, tmp_path / "out", sac_dist, workers=0, stream=None, plots=True)
    _, runs, _ = prepare(spec, sac_dist)
    (run,) = runs
    assert run.config["drift"] == {} and "arm_extension_end" not in run.labels
    prog = MotionProgram.standard(speed=1.0, move=2.1, rest=2.1, lead=0.05)
    wins = windows(prog)
    assert res.failed == 0 and len(res.rows) == len(wins) == 4
    pp = PlantParameters(**run.config["plant"])
    d = {"base_acceleration": floor_vibration(len(prog.u_ref), prog.sample_period, 2, rms=0.02),
         "probe_force": probe_touches(prog, 4.0)}
    ref = {}
    for name, cp in (("ff", ControllerParameters(enable_control=False)),
                     ("with", ControllerParameters())):
        ref[name] = window_powers(run_closed_loop(pp, SupervisoryAdaptiveController(cp), prog,
                                                 record=(), disturbance=d)["y"], wins)
    for row, (label, _, _), p_ff, p_with in zip(res.rows, wins, ref["ff"], ref["with"]):
        assert row["event"] == label and row["segment"] == label.split()[0]
        assert math.isclose(row["P_ff"], p_ff, rel_tol=1e-9)
        assert math.isclose(row["P_with"], p_with, rel_tol=1e-9)
        assert row["reduction"] == pytest.approx(1 - p_with / p_ff)
        assert row["bound_ok"] == (row["P_with"] <= 1.1 * row["P_ff"])
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "(disturbance)" in text and "P_with > 1.1 P_ff" in text
    assert (tmp_path / "out" / "reduction_ecdf.png").stat().st_size > 0


@pytest.mark.parametrize("extra, needle", [
    ("floor_level = 0.03", "unknown key 'floor_level'"),
    ("hold_extension = 1", "hold_extension must be true or false"),
    ("touch_force = -1.0", "touch_force must be a finite number >= 0"),
    ("[fault]\nkind = 'sensor stuck'\ncycle = 1", "cannot be combined"),
])
def test_bad_disturbance_sections_are_refused(tmp_path, extra, needle):
    from sac_fmu.campaign import SpecError
    from sac_fmu.campaign.spec import load_spec

    spec = tmp_path / "d.toml"
    text = DIST_SPEC.format(extra="")
    if extra.startswith("touch_force"):
        text = text.replace("touch_force = 4.0", extra)
    elif "[fault]" in extra:
        text = text.replace("cycles = 1", "cycles = 2") + extra + "\n"
    else:
        text = text.replace("touch_force = 4.0", "touch_force = 4.0\n" + extra)
    spec.write_text(text)
    with pytest.raises(SpecError, match=needle):
        load_spec(spec)


def test_disturbance_campaign_spec_draws_the_family_plants(sac_dist):
    """campaigns/disturbance.toml: the plants of plant_models.family (drift drawn, not run)."""
    from pathlib import Path

    from plant_models.family import sample_family_plant
    from sac_fmu.campaign import prepare

    spec, runs, _ = prepare(Path(__file__).resolve().parents[1] / "campaigns" /
                            "disturbance.toml", sac_dist)
    assert spec.plants >= 200 and spec.cycles == 2 and len(runs) == spec.plants
    for i in (0, 7, 199):
        want = sample_family_plant(i)
        got = runs[i].config["plant"]
        assert runs[i].config["drift"] == {}
        for k, v in want.items():
            assert got[k] == pytest.approx(v, rel=1e-12), k


def test_feed_forward_equals_the_controller_without_control():
    """scenarios.lqg.FeedForward (what the oracle rides on) gives the same commands, bit for
    bit, as the controller with enable_control = false (a second implementation)."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PlantParameters
    from scenarios.closed_loop import run_closed_loop
    from scenarios.lqg import FeedForward
    from scenarios.motion import MotionProgram

    prog = MotionProgram.standard(short=True)
    pp = PlantParameters(arm_extension=0.6, seed=4)
    a = run_closed_loop(pp, FeedForward(), prog, record=())
    b = run_closed_loop(pp, SupervisoryAdaptiveController(
        ControllerParameters(enable_control=False)), prog, record=())
    assert np.array_equal(a["u"], b["u"]) and np.array_equal(a["y"], b["y"])


def test_oracle_gains_against_the_riccati_equation_and_the_plant():
    """The oracle's design model reproduces the plant's noiseless response to a command
    delayed by the exchange's sample; its LQ gain solves scipy's DARE; with no velocity
    weight the gains on the deviation and on the feed-forward transient coincide."""
    import dataclasses

    from scipy.linalg import block_diag, solve_discrete_are

    from plant_models import CMMPlant, PlantParameters
    from scenarios.lqg import OracleDesign, oracle_gains

    pp = PlantParameters(arm_extension=0.7, noise_std=0.0, sensor_bias=0.0)
    des = OracleDesign(control_weight=0.2, velocity_weight=0.5)
    g = oracle_gains(pp, des, 0.7, 1.0)
    plant = CMMPlant(dataclasses.replace(pp), fixed_direction=1)
    n = 200
    u = np.where(np.arange(n) >= 5, 0.6, 0.0)
    y, out = [], plant.outputs()
    for k in range(n):
        y.append(out[0])
        # the exchange: u(k) computed at t_k is applied over [t_k + h, t_k + 2h]
        out = plant.step(float(u[k - 1]) if k else 0.0, des.sample_period)
    x, ym = np.zeros(g["N"]), []
    for k in range(n):
        ym.append(float(g["C"] @ x))
        x = g["A"] @ x + g["B"] * u[k]
    assert np.max(np.abs(np.array(y) - ym)) < 1e-9 * np.max(np.abs(y))
    A2 = block_diag(g["A"], g["A"])
    B2 = np.concatenate([g["B"], np.zeros(g["N"])])[:, None]
    Cz = np.concatenate([g["C"], g["C"]])[None, :]
    Q = Cz.T @ Cz
    Q[0, 0] += 0.5 * (pp.accelerometer_sensitivity * 2 * np.pi * pp.servo_frequency
                      / 9.80665) ** 2
    r = 0.2 * g["gain_energy"]
    S = solve_discrete_are(A2, B2, Q, np.array([[r]]))
    K = np.linalg.solve(B2.T @ S @ B2 + r, B2.T @ S @ A2)[0]
    np.testing.assert_allclose(np.concatenate([g["Kd"], g["Kz"]]), K, rtol=1e-6, atol=1e-9)
    g0 = oracle_gains(pp, OracleDesign(control_weight=0.2), 0.7, 1.0)
    np.testing.assert_allclose(g0["Kd"], g0["Kz"], rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(g["A"] - np.outer(g["B"], g["Kd"])))) < 1.0


def test_oracle_design_refuses_bad_values():
    from scenarios.lqg import OracleDesign

    with pytest.raises(ValueError, match="control_weight must be a finite number > 0, got -1"):
        OracleDesign(control_weight=-1)
    with pytest.raises(ValueError, match="computation_delay must be an integer >= 0"):
        OracleDesign(computation_delay=1.5)
    with pytest.raises(ValueError, match="extension_step must be in"):
        OracleDesign(extension_step=2.0)
