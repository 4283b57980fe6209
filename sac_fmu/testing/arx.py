"""ARX test systems: known models, their simulation and the on-line order of the estimator.

Shared by the order tests (``tests/test_order.py``) and the benchmarks
(``benchmarks/bench_identifier.py``, ``benchmarks/order_vs_extension.py``).
ARX convention of the paper, eq. 1:
``y(t) = -sum_i a_i y(t-i) + sum_i b_i u(t-1-i) + v(t)``.
"""
from __future__ import annotations

import numpy as np

from controller.identification import DDSIdentifier
from controller.order import OrderSelector

__all__ = ["N_WINDOW", "B_OF", "arx_poly", "simulate_switching_arx", "run_orders"]

#: Order window of the tests (samples; the paper's section 3.3 value).
N_WINDOW = 120

#: Numerator b_0..b_(k-1) of the ARX(k, k-1) test system of order k.
B_OF = {2: [1.0, 0.5], 4: [1.0, 0.5, -0.4, 0.3], 6: [1.0, 0.5, -0.4, 0.3, 0.2, -0.2]}


def arx_poly(order: int) -> np.ndarray:
    """A(q) with order/2 lightly damped complex pole pairs (radius 0.9)."""
    freqs = [0.35, 1.0, 1.8, 2.5]
    poles = []
    for i in range(order // 2):
        poles += [0.9 * np.exp(1j * freqs[i]), 0.9 * np.exp(-1j * freqs[i])]
    return np.real(np.poly(poles))


def simulate_switching_arx(models, switch_times, T, seed, noise=0.1):
    """ARX recursion y(t) = -sum a_i y(t-i) + sum b_i u(t-1-i) + v(t), model changing at switch_times."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(T)
    v = noise * rng.standard_normal(T)
    y = np.zeros(T)
    seg = 0
    for t in range(T):
        while seg + 1 < len(models) and t >= switch_times[seg]:
            seg += 1
        a, b = models[seg]
        acc = v[t]
        for i in range(1, len(a)):
            if t - i >= 0:
                acc -= a[i] * y[t - i]
        for i in range(len(b)):
            if t - 1 - i >= 0:
                acc += b[i] * u[t - 1 - i]
        y[t] = acc
    return y, u


def run_orders(y, u, n_max=8, **kwargs):
    ident = DDSIdentifier(n_max=n_max, forgetting=0.99, info_init=1e6)
    sel = OrderSelector(n_max=n_max, order_window=N_WINDOW, **kwargs)
    acc = np.empty(len(y), dtype=int)
    for t in range(len(y)):
        ident.update(y[t], u[t])
        acc[t] = sel.update(ident.loss_increments)
    return acc

