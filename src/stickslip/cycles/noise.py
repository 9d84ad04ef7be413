"""The white-noise level of a record's sensors, estimated where the bit sticks."""

from __future__ import annotations

import warnings
from math import comb

import numpy as np
from scipy.ndimage import convolve1d

from stickslip.cycles.phases import stick_mask

ORDER = 4  # fourth differences: a signal smooth on the sampling scale nearly cancels
CHECK_ORDER = 6  # sixth differences: where they read much less, the signal is not smooth
SMOOTH_RATIO = 1.2  # the fourth differences' estimate above this x the sixth's: signal in it
MATERIAL = 0.002  # ... said where the estimate is above this x the top speed / the median torque
MIN_WINDOWS = 50  # windows of ORDER + 1 samples needed where the bit sticks
REST_SECONDS = 0.18  # the running mean that tells a bit at rest from one breaking away (>= 3 samples)


def sensor_noise(record, omega: float) -> tuple[float, float]:
    """Robust white-noise std of a record's bit speed and torque: ``1.4826 MAD`` of the
    fourth differences divided by ``sqrt(70)`` (their variance is 70 sigma^2 for white noise,
    while a signal smooth on the sampling scale nearly cancels).

    The windows are chosen on the speed's running mean over ``REST_SECONDS``, not on each
    sample's reading (choosing on the noisy value itself would cut the noise's tails). The
    speed's is taken where that mean lies well below the stick level. The torque's only where
    the bit is at rest: the mean within two of its standard errors of the speed's rest level
    (the mode of the mean in the stick, so that a sensor's offset does not read as motion). A
    bit that breaks away creeps first, its torque already shaking at the sampling scale while
    its speed is still far below the stick level (on the reference recipe's records that
    raised the estimate from 30 to 43 N m). Each falls back to the wider set, and to the whole
    record, where fewer than ``MIN_WINDOWS`` windows of five samples are left, and says so in
    a ``UserWarning``; so it does where the sixth differences read much less than the fourth
    (the signal is not smooth over five samples: a record sampled too slowly, or noise that a
    filter has coloured), each only where the estimate is not negligible (``MATERIAL``)."""
    w = np.asarray(record.bit_speed.values, float)
    q = np.asarray(record.bit_torque.values, float)
    if w.size <= CHECK_ORDER:
        return 0.0, 0.0
    name = record.attrs.get("source", "the record")
    from stickslip.records.read import sampling_rate

    rate = sampling_rate(record)
    span = max(3, int(round(REST_SECONDS * rate)) if np.isfinite(rate) else 3)
    span += span % 2 == 0
    mean = _running_mean(w, span)
    everywhere = np.ones(w.size, dtype=bool)
    stick = stick_mask(mean, omega) & (np.abs(mean) < 0.05 * abs(omega)) & np.isfinite(w)
    stick &= ~_glitched(w, rate) & ~_glitched(q, rate)  # a spike spoils five differences
    fallback = []
    if _windows(stick, ORDER).sum() < MIN_WINDOWS:
        stick = everywhere
        fallback.append("the bit sticks nowhere long enough (taken over the whole record)")
    speed = difference_noise(np.diff(w, ORDER)[_windows(stick, ORDER)])
    standard_error = speed / np.sqrt(span)
    level = _rest_level(mean[stick], standard_error)
    rest = stick & (np.abs(mean - level) < 2.0 * standard_error + 1e-6 * abs(omega))
    if _windows(rest, ORDER).sum() < MIN_WINDOWS:
        rest = stick
        if not fallback:
            fallback.append("the bit is at rest too briefly (taken over the whole stick, with "
                            "the breakaway's creep)")
    torque = difference_noise(np.diff(q, ORDER)[_windows(rest, ORDER)])
    torque_level = float(np.nanmedian(np.abs(q)))
    _warn_if_unsure(name, rate, fallback, {
        "speed": (speed, _check(w, stick), "rad/s", abs(omega)),
        "torque": (torque, _check(q, rest), "N m", torque_level)})
    return speed, torque


def _glitched(x: np.ndarray, rate: float) -> np.ndarray:
    """The samples the loader's glitch detector flags (spikes, stuck and garbage stretches;
    the torque's peaks at the bit's arrests too, which are signal, not noise)."""
    from stickslip.records.read import detect_glitches

    if not np.isfinite(rate) or not np.any(np.isfinite(x)):
        return np.zeros(x.size, dtype=bool)
    return detect_glitches(np.where(np.isfinite(x), x, np.nanmedian(x)), rate)["mask"]


def _running_mean(x: np.ndarray, span: int) -> np.ndarray:
    """The mean of the finite samples within ``span`` (odd) of each (NaN where none is); a
    direct sum a window, so that one huge glitch does not spoil the rest as a running sum's
    rounding would."""
    finite = np.isfinite(x)
    weights = np.ones(span)
    with np.errstate(all="ignore"):
        total = convolve1d(np.where(finite, x, 0.0), weights, mode="nearest")
        count = convolve1d(finite.astype(float), weights, mode="nearest")
        return np.where(count > 0, total / np.maximum(count, 1.0), np.nan)


def _rest_level(mean: np.ndarray, standard_error: float) -> float:
    """The speed's level at rest: the mode of its running mean (a histogram of bins of half a
    standard error, then the median within one of the fullest bin), which the creep of a
    breakaway, all to one side, does not move as it does the median."""
    mean = mean[np.isfinite(mean)]
    if mean.size == 0:
        return 0.0
    lo, hi = (float(v) for v in np.percentile(mean, [0.5, 99.5]))  # a glitch's few do not set it
    mean = mean[(mean >= lo) & (mean <= hi)]
    width = max(0.5 * standard_error, 1e-12 * max(abs(lo), abs(hi), 1.0))
    bins = min(max(int(np.ceil((hi - lo) / width)), 1), 100_000)
    counts, edges = np.histogram(mean, bins=bins, range=(lo, hi + width))
    peak = 0.5 * (edges[np.argmax(counts)] + edges[np.argmax(counts) + 1])
    near = mean[np.abs(mean - peak) <= max(standard_error, width)]
    return float(np.median(near)) if near.size else peak


def _check(x: np.ndarray, mask: np.ndarray) -> float:
    """The white-noise std from the sixth differences over ``mask``."""
    return difference_noise(np.diff(x, CHECK_ORDER)[_windows(mask, CHECK_ORDER)], CHECK_ORDER)


def _warn_if_unsure(name, rate, fallback, estimates) -> None:
    where = f"{name} at {rate:.3g} Hz"
    material = {what: fourth > MATERIAL * level for what, (fourth, _, _, level) in estimates.items()}
    for what, (fourth, sixth, unit, _) in estimates.items():
        if material[what] and sixth > 0 and fourth > SMOOTH_RATIO * sixth:
            warnings.warn(f"the {what}'s white-noise estimate of {where} holds signal: "
                          f"{fourth:.3g} {unit} from fourth differences, {sixth:.3g} from sixth "
                          "(the signal is not smooth over five samples; a faster record, or a "
                          "known noise level, is needed for a true one)", UserWarning, stacklevel=3)
    if fallback and material["torque"]:
        what = "torque's white-noise estimate" if "rest" in fallback[0] else \
            "white-noise estimates (speed and torque)"
        warnings.warn(f"the {what} of {where} may hold signal: {fallback[0]}", UserWarning,
                      stacklevel=3)


def _windows(mask: np.ndarray, order: int) -> np.ndarray:
    """Where ``mask`` holds on all ``order + 1`` samples of a difference's window."""
    n = mask.size - order
    ok = np.ones(max(n, 0), dtype=bool)
    for j in range(order + 1):
        ok &= mask[j:j + n]
    return ok


def difference_noise(d, order: int = ORDER) -> float:
    """White-noise std from differences ``d`` of ``order``: ``1.4826 MAD / sqrt(C(2 order,
    order))`` (``sqrt(70)`` for the fourth); non-finite differences left out."""
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    mad = 1.4826 * np.median(np.abs(d - np.median(d))) if d.size else 0.0
    return float(mad / np.sqrt(comb(2 * order, order)))
