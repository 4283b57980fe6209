"""The plant's parameter table: one spec per field, validation from it, FMI names.

References: the dataclass's own fields (every field declared once, in order),
the spec's declared bounds (a value on each side of every finite bound), and
round trips through the FMI names.
"""
from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from plant_models import PlantParameters
from plant_models.parameters import PARAMETER_SPECS, SPEC_BY_NAME, check_extension


def test_every_field_has_one_spec_in_order():
    assert [f.name for f in dataclasses.fields(PlantParameters)] == [s.name for s in PARAMETER_SPECS]
    p = PlantParameters()
    for spec in PARAMETER_SPECS:
        assert getattr(p, spec.name) == spec.default
        assert spec.check(spec.default) == spec.default


def _outside(spec):
    """(just outside, just inside) pairs around each finite bound of a numeric spec."""
    pairs = []
    for bound, inclusive, sign in ((spec.min, spec.min_inclusive, -1), (spec.max, spec.max_inclusive, +1)):
        if bound is None or spec.choices is not None:
            continue
        if spec.type is int:
            pairs.append((int(bound) + sign, int(bound)))
        else:
            step = 1e-9 * max(1.0, abs(bound))
            pairs.append((bound + sign * step if inclusive else bound,
                          bound if inclusive else bound - sign * step))
    return pairs


@pytest.mark.parametrize("spec", [s for s in PARAMETER_SPECS if s.choices is None],
                         ids=lambda s: s.name)
def test_declared_bounds_are_the_validated_ones(spec):
    # the arm lengths' cross-check (retracted <= extended) kept out of the way
    other = {"arm_length_retracted": {"arm_length_extended": 1e-9},
             "arm_length_extended": {"arm_length_retracted": 1e-9}}.get(spec.name, {})
    for bad, good in _outside(spec):
        value = (good,) + spec.default[1:] if spec.per_mode else good
        PlantParameters(**{spec.name: value, **other})
        value = (bad,) + spec.default[1:] if spec.per_mode else bad
        name = f"{spec.name}[1]" if spec.per_mode else spec.name
        with pytest.raises(ValueError, match=rf"^{re.escape(name)} must be "):
            PlantParameters(**{spec.name: value, **other})


def test_choices_are_validated():
    assert PlantParameters(filter_order=8, filter_type="bessel").filter_order == 8
    with pytest.raises(ValueError, match=r"filter_order must be one of \[2, 4, 6, 8\], got 5"):
        PlantParameters(filter_order=5)
    with pytest.raises(ValueError, match=r"filter_type must be one of"):
        PlantParameters(filter_type="Butterworth")


def test_arm_extension_bounds_come_from_the_table():
    spec = SPEC_BY_NAME["arm_extension"]
    assert (spec.min, spec.max, spec.variability) == (0.0, 1.0, "tunable")
    assert check_extension(0.25) == 0.25
    for bad in (-1e-12, 1.0 + 1e-12):
        with pytest.raises(ValueError, match=r"arm_extension must be in \[0, 1\]"):
            check_extension(bad)


def test_per_mode_fields_accept_sequences_and_check_lengths():
    p = PlantParameters(arm_mode_damping=np.array([0.01, 0.02, 0.03, 0.04]))
    assert p.arm_mode_damping == (0.01, 0.02, 0.03, 0.04)
    assert all(type(v) is float for v in p.arm_mode_damping)
    hash(p)  # frozen and hashable: tuples, not arrays
    three = dict(arm_mode_frequencies_extended=(14.0, 21.0, 26.0),
                 arm_mode_exponents=(1.6, 2.0, 2.0), arm_mode_damping=(0.02,) * 3,
                 arm_mode_participation=(1.1, 0.1, 0.1), arm_mode_effective_mass=(7.5, 0.2, 0.2))
    assert PlantParameters(**three).n_modes == 3
    with pytest.raises(ValueError, match=r"arm_mode_damping must have 3 entries"):
        PlantParameters(**{**three, "arm_mode_damping": (0.02,) * 4})


def test_fmi_names_round_trip():
    rng = np.random.default_rng(0)
    p = PlantParameters(arm_extension=0.3, seed=11, filter_order=6, filter_type="bessel",
                        arm_mode_damping=tuple(rng.uniform(0.005, 0.04, 4)),
                        arm_mode_participation=(1.3, -0.2, 0.05, 0.25))
    flat = p.to_fmi()
    assert flat["filter_type"] == 1 and flat["arm_mode_damping[1]"] == p.arm_mode_damping[0]
    assert [k for k in flat if k.startswith("arm_mode_participation")] == [
        f"arm_mode_participation[{i}]" for i in range(1, 5)]
    assert not any(isinstance(v, tuple) for v in flat.values())
    assert PlantParameters.from_fmi(flat) == p
    # a partial set: the others keep their defaults, one mode at a time
    q = PlantParameters.from_fmi({"arm_mode_frequencies_extended[2]": 19.0, "noise_std": 0.001})
    d = PlantParameters()
    assert q.arm_mode_frequencies_extended == (d.arm_mode_frequencies_extended[0], 19.0,
                                               *d.arm_mode_frequencies_extended[2:])
    assert q.noise_std == 0.001 and q.servo_gain == d.servo_gain


@pytest.mark.parametrize("values,match", [
    ({"arm_mode_damping": 0.02}, r"unknown plant parameter\(s\) \['arm_mode_damping'\]"),
    ({"arm_mode_damping[5]": 0.02}, r"unknown plant parameter\(s\) \['arm_mode_damping\[5\]'\]"),
    ({"arm_mode_damping[0]": 0.02}, r"unknown plant parameter"),
    ({"servo_gian": 0.05}, r"\['servo_gian'\]"),
    ({"filter_type": 2}, r"filter_type code must be one of 0 = butterworth, 1 = bessel, got 2"),
    ({"filter_type": "bessel"}, r"filter_type code must be one of"),
    ({"arm_mode_damping[2]": math.nan}, r"arm_mode_damping\[2\] must be finite"),
])
def test_fmi_names_refused(values, match):
    with pytest.raises(ValueError, match=match):
        PlantParameters.from_fmi(values)
