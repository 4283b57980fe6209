"""Tests of controller/validation.py and of the parts' generic state (controller/part.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller import SupervisoryAdaptiveController
from controller.parameters import SPEC_BY_NAME
from controller.part import Part
from controller.validation import (check_bool, check_horizons, check_int, check_real,
                                   check_sample, finite_vector, range_text)


@pytest.mark.parametrize("args, kwargs, text", [
    ((0.0, 1.0), dict(lo_inclusive=False), "in (0, 1]"),
    ((0.0, 1.0), dict(hi_inclusive=False), "in [0, 1)"),
    ((1, None), {}, ">= 1"),
    ((0.0, None), dict(lo_inclusive=False), "> 0"),
    ((None, 5.5), {}, "<= 5.5"),
    ((None, None), {}, ""),
])
def test_range_text(args, kwargs, text):
    assert range_text(*args, **kwargs) == text


@pytest.mark.parametrize("value, err, message", [
    (1.2, ValueError, "forgetting must be in (0, 1], got 1.2"),
    (0.0, ValueError, "forgetting must be in (0, 1], got 0.0"),
    (math.nan, ValueError, "forgetting must be finite and in (0, 1], got nan"),
    (True, TypeError, "forgetting must be a real number, got True"),
    ("x", TypeError, "forgetting must be a real number, got 'x'"),
    (None, TypeError, "forgetting must be a real number, got None"),
])
def test_check_real_names_value_and_range(value, err, message):
    with pytest.raises(err) as exc:
        check_real("forgetting", value, 0.0, 1.0, lo_inclusive=False)
    assert str(exc.value) == message


def test_check_real_accepts_and_converts():
    assert check_real("x", 1, 0.0, 1.0) == 1.0 and type(check_real("x", 1)) is float
    assert check_real("x", np.float32(0.5), 0.0, 1.0) == 0.5
    assert check_real("x", "0.25") == 0.25          # numeric text, as float() reads it


@pytest.mark.parametrize("value, kwargs, err, message", [
    (0, {}, ValueError, "n must be an integer in [1, 24], got 0"),
    (2.5, {}, TypeError, "n must be an integer, got 2.5"),
    (3.0, {}, TypeError, "n must be an integer, got 3.0"),
    (True, {}, TypeError, "n must be an integer, got True"),
    ("3", {}, TypeError, "n must be an integer, got '3'"),
    (25.0, dict(integral_float=True), ValueError, "n must be an integer in [1, 24], got 25.0"),
])
def test_check_int_names_value_and_range(value, kwargs, err, message):
    with pytest.raises(err) as exc:
        check_int("n", value, 1, 24, **kwargs)
    assert str(exc.value) == message


def test_check_int_and_bool_accept():
    assert check_int("n", np.int16(7), 1, 24) == 7
    assert check_int("n", 7.0, 1, 24, integral_float=True) == 7
    assert check_int("n", 10 ** 6, 1) == 10 ** 6
    assert check_bool("b", np.bool_(True)) is True and check_bool("b", 0) is False
    with pytest.raises(TypeError, match="b must be a bool, got 2"):
        check_bool("b", 2)


def test_parameter_spec_check_is_the_validation_module():
    """The parameter table's check gives the same values and errors as the checks it uses."""
    spec = SPEC_BY_NAME["forgetting"]
    for bad in (1.2, 0.0, math.inf):
        with pytest.raises(ValueError) as a:
            spec.check(bad)
        with pytest.raises(ValueError) as b:
            check_real("forgetting", bad, 0.0, 1.0, lo_inclusive=False)
        assert str(a.value) == str(b.value)
    assert SPEC_BY_NAME["n_max"].check(8.0) == 8            # an integral float from an FMI tool
    with pytest.raises(ValueError, match=r"n_max must be an integer in \[1, 24\], got 0"):
        SPEC_BY_NAME["n_max"].check(0)
    with pytest.raises(ValueError, match="kalman_reset must be > 0, got -1.0"):
        SPEC_BY_NAME["kalman_reset"].check(-1.0)


def test_vectors_horizons_and_samples():
    v = finite_vector("x", [1, 2, 3], 3)
    assert v.dtype == float and v.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="x must have length 2, got 3"):
        finite_vector("x", [1, 2, 3], 2)
    with pytest.raises(ValueError, match="x must be finite"):
        finite_vector("x", [1.0, math.inf])
    # a sum that overflows is not a non-finite element
    assert finite_vector("x", [1e308, 1e308]).tolist() == [1e308, 1e308]
    assert check_horizons(4, 2) == (4, 2)
    with pytest.raises(ValueError, match=r"control_horizon must be an integer in \[1, 3\], got 4"):
        check_horizons(3, 4)
    assert check_sample(np.float64(0.5), 1, -1) == (0.5, 1.0, -1)
    for bad in ((math.nan, 0.0, 0), (0.0, 0.0, 2), (0.0, 0.0, True), ("y", 0.0, 0)):
        with pytest.raises(ValueError):
            check_sample(*bad)


# ------------------------------------------------------------------- parts' state
def _stepped(n: int = 700) -> SupervisoryAdaptiveController:
    sac = SupervisoryAdaptiveController(n_max=4, n_init=4, order_window=20)
    rng = np.random.default_rng(3)
    u_ref, d = 0.0, 0
    for k in range(n):
        if k == 200:
            u_ref, d = 1.0, 1
        if k == 450:
            u_ref, d = -1.0, -1
        sac.step(0.01 * rng.standard_normal() + 0.02 * u_ref, u_ref, d)
    return sac


def test_state_is_assembled_from_the_parts():
    sac = _stepped()
    st = sac.get_state()
    assert list(st["parts"]) == list(sac.parts)
    assert all(isinstance(part, Part) for part in sac.parts.values())
    for name, part in sac.parts.items():
        assert getattr(sac, name) is part
        own = part.get_state()
        assert set(own) == set(type(part).FIELDS) | set(type(part).BLOCKS)
        assert set(st["parts"][name]) == set(own)


@pytest.mark.parametrize("part, field, value, message", [
    ("transient", "mode", "1", "TransientSupervisor.mode must be an integer"),
    ("transient", "e2", True, "TransientSupervisor.e2 must be a real number"),
    ("history", "y", [0.0, 1.0], "DataHistory.y must have length 7"),
    ("model", "a", np.zeros(3), "ModelInUse.a must have shape (4,)"),
    ("estimator", "saved", [1, 2], "Estimator.saved must be None or a dict"),
    ("memory", "key", 1, "DirectionMemory.key must be a str"),
])
def test_set_state_rejects_a_field_of_another_kind_and_leaves_the_instance(part, field, value,
                                                                            message):
    sac = _stepped()
    good = sac.get_state()
    bad = sac.get_state()
    bad["parts"][part][field] = value
    with pytest.raises(ValueError) as exc:
        sac.set_state(bad)
    assert message in str(exc.value)
    after = sac.get_state()
    assert np.array_equal(after["parts"]["history"]["y"], good["parts"]["history"]["y"])
    assert after["parts"]["transient"] == good["parts"]["transient"]
    # a part missing, or a part's name missing
    del bad["parts"]["memory"]
    with pytest.raises(ValueError, match=r"missing parts \['memory'\]"):
        sac.set_state(bad)
    bad = sac.get_state()
    del bad["parts"]["change"]["res_var"]
    with pytest.raises(ValueError, match=r"ChangeDetection state is missing \['res_var'\]"):
        sac.set_state(bad)


def test_restored_read_only_fields_stay_read_only():
    sac = _stepped()
    twin = SupervisoryAdaptiveController()
    twin.set_state(sac.get_state())
    assert not twin.model.a.flags.writeable and not twin.model.b.flags.writeable
    assert np.array_equal(twin.model.a, sac.model.a)
