"""The white-noise level of a record's sensors, estimated where the bit sticks."""

from __future__ import annotations

import numpy as np

from stickslip.cycles.phases import stick_mask


def sensor_noise(record, omega: float) -> tuple[float, float]:
    """Robust white-noise std of a record's bit speed and torque: ``1.4826 MAD`` of the
    fourth differences divided by ``sqrt(70)`` (their variance is 70 sigma^2 for white noise,
    while a signal smooth on the sampling scale nearly cancels), taken where the bit sticks
    well below the stick level (true speed ~0) when at least 50 such runs of five samples
    exist, else over the whole record."""
    w, q = record.bit_speed.values, record.bit_torque.values
    inner = stick_mask(w, omega) & (np.abs(w) < 0.05 * abs(omega))
    order = 4
    n = w.size - order
    ok = np.ones(max(n, 0), dtype=bool)
    for j in range(order + 1):
        ok &= inner[j:j + n]
    if ok.sum() < 50:
        ok = np.ones(max(n, 0), dtype=bool)
    return (difference_noise(np.diff(w, order)[ok]), difference_noise(np.diff(q, order)[ok]))


def difference_noise(d) -> float:
    """White-noise std from fourth differences ``d``: ``1.4826 MAD / sqrt(70)``."""
    mad = 1.4826 * np.median(np.abs(d - np.median(d))) if d.size else 0.0
    return float(mad / np.sqrt(70.0))
