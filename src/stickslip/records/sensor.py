"""The measurement model of a record's channels: simulations seen as the record's sensors saw
the bit.

A record's bit speed and torque are often low-passed by the acquisition (the test rig's bit
speed: its spectrum falls by four decades from 10 to 30 Hz). A low-pass rounds the bit's stop, where
the speed's slope jumps: the filtered speed passes below zero and the breakaway torque's peak is
cut. A model compared with such a record through raw series can match neither. ``[sensor]
cutoff`` names the filter; the comparison report and the calibration pass the simulated series
through it (zero-phase Butterworth, as the record's own processing is assumed to be) before the
record's white sensor noise is added. The campaign store keeps the raw series. One cutoff holds
for both channels. Noise that entered before the record's filter is not modelled: the white-noise
estimate (:mod:`stickslip.cycles.noise`) sees only what is left above it.
"""

from __future__ import annotations

import numpy as np

from stickslip.errors import StickslipError


def low_pass(series, rate: float, cutoff: float | None, order: int = 4, where: str = "[sensor]"):
    """``series`` (..., time) at ``rate`` Hz through a zero-phase Butterworth low-pass of
    ``order`` at ``cutoff`` Hz (None: unchanged). Rows holding NaN stay NaN."""
    x = np.asarray(series, float)
    if cutoff is None:
        return x
    if not cutoff < 0.5 * rate:
        raise StickslipError(f"{where} cutoff must be below half the sampling rate "
                             f"({0.5 * rate:g} Hz), got {cutoff:g} Hz")
    from scipy.signal import butter, sosfiltfilt

    sos = butter(order, cutoff, fs=rate, output="sos")
    flat = x.reshape(-1, x.shape[-1])
    out = np.full_like(flat, np.nan)
    good = np.all(np.isfinite(flat), axis=1)
    shortest = 3 * (2 * sos.shape[0] + 1) + 1
    if good.any() and flat.shape[1] >= shortest:
        out[good] = sosfiltfilt(sos, flat[good], axis=-1)
    elif good.any():
        raise StickslipError(f"{where} cutoff {cutoff:g} Hz: a series of {flat.shape[1]} samples "
                             f"is too short to filter (at least {shortest})")
    return out.reshape(x.shape)


def check_rate(sensor, rate: float, source: str, what: str) -> None:
    """A one-line error naming ``source`` unless the ``[sensor]`` cutoff lies below 0.4 x
    ``rate`` (Hz, ``what`` says whose: a zero-phase Butterworth closer to half the rate is
    distorted by its digital design and no longer the record's filter)."""
    if sensor.cutoff is not None and not sensor.cutoff < 0.4 * rate:
        raise StickslipError(f"{source}: [sensor] cutoff must be below 0.4 x {what} "
                             f"({0.4 * rate:g} Hz), got {sensor.cutoff:g} Hz")


def seen_by_sensor(speed, torque, rate: float, sensor) -> tuple[np.ndarray, np.ndarray]:
    """Bit speed and torque through the ``[sensor]`` settings' filter (none: unchanged)."""
    return (low_pass(speed, rate, sensor.cutoff, sensor.order),
            low_pass(torque, rate, sensor.cutoff, sensor.order))
