"""Tests of the plant family sampler (plant_models/family.py)."""
import math

import numpy as np
import pytest

from plant_models import PlantParameters
from plant_models.family import (FAMILY_TABLE, draw_family_plant, extension_schedule,
                                 family_plant_parameters, sample_family_plant)


def test_same_index_same_plant_and_independent_of_other_draws():
    a = sample_family_plant(7, family_seed=3)
    sample_family_plant(8, family_seed=3)
    assert a == sample_family_plant(7, family_seed=3)
    assert a != sample_family_plant(7, family_seed=4)
    assert a != sample_family_plant(6, family_seed=3)


def test_draw_order_is_the_table_order():
    # independent reference: the generator drawn by hand in the table's order
    rng = np.random.default_rng([0, 5])
    ext = rng.uniform(0, 1)
    drift = rng.uniform(-0.3, 0.3)
    f1 = 14.0 * math.exp(rng.uniform(math.log(0.75), math.log(1.3)))
    d = draw_family_plant(5, 0)
    assert d.parameters["arm_extension"] == ext
    assert d.arm_extension_final == min(max(ext + drift, 0.0), 1.0)
    assert d.parameters["arm_mode_frequencies_extended[1]"] == pytest.approx(f1, rel=1e-15)


def test_ranges_over_many_draws():
    draws = [sample_family_plant(i) for i in range(300)]
    for row in FAMILY_TABLE:
        if row.name == "arm_extension_drift":
            continue
        v = np.array([d[row.name] for d in draws], dtype=float)
        if row.kind == "choice":
            assert set(v) == {row.low, row.high}
        elif row.kind == "scale-log-uniform":
            base = PlantParameters().arm_mode_frequencies_extended[int(row.name[-2]) - 1]
            assert v.min() >= base * row.low and v.max() <= base * row.high
        else:
            assert v.min() >= row.low and v.max() <= row.high, row.name
            # spread over the range, not stuck at one value
            assert v.max() - v.min() > 0.8 * (row.high - row.low) or row.kind == "log-uniform"
    # log-uniform: the log is uniform, so its median is the log-midpoint
    noise = np.log([d["noise_std"] for d in draws])
    assert abs(np.median(noise) - 0.5 * (math.log(5e-4) + math.log(5e-3))) < 0.2


def test_plant_parameters_conversion():
    d = draw_family_plant(2)
    p = d.plant_parameters(seed=4)
    assert p.seed == 4
    assert p.arm_mode_damping[2] == d.parameters["arm_mode_damping[3]"]
    assert p.servo_delay == d.parameters["servo_delay"]
    with pytest.raises(ValueError, match="not a plant parameter"):
        family_plant_parameters({"no_such": 1.0})
    with pytest.raises(ValueError, match="mode index"):
        family_plant_parameters({"arm_mode_damping[5]": 0.01})


def test_extension_schedule_linear_blocks():
    s = extension_schedule(0.2, 0.5, 400, every=40)
    assert s.shape == (400,)
    assert len(np.unique(s)) == 10
    assert s[0] > 0.2 and s[-1] < 0.5 and np.all(np.diff(s) >= 0)
    with pytest.raises(ValueError):
        extension_schedule(0, 1, 0)
