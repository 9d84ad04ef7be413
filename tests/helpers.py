"""Small independent measurements used by several tests."""

import numpy as np


def upward_crossing_periods(time, speed, level):
    """Times between successive upward crossings of ``level`` (linear interpolation)."""
    x = np.asarray(speed) - level
    i = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    t = time[i] - x[i] * (time[i + 1] - time[i]) / (x[i + 1] - x[i])
    return np.diff(t)
