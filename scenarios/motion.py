"""Motion programs: the reference command ``u_ref`` and ``direction`` signal.

A CMM measurement program moves the X carriage between points: the velocity
command steps to the travel speed, holds, and steps back to zero. The
``direction`` signal is what the program knows of the travel: +1 while
moving +X, -1 while moving -X, 0 at rest (from the stop command on).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MotionProgram"]


@dataclass(frozen=True)
class MotionProgram:
    """A sampled motion program.

    Attributes
    ----------
    u_ref : ndarray, shape (n,)
        Reference velocity command at each sample (V).
    direction : ndarray of int, shape (n,)
        Direction signal at each sample (+1, -1, 0).
    events : dict of str to int
        Sample index of each event: ``start(+X)``, ``stop(+X)``,
        ``start(-X)``, ``stop(-X)`` (the first sample with the new command).
    sample_period : float
        Sample period (s).
    text : str
        One-line description.
    """

    u_ref: np.ndarray
    direction: np.ndarray
    events: dict = field(default_factory=dict)
    sample_period: float = 0.0025
    text: str = ""

    def describe(self) -> str:
        return self.text

    @classmethod
    def standard(cls, speed: float = 1.0, move: float = 1.5, rest: float = 1.5, lead: float = 0.25,
                 sample_period: float = 0.0025, short: bool = False) -> "MotionProgram":
        """Rest, a +X move, rest, a -X move, rest (the Table 2 events).

        Parameters
        ----------
        speed : float
            Command amplitude during travel (V); > 0.
        move : float
            Duration of each move (s); long enough for the start vibration to
            decay before the stop (J uses 256 samples = 0.64 s at 400 Hz).
        rest : float
            Rest between and after the moves (s).
        lead : float
            Rest before the first move (s).
        sample_period : float
            Sample period (s).
        short : bool
            Shorter move and rest (for tests): 0.9 s each.
        """
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a positive finite command in V, got {speed!r}")
        if short:
            move, rest = 0.9, 0.9
        for name, value in (("move", move), ("rest", rest), ("lead", lead)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive duration in s, got {value!r}")
        h = sample_period
        n_lead, n_move, n_rest = (int(round(x / h)) for x in (lead, move, rest))
        segments = [(0.0, 0, n_lead), (speed, 1, n_move), (0.0, 0, n_rest),
                    (-speed, -1, n_move), (0.0, 0, n_rest)]
        u_ref = np.concatenate([np.full(n, v) for v, _, n in segments])
        direction = np.concatenate([np.full(n, d, dtype=int) for _, d, n in segments])
        starts = np.cumsum([0] + [n for _, _, n in segments])
        events = {"start(+X)": int(starts[1]), "stop(+X)": int(starts[2]),
                  "start(-X)": int(starts[3]), "stop(-X)": int(starts[4])}
        text = (f"{lead:g} s rest, +X move at {speed:g} V for {move:g} s, {rest:g} s rest, "
                f"-X move at {speed:g} V for {move:g} s, {rest:g} s rest")
        return cls(u_ref=u_ref, direction=direction, events=events, sample_period=h, text=text)
