"""Per-sample cost of the predictive-control and change-detection blocks (n = 8).

Run: ``python benchmarks/bench_blocks.py``.  Prints microseconds per call
(best of 5 repeats of timeit).  The whole controller step budget is 50 us at n_max = 8.
"""

from __future__ import annotations

import timeit

import numpy as np

from controller.change import Cusum, DirectionChange, ReferenceSmoother, VarianceChangeDetector
from controller.predictive import KalmanFilter, PredictiveLaw, arx_to_observer_ss, two_step_prediction


def _us(stmt, number: int = 20000) -> float:
    return min(timeit.repeat(stmt, number=number, repeat=5)) / number * 1e6


def main() -> None:
    rng = np.random.default_rng(0)
    n = 8
    poles = np.array([r * np.exp(s * 1j * w) for r, w in zip([0.95, 0.9, 0.93, 0.97], [0.3, 0.8, 1.4, 2.2])
                            for s in (1, -1)])
    a = np.real(np.poly(poles))[1:]
    b = rng.normal(size=n)
    A, B, C = arx_to_observer_ss(a, b)
    kf = KalmanFilter(n)
    kf.set_model(A, B, C, noise_var=0.01)
    law = PredictiveLaw(A, B, C, horizon=4, weight=0.05)
    law3 = PredictiveLaw(A, B, C, horizon=8, weight=0.05, control_horizon=3)
    x = rng.normal(size=n)
    ys = iter(rng.normal(size=10_000_000).tolist())
    fdet, cus, dirc, sm = VarianceChangeDetector(), Cusum(), DirectionChange(), ReferenceSmoother()

    kf_g = KalmanFilter(n)
    kf_g.set_model(A, B, C, noise_var=0.01, meas_var=0.001)   # general path (not dead-beat)

    def kf_step():
        kf.update(next(ys))
        kf.predict(0.1)

    def kf_step_general():
        kf_g.update(next(ys))
        kf_g.predict(0.1)

    def kf_after_reset():
        kf_g.reset_covariance(100.0)
        kf_g.update(next(ys))
        kf_g.predict(0.1)

    rows = [
        ("law.control (Np=4, Nu=1)", lambda: law.control(x, 0.2)),
        ("law.control (Np=8, Nu=3)", lambda: law3.control(x, 0.2)),
        ("kf update+predict, dead-beat (R=0)", kf_step),
        ("kf update+predict, meas_var>0", kf_step_general),
        ("kf reset_cov+update+predict", kf_after_reset),
        ("two_step_prediction", lambda: two_step_prediction(A, B, C, x, 0.1, 0.1)),
        ("VarianceChangeDetector.update", lambda: fdet.update(next(ys))),
        ("Cusum.update", lambda: cus.update(next(ys))),
        ("DirectionChange.update", lambda: dirc.update(1)),
        ("ReferenceSmoother.update", lambda: sm.update(0.5)),
        ("next(ys) overhead (subtract)", lambda: next(ys)),
    ]
    for name, fn in rows:
        print(f"{name:34s} {_us(fn):7.2f} us")
    setup = [("PredictiveLaw(...) on model change", lambda: PredictiveLaw(A, B, C, horizon=4, weight=0.05)),
             ("arx_to_observer_ss", lambda: arx_to_observer_ss(a, b)),
             ("kf.set_model", lambda: kf.set_model(A, B, C, noise_var=0.01)),
             ("law.is_stable()", law.is_stable),
             ("kf.rebuild_from_history", lambda: kf.rebuild_from_history(np.ones(n), np.ones(n - 1)))]
    for name, fn in setup:
        print(f"{name:34s} {_us(fn, 2000):7.2f} us")


if __name__ == "__main__":
    main()
