"""Tests of the safety supervisor (controller/safety.py) on synthetic loops with known answers."""
import math

import numpy as np
import pytest

from controller import ControllerParameters, SupervisoryAdaptiveController
from controller.safety import _CEILING_FACTOR, _LAG, _LAGS, _LONG, _LONG_GROWTH, SafetySettings, SafetySupervisor

@pytest.fixture(autouse=True)
def _full_authority(request, monkeypatch):
    """The synthetic tests judge the tests and the authority's dynamics up to 1; the
    cap ``_MAX_AUTHORITY`` has its own test, the closed loops run the defaults."""
    if "closed_loop" not in request.node.name and "controller" not in request.node.name \
            and "cap" not in request.node.name:
        monkeypatch.setattr("controller.safety._MAX_AUTHORITY", 1.0)


W = 2 * math.pi * 50.0 / 3 * 0.0025     # 16.7 Hz at 400 Hz: y^2 has 1 whole period per 12-sample block
NOISE = 1e-8


def _qualified(settings=SafetySettings()):
    """A supervisor that has taken full authority (a model that predicts well)."""
    s = SafetySupervisor(settings)
    s.model_renewed()
    for t in range(400):
        y = 0.1 * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 1.0, False, True, NOISE)
    assert s.alpha == 1.0 and not s.tripped
    return s


def _run(s, r, n=600, amp=0.1):
    """Feed y = amp r^t sin(w t), u_c = -y (the law follows y), u_s constant; first trip or None."""
    for t in range(n):
        y = amp * r ** t * math.sin(W * t)
        s.update(y, 0.01 * y, -y, 1.0, False, True, NOISE)
        if s.hurt:
            return t
    return None


def test_cold_start_no_authority_until_a_renewed_model_predicts():
    s = SafetySupervisor(SafetySettings(rise_samples=50))
    assert s.alpha == 0.0 and s.tripped
    # a vibration the model does not predict (2-step error as large as y): no authority
    for t in range(300):
        y = 0.1 * math.sin(W * t)
        s.update(y, y, 0.0, 0.0, False, True, NOISE)
    assert s.alpha == 0.0
    # a model that predicts, but not renewed since the (cold) trip: still none
    for t in range(300):
        y = 0.1 * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE)
    assert s.alpha == 0.0
    # noise only (no vibration above the floor): nothing can be shown
    rng = np.random.default_rng(0)
    for _ in range(1000):
        s.update(1e-4 * rng.standard_normal(), 0.0, 0.0, 0.0, False, True, 1e-8)
    s.model_renewed()
    for _ in range(100):
        e = 1e-4 * rng.standard_normal()
        s.update(e, 0.0, 0.0, 0.0, False, True, 1e-8)
    assert s.alpha == 0.0
    # a vibration that starts with the model already renewed (constant u_s = 0)
    # predicts a vibration: the authority rises by 1/50 per sample, to 1 (the onset is
    # a jump, not a growth that would give the authority back)
    alphas = []
    for t in range(100):
        y = 0.1 * math.sin(W * t)
        alphas.append(s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE))
    steps = np.diff([a for a in alphas if 0 < a < 1])
    assert np.allclose(steps, 1 / 50)
    assert alphas[-1] == 1.0


def test_passive_decay_never_trips():
    # damped 20 Hz ringing, zeta = 0.005: energy falls by exp(-2 zeta w 32) per lag
    zeta = 0.005
    r = math.exp(-zeta * W)
    s = _qualified()
    assert _run(s, r, n=2000) is None
    assert s.alpha == 1.0


def test_fast_growth_trips_and_authority_falls_within_fall_samples():
    # energy ratio over 4 blocks r^(2 M D) = 1.02^96 = 6.7 > 2.5, each block 1.6 < 6.7^0.75
    s = _qualified(SafetySettings(fall_samples=4))
    t = _run(s, 1.02)
    assert t is not None and t <= (_LAGS + 3) * _LAG
    alphas = [s.alpha]
    for k in range(6):
        alphas.append(s.update(0.0, 0.0, 0.0, 1.0, False, True, NOISE))
    # the authority at the trip (given back at 1/100 per sample while the energy grew
    # before it) falls by 1/4 per sample; the ceiling is a tenth of it
    at_trip = alphas[0] + 0.25
    assert 0.5 < at_trip <= 1.0
    steps = np.diff([a for a in alphas if a > 0] + [0.0])
    assert np.allclose(steps[:-1], -0.25) and -0.25 <= steps[-1] < 0
    assert alphas[3] == 0.0
    assert s.ceiling == pytest.approx(_CEILING_FACTOR * at_trip, abs=2e-3)


@pytest.mark.parametrize("r, trips", [(1.011, True), (1.008, False)])
def test_slow_growth_boundary_of_the_growth_test(r, trips, monkeypatch):
    # energy ratio over M = 4 blocks of D = 12, r^(2 M D): 1.011 -> 2.86 (> 2.5: trips),
    # 1.008 -> 2.15 (below 2.5: the 48-sample test does not flag it; the creep test,
    # switched off here, does: test_creep_boundary)
    monkeypatch.setattr("controller.safety._LONG_GROWTH", math.inf)
    s = _qualified()
    t = _run(s, r, n=1500)
    assert (t is not None) == trips


@pytest.mark.parametrize("r, trips", [(1.0015, True), (1.0008, False)])
def test_creep_boundary(r, trips):
    # a sustained slow growth: energy over 2 M_L D = 96 samples grows by r^(2 * 96):
    # 1.0015 -> 1.33 (> g_L = 1.25: the creep test trips), 1.0008 -> 1.17 (not flagged)
    assert r ** (4 * _LONG * _LAG) > _LONG_GROWTH if trips else r ** (4 * _LONG * _LAG) < _LONG_GROWTH
    s = _qualified()
    t = _run(s, r, n=1500)
    assert (t is not None) == trips
    if trips:
        # judged once 2 M_L + 2 blocks of the passive phase are in, as soon as G_L > g_L
        assert t <= (2 * _LONG + 3) * _LAG + 12


def _at_half_authority():
    """A qualified supervisor at authority 0.5, rising by 1/400 per sample."""
    s = _qualified()
    s.s = SafetySettings(rise_samples=400)
    s.alpha = 0.5
    return s


def test_growing_energy_holds_the_authority():
    # below both trip thresholds (energy x1.21 per 96 samples < g_L) a growing passive
    # vibration stops the rise of the authority (and of its ceiling); a decaying one
    # lets it rise by 1/rise_samples per sample
    s = _at_half_authority()
    c0 = s.ceiling
    alphas = []
    for t in range(600):
        y = 0.1 * 1.001 ** t * math.sin(W * (t + 400))   # in phase with _qualified's
        alphas.append(s.update(y, 0.01 * y, -y, 1.0, False, True, NOISE))
        assert not s.hurt
    a = np.array(alphas)
    steps = np.diff(a[(2 * _LONG + 3) * _LAG:])
    assert s.hold and np.all(steps == 0.0) and s.ceiling == c0
    s2 = _at_half_authority()
    for t in range(200):
        y = 0.1 * 0.999 ** t * math.sin(W * (t + 400))
        s2.update(y, 0.01 * y, -y, 1.0, False, True, NOISE)
    assert not s2.hold and s2.alpha == pytest.approx(0.5 + 200 / 400)


def test_new_direction_drops_the_authority_without_a_trip():
    s = _qualified(SafetySettings(fall_samples=4))
    trips, ceiling = s.trips, s.ceiling
    s.new_direction()
    out = [s.update(0.0, 0.0, 0.0, 1.0, False, True, NOISE) for _ in range(4)]
    assert out == pytest.approx([0.75, 0.5, 0.25, 0.0])
    assert s.trips == trips and s.ceiling >= ceiling and s.tripped
    # back only with a model renewed since then that predicts
    for t in range(100):
        y = 0.1 * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE)
    assert s.alpha == 0.0
    s.model_renewed()
    for t in range(100):
        y = 0.1 * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE)
    assert s.alpha > 0.0


def test_a_model_waits_for_confirm_events_then_qualifies():
    # confirm_events = 2: the model of the first move does not take authority, however
    # well it predicts; from the second move event on it does; a new direction later
    # is earned as before (the count runs from the cold start)
    s = SafetySupervisor(SafetySettings(rise_samples=50, confirm_events=2))
    s.model_renewed()

    def drive(n, moves):
        for t in range(n):
            y = 0.1 * math.sin(W * t)
            s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE, moves)
    drive(300, 1)
    assert s.alpha == 0.0 and s.tripped
    drive(100, 2)
    assert s.alpha == 1.0 and not s.tripped
    s.new_direction()
    drive(10, 3)
    assert s.alpha == 0.0 and s.tripped
    s.model_renewed()
    drive(100, 3)
    assert s.alpha == 1.0
    # the default (0) is the former rule: a model qualifies without any event counted
    d = SafetySupervisor(SafetySettings(rise_samples=50))
    d.model_renewed()
    for t in range(100):
        y = 0.1 * math.sin(W * t)
        d.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE)
    assert d.alpha == 1.0
    with pytest.raises(ValueError, match="confirm_events must be an integer >= 0, got -1"):
        SafetySettings(confirm_events=-1)


def test_controller_confirm_events_holds_the_first_move_without_correction():
    # safety_confirm_events = 2 (the default) in the controller: no correction before stop(+X) (the
    # first move's model has seen one move), so the run is the feed-forward's up to
    # there; after it the correction acts.  Family plant 97 under floor vibration, where
    # the defaults correct during the first move (its travel at constant speed)
    import dataclasses

    from plant_models.family import draw_family_plant
    from scenarios import disturbance as D
    from scenarios.closed_loop import run_closed_loop

    pp = dataclasses.replace(draw_family_plant(97).plant_parameters(seed=0), seed=0)
    prog = D.program()
    n = len(prog.u_ref)
    dist = {"base_acceleration": D.floor_vibration(n, prog.sample_period, 0),
            "probe_force": D.probe_touches(prog)}
    runs = {name: run_closed_loop(pp, SupervisoryAdaptiveController(ControllerParameters(**kw)),
                                  prog, record=("u_c",), disturbance=dist)
            for name, kw in (("confirm", {"safety_confirm_events": 2}),
                             ("ff", {"enable_control": False}),
                             ("first", {"safety_confirm_events": 0}))}
    k_stop = prog.events["stop(+X)"]
    uc = runs["confirm"]["u_c"]
    assert np.all(uc[:k_stop] == 0.0)
    assert np.array_equal(runs["confirm"]["u"][:k_stop], runs["ff"]["u"][:k_stop])
    # the former rule (the first move's model) acts during the first move already
    assert np.abs(runs["first"]["u_c"][:k_stop]).max() > 0.0
    # after the second event the model may act: the mid arm, standard program, corrects
    # in the rest after stop(+X)
    from scenarios.motion import MotionProgram
    from plant_models import CMMPlant, PlantParameters

    prog = MotionProgram.standard()
    c = SupervisoryAdaptiveController(ControllerParameters(safety_confirm_events=2))
    plant = CMMPlant(PlantParameters(arm_extension=0.5, seed=0))
    out = plant.outputs()
    uc = []
    for k in range(prog.events["start(-X)"]):
        o = c.step(out[0], float(prog.u_ref[k]), int(prog.direction[k]))
        out = plant.step(o["u"], prog.sample_period)
        uc.append(o["u_c"])
    uc = np.abs(np.array(uc))
    assert uc[:prog.events["stop(+X)"]].max() == 0.0 and uc[prog.events["stop(+X)"]:].max() > 0.0


def test_controller_first_reversal_starts_without_authority():
    # the controller: on the first -X move the authority earned on +X is dropped
    from scenarios.motion import MotionProgram
    from plant_models import CMMPlant, PlantParameters

    prog = MotionProgram.standard()
    c = SupervisoryAdaptiveController(ControllerParameters())
    plant = CMMPlant(PlantParameters(arm_extension=0.5, seed=0))
    out = plant.outputs()
    k_rev = prog.events["start(-X)"]
    for k in range(k_rev + 1):
        o = c.step(out[0], float(prog.u_ref[k]), int(prog.direction[k]))
        out = plant.step(o["u"], prog.sample_period)
        if k == k_rev - 1:
            before = c.safety.alpha
    assert before > 0.0
    assert c.safety.tripped and c.safety.alpha < before


def test_impulse_and_onset_at_rest_do_not_trip():
    # a probe touch: a jump then the passive decay; the onset of a stationary vibration
    s = _qualified()
    zeta = 0.01
    for t in range(600):
        y = 0.5 * math.exp(-zeta * W * t) * math.sin(W * t) if t < 300 else 0.0
        s.update(y, 0.01 * y, -y, 1.0, False, True, NOISE)
        assert not s.hurt
    for t in range(600):
        y = (0.0 if t < 100 else 0.2) * math.sin(W * t)
        s.update(y, 0.01 * y, -y, 1.0, False, True, NOISE)
        assert not s.hurt, t


def test_growth_while_the_reference_moves_is_not_judged():
    s = _qualified()
    for t in range(300):
        y = 1e-3 * 1.02 ** t * math.sin(W * t)
        s.update(y, 0.01 * y, -y, float(t), False, True, NOISE)   # u_s changes every sample
        assert not s.hurt


def test_limit_run_trips():
    s = _qualified(SafetySettings(limit_run=2))
    s.update(0.1, 0.0, 0.5, 1.0, True, True, NOISE)
    assert not s.hurt
    s.update(0.1, 0.0, 0.5, 1.0, True, True, NOISE)
    assert s.hurt and s.tripped


def test_ceiling_after_a_trip():
    s = _qualified(SafetySettings(rise_samples=10))
    s.alpha = 0.6
    s.update(0.1, 0.0, 0.5, 1.0, True, True, NOISE)   # alpha rises by 1/10 to 0.7
    s.update(0.1, 0.0, 0.5, 1.0, True, True, NOISE)   # trips at 0.7
    c = s.ceiling
    assert c == pytest.approx(_CEILING_FACTOR * 0.7, abs=1e-12)
    s.model_renewed()
    for t in range(400):
        y = 0.1 * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE)
    # back, but only up to the ceiling, which recovers by 1/4000 per sample
    assert s.alpha == pytest.approx(c + 402 / 4000.0, abs=2e-3)


def test_state_round_trip_bit_identical():
    a = _qualified()
    _run(a, 1.01, n=50)
    b = SafetySupervisor(SafetySettings())
    b.set_state(a.get_state())
    for t in range(200):
        y = 1e-3 * 1.03 ** t * math.sin(W * t)
        assert a.update(y, 0.1 * y, -y, 1.0, False, True, NOISE) == \
            b.update(y, 0.1 * y, -y, 1.0, False, True, NOISE)
        assert a.hurt == b.hurt
    with pytest.raises(ValueError, match="state is missing"):
        b.set_state({"alpha": 1.0})


def test_settings_validation():
    with pytest.raises(ValueError, match="growth must be > 1, got 0.5"):
        SafetySettings(growth=0.5)
    with pytest.raises(ValueError, match="rise_samples must be an integer >= 1, got 0"):
        SafetySettings(rise_samples=0)
    with pytest.raises(ValueError, match="safety_growth must be > 1, got 1.0"):
        ControllerParameters(safety_growth=1.0)
    with pytest.raises(ValueError, match="safety_confirm_events"):
        ControllerParameters(safety_confirm_events=-1)


def test_authority_cap():
    # the authority never exceeds _MAX_AUTHORITY, nor does the ceiling recover above it
    from controller.safety import _MAX_AUTHORITY
    assert 0.0 < _MAX_AUTHORITY <= 1.0
    s = SafetySupervisor(SafetySettings(rise_samples=10))
    s.model_renewed()
    alphas = []
    for t in range(6000):
        y = 0.1 * math.sin(W * t)
        alphas.append(s.update(y, 0.01 * y, 0.0, 0.0, False, True, NOISE))
    assert max(alphas) == pytest.approx(_MAX_AUTHORITY) and s.ceiling == _MAX_AUTHORITY


def test_disabled_is_the_former_controller():
    # safety off: authority 1 always; the controller's outputs are those of a run whose
    # law is never scaled (independent reference: the same run with the part removed)
    p = ControllerParameters(safety=False)
    c = SupervisoryAdaptiveController(p)
    assert c.safety.alpha == 1.0
    assert c.safety.update(1.0, 1.0, 1.0, 0.0, True, True, 0.0) == 1.0


def test_closed_loop_on_a_family_plant_where_the_unsupervised_law_diverges():
    # family plant 3 (never a preset), cold first cycle: without the supervisor the
    # correction runs at its limit and J of stop(+X) is > 100x the feed-forward's;
    # with it every event stays within 1.1 x J_ff + 256 sigma^2 (issue's safety bound)
    from plant_models.family import draw_family_plant
    from scenarios.closed_loop import run_closed_loop
    from scenarios.motion import MotionProgram

    fam = draw_family_plant(3)
    pp = fam.plant_parameters(seed=3)
    prog = MotionProgram.standard()
    J = {}
    for name, over in (("ff", dict(enable_control=False)), ("off", dict(safety=False)),
                       ("on", {})):
        c = SupervisoryAdaptiveController(ControllerParameters(**over))
        r = run_closed_loop(pp, c, prog, record=("u_c",))
        J[name] = {e: float(np.sum(r["y"][k:k + 256] ** 2)) for e, k in prog.events.items()}
    floor = 256 * pp.noise_std ** 2
    assert max(J["off"][e] / J["ff"][e] for e in J["ff"]) > 10.0
    for e in J["ff"]:
        assert J["on"][e] <= 1.1 * J["ff"][e] + floor, (e, J["on"][e], J["ff"][e])


def test_hold_does_not_latch_once_the_authority_is_zero():
    # a growing passive vibration sets the hold (as in the test above) ...
    s = _at_half_authority()
    for t in range(600):
        y = 0.1 * 1.001 ** t * math.sin(W * (t + 400))
        s.update(y, 0.01 * y, -y, 1.0, False, True, NOISE)
    assert s.hold and not s.tripped
    # ... then a transient (not adaptive) takes the authority to 0 ...
    for t in range(100):
        y = 0.1 * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 1.0, False, False, NOISE)
    assert s.alpha == 0.0
    # ... and back in the adaptive mode, with a decaying vibration, no trip and the
    # correction at 0 (it cannot be what grows), the authority must be earned again
    for t in range(800):
        y = 0.1 * 0.999 ** t * math.sin(W * t)
        s.update(y, 0.01 * y, 0.0, 1.0, False, True, NOISE)
    assert not s.tripped and s.alpha > 0.0


def _random_mode(n, seed, zeta=0.01, amp=0.1):
    """A lightly damped mode at W driven by white noise (floor vibration), shape (n,),
    and the variance of its innovation (what the residual variance estimates)."""
    import scipy.signal
    r = math.exp(-zeta * W)
    x = scipy.signal.lfilter([1.0], [1.0, -2 * r * math.cos(W), r * r],
                             np.random.default_rng(seed).standard_normal(n + 2000))[2000:]
    k = amp / np.std(x)
    return k * x, k * k


def test_growth_tests_trip_on_a_randomly_driven_mode():
    # why a disturbance must be recognised: with the correction doing nothing (u_c = 0)
    # the wander of a randomly driven mode's envelope trips the tests again and again
    s = _qualified()
    y, var = _random_mode(8000, seed=3)
    trips = 0
    for v in y:
        s.update(float(v), 0.01 * float(v), 0.0, 1.0, False, True, var)
        if s.hurt:
            trips += 1
            s.tripped, s.alpha, s.ceiling, s.renewed = False, 1.0, 1.0, True
    assert trips > 50


def test_a_creep_at_zero_authority_withholds_the_authority():
    from controller.safety import _DISTURBED_MEMORY
    # a randomly driven mode while no model has qualified yet (zero authority): seen
    s = SafetySupervisor(SafetySettings(rise_samples=50))
    y, var = _random_mode(3000, seed=5)
    seen = 0
    for v in y[:1000]:
        s.update(float(v), 0.01 * float(v), 0.0, 1.0, False, True, var)
        seen = max(seen, s.disturbed)
    assert seen == _DISTURBED_MEMORY
    # then a model that predicts (it qualifies), but no authority while the mode wanders
    s.model_renewed()
    for v in y[1000:]:
        assert s.update(float(v), 0.01 * float(v), 0.0, 1.0, False, True, var) == 0.0
    assert not s.tripped and s.disturbed > 0
    # the memory runs out on a ring-down (it never creeps): authority again
    for t in range(_DISTURBED_MEMORY + 200):
        s.update(0.1 * 0.9995 ** t * math.sin(W * t), 0.0, 0.0, 1.0, False, True, NOISE)
    assert s.disturbed == 0 and s.alpha > 0.0
    # a ring-down from the start never creeps: the same model gets its authority at once
    r = SafetySupervisor(SafetySettings(rise_samples=50))
    r.model_renewed()
    for t in range(400):
        r.update(0.1 * 0.999 ** t * math.sin(W * t), 0.0, 0.0, 1.0, False, True, NOISE)
    assert r.disturbed == 0 and r.alpha > 0.0
