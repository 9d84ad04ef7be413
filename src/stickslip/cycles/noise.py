"""The white-noise level of a record's sensors, estimated where the bit sticks."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter1d

from stickslip.cycles.phases import stick_mask

ORDER = 4  # fourth differences: a signal smooth on the sampling scale nearly cancels
MIN_WINDOWS = 50  # windows of ORDER + 1 samples needed where the bit sticks
REST_WINDOW = 9  # samples of the running mean that tells a bit at rest from one breaking away


def sensor_noise(record, omega: float) -> tuple[float, float]:
    """Robust white-noise std of a record's bit speed and torque: ``1.4826 MAD`` of the
    fourth differences divided by ``sqrt(70)`` (their variance is 70 sigma^2 for white noise,
    while a signal smooth on the sampling scale nearly cancels).

    The speed's is taken where the bit sticks well below the stick level (true speed ~0).
    The torque's only where the bit is at rest: the speed's running mean over
    ``REST_WINDOW`` samples within two of its standard errors of 0. A bit that breaks away
    creeps first, its torque already shaking at the sampling scale while its speed is still
    far below the stick level (on the reference recipe's records that raised the estimate
    from 30 to 43 N m). Each falls back to the wider set, and to the whole record, where
    fewer than ``MIN_WINDOWS`` windows of five samples are left."""
    w, q = record.bit_speed.values, record.bit_torque.values
    if w.size <= ORDER:
        return 0.0, 0.0
    everywhere = np.ones(max(w.size - ORDER, 0), dtype=bool)
    sticks = _windows(stick_mask(w, omega) & (np.abs(w) < 0.05 * abs(omega)))
    if sticks.sum() < MIN_WINDOWS:
        sticks = everywhere
    speed = difference_noise(np.diff(w, ORDER)[sticks])
    mean = uniform_filter1d(np.asarray(w, float), REST_WINDOW, mode="nearest")
    rest = _windows(_padded(sticks) & (np.abs(mean) < 2.0 * speed / np.sqrt(REST_WINDOW)
                                       + 1e-6 * abs(omega)))
    if rest.sum() < MIN_WINDOWS:
        rest = sticks
    return speed, difference_noise(np.diff(q, ORDER)[rest])


def _windows(mask: np.ndarray) -> np.ndarray:
    """Where ``mask`` holds on all ``ORDER + 1`` samples of a fourth difference's window."""
    n = mask.size - ORDER
    ok = np.ones(max(n, 0), dtype=bool)
    for j in range(ORDER + 1):
        ok &= mask[j:j + n]
    return ok


def _padded(windows: np.ndarray) -> np.ndarray:
    """The samples that some window of ``windows`` covers."""
    out = np.zeros(windows.size + ORDER, dtype=bool)
    for j in range(ORDER + 1):
        out[j:j + windows.size] |= windows
    return out


def difference_noise(d) -> float:
    """White-noise std from fourth differences ``d``: ``1.4826 MAD / sqrt(70)``."""
    mad = 1.4826 * np.median(np.abs(d - np.median(d))) if d.size else 0.0
    return float(mad / np.sqrt(70.0))
