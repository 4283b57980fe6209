"""Tests of the disturbance scenario's inputs and windows (scenarios/disturbance.py)."""
import numpy as np
import scipy.signal

from scenarios.disturbance import (FLOOR_BAND, FLOOR_RMS, TOUCH_FORCE, floor_vibration, program,
                                   probe_touches, window_powers, windows)


def test_floor_vibration_level_band_and_seed():
    h = 0.0025
    a = floor_vibration(40000, h, seed=3)
    assert abs(np.sqrt(np.mean(a * a)) - FLOOR_RMS) < 1e-12
    assert np.array_equal(a, floor_vibration(40000, h, seed=3))
    assert not np.array_equal(a, floor_vibration(40000, h, seed=4))
    # independent reference: Welch spectrum; >= 95% of the power inside the band
    f, pxx = scipy.signal.welch(a, fs=1 / h, nperseg=1024)
    inside = (f >= FLOOR_BAND[0] * 0.8) & (f <= FLOOR_BAND[1] * 1.25)
    assert pxx[inside].sum() / pxx.sum() > 0.95


def test_probe_touches_one_per_segment_and_windows_inside_segments():
    prog = program(short=True)
    f = probe_touches(prog)
    assert np.count_nonzero(f) == 1 + len(prog.events)
    assert set(f[f != 0]) == {TOUCH_FORCE}
    wins = windows(prog)
    ev = sorted(prog.events.values())
    for _, a, b in wins:
        assert b - a == 400
        # a window never straddles an event and starts 1 s after one
        assert not any(a < k < b for k in ev)
        assert min(a - k for k in ev if k <= a) >= 400


def test_window_power_is_the_variance():
    y = np.concatenate([np.full(400, 3.0), np.sin(np.arange(400))])
    p = window_powers(y, [("a", 0, 400), ("b", 400, 800)])
    assert p[0] == 0.0
    assert abs(p[1] - np.var(np.sin(np.arange(400)))) < 1e-15
