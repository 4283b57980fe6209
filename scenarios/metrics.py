"""Event metrics of the paper's Table 2 experiment, as pure functions of arrays.

All functions take plain sampled arrays (``y``: vibration in V, ``velocity``:
carriage velocity) and event sample indices (the first sample with the new
command), so they apply equally to Python closed-loop runs and to FMU
co-simulation results.

Definitions
-----------
J (eq. 16)
    ``J = sum_{k=k0}^{k0+255} y(k)^2``: the 256 samples from the event on.
peak-to-peak
    ``max(y) - min(y)`` over the same 256 samples.
settling time
    Time from the event to the last sample, before the next event (or the
    end of the record), at which ``|y - y_rest| > band``.  ``y_rest`` is the
    median of ``y`` over the last quarter of that interval (the level the
    vibration settles to, e.g. a sensor bias), and ``band`` is an absolute
    threshold.  By default ``band = settle_fraction * (peak |y - y_rest|)`` of
    the run itself; when comparing a controlled run with an uncontrolled one,
    :func:`compare_runs` uses the *uncontrolled* run's band for both, so that
    the two settling times are measured against the same threshold.  A run
    that never leaves the band has settling time 0.
motion time (velocity rise / fall time)
    Time from the event until the velocity enters, and stays in until the
    next event, the band ``|v - v_final| <= motion_fraction * |v_final - v_0|``
    (``v_0``: velocity at the event, ``v_final``: mean velocity over the last
    quarter of the interval).  For a start this is the rise time to the
    travel speed, for a stop the fall time to rest.  The motion delay caused
    by the controller is the controlled motion time minus the uncontrolled
    one.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

__all__ = [
    "EVENT_NAMES",
    "J_SAMPLES",
    "performance_index",
    "peak_to_peak",
    "event_interval",
    "settling_time",
    "motion_time",
    "event_metrics",
    "compare_runs",
    "improvement",
]

#: The events of Table 2, in the paper's column order.
EVENT_NAMES: tuple[str, ...] = ("start(+X)", "stop(+X)", "start(-X)", "stop(-X)")
#: Number of samples in the index J of eq. (16).
J_SAMPLES = 256


def performance_index(y: np.ndarray, k0: int, n: int = J_SAMPLES) -> float:
    """Index J of eq. (16).

    Parameters
    ----------
    y : ndarray, shape (N,)
        Vibration signal (V).
    k0 : int
        Event sample index.
    n : int
        Number of samples (256 in the paper).

    Returns
    -------
    float
        ``sum(y[k0:k0+n]**2)`` (V^2).
    """
    # (16) J(s) = sum_{k=1}^{256} y_s(k)^2
    seg = np.asarray(y, dtype=float)[k0:k0 + n]
    if len(seg) < n:
        raise ValueError(f"J needs {n} samples after the event at {k0}, got {len(seg)}")
    return float(np.dot(seg, seg))


def peak_to_peak(y: np.ndarray, k0: int, n: int = J_SAMPLES) -> float:
    """Peak-to-peak of ``y[k0:k0+n]`` (V)."""
    seg = np.asarray(y, dtype=float)[k0:k0 + n]
    return float(seg.max() - seg.min())


def event_interval(events: Mapping[str, int], name: str, n_total: int) -> tuple[int, int]:
    """Samples ``[k0, k1)`` from event ``name`` to the next event (or the end)."""
    k0 = int(events[name])
    later = [int(k) for k in events.values() if int(k) > k0]
    k1 = min(later) if later else n_total
    return k0, k1


def _rest_level(seg: np.ndarray) -> float:
    return float(np.median(seg[len(seg) * 3 // 4:]))


def settling_time(y: np.ndarray, k0: int, k1: int, h: float, band: float | None = None,
                  settle_fraction: float = 0.1) -> tuple[float, float]:
    """Settling time of the vibration after an event.

    Parameters
    ----------
    y : ndarray, shape (N,)
        Vibration (V).
    k0, k1 : int
        Interval ``[k0, k1)``: from the event to the next event.
    h : float
        Sample period (s).
    band : float, optional
        Absolute band (V) around the rest level; default
        ``settle_fraction * max |y - y_rest|`` over the interval.
    settle_fraction : float
        Fraction of the peak used for the default band.

    Returns
    -------
    time : float
        Settling time (s).
    band : float
        The band used (V).
    """
    seg = np.asarray(y, dtype=float)[k0:k1]
    dev = np.abs(seg - _rest_level(seg))
    if band is None:
        band = settle_fraction * float(dev.max())
    outside = np.nonzero(dev > band)[0]
    t = 0.0 if len(outside) == 0 else float((outside[-1] + 1) * h)
    return t, float(band)


def motion_time(velocity: np.ndarray, k0: int, k1: int, h: float,
                motion_fraction: float = 0.1) -> float:
    """Velocity rise (start) or fall (stop) time after an event (s).

    Time until ``|v - v_final| <= motion_fraction * |v_final - v(k0)|`` holds
    for good (until ``k1``).  ``nan`` if the velocity does not change.
    """
    seg = np.asarray(velocity, dtype=float)[k0:k1]
    v_final = float(np.mean(seg[len(seg) * 3 // 4:]))
    step = abs(v_final - seg[0])
    if step == 0.0:
        return float("nan")
    outside = np.nonzero(np.abs(seg - v_final) > motion_fraction * step)[0]
    return 0.0 if len(outside) == 0 else float((outside[-1] + 1) * h)


def event_metrics(y: np.ndarray, velocity: np.ndarray | None, events: Mapping[str, int],
                  h: float, bands: Mapping[str, float] | None = None,
                  settle_fraction: float = 0.1, motion_fraction: float = 0.1
                  ) -> dict[str, dict[str, float]]:
    """All metrics of every event of one run.

    Parameters
    ----------
    y : ndarray, shape (N,)
        Vibration (V).
    velocity : ndarray, shape (N,) or None
        Carriage velocity (any unit); None skips the motion time.
    events : mapping of str to int
        Event name to sample index (e.g. ``MotionProgram.events``).
    h : float
        Sample period (s).
    bands : mapping of str to float, optional
        Settling band per event (V); default: the run's own (see module doc).

    Returns
    -------
    dict
        ``{event: {"J", "peak_to_peak", "settling_time", "settling_band",
        "motion_time"}}``.
    """
    y = np.asarray(y, dtype=float)
    out: dict[str, dict[str, float]] = {}
    for name in events:
        k0, k1 = event_interval(events, name, len(y))
        band = None if bands is None else bands[name]
        ts, band_used = settling_time(y, k0, k1, h, band, settle_fraction)
        out[name] = {
            "J": performance_index(y, k0),
            "peak_to_peak": peak_to_peak(y, k0),
            "settling_time": ts,
            "settling_band": band_used,
            "motion_time": (float("nan") if velocity is None
                            else motion_time(velocity, k0, k1, h, motion_fraction)),
        }
    return out


def improvement(without: float, with_: float) -> float:
    """Relative reduction ``1 - with/without`` (0.8 = 80% better)."""
    return float(1.0 - with_ / without) if without != 0 else float("nan")


def compare_runs(y_without: np.ndarray, y_with: np.ndarray, v_without: np.ndarray | None,
                 v_with: np.ndarray | None, events: Mapping[str, int], h: float,
                 settle_fraction: float = 0.1, motion_fraction: float = 0.1
                 ) -> dict[str, dict[str, float]]:
    """Table 2 comparison of a controlled run against an uncontrolled one.

    The settling band of each event is taken from the uncontrolled run and
    used for both runs.

    Returns
    -------
    dict
        ``{event: {"J_without", "J_with", "J_improvement", "p2p_without",
        "p2p_with", "p2p_improvement", "settling_without", "settling_with",
        "settling_improvement", "motion_without", "motion_with",
        "motion_delay"}}``; improvements are fractions (0.8 = 80%), times in s.
    """
    m0 = event_metrics(y_without, v_without, events, h, None, settle_fraction, motion_fraction)
    bands = {e: m0[e]["settling_band"] for e in m0}
    m1 = event_metrics(y_with, v_with, events, h, bands, settle_fraction, motion_fraction)
    out = {}
    for e in m0:
        a, b = m0[e], m1[e]
        out[e] = {
            "J_without": a["J"], "J_with": b["J"], "J_improvement": improvement(a["J"], b["J"]),
            "p2p_without": a["peak_to_peak"], "p2p_with": b["peak_to_peak"],
            "p2p_improvement": improvement(a["peak_to_peak"], b["peak_to_peak"]),
            "settling_without": a["settling_time"], "settling_with": b["settling_time"],
            "settling_improvement": improvement(a["settling_time"], b["settling_time"]),
            "motion_without": a["motion_time"], "motion_with": b["motion_time"],
            "motion_delay": b["motion_time"] - a["motion_time"],
        }
    return out
