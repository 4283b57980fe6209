"""Two-step forecast straight from the identified ARX model (the paper's Fig. 6).

The paper shows two different two-step predictions of the vibration: Fig. 6
from the on-line DDS model itself (the ARX difference equation run on the
measured past) and Fig. 7 from the Kalman state of the predictive
controller.  The controller's ``y_pred2`` output is the second one
(:meth:`controller.predictive.KalmanFilter.two_step`); this module gives the
first one, the ``y_pred2_arx`` output.

With the ARX(n, n-1) model of eq. (1) on the applied input ``u`` (one sample
of delay)::

    y(t+1) = -sum_{i=1..n} a_i y(t+1-i) + sum_{i=0..n-1} b_i u(t-i)
    y(t+2) = -a_1 yhat(t+1) - sum_{i=2..n} a_i y(t+2-i) + sum_{i=0..n-1} b_i u(t+1-i)

with ``u(t+1) = u(t)`` (the same assumption as ``y_pred2``): everything on
the right is measured or already applied at ``t``, except ``yhat(t+1)``,
which is the one-step forecast.  No state, no filter: the forecast depends
only on the model in use and the last ``n`` outputs and inputs.
"""
from __future__ import annotations

from operator import mul
from typing import Sequence

import numpy as np

__all__ = ["ArxForecaster", "arx_two_step"]


def arx_two_step(a: Sequence[float], b: Sequence[float], y_hist: Sequence[float],
                 u_hist: Sequence[float]) -> float:
    """Two-step-ahead forecast ``yhat(t+2|t)`` of ARX(n, n-1) on the measured past.

    Parameters
    ----------
    a : sequence of float, shape (n,)
        ``a_1..a_n`` of ``A(q) = 1 + a_1 q^-1 + ... + a_n q^-n``.
    b : sequence of float, shape (n,)
        ``b_0..b_{n-1}`` of ``B(q)`` (the model is ``A y = B q^-1 u``).
    y_hist : sequence of float, shape (>= n,)
        Outputs, oldest first, ending with ``y(t)`` (V).
    u_hist : sequence of float, shape (>= n,)
        Inputs, oldest first, ending with ``u(t)`` (V), the input just
        computed (held at ``t + 1``).

    Returns
    -------
    float
        ``yhat(t+2|t)`` (V).

    Raises
    ------
    ValueError
        ``a`` and ``b`` of different lengths, or histories shorter than ``n``.
    """
    n = len(a)
    if len(b) != n:
        raise ValueError(f"a and b must have the same length, got {len(a)} and {len(b)}")
    if len(y_hist) < n or len(u_hist) < n:
        raise ValueError(f"y_hist and u_hist need at least n = {n} samples, "
                         f"got {len(y_hist)} and {len(u_hist)}")
    f = ArxForecaster()
    f.set_model(a, b)
    return f.forecast(list(y_hist), list(u_hist)[:-1], float(u_hist[-1]))


class ArxForecaster:
    """The ``y_pred2_arx`` forecast of the model in use (see the module docstring).

    The model is set with :meth:`set_model` whenever the model in use
    changes; :meth:`forecast` is called once per sample.  Its only state is
    the model, a deterministic function of the controller's model in use.

    The two recursions are linear in the data, so :meth:`set_model` folds them
    into one set of weights (``yhat(t+1)`` substituted into ``yhat(t+2)``)::

        yhat(t+2) = sum_{j=0..n-1} c_j y(t-j) + sum_{j=0..n-1} d_j u(t-j)
        c_j = a_1 a_{j+1} - a_{j+2}          (a_{n+1} = 0)
        d_j = -a_1 b_j + b_{j+1} + [j = 0] b_0   (b_n = 0)

    and a forecast is two dot products.
    """

    def __init__(self) -> None:
        self._n = 0
        self._cy: list[float] = []   # c_{n-1} .. c_0, aligned with y(t-n+1) .. y(t)
        self._du: list[float] = []   # d_{n-1} .. d_1, aligned with u(t-n+1) .. u(t-1)
        self._d0 = 0.0

    @property
    def order(self) -> int:
        """Order ``n`` of the model (0 = no model yet)."""
        return self._n

    def set_model(self, a: Sequence[float], b: Sequence[float]) -> None:
        """Use ARX ``(a, b)``, shapes (n,) and (n,) (``b`` is ``b_0..b_{n-1}``)."""
        a_l = [float(v) for v in np.asarray(a, dtype=float).ravel()]
        b_l = [float(v) for v in np.asarray(b, dtype=float).ravel()]
        n = len(a_l)
        if len(b_l) != n:
            raise ValueError(f"a and b must have the same length, got {n} and {len(b_l)}")
        if n == 0:
            self._n, self._cy, self._du, self._d0 = 0, [], [], 0.0
            return
        a1 = a_l[0]
        ax = a_l + [0.0]
        bx = b_l + [0.0]
        # (1) twice, yhat(t+1) substituted: c_j = a_1 a_{j+1} - a_{j+2}
        c = [a1 * ax[j] - ax[j + 1] for j in range(n)]
        # d_j = -a_1 b_j + b_{j+1} (+ b_0 at j = 0: u(t+1) = u(t))
        d = [-a1 * bx[j] + bx[j + 1] for j in range(n)]
        d[0] += b_l[0]
        self._n = n
        self._cy = c[::-1]
        self._du = d[:0:-1]
        self._d0 = d[0]

    def forecast(self, y_hist: Sequence[float], u_past: Sequence[float], u_now: float) -> float:
        """``yhat(t+2|t)`` (V); 0 without a model.

        Parameters
        ----------
        y_hist : sequence of float, shape (>= n,)
            Outputs, oldest first, ending with ``y(t)`` (V).
        u_past : sequence of float, shape (>= n - 1,)
            Inputs, oldest first, ending with ``u(t-1)`` (V).
        u_now : float
            ``u(t)`` (V), held at ``t + 1``.
        """
        n = self._n
        if n == 0:
            return 0.0
        y2 = self._d0 * u_now + sum(map(mul, self._cy, y_hist[len(y_hist) - n:]))
        if n > 1:
            y2 += sum(map(mul, self._du, u_past[len(u_past) - n + 1:]))
        return y2
