"""Lower bound on J for any command under the motion-delay budget (exact plant, no noise).

For each arm preset and Table 2 event, the command ``u`` that minimises
``J = sum_{k<256} y(k)^2`` (eq. 16, the sensor bias included, as measured)
subject to the motion metric of :mod:`scenarios.metrics` staying within the
issue's budget: the velocity inside ``|v - v_final| <= 0.1 |dv|`` from
``motion_time_without + 100 ms`` on (145 ms here, i.e. sample 58).  The
command is free for 140 samples (350 ms) and then at the new reference.  It
uses the plant's own linear model (``plant_models.linear_model``, drive
coupling of the direction of travel, exact delayed ZOH of
``scenarios.lqg.discretise_with_delay``), so no feedback controller, however
good, can do better on the same metric (up to the white measurement noise,
whose 256 samples add ``256 sigma^2 = 0.001 V^2`` to every J, included).

The problem is a convex QP (quadratic cost, linear velocity constraints),
solved with ``scipy.optimize.minimize`` (SLSQP, stops at its iteration
limit): the command found is feasible (checked), so its J is reachable and
the optimum is at most that.  The column "CS bound" is the Cauchy-Schwarz
floor ``(sum_{k<58} (y + b))^2 / 58 + (sum_{58<=k<256} (y + b))^2 / 198``
for the same split of the acceleration between the two windows (a constant
acceleration in each): it shows how close the command found is to the best
any shape could do for that split (within 0.01 V^2 on every event).

Usage::

    python benchmarks/shaping_bound.py

Measured (corrected plant, commit 384b152): retracted 65.0 / 83.8 / 83.1 /
63.8% (start+X, stop+X, start-X, stop-X), mean 73.9%; mid 91-97%;
extended 97-99%.
"""
from __future__ import annotations

import numpy as np
import scipy.optimize as so

from plant_models import PRESETS as ARM
from plant_models import PlantParameters, linear_model
from scenarios.lqg import discretise_with_delay
from scenarios.metrics import EVENT_NAMES, J_SAMPLES

H = 0.0025
K = 600          # samples simulated after the event
M = 140          # free command samples
#: (event, direction of the model, sign of the command step)
EVENTS = (("start(+X)", 1, 1), ("stop(+X)", 1, -1), ("start(-X)", -1, -1), ("stop(-X)", -1, 1))


def step_responses(pp: PlantParameters, direction: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-step responses of ``y`` (V) and velocity (m/s), shape (K,), at the sampling instants."""
    A, B, C = discretise_with_delay(linear_model(pp, direction), H, pp.servo_delay)
    x = np.zeros(A.shape[0])
    hy, hv = np.zeros(K), np.zeros(K)
    for k in range(K):
        hy[k] = float((C @ x).ravel()[0])
        hv[k] = x[0]
        x = A @ x + B[:, 0]
    return hy, hv


def best_command(pp: PlantParameters, direction: int, sign: int, k_motion: int = 58):
    """Minimum-J normalised command ``w`` (0 -> 1 in ``sign`` direction) and its ``y``."""
    hy, hv = step_responses(pp, direction)

    def toeplitz(h: np.ndarray) -> np.ndarray:
        T = np.zeros((K, M + 1))
        for j in range(M + 1):
            T[j:, j] = h[:K - j]
        return T

    # increments of w: dw(j) = w(j) - w(j-1), dw(M) = 1 - w(M-1)
    D = np.zeros((M + 1, M))
    c = np.zeros(M + 1)
    for j in range(M):
        D[j, j] = 1.0
        if j:
            D[j, j - 1] = -1.0
    D[M, M - 1] = -1.0
    c[M] = 1.0
    Ty, Tv = toeplitz(hy), toeplitz(hv)
    Yw, yc, Vw, vc = Ty @ D, Ty @ c, Tv @ D, Tv @ c
    b = pp.sensor_bias * sign
    Aj, bj = Yw[:J_SAMPLES], yc[:J_SAMPLES] + b
    vf = hv[-1]
    G = np.vstack([Vw[k_motion:], -Vw[k_motion:]])
    h = np.concatenate([1.1 * vf - vc[k_motion:], vc[k_motion:] - 0.9 * vf])
    Q, q = Aj.T @ Aj, Aj.T @ bj
    res = so.minimize(lambda w: (float(w @ Q @ w + 2 * q @ w + bj @ bj), 2 * (Q @ w + q)),
                      np.clip(np.arange(M) / 46.0, 0.0, 1.0), jac=True, method="SLSQP",
                      constraints=[{"type": "ineq", "fun": lambda w: h - G @ w, "jac": lambda w: -G}],
                      options={"maxiter": 500, "ftol": 1e-12})
    w = res.x
    violation = float(max(0.0, np.max(G @ w - h)))
    y = sign * (Yw @ w + yc) + pp.sensor_bias
    return w, y, violation


def main() -> None:
    sig2 = PlantParameters().noise_std ** 2
    print("| preset | event | J without | best J | best improvement | CS bound J | "
          "CS improvement |\n| --- | --- | --- | --- | --- | --- | --- |")
    for name, e in ARM.items():
        pp = PlantParameters(arm_extension=e)
        imps = []
        for ev, d, s in EVENTS:
            hy, _ = step_responses(pp, d)
            y0 = s * hy + pp.sensor_bias
            J0 = float(np.sum(y0[:J_SAMPLES] ** 2)) + J_SAMPLES * sig2
            w, y, viol = best_command(pp, d, s)
            assert viol < 1e-9, viol
            J = float(np.sum(y[:J_SAMPLES] ** 2)) + J_SAMPLES * sig2
            s1, s2 = np.sum(y[:58]), np.sum(y[58:J_SAMPLES])
            lb = s1 ** 2 / 58 + s2 ** 2 / (J_SAMPLES - 58) + J_SAMPLES * sig2
            imps.append(1 - J / J0)
            print(f"| {name} | {ev} | {J0:.3f} | {J:.3f} | {100 * (1 - J / J0):.1f}% | {lb:.3f} | "
                  f"{100 * (1 - lb / J0):.1f}% |")
        print(f"| {name} | mean | | | {100 * np.mean(imps):.1f}% | | |")
    assert tuple(ev for ev, _, _ in EVENTS) == EVENT_NAMES


if __name__ == "__main__":
    main()
