"""Shortened long run (sac_fmu.testing.long_run; the hour: benchmarks/long_run.py): 2 simulated minutes.

References: the stabilised-forgetting bound ``S >= I / info_init`` (smallest
eigenvalue of the identifier's information matrix, by numpy, independent of
the identifier's own factorisation), numpy's Cholesky of the same matrix, the
uncontrolled plant with the same seed (control must lower J), and the first
minute's J (the second must equal it within 10%).  The full hour is
``python benchmarks/long_run.py`` (results/long_run.md).
"""
from __future__ import annotations

import numpy as np

from sac_fmu.testing import long_run as lr


def test_two_minutes_finite_pd_flat_and_steady():
    r = lr.long_run(minutes=2, check_every=400, progress=False)
    assert r["samples"] == 2 * 24000
    assert r["nonfinite"] == 0
    assert r["pd_failures"] == 0 and r["chol_failures"] == 0 and r["checks"] == 120
    assert r["min_eig_ratio"] >= 1.0 - 1e-9 and r["min_pivot_ratio"] >= 1.0 - 1e-9
    assert r["params"].u_min <= r["u_min"] and r["u_max"] <= r["params"].u_max
    # the state does not grow; Python's allocator holds about the same number of blocks
    assert r["state_size"][1] <= r["state_size"][0]
    assert abs(int(r["blocks"][1]) - int(r["blocks"][0])) < 1000
    J, J0 = r["J"], r["J_uncontrolled"]
    assert np.all(J < 0.5 * J0)
    assert abs(J[1] - J[0]) <= 0.10 * J[0]
    v = lr.verdicts(r)
    assert all(ok for ok, _ in v.values()), v
