"""Communication steps of several sample periods: the controller and its FMU.

A step of ``m`` sample periods runs ``m`` samples with the inputs held
(``SupervisoryAdaptiveController.step_held``); held values are not
measurements, so nothing is estimated from them and ``u = u_s``.

References: ``step`` itself (``m = 1``), the reference rule written out
(moving average of ``shaping_samples`` samples, then eq. 15), the Python
controller's ``step_held`` for the FMU in fmpy's ``simulate_fmu`` (its
defaults: a 10 ms step for a 10 s run) and in a C host that steps like the
FMI Compliance Checker (``fmuCheck -h 0.01``: accumulated time, final step
kept).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from controller import ControllerParameters, SupervisoryAdaptiveController
from plant_models import PRESETS, CMMPlant, PlantParameters

H = 0.0025
MI = "SupervisoryAdaptiveController"


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def _same(a, b) -> bool:
    """Nested states (dicts, lists, arrays, scalars) equal bit for bit."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, z) for x, z in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return type(a) is type(b) and (a == b or (a != a and b != b))


def _warm_controller(n: int = 900) -> tuple:
    """A controller (defaults) after a +X move and stop in closed loop with the mid plant."""
    sac = SupervisoryAdaptiveController()
    plant = CMMPlant(PlantParameters(arm_extension=PRESETS["mid"]))
    y = float(plant.outputs().y)
    u = 0.0
    outs = []
    for k in range(n):
        u_ref = 1.0 if 20 <= k < 400 else 0.0
        d = 1 if 20 <= k < 400 else 0
        out = sac.step(y, u_ref, d)
        outs.append(out)
        y = float(plant.step(u, H).y)
        u = out["u"]
    return sac, plant, y, outs


def test_step_held_of_one_sample_is_step_bit_for_bit():
    a = SupervisoryAdaptiveController()
    b = SupervisoryAdaptiveController()
    plant = CMMPlant(PlantParameters(arm_extension=PRESETS["extended"]))
    y = float(plant.outputs().y)
    u = 0.0
    for k in range(500):
        u_ref, d = (1.0, 1) if 20 <= k < 300 else (0.0, 0)
        ra = a.step(y, u_ref, d)
        rb = b.step_held(y, u_ref, d, 1)
        for key in ra:
            assert np.array_equal(_bits(ra[key]), _bits(rb[key])), (k, key)
        y = float(plant.step(u, H).y)
        u = ra["u"]
    assert ra["mode"] == 1 and _same(a.get_state(), b.get_state())


def test_held_samples_estimate_nothing_and_give_the_smoothed_reference():
    sac, _, y, outs = _warm_controller()
    assert outs[-1]["mode"] == 1            # in control before the coarse steps
    p = sac.params
    ident_before = sac.ident.get_state()
    mean_before = sac.mean.get_state()
    u_s = outs[-1]["u_s"]
    hist = [0.0] * p.shaping_samples         # u_ref of the last L samples (all 0 since k=400)
    m = 4
    rng = np.random.default_rng(3)
    for j in range(30):
        u_ref = 0.8 if j >= 5 else 0.0
        d = 1 if j >= 5 else 0
        yj = y + 0.05 * float(rng.standard_normal())
        out = sac.step_held(yj, u_ref, d, m)
        # reference rule, one sample period at a time: moving average, then eq. (15)
        for _ in range(m):
            hist = hist[1:] + [u_ref]
            u_r = sum(hist) / len(hist)
            u_s = u_s + p.smoothing * (u_r - u_s)
        assert out["u_s"] == pytest.approx(u_s, rel=1e-12, abs=1e-15)
        assert out["u"] == out["u_s"] and out["u_c"] == 0.0
        assert out["mode"] == 0 and not out["estimating"]
        assert sac.measurement_stuck
    # nothing was estimated: identifier (factorisation, losses) and mean untouched
    after = sac.ident.get_state()
    for key in ("t", "S", "C", "losses", "phi"):
        assert np.array_equal(np.asarray(after[key]), np.asarray(ident_before[key])), key
    assert sac.mean.get_state() == mean_before


def test_one_sample_steps_resume_after_the_hold_off():
    sac, plant, y, _ = _warm_controller()
    u = 0.0
    for _ in range(10):
        out = sac.step_held(y, 0.0, 0, 4)
        for _ in range(4):
            y = float(plant.step(u, H).y)
        u = out["u"]
    hold = sac.params.n_max + 3              # the history depth
    stuck, modes, est = [], [], []
    for k in range(400):
        u_ref, d = (1.0, 1) if k >= 1 else (0.0, 0)   # a move: its estimation window opens
        out = sac.step(y, u_ref, d)
        stuck.append(sac.measurement_stuck)
        modes.append(out["mode"])
        est.append(out["estimating"])
        y = float(plant.step(u, H).y)
        u = out["u"]
    assert stuck[: hold - 1] == [True] * (hold - 1) and not any(stuck[hold - 1:])
    assert not any(est[: hold - 1]) and any(est[hold:])
    assert modes[hold - 1] == 1              # the model was in control before: back at once


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "4"])
def test_step_held_rejects_a_bad_number_of_samples_without_state_change(bad):
    sac, _, y, _ = _warm_controller(200)
    before = sac.get_state()
    with pytest.raises((TypeError, ValueError), match=r"samples must be an integer.*, got"):
        sac.step_held(y, 0.0, 0, bad)
    with pytest.raises(ValueError, match="finite"):
        sac.step_held(float("nan"), 0.0, 0, 3)
    assert _same(sac.get_state(), before) and not sac.measurement_stuck


# ------------------------------------------------------------------ the FMU
def _signal(stop: float = 10.0) -> np.ndarray:
    """Input signal on the 2.5 ms grid: vibration-like y, a +X move and a -X move."""
    t = np.arange(0.0, stop + H / 2, H)
    rng = np.random.default_rng(7)
    y = 0.2 * np.sin(2 * np.pi * 27.0 * t) * np.exp(-((t % 2.5) / 0.4)) \
        + 0.002 * rng.standard_normal(t.size)
    u_ref = np.where((t % 5.0) < 1.0, 1.0, np.where(((t % 5.0) >= 2.5) & ((t % 5.0) < 3.5),
                                                     -1.0, 0.0))
    d = np.sign(u_ref).astype(np.int32)
    sig = np.zeros(t.size, dtype=[("time", np.float64), ("y", np.float64),
                                  ("u_ref", np.float64), ("direction", np.int32)])
    sig["time"], sig["y"], sig["u_ref"], sig["direction"] = t, y, u_ref, d
    return sig


def _start_parameters(path) -> dict:
    from fmpy import read_model_description

    from test_fmu_controller import start_parameters

    return start_parameters(read_model_description(str(path)))


@pytest.mark.fmu
def test_fmpy_simulate_fmu_with_its_defaults_runs_10_s(fmu_dir):
    from fmpy import read_model_description, simulate_fmu

    path = fmu_dir / f"{MI}.fmu"
    md = read_model_description(str(path))
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False
    assert float(md.defaultExperiment.stepSize) == H
    res = simulate_fmu(str(path), stop_time=10.0, input=_signal(),
                       output=["y", "u_ref", "direction", "u", "u_s", "mode", "estimating"])
    assert res.size == 1001 and res["time"][-1] == pytest.approx(10.0)
    # fmpy doubled its output interval to 10 ms: four samples per step, inputs held.
    # Row k+1 holds the inputs set before step k and the outputs after it.
    py = SupervisoryAdaptiveController(**_start_parameters(path))
    ref = [py.step_held(float(r["y"]), float(r["u_ref"]), int(r["direction"]), 4)
           for r in res[1:]]
    for key in ("u", "u_s"):
        assert np.array_equal(_bits(res[key][1:]), _bits([o[key] for o in ref])), key
    assert list(res["mode"][1:]) == [o["mode"] for o in ref]
    assert not res["estimating"].any() and np.array_equal(res["u"], res["u_s"])
    assert np.ptp(res["u_s"]) > 1.0           # the reference got through, both ways


@pytest.mark.fmu
def test_fmu_steps_of_two_periods_equal_step_held_and_a_non_multiple_is_refused(fmu_dir):
    from test_fmu_controller import Ctl

    f = Ctl(fmu_dir / f"{MI}.fmu", "multi2")
    try:
        py = SupervisoryAdaptiveController(**_start_parameters(fmu_dir / f"{MI}.fmu"))
        sig = _signal(1.0)
        for k in range(0, 200, 2):
            r = sig[k]
            assert f.step_status(float(r["y"]), float(r["u_ref"]), int(r["direction"]),
                                 h=2 * H) == 0
            assert f.get("u") == py.step_held(float(r["y"]), float(r["u_ref"]),
                                              int(r["direction"]), 2)["u"]
        # back to one-sample steps: the same as the Python controller's step
        for k in range(200, 260):
            r = sig[k]
            assert f.step_status(float(r["y"]), float(r["u_ref"]), int(r["direction"])) == 0
            assert f.get("u") == py.step(float(r["y"]), float(r["u_ref"]),
                                         int(r["direction"]))["u"]
        for h in (1.5 * H, 0.001, 2.0 * H + 1e-9):
            n0 = len(f.logs)
            assert f._do_step_at(f.t, h) == 3
            assert any(st == 3 and repr(h) in m and repr(H) in m and "multiple" in m
                       for st, m in f.logs[n0:]), f.logs[n0:]
        assert f.step_status(0.0, 0.0, 0, h=3 * H) == 0   # still working
    finally:
        f.close()


_FMUCHECK_LIKE_HOST = r'''
#include "fmi2_host.h"
static void logger(void* e, const char* i, int s, const char* c, const char* m, ...) {
    fprintf(stderr, "[%s %d] %s\n", i, s, m);
}
int main(int argc, char** argv) {
    /* host lib.so resource-uri guid tend hstep vr_y vr_u_ref vr_direction vr_u */
    void* h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    Fmi2 f;
    fmi2_bind(h, &f);
    CB cb = {logger, calloc, free, NULL, NULL};
    C c = f.inst("checker", 1, argv[3], argv[2], &cb, 0, 1);
    if (!c) return 4;
    double tend = atof(argv[4]), hstep = atof(argv[5]);
    VR vy = atoi(argv[6]), vr = atoi(argv[7]), vd = atoi(argv[8]), vu = atoi(argv[9]);
    if (f.setup(c, 0, 0.0, 0.0, 0, 0.0) || f.enter(c) || f.leave(c)) return 5;
    /* the FMI Compliance Checker's loop: time accumulated, the last step kept
       (canHandleVariableCommunicationStepSize = false) */
    double tcur = 0.0;
    while (tcur < tend) {
        double y, ur, u;
        int d;
        if (scanf("%la %la %d", &y, &ur, &d) != 3) return 6;
        if (f.setr(c, &vy, 1, &y) || f.setr(c, &vr, 1, &ur) || f.seti(c, &vd, 1, &d)) return 7;
        int st = f.dostep(c, tcur, hstep, 1);
        if (st > 1) { printf("status %d\n", st); break; }
        tcur = tcur + hstep;
        if (f.getr(c, &vu, 1, &u)) return 8;
        printf("%a\n", u);
    }
    if (f.term(c)) return 9;
    f.freei(c);
    return 0;
}
'''


@pytest.mark.fmu
def test_c_host_stepping_like_fmucheck_h_0_01(fmu_dir, tmp_path):
    from fmpy import read_model_description

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc: the FMUs then work in Python hosts only")
    (tmp_path / "host.c").write_text(_FMUCHECK_LIKE_HOST)
    exe = tmp_path / "host"
    subprocess.run([gcc, "-O1", "-I", str(Path(__file__).parent), "-o", str(exe),
                    str(tmp_path / "host.c"), "-ldl"],
                   check=True, capture_output=True)
    path = fmu_dir / f"{MI}.fmu"
    unz = tmp_path / "fmu"
    with zipfile.ZipFile(path) as z:
        z.extractall(unz)
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    tend = float(md.defaultExperiment.stopTime)
    sig = _signal(tend)[::4]                 # one input row per 10 ms step
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "LD_PRELOAD", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PATH"] = "/usr/bin:/bin"
    lines = "\n".join(f"{float(r['y']).hex()} {float(r['u_ref']).hex()} {int(r['direction'])}"
                      for r in sig) + "\n"

    def run(hstep: str):
        return subprocess.run(
            [str(exe), str(unz / "binaries/linux64" / f"{MI}.so"), (unz / "resources").as_uri(),
             md.guid, repr(tend), hstep, str(vr["y"]), str(vr["u_ref"]), str(vr["direction"]),
             str(vr["u"])], input=lines, capture_output=True, text=True, env=env,
            cwd=str(tmp_path), timeout=300)

    r = run("0.01")
    assert r.returncode == 0, r.stderr[-3000:]
    got = [float.fromhex(x) for x in r.stdout.split()]
    py = SupervisoryAdaptiveController(**_start_parameters(path))
    n = len(got)
    assert n == round(tend / 0.01)
    ref = [py.step_held(float(s["y"]), float(s["u_ref"]), int(s["direction"]), 4)["u"]
           for s in sig[:n]]
    assert np.array_equal(_bits(got), _bits(ref))
    # a step that is not a whole multiple: fmi2Error, the log line names both values
    r = run("0.00375")
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip() == "status 3"
    assert "0.00375" in r.stderr and "0.0025" in r.stderr and "multiple" in r.stderr


def test_defaults_sample_period_is_the_default_experiment_step():
    from fmu_src.sac_controller_slave import fmu_specs

    spec = fmu_specs(8)[0]
    assert spec.fixed_step and spec.sample_period == ControllerParameters().sample_period
    # the DefaultExperiment's stop time is a whole number of steps of it
    assert (spec.stop_time / spec.sample_period) == round(spec.stop_time / spec.sample_period)
