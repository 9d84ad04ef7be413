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


MIN_CUTOFF_SHARE = 1e-5  # of the rate: below it the digital Butterworth loses its accuracy
# (a tone at a fifth of the cutoff, order 8: 5e-6 relative error at 1e-5 and 1e-4, 2e-3 at 1e-6)
EDGE_PERIODS = 3.0  # the series is extended by this many 1/cutoff at each end before filtering
CYCLE_FACTOR = 2.0  # the cutoff must exceed this x the record's stick-slip frequency


def _checked(rate, cutoff, order, where):
    """The filter's arguments, or a one-line error naming the bad one."""
    def number(value, name, unit):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not np.isfinite(value) or not value > 0:
            raise StickslipError(f"{where} {name} must be a finite number > 0 {unit}, got {value!r}")
        return float(value)

    rate, cutoff = number(rate, "sampling rate", "Hz"), number(cutoff, "cutoff", "Hz")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 8:
        raise StickslipError(f"{where} order must be an integer in 1..8, got {order!r}")
    if not cutoff < 0.5 * rate:
        raise StickslipError(f"{where} cutoff must be below half the sampling rate "
                             f"({0.5 * rate:.10g} Hz), got {cutoff:.10g} Hz")
    if not cutoff >= MIN_CUTOFF_SHARE * rate:
        raise StickslipError(f"{where} cutoff must be at least {MIN_CUTOFF_SHARE:g} x the sampling "
                             f"rate ({MIN_CUTOFF_SHARE * rate:.4g} Hz; below it the digital filter "
                             f"is not accurate), got {cutoff:.4g} Hz")
    return rate, cutoff, int(order)


def low_pass(series, rate: float, cutoff: float | None, order: int = 4, where: str = "[sensor]",
             what: str = "a series"):
    """``series`` (..., time) at ``rate`` Hz through a zero-phase Butterworth low-pass of
    ``order`` at ``cutoff`` Hz (None: unchanged). A row holding any NaN or inf comes back all
    NaN (a failed realization); ``what`` names the series in the error of one too short."""
    x = np.asarray(series, float)
    if cutoff is None:
        return x
    rate, cutoff, order = _checked(rate, cutoff, order, where)
    if x.ndim == 0:
        raise StickslipError(f"{where} cutoff {cutoff:g} Hz: {what} must be an array over time, "
                             f"got a single value")
    from scipy.signal import butter, sosfiltfilt

    sos = butter(order, cutoff, fs=rate, output="sos")
    shortest = 3 * (2 * sos.shape[0] + 1) + 1
    if x.shape[-1] < shortest:
        raise StickslipError(f"{where} cutoff {cutoff:g} Hz: {what} of {x.shape[-1]} samples "
                             f"is too short to filter (at least {shortest})")
    if x.size == 0:
        return x.copy()
    flat = x.reshape(-1, x.shape[-1])
    out = np.full_like(flat, np.nan)
    good = np.all(np.isfinite(flat), axis=1)
    if good.any():
        # the record was cut from a longer filtered stream; a series that ends here is extended
        # (odd reflection) over EDGE_PERIODS / cutoff, not scipy's 3 x the order's samples: on the
        # 50 Hz reference record at 0.5 Hz its last second moves 0.44 rad/s instead of 4.7
        pad = min(x.shape[-1] - 1, int(np.ceil(EDGE_PERIODS * rate / cutoff)))
        out[good] = sosfiltfilt(sos, flat[good], axis=-1, padlen=max(pad, shortest - 1))
    return out.reshape(x.shape)


def check_rate(sensor, rate: float, source: str, what: str, period: float | None = None,
               record: str = "the record", filtered_at_rate: bool = True) -> None:
    """A one-line error naming ``source`` unless the ``[sensor]`` cutoff lies below 0.4 x
    ``rate`` (Hz, ``what`` says whose: a zero-phase Butterworth closer to half the rate is
    distorted by its digital design and no longer the record's filter) and, when the
    simulations are filtered at this rate (``filtered_at_rate``), above
    :data:`MIN_CUTOFF_SHARE` x ``rate``; with ``record``'s median ``period`` (s), also above
    :data:`CYCLE_FACTOR` x its stick-slip frequency (a lower cutoff erases the very cycle that
    the comparison reads)."""
    cutoff = sensor.cutoff
    if cutoff is None:
        return
    if not cutoff < 0.4 * rate:
        raise StickslipError(f"{source}: [sensor] cutoff must be below 0.4 x {what} "
                             f"({0.4 * rate:.10g} Hz), got {cutoff:.10g} Hz")
    if filtered_at_rate and not cutoff >= MIN_CUTOFF_SHARE * rate:
        raise StickslipError(f"{source}: [sensor] cutoff must be at least {MIN_CUTOFF_SHARE:g} x "
                             f"{what} ({MIN_CUTOFF_SHARE * rate:.4g} Hz; below it the digital "
                             f"filter is not accurate), got {cutoff:.4g} Hz")
    if period is not None and np.isfinite(period) and period > 0 \
            and not cutoff > CYCLE_FACTOR / period:
        raise StickslipError(f"{source}: [sensor] cutoff must be above {CYCLE_FACTOR:g} x the "
                             f"stick-slip frequency of {record} ({CYCLE_FACTOR / period:.4g} Hz: its "
                             f"median period is {period:.4g} s; a lower cutoff erases the cycle), "
                             f"got {cutoff:.4g} Hz")


def seen_by_sensor(speed, torque, rate: float, sensor, where: str = "[sensor]",
                   what: str = "a series") -> tuple[np.ndarray, np.ndarray]:
    """Bit speed and torque through the ``[sensor]`` settings' filter (none: unchanged)."""
    if sensor is not None and not hasattr(sensor, "cutoff"):
        raise StickslipError(f"{where} sensor must be a config's sensor settings "
                             f"(config.sensor) or None, got {type(sensor).__name__}")
    cutoff, order = getattr(sensor, "cutoff", None), getattr(sensor, "order", 4)
    return (low_pass(speed, rate, cutoff, order, where, what),
            low_pass(torque, rate, cutoff, order, where, what))
