"""Tests of the supervisory adaptive controller (controller/sac.py, controller/parameters.py).

Every test checks behaviour against an independent reference: a second
instance restored from a saved state, the uncontrolled plant, a direct ARX
recursion, or the documented meaning of a switch.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller import PARAMETER_SPECS, PRESETS, ControllerParameters, SupervisoryAdaptiveController
from controller.sac import OUTPUT_NAMES
from plant_models import CMMPlant, PlantParameters
from plant_models import PRESETS as ARM
from scenarios.closed_loop import run_closed_loop, run_events
from scenarios.metrics import EVENT_NAMES
from scenarios.motion import MotionProgram

H = 0.0025


def _program(cycles: int = 1) -> MotionProgram:
    prog = MotionProgram.standard(short=True)
    if cycles == 1:
        return prog
    from scenarios.closed_loop import repeat_program
    return repeat_program(prog, cycles)[0]


def _drive(sac: SupervisoryAdaptiveController, plant: CMMPlant, prog: MotionProgram,
           k0: int, k1: int, out):
    """Closed loop over samples [k0, k1); returns the list of outputs and the plant output."""
    res = []
    for k in range(k0, k1):
        o = sac.step(out.y, float(prog.u_ref[k]), int(prog.direction[k]))
        res.append(o)
        out = plant.step(o["u"], H)
    return res, out


# ---------------------------------------------------------------- parameters
def test_parameter_specs_match_dataclass_and_presets():
    names = [s.name for s in PARAMETER_SPECS]
    assert names == [f.name for f in dataclasses.fields(ControllerParameters)]
    for s in PARAMETER_SPECS:
        assert s.fmi_type in ("Real", "Integer", "Boolean")
        assert isinstance(s.default, s.type)
        assert s.description
    paper = PRESETS["paper"]
    # the paper's section 3.3 values
    assert (paper.horizon, paper.control_weight, paper.forgetting, paper.order_window,
            paper.order_confidence, paper.order_persistence, paper.change_window_1,
            paper.change_window_2, paper.change_f_alpha, paper.cusum_delta, paper.smoothing,
            paper.n_max, paper.n_init, paper.control_horizon, paper.relative_weight) == (
        4, 0.05, 0.99, 120, 0.99, 3, 50, 50, 2.73, 0.1, 0.95, 8, 2, 1, False)
    p = ControllerParameters.preset("paper", horizon=6)
    assert p.horizon == 6 and p.control_weight == 0.05


@pytest.mark.parametrize("kwargs, message", [
    (dict(forgetting=1.2), "forgetting must be in (0, 1], got 1.2"),
    (dict(forgetting=0.0), "forgetting must be in (0, 1], got 0.0"),
    (dict(n_max=8, n_init=9), "n_init must be <= n_max = 8, got n_init = 9"),
    (dict(n_max=8, n_init=2, order_window=16), "order_window must be >= 2*n_max + 1 = 17"),
    (dict(u_min=1.0, u_max=0.5), "u_min must be < u_max"),
    (dict(control_horizon=5, horizon=4), "control_horizon must be <= horizon = 4"),
    (dict(smoothing=1.5), "smoothing must be in (0, 1], got 1.5"),
    (dict(cusum_h=float("nan")), "cusum_h must be finite"),
    (dict(n_max=0), "n_max must be an integer in [1, 24], got 0"),
    (dict(horizon=0), "horizon must be an integer in [1, 200], got 0"),
])
def test_bad_parameters_rejected_with_name_value_and_range(kwargs, message):
    with pytest.raises(ValueError) as err:
        SupervisoryAdaptiveController(**kwargs)
    assert message in str(err.value)


def test_wrong_types_and_unknown_names_rejected():
    with pytest.raises(TypeError, match="n_max must be an integer, got 2.5"):
        ControllerParameters(n_max=2.5)
    with pytest.raises(TypeError, match="enable_control must be a bool"):
        ControllerParameters(enable_control="yes")
    with pytest.raises(TypeError, match="unknown controller parameter"):
        SupervisoryAdaptiveController(horizn=4)


def _same_state(a, b) -> bool:
    """Nested equality of two get_state() results (arrays compared exactly)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(
            _same_state(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return (isinstance(b, (list, tuple)) and len(a) == len(b)
                and all(_same_state(x, z) for x, z in zip(a, b)))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return a == b or (a != a and b != b)


@pytest.mark.parametrize("args", [
    (float("nan"), 0.0, 0), (float("inf"), 0.0, 1), (0.0, float("-inf"), 0),
    (0.0, float("nan"), -1), (0.0, 0.0, 2), (0.0, 0.0, -2), (0.0, 0.0, 0.5),
    (0.0, 0.0, True), (0.0, 0.0, float("nan")), (0.0, 0.0, "1"), ("x", 0.0, 0),
    (None, 0.0, 0), (0.0, 0.0, np.array([1, 1])),
])
def test_step_rejects_bad_inputs_without_changing_state(args):
    """Non-finite y / u_ref, direction outside {-1, 0, 1}: ValueError, complete state unchanged."""
    prog = _program(1)
    sac = SupervisoryAdaptiveController()
    plant = CMMPlant(PlantParameters(arm_extension=ARM["mid"], seed=2))
    k_mid = int(prog.events["start(+X)"]) + 25          # mid-run, estimating
    _, out = _drive(sac, plant, prog, 0, k_mid, plant.outputs())
    before = sac.get_state()
    with pytest.raises(ValueError):
        sac.step(*args)
    assert _same_state(sac.get_state(), before)
    # and the next good sample gives what an untouched twin gives
    twin = SupervisoryAdaptiveController()
    twin.set_state(before)
    a = sac.step(out.y, float(prog.u_ref[k_mid]), int(prog.direction[k_mid]))
    b = twin.step(out.y, float(prog.u_ref[k_mid]), int(prog.direction[k_mid]))
    for key in OUTPUT_NAMES:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


# ------------------------------------------------------------------- outputs
def test_outputs_complete_with_shapes():
    sac = SupervisoryAdaptiveController(n_max=6, n_init=2)
    o = sac.step(0.01, 1.0, 1)
    assert tuple(o) == OUTPUT_NAMES
    for name in ("a", "b", "loss"):
        assert o[name].shape == (6,)
    assert o["u"] == o["u_s"] + o["u_c"]


def test_array_outputs_are_read_only_snapshots_that_later_steps_leave_alone():
    # a, b and loss are handed out without a copy: they must be immutable and
    # an output kept from an earlier step must keep its values
    sac = SupervisoryAdaptiveController(n_max=4, n_init=2)
    plant = CMMPlant(PlantParameters(arm_extension=1.0, seed=3))
    prog = _program()
    y = plant.outputs().y
    kept = []
    for k in range(600):
        o = sac.step(y, float(prog.u_ref[k]), int(prog.direction[k]))
        kept.append({n: (o[n], o[n].copy()) for n in ("a", "b", "loss")})
        y = plant.step(o["u"], 0.0025).y
    for n in ("a", "b", "loss"):
        with pytest.raises(ValueError):
            o[n][0] = 1.0
        # the values of every kept output are those it had when returned
        assert all(np.array_equal(arr, copy) for d in kept for arr, copy in [d[n]])
        # and they did change over the run (the check is not vacuous)
        assert not np.array_equal(kept[0][n][1], kept[-1][n][1])


# --------------------------------------------------------------------- state
def test_state_round_trip_mid_run_is_bit_exact():
    prog = _program(2)
    params = PRESETS["default"]
    plant_p = PlantParameters(arm_extension=ARM["extended"], seed=3)
    sac, plant = SupervisoryAdaptiveController(params), CMMPlant(plant_p)
    k_mid = int(prog.events["start(-X)"]) + 37      # inside an estimation window, after a reversal
    _, out = _drive(sac, plant, prog, 0, k_mid, plant.outputs())
    state = sac.get_state()
    plant_state = plant.get_state()
    twin = SupervisoryAdaptiveController(n_max=3, n_init=2)    # other parameters: the state carries them
    twin.set_state(state)
    plant2 = CMMPlant(plant_p)
    plant2.set_state(plant_state)
    # the saved state is a copy: stepping the original must not change it
    ref, _ = _drive(sac, plant, prog, k_mid, len(prog.u_ref), out)
    got, _ = _drive(twin, plant2, prog, k_mid, len(prog.u_ref), plant2.outputs())
    assert len(ref) == len(got)
    for a, b in zip(ref, got):
        for key in OUTPUT_NAMES:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key
    # the saved state was not changed by stepping the original: restoring it again
    # gives the same first output as the twin had
    third = SupervisoryAdaptiveController()
    third.set_state(state)
    plant3 = CMMPlant(plant_p)
    plant3.set_state(plant_state)
    first, _ = _drive(third, plant3, prog, k_mid, k_mid + 1, plant3.outputs())
    for key in OUTPUT_NAMES:
        assert np.array_equal(np.asarray(first[0][key]), np.asarray(got[0][key])), key


def test_set_state_rejects_foreign_dicts():
    sac = SupervisoryAdaptiveController()
    with pytest.raises(ValueError, match="version"):
        sac.set_state({"version": "something else"})
    st = sac.get_state()
    del st["parts"]["model"]
    with pytest.raises(ValueError, match="missing"):
        sac.set_state(st)


# ------------------------------------------------------------------ switches
def _closed_loop(params: ControllerParameters, arm: str = "extended", cycles: int = 1, seed: int = 0):
    prog = _program(cycles)
    sac = SupervisoryAdaptiveController(params)
    return run_closed_loop(PlantParameters(arm_extension=ARM[arm], seed=seed), sac, prog), prog


def test_enable_control_off_gives_u_equal_u_s():
    r, prog = _closed_loop(PRESETS["default"].replace(enable_control=False))
    assert np.array_equal(r["u"], r["u_s"])
    assert not np.any(r["u_c"])
    # and u_s is eq. (15) applied to the moving average of u_ref (independent computation)
    a_s = PRESETS["default"].smoothing
    L = PRESETS["default"].shaping_samples
    u_r = np.convolve(prog.u_ref, np.ones(L) / L)[: len(prog.u_ref)]
    us, ref = 0.0, []
    for v in u_r:
        us = us + a_s * (v - us)
        ref.append(us)
    assert np.allclose(r["u_s"], ref, rtol=0, atol=1e-12)
    # with control on, the correction is used
    r_on, _ = _closed_loop(PRESETS["default"])
    assert np.any(r_on["u_c"] != 0.0)


def test_supervise_transient_off_never_enters_mode_0():
    r_on, _ = _closed_loop(PRESETS["default"])
    assert np.any(r_on["mode"] == 0)            # start-up and the reversal
    r_off, _ = _closed_loop(PRESETS["default"].replace(supervise_transient=False))
    assert np.all(r_off["mode"] == 1)


def test_supervise_change_off_never_signals_abrupt_change():
    r_on, prog = _closed_loop(PRESETS["default"])
    k = int(prog.events["start(-X)"])
    assert r_on["abrupt_change"][k]             # the reversal is a known abrupt change
    r_off, _ = _closed_loop(PRESETS["default"].replace(supervise_change=False))
    assert not np.any(r_off["abrupt_change"])


def test_supervise_mean_off_uses_raw_measurement():
    p = PRESETS["default"]
    r_on, _ = _closed_loop(p)
    # eq. (11) on the measured y, computed independently
    k = np.arange(1, len(r_on["y"]) + 1)
    assert np.allclose(r_on["noise_mean"], np.cumsum(r_on["y"]) / k, rtol=1e-12, atol=1e-15)
    r_off, _ = _closed_loop(p.replace(supervise_mean=False))
    assert not np.any(r_off["noise_mean"])
    assert not np.array_equal(r_on["u"], r_off["u"])


def test_supervise_order_off_accepts_every_test_order():
    r_off, _ = _closed_loop(PRESETS["paper"].replace(supervise_order=False))
    est = r_off["estimating"].astype(bool)
    # the order in use is the F-test order of the previous sample whenever estimating
    assert np.array_equal(r_off["order"][1:][est[1:]], r_off["order_test"][:-1][est[1:]])
    r_on, _ = _closed_loop(PRESETS["paper"])
    changes_on = np.count_nonzero(np.diff(r_on["order"]))
    changes_off = np.count_nonzero(np.diff(r_off["order"]))
    assert changes_off > changes_on


def test_supervise_identifiability_off_never_freezes_for_lack_of_information():
    p = PRESETS["default"].replace(estimation_window=0)
    r_on, _ = _closed_loop(p)
    r_off, _ = _closed_loop(p.replace(supervise_identifiability=False))
    assert not np.all(r_on["estimating"])       # frozen at rest before the first move
    assert np.all(r_off["estimating"])


def test_estimation_window_freezes_between_moves():
    p = PRESETS["default"]
    r, prog = _closed_loop(p.replace(estimation_window=100, supervise_identifiability=False))
    k = int(prog.events["start(+X)"])
    assert np.all(r["estimating"][k:k + 100])
    assert not np.any(r["estimating"][k + 101:int(prog.events["stop(+X)"])])


# ------------------------------------------------------------- model in use
def test_increment_model_in_use_equals_arx_recursion_on_increments():
    """The state-space model used for control reproduces the identified ARX on du."""
    r, prog = _closed_loop(PRESETS["default"])
    sac = SupervisoryAdaptiveController(PRESETS["default"])
    run_closed_loop(PlantParameters(arm_extension=ARM["extended"]), sac, prog)
    k, a, b = sac.model.order, sac.model.a[: sac.model.order], sac.model.b[: sac.model.order]
    A, B, C = sac.kf.A, sac.kf.B, sac.kf.C
    rng = np.random.default_rng(0)
    u = rng.standard_normal(60)
    du = np.diff(np.concatenate(([0.0], u)))
    # direct ARX recursion y(t) = -sum a_i y(t-i) + sum b_i du(t-1-i)
    y_ref = np.zeros(60)
    for t in range(60):
        y_ref[t] = sum(-a[i] * y_ref[t - 1 - i] for i in range(k) if t - 1 - i >= 0) + \
            sum(b[i] * du[t - 1 - i] for i in range(k) if t - 1 - i >= 0)
    x = np.zeros(A.shape[0])
    y_ss = np.zeros(60)
    for t in range(60):
        y_ss[t] = C @ x
        x = A @ x + B * u[t]
    assert np.allclose(y_ss, y_ref, rtol=1e-10, atol=1e-12)


def test_direction_memory_restores_the_model_of_the_new_direction():
    prog = _program(2)
    p = PRESETS["default"]
    sac = SupervisoryAdaptiveController(p)
    plant = CMMPlant(PlantParameters(arm_extension=ARM["extended"]))
    out = plant.outputs()
    n = len(prog.u_ref) // 2
    ev = {k: int(v) for k, v in prog.events.items()}   # events of the last cycle
    first_minus = ev["start(-X)"] - n
    # up to the end of the first -X move and its estimation window
    _, out = _drive(sac, plant, prog, 0, ev["start(+X)"] + 1, out)
    stored_minus = sac.memory.store["-1"]
    # the -X entry was stored at the second +X start: the model learnt during the first -X move
    assert stored_minus["order"] >= 1
    ident_S = stored_minus["est"]["ident"]["S"].copy()
    a_minus = stored_minus["a"].copy()
    _, out = _drive(sac, plant, prog, ev["start(+X)"] + 1, ev["start(-X)"] + 1, out)
    assert first_minus < ev["start(-X)"]
    # at the second reversal the -X information matrix is back in the identifier
    S_now = sac.ident.get_state()["S"]
    stored_plus_S = sac.memory.store["1"]["est"]["ident"]["S"]
    # one update (this sample) separates the restored S from the stored one
    lam = p.forgetting
    assert np.linalg.norm(S_now - lam * ident_S) < np.linalg.norm(S_now - lam * stored_plus_S)
    assert not np.array_equal(a_minus, sac.memory.store["1"]["a"])
    # without the memory the identifier continues from the +X information
    sac2 = SupervisoryAdaptiveController(p.replace(direction_memory=False))
    plant2 = CMMPlant(PlantParameters(arm_extension=ARM["extended"]))
    _drive(sac2, plant2, prog, 0, ev["start(-X)"] + 1, plant2.outputs())
    assert sac2.memory.store == {}


# ------------------------------------------------------------- closed loop
def test_closed_loop_reduces_J_against_the_uncontrolled_plant():
    prog = MotionProgram.standard(short=True)
    plant = PlantParameters(arm_extension=ARM["extended"])
    r = run_events(plant, PRESETS["default"], seed=0, program=prog, cycles=2)
    m = r["metrics"]
    for e in EVENT_NAMES:
        # measured with the defaults on this program (seeds 0-2, nominal plant and arm
        # modes 15% lower): 0.943-0.981 per event, motion delay 55-68 ms
        assert m[e]["J_improvement"] > 0.90, (e, m[e])
        assert m[e]["motion_delay"] < 0.1, (e, m[e])
    # the uncontrolled run really is u = u_ref
    assert np.array_equal(r["without"]["u"], np.tile(prog.u_ref, 2))


@pytest.mark.parametrize("scale, ratio", [(1.0, 0.93), (0.85, 0.75)])
def test_adaptive_correction_improves_on_the_shaping_alone(scale, ratio):
    """Same runs with enable_control off: the feedback's own share of the reduction.

    Measured (seeds 0-2, sum of J over the four events, control on / off):
    0.77-0.86 on the nominal plant (the ramp length is tuned there), 0.60-0.64
    with every arm mode 15% lower (the ramp no longer fits, the feedback adapts).
    """
    prog = MotionProgram.standard(short=True)
    f0 = PlantParameters().arm_mode_frequencies_extended
    plant = PlantParameters(arm_extension=ARM["extended"],
                            arm_mode_frequencies_extended=tuple(scale * f for f in f0))
    r_on = run_events(plant, PRESETS["default"], seed=0, program=prog, cycles=2)
    r_off = run_events(plant, PRESETS["default"].replace(enable_control=False), seed=0,
                       program=prog, cycles=2)
    j_on = sum(r_on["metrics"][e]["J_with"] for e in EVENT_NAMES)
    j_off = sum(r_off["metrics"][e]["J_with"] for e in EVENT_NAMES)
    assert j_on < ratio * j_off, (j_on, j_off)


def test_stability_check_agrees_with_python_control_poles():
    """The supervisor's check of model + law against poles computed by python-control."""
    import control

    prog = _program(1)
    # the paper preset has no stability check (an addition of this project): switched on here
    for params in (PRESETS["default"], PRESETS["paper"].replace(stability_check=True)):
        sac = SupervisoryAdaptiveController(params)
        plant = CMMPlant(PlantParameters(arm_extension=ARM["mid"]))
        out = plant.outputs()
        checked = 0
        for k in range(0, len(prog.u_ref), 97):
            _, out = _drive(sac, plant, prog, k, min(k + 97, len(prog.u_ref)), out)
            A, B = sac.kf.A, sac.kf.B
            if sac.model.law is None and not sac.model.ok and not np.any(sac.model.b):
                continue
            from controller.predictive import PredictiveLaw
            law = PredictiveLaw(A, B, sac.kf.C, params.horizon, params.control_weight,
                                params.control_horizon, params.relative_weight)
            cl = control.ss(A - np.outer(B, law.Kx), B.reshape(-1, 1), np.eye(A.shape[0]),
                            np.zeros((A.shape[0], 1)), dt=H)
            stable = bool(np.max(np.abs(cl.poles())) < params.stability_margin) and bool(np.any(law.g))
            assert sac.model.ok == stable
            checked += 1
        assert checked >= 5


def test_order_change_rule_is_asymmetric_and_conservative():
    """More than N_f consecutive indications up (section 2.3: "greater than N_f"), more
    than order_persistence_down down; the most conservative order of the run."""
    sac = SupervisoryAdaptiveController(n_max=8, n_init=4, order_persistence=3,
                                        order_persistence_down=5, order_robust=False)
    accepted = []
    for k in (6, 5, 6, 6, 6, 6, 2, 3, 2, 2, 2, 2, 5, 3):
        sac.order.accept(k)
        accepted.append(sac.order.accepted)
    # 6,5,6 (3 = N_f) not yet; the 4th -> 5 (smallest of the run); 6,6 too short; then
    # six indications below: 2,3,2,2,2,2 -> 3 (largest of the run); 5 up (1 of 4); 3 = current
    assert accepted == [4, 4, 4, 5, 5, 5, 5, 5, 5, 5, 5, 3, 3, 3]
    off = SupervisoryAdaptiveController(n_max=8, n_init=4, supervise_order=False)
    for k in (6, 2, 7):
        off.order.accept(k)
        assert off.order.accepted == k


def test_regressors_rebuilt_exactly_after_frozen_periods():
    """While frozen outside the estimation window the identifier is not run; on resume
    its regressors must equal those of an identifier fed with every sample."""
    from controller.identification import DDSIdentifier

    prog = _program(1)
    p = PRESETS["default"]
    sac = SupervisoryAdaptiveController(p)
    plant = CMMPlant(PlantParameters(arm_extension=ARM["mid"]))
    out = plant.outputs()
    ref = DDSIdentifier(p.n_max, p.forgetting, p.info_init)
    u_prev = 0.0
    was_estimating = False
    resumes = 0
    for k in range(len(prog.u_ref)):
        o = sac.step(out.y, float(prog.u_ref[k]), int(prog.direction[k]))
        if o["estimating"] and not was_estimating and k > 0:
            # after this step's update both have seen the same data
            mine, theirs = sac.ident.get_state(), ref.get_state()
            resumes += 1
        ref.update(out.y - o["noise_mean"], o["u"] - u_prev)
        if o["estimating"] and not was_estimating and k > 0:
            theirs = ref.get_state()
            assert np.array_equal(mine["phi"], theirs["phi"])
            assert np.array_equal(mine["phi_last"], theirs["phi_last"])
            assert mine["t"] == theirs["t"] == k
        was_estimating = o["estimating"]
        u_prev = o["u"]
        out = plant.step(o["u"], H)
    assert resumes >= 3


def test_state_survives_the_fmu_state_codec_bit_exactly():
    """get_state -> bytes -> set_state (the FMU's serialisation path) continues bit-identically."""
    codec = pytest.importorskip("fmu_src.state_codec")
    prog = _program(1)
    plant_p = PlantParameters(arm_extension=ARM["extended"], seed=1)
    sac, plant = SupervisoryAdaptiveController(), CMMPlant(plant_p)
    k_mid = int(prog.events["stop(+X)"]) + 11
    _, out = _drive(sac, plant, prog, 0, k_mid, plant.outputs())
    blob = codec.encode_state(sac.get_state(), "SupervisoryAdaptiveController", "0" * 16)
    twin = SupervisoryAdaptiveController()
    twin.set_state(codec.decode_state(blob, "SupervisoryAdaptiveController", "0" * 16))
    plant2 = CMMPlant(plant_p)
    plant2.set_state(plant.get_state())
    ref, _ = _drive(sac, plant, prog, k_mid, k_mid + 600, out)
    got, _ = _drive(twin, plant2, prog, k_mid, k_mid + 600, plant2.outputs())
    for a, b in zip(ref, got):
        for key in OUTPUT_NAMES:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


# ------------------------------------------------------------ sensor faults
def _stuck_run(params: ControllerParameters, k0: int, k1: int):
    """Extended arm, 2 short cycles; the controller is fed y(k0 - 1) for samples [k0, k1)."""
    prog = _program(2)
    sac = SupervisoryAdaptiveController(params)
    plant = CMMPlant(PlantParameters(arm_extension=ARM["extended"], seed=0))
    out = plant.outputs()
    rows, snaps = [], []
    last = held = 0.0
    for k in range(len(prog.u_ref)):
        fed = out.y
        if k0 <= k < k1:
            held = last if k == k0 else held
            fed = held
        last = fed
        o = sac.step(fed, float(prog.u_ref[k]), int(prog.direction[k]))
        rows.append(o)
        snaps.append((sac.ident.get_state(), sac.mean.get_state(), sac.measurement_stuck))
        out = plant.step(o["u"], H)
    return rows, snaps, prog


def test_stuck_measurement_freezes_estimation_and_holds_the_model():
    p = PRESETS["default"]
    prog = _program(2)
    k0 = int(prog.events["start(+X)"]) + 20   # measured (2nd) cycle, in the estimation window
    k1 = k0 + 200
    rows, snaps, _ = _stuck_run(p, k0, k1)
    n_det = k0 + p.stuck_samples - 1          # y(k) == y(k-1) from k0 on: detected here
    n_end = k1 - 1 + (p.n_max + 3)            # hold-off of len(history) samples after y moves
    assert not snaps[n_det - 1][2] and all(s[2] for s in snaps[n_det:n_end])
    assert not snaps[n_end][2]
    assert rows[n_det - 1]["estimating"]      # it was estimating before the detection
    for k in range(n_det, n_end):
        o = rows[k]
        # documented reaction: estimation frozen, u = u_s, mode 0, model in use held
        assert not o["estimating"] and o["mode"] == 0 and o["u"] == o["u_s"] and o["u_c"] == 0.0
        assert np.array_equal(o["a"], rows[n_det - 1]["a"]) and o["order"] == rows[n_det - 1]["order"]
        # the identifier and the measurement mean see none of these samples
        assert snaps[k][0]["t"] == snaps[n_det - 1][0]["t"]
        assert snaps[k][1] == snaps[n_det - 1][1]
    # the model was in control before the fault: back to mode 1 at the end of the hold-off,
    # estimation resumes (still inside the estimation window after the move event)
    assert rows[n_end]["mode"] == 1
    assert rows[n_end]["estimating"]
    # the switch: without the monitor the identifier adapts on the frozen data
    rows_off, snaps_off, _ = _stuck_run(p.replace(stuck_samples=0), k0, k1)
    assert all(r["estimating"] for r in rows_off[n_det:k1])
    assert not any(s[2] for s in snaps_off)
    # nothing differs before the detection
    for a, b in zip(rows[:n_det], rows_off[:n_det]):
        assert a["u"] == b["u"]


def test_stuck_monitor_needs_the_full_run_of_exact_repeats():
    """stuck_samples - 1 repeats (or values that differ in the last bit) never trigger it."""
    p = PRESETS["default"]
    prog = _program(1)
    k0 = int(prog.events["start(+X)"]) + 30
    rows, snaps, _ = _stuck_run(p, k0, k0 + p.stuck_samples - 1)   # one repeat short
    assert not any(s[2] for s in snaps)
    sac = SupervisoryAdaptiveController(p)
    y = 0.01
    for k in range(40):
        sac.step(y, 0.0, 0)
        y = np.nextafter(y, 1.0)        # changes by one ulp every sample
        assert not sac.measurement_stuck


def _bias_run(params: ControllerParameters, k0: int, step: float):
    """Extended arm, 2 short cycles; ``step`` V added to the y fed from sample k0 on."""
    prog = _program(2)
    sac = SupervisoryAdaptiveController(params)
    plant = CMMPlant(PlantParameters(arm_extension=ARM["extended"], seed=0))
    out = plant.outputs()
    rows, fed = [], []
    for k in range(len(prog.u_ref)):
        y = out.y + (step if k >= k0 else 0.0)
        fed.append(y)
        o = sac.step(y, float(prog.u_ref[k]), int(prog.direction[k]))
        o["mean_offset"] = sac.mean_offset
        rows.append(o)
        out = plant.step(o["u"], H)
    return rows, np.array(fed), prog


def test_mean_step_detector_follows_a_bias_step():
    p = PRESETS["default"]
    prog = _program(2)
    ke = int(prog.events["start(+X)"])       # measured cycle's +X move event
    k0, step = ke + 20, 0.05                 # the step 50 ms into the move (as in the scenario)
    rows, fed, _ = _bias_run(p, k0, step)
    m = np.array([r["noise_mean"] for r in rows])
    # reference: eq. (11) on the data without the step, plus the step
    k = np.arange(1, len(fed) + 1)
    clean = fed - np.where(k - 1 >= k0, step, 0.0)
    ideal = np.cumsum(clean) / k + np.where(k - 1 >= k0, step, 0.0)
    # stated time: the first full quiet window after the event (quiet + window samples)
    k_det = ke + p.mean_step_quiet + p.mean_step_window
    assert np.all(np.abs(m[k_det:] - ideal[k_det:]) < 0.05 * step)
    # before the step: eq. (11) exactly
    assert np.allclose(m[:k0], np.cumsum(fed[:k0]) / k[:k0], rtol=1e-12, atol=1e-15)
    # one detection, in the quiet part of the move: the offset takes the step; the
    # reaction is documented as an abrupt change with the transient mode
    off = np.array([r["mean_offset"] for r in rows])
    det = np.flatnonzero(np.diff(off)) + 1
    assert ke + p.mean_step_quiet <= det[0] < k_det
    # then only refinements, once per full quiet window, each a small part of the step,
    # which bring the offset closer to the injected step than the one-window estimate
    assert len(det) >= 2 and np.all(np.abs(np.diff(off)[det[1:] - 1]) < 0.02 * step)
    assert np.all(np.diff(det[1:]) >= p.mean_step_window)
    first_error = abs(off[det[0]] - step)
    assert abs(off[-1] - step) < 0.5 * first_error and abs(off[-1] - step) < 0.01 * step
    r = rows[det[0]]
    assert r["abrupt_change"] and r["mode"] == 0 and not r["estimating"]
    # the switch: the cumulative mean alone still lacks most of the step at the end
    rows_off, _, _ = _bias_run(p.replace(mean_step_threshold=0.0), k0, step)
    m_off = rows_off[-1]["noise_mean"]
    assert ideal[-1] - m_off > 0.5 * step
    assert abs(ideal[-1] - m[-1]) < 0.05 * step


@pytest.mark.parametrize("delay", [240, 310])
def test_bias_step_at_rest_is_located_and_keeps_the_clean_estimate(delay):
    """A step at rest: one detection, the onset found to a few samples, the mean right.

    ``delay`` samples after stop(+X): 240 lies inside the first quiet window (and the
    estimation window, 300 samples, is still open: the estimator returns to the one
    of before the event), 310 after the estimation window (the estimate is kept).
    """
    p = PRESETS["default"]
    prog = _program(2)
    k0, step = int(prog.events["stop(+X)"]) + delay, 0.05
    rows, fed, _ = _bias_run(p, k0, step)
    off = np.array([r["mean_offset"] for r in rows])
    det = np.flatnonzero(np.abs(np.diff(off)) > 0.5 * step) + 1
    assert len(det) == 1
    d0 = det[0]
    # the reference: eq. (11) on the data without the step, plus the step from k0 on
    k = np.arange(1, len(fed) + 1)
    clean = fed - np.where(k - 1 >= k0, step, 0.0)
    ideal = np.cumsum(clean) / k + np.where(k - 1 >= k0, step, 0.0)
    m = np.array([r["noise_mean"] for r in rows])
    assert np.all(np.abs(m[d0:] - ideal[d0:]) < 0.02 * step)
    # the onset, counted back from the detection
    sac = SupervisoryAdaptiveController(p)
    plant = CMMPlant(PlantParameters(arm_extension=ARM["extended"], seed=0))
    out = plant.outputs()
    for j in range(d0 + 1):
        o = sac.step(out.y + (step if j >= k0 else 0.0), float(prog.u_ref[j]),
                     int(prog.direction[j]))
        out = plant.step(o["u"], H)
    assert abs((d0 - sac.mean_step.onset_age + 1) - k0) <= 5
    # the model in use: back to the pre-event estimate only if the step reached data
    # that the identifier took
    kept = np.array_equal(rows[d0]["a"], rows[d0 - 1]["a"])
    assert kept == (k0 > int(prog.events["stop(+X)"]) + p.estimation_window)


def test_mean_step_detector_inert_without_a_step():
    """Fault-free: the run with the detector on is bit-identical to the run with it off."""
    p = PRESETS["default"]
    rows_on, _, _ = _bias_run(p, 10 ** 9, 0.0)
    rows_off, _, _ = _bias_run(p.replace(mean_step_threshold=0.0), 10 ** 9, 0.0)
    assert all(r["mean_offset"] == 0.0 for r in rows_on)
    for a, b in zip(rows_on, rows_off):
        for key in OUTPUT_NAMES:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


# ------------------------------------------------ transient end on the noise floor
def test_two_step_error_of_an_adequate_arx_model_is_one_plus_a1_squared_sigma2():
    """The reference of the noise-floor end test: for y(t) = -a_1 y(t-1) - a_2 y(t-2)
    + e(t) the two-step predictor's error is e(t) - a_1 e(t-1), variance
    (1 + a_1^2) sigma^2; computed here with the controller's own Kalman filter and
    two-step prediction (observer form, dead-beat state) on simulated data."""
    from controller.predictive import KalmanFilter, arx_to_observer_ss

    a = np.array([-1.6, 0.81])
    sigma = 0.01
    rng = np.random.default_rng(5)
    n = 40000
    e = sigma * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = -a[0] * y[t - 1] - a[1] * y[t - 2] + e[t]
    A, B, C = arx_to_observer_ss(a, np.zeros(2))
    kf = KalmanFilter(2, p_init=1.0)
    kf.set_model(A, B, C, noise_var=sigma ** 2)
    pred = np.full(n, np.nan)
    for t in range(n):
        kf.update(y[t])
        if t + 2 < n:
            pred[t + 2] = float(C @ (A @ (A @ kf.x)))
        kf.predict(0.0)
    err = (y - pred)[100:]
    expected = (1 + a[0] ** 2) * sigma ** 2
    # err = e(t) - a_1 e(t-1) is MA(1): its squares are correlated at lag 1, so the
    # variance estimate's relative standard error is sqrt(2 (1 + 2 rho_1^2) / n),
    # rho_1 = -a_1 / (1 + a_1^2); the test allows 5 of them (about 4%)
    rho = -a[0] / (1 + a[0] ** 2)
    se = np.sqrt(2 * (1 + 2 * rho ** 2) / len(err))
    assert abs(np.mean(err ** 2) / expected - 1) < 5 * se




def test_transient_after_a_false_alarm_ends_on_the_noise_floor():
    """No plant change: a transient entered in a quiet phase ends after the minimum
    length with the noise-floor test (ratio 2) but only at transient_max_samples
    without it (on noise the ratio test cannot pass: its energy ratio is > 1)."""
    ends = {}
    for ratio in (0.0, 2.0):
        prog = MotionProgram.standard()
        params = PRESETS["default"].replace(transient_noise_ratio=ratio)
        sac = SupervisoryAdaptiveController(params)
        # retracted: the stop's vibration has died out after 0.25 s (noise only)
        plant = CMMPlant(PlantParameters(arm_extension=ARM["retracted"], seed=2))
        k0 = int(prog.events["stop(+X)"]) + 100
        rows, out = _drive(sac, plant, prog, 0, k0, plant.outputs())
        assert rows[-1]["mode"] == 1 and sac.model.validated
        floor = sac.change.res_var
        sac.transient.enter()          # what a residual alarm does (paper 3.2)
        assert sac.transient.floor == floor
        rows, out = _drive(sac, plant, prog, k0, int(prog.events["start(-X)"]), out)
        modes = np.array([r["mode"] for r in rows])
        assert modes[0] == 0
        first = int(np.argmax(modes == 1))
        assert modes[first:].min() == 1
        ends[ratio] = first + 1         # the transient's length in samples (its counter)
    assert ends[0.0] == params.transient_max_samples
    assert params.transient_min_samples <= ends[2.0] < 2 * params.transient_min_samples
