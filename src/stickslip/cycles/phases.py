"""Stick and slip phases of a bit-speed series (NumPy only: imported by campaign workers)."""

from __future__ import annotations

import numpy as np

from stickslip.errors import check


def stick_mask(speed: np.ndarray, omega: float, stick_level: float = 0.05,
               slip_level: float = 0.25) -> np.ndarray:
    """True where the bit sticks (Schmitt trigger on ``speed / omega``)."""
    check(0 <= stick_level < slip_level, "stick_level", stick_level,
          f"be >= 0 and < slip_level ({slip_level})")
    low, high = stick_level * abs(omega), slip_level * abs(omega)
    state = np.full(speed.size, -1, dtype=np.int8)  # -1 undecided, 1 stick, 0 slip
    state[speed < low] = 1
    state[speed > high] = 0
    # hold the last decided state through the band between the two levels
    decided = np.nonzero(state >= 0)[0]
    if decided.size == 0:
        return np.zeros(speed.size, dtype=bool)
    index = np.maximum.accumulate(np.where(state >= 0, np.arange(speed.size), 0))
    held = state[index]
    held[: decided[0]] = state[decided[0]]
    return held == 1
