"""The measured side of a diagnosis: the record's cycles, slip samples, folds and sensor
noise, and the gap of a simulation to it."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from stickslip.cycles.indicators import cycle_indicators
from stickslip.cycles.noise import difference_noise, sensor_noise
from stickslip.cycles.segmentation import segment, sliding_window_average
from stickslip.errors import StickslipError, check
from stickslip.identify.least_squares import check_samples_per_cycle, check_slip_torque
from stickslip.arrays import runs

DYNAMIC = ("period", "speed_max", "stick_duration", "breakaway_torque")
TRANSIENT = 20.0
FOLDS = 3
SWA_WIDTH = 0.5
NO_STICK_SLIP = 10.0  # the dynamic part (in cycle spreads) of a model without stick-slip
LINE_BAND = (0.5, 10.0)  # Hz: where a periodic component of the slip-torque residual is sought
LINE_WINDOW = 101  # periodogram bins of the local level a line is measured against
HARMONIC_WIDTH = 0.03  # of the cycle frequency: bins this near a harmonic of it are left out
LINE_SHARE = 0.02  # of the band's residual power, at least, in a line that counts
PHASE_BINS = 20  # of a cycle's slip phase: the law's misfit repeats with the cycle, a random torque not
# a residual whose autocorrelation falls below minus this within 5 s holds a periodic forcing
# (a 2 Hz bit bounce: -0.9), not a random torque (an Ornstein-Uhlenbeck one stays above -0.1)
PERIODIC_ACF = 0.3
# a top-speed channel that swings within the cycles (a compliant drive) joins the gap: its
# swing (the median over cycle-long windows of the top speed's std) must exceed its white noise
# by this factor (a window of pure noise: 1 +- 1/sqrt(2 n), n its samples) and be this share of
# the set speed at least
TOP_SWING_NOISE = 1.1
TOP_SWING_SHARE = 0.002
TOP_SWING_PRECISION = 0.1  # of the swing: its spread's floor (the catalogue's drive is one-parameter)


def top_swing(top, window: int) -> np.ndarray:
    """The top speed's std in consecutive windows of ``window`` samples."""
    n = top.size // window
    if n < 1:
        return np.array([])
    return np.std(np.asarray(top[: n * window], float).reshape(n, window), axis=1)


def white_noise(x) -> float:
    """Robust white-noise std of a series from its finite fourth differences."""
    d = np.diff(np.asarray(x, float), 4)
    return difference_noise(d[np.isfinite(d)])


class SlipData(NamedTuple):
    """The record's series the law fits read (speed rad/s, acceleration rad/s^2, torque N m)."""

    speed: np.ndarray
    acceleration: np.ndarray
    torque: np.ndarray
    rate: float


class RecordTarget:
    """A record prepared for diagnosis against ``config``'s drillstring."""

    def __init__(self, record, config, top_speed=None):
        self.record = record
        self.seg = segment(record, omega=top_speed)
        self.omega = self.seg.omega
        self.rate = float(record.attrs.get("sampling_rate", 1 / np.median(np.diff(record.time.values))))
        t = record.time.values
        self.arrays = SlipData(record.bit_speed.values, record.bit_acceleration.values,
                               record.bit_torque.values, self.rate)
        self.cycles = cycle_indicators(t, self.arrays.speed, self.arrays.torque, self.omega)
        n = self.seg.n_cycles
        if n < 2 * FOLDS:
            raise StickslipError(f"{record.attrs.get('source', 'record')}: {n} complete stick-slip "
                                 f"cycles; diagnose needs at least {2 * FOLDS} (its fits are "
                                 "cross-validated over cycles): use a longer record")
        check_samples_per_cycle(self.seg, record)
        self.cycle_of_sample = np.full(t.size, -1)
        for c in range(n):
            self.cycle_of_sample[self.seg.starts[c]:self.seg.starts[c + 1]] = c
        self.slip = (~self.seg.stick) & (self.cycle_of_sample >= 0) & np.isfinite(self.arrays.acceleration)
        check(int(self.slip.sum()) >= 10, "slip samples", int(self.slip.sum()),
              "number at least 10 (the record has too little slip phase to fit a law)")
        check_slip_torque(self.arrays.torque[self.slip], record.attrs.get("source", "record"))
        self.torque_scale = float(np.std(self.arrays.torque[self.slip]))
        self.spread = {k: max(float(np.std(self.cycles[k], ddof=1)), 0.02 * abs(float(np.median(self.cycles[k]))))
                       for k in DYNAMIC}
        self.model = config.modal_model()
        self.duration = float(t[-1] - t[0]) + TRANSIENT
        # the simulations are seen through the record's sensors (as in the report): extremes
        # such as the breakaway torque and the peak speed are biased upward by white noise
        self.noise = sensor_noise(record, self.omega)
        self.top_window = max(int(round(float(np.median(self.cycles["period"])) * self.rate)), 2)
        self.top_noise, self.top_swing = 0.0, None
        if "top_speed" in record and np.all(np.isfinite(record.top_speed.values)):
            top = record.top_speed.values
            swings = top_swing(top, self.top_window)
            self.top_noise = white_noise(top)
            level = float(np.median(swings)) if swings.size >= 2 * FOLDS else 0.0
            if level > max(TOP_SWING_NOISE * self.top_noise, TOP_SWING_SHARE * abs(self.omega)):
                self.top_swing = (level, max(float(np.std(swings, ddof=1)), TOP_SWING_PRECISION * level))

    def residual_structure(self, residual) -> dict:
        """What the size of the gap does not show: a periodic component of the slip-torque
        residual (the largest periodogram bin in :data:`LINE_BAND` over the median of its
        :data:`LINE_WINDOW` neighbours, about ln(bins) / ln 2 ~ 12 for noise: a forcing the
        model lacks; harmonics of the stick-slip cycle are left out, where a law's misfit
        repeats, and a line under :data:`LINE_SHARE` of the band's power counts 1) and a
        drift
        over the record (the t statistic of the slope of the per-cycle mean residual against
        time, its error widened for the cycles' lag-1 correlation: a law that changes along the
        record). NaN where the record is too short."""
        r = np.where(self.slip & np.isfinite(residual), residual, 0.0)
        r[self.slip] -= np.mean(r[self.slip])
        freq = np.fft.rfftfreq(r.size, 1.0 / self.rate)
        power = np.abs(np.fft.rfft(r)) ** 2
        band = (freq >= LINE_BAND[0]) & (freq <= min(LINE_BAND[1], 0.45 * self.rate))
        line_ratio, line_hz = np.nan, np.nan
        if band.sum() >= 4 * LINE_WINDOW:
            from scipy.ndimage import median_filter

            # each bin against the median of its neighbours: a line, not a coloured spectrum
            # (a correlated torque fluctuation leaves a red residual)
            level = median_filter(power, size=LINE_WINDOW, mode="nearest")[band]
            ratio = np.where(level > 0, power[band] / np.where(level > 0, level, 1.0), 0.0)
            # a line at a harmonic of the stick-slip cycle is the law's misfit repeating with
            # the cycle (frictional memory leaves such lines), not a forcing: left out
            # (a fixed window: the misfit's lines sit on the harmonics to 0.1 % on the confusion
            # records; a window grown with the cycles' spread covered whole bands on irregular
            # records and hid a 2 Hz forcing)
            cycle = 1.0 / float(np.median(self.cycles["period"]))
            near = np.abs(freq[band] - cycle * np.round(freq[band] / cycle))
            ratio[near < max(3.0 * (freq[1] - freq[0]), HARMONIC_WIDTH * cycle)] = 0.0
            # and a line must carry a share of the band's power: on a long record a minute one
            # stands out of its neighbours' median (the strongest of the 20 highest that does)
            index, total = np.flatnonzero(band), float(np.sum(power[band]))
            line_ratio, line_hz = 1.0, float(freq[band][int(np.argmax(ratio))])
            for peak in np.argsort(ratio)[::-1][:20]:
                at = index[peak]
                if np.sum(power[at - 2:at + 3]) >= LINE_SHARE * total:
                    line_ratio, line_hz = float(ratio[peak]), float(freq[at])
                    break
        means, times = [], []
        for c in range(self.seg.n_cycles):
            sel = self.slip & (self.cycle_of_sample == c) & np.isfinite(residual)
            if sel.sum() >= 3:
                means.append(float(np.mean(residual[sel])))
                times.append(float(np.mean(np.flatnonzero(sel))) / self.rate)
        trend_t = np.nan
        if len(means) >= 6:
            x, y = np.asarray(times) - np.mean(times), np.asarray(means)
            slope = float(x @ (y - y.mean()) / (x @ x))
            e = y - y.mean() - slope * x
            se = np.sqrt(float(e @ e) / (y.size - 2) / float(x @ x))
            # cycles that remember each other (a slow fluctuation): fewer independent ones
            rho = float(e[1:] @ e[:-1] / (e @ e)) if e @ e > 0 else 0.0
            if rho > 0:
                se *= np.sqrt((1 + min(rho, 0.99)) / (1 - min(rho, 0.99)))
            trend_t = float(slope / se) if se > 0 else (0.0 if slope == 0 else np.inf)
        return {"line_hz": line_hz, "line_ratio": line_ratio, "trend_t": trend_t}

    def fluctuation(self, residual) -> tuple[float, float]:
        """(relative std, correlation time s) of the random torque a model whose law leaves
        ``residual`` (law - measured torque, every sample) would need: the slip-phase residual
        relative to the law, less its mean at each phase of the cycles' slip (what repeats with
        the cycle is the law's misfit, not a random torque), its variance less the sensor
        noise's; the correlation time the e-folding lag of its autocorrelation within slip
        runs. (0, 0) where nothing is left above the noise, or where the autocorrelation swings
        below -:data:`PERIODIC_ACF` (a periodic forcing, which the residual's line test judges)."""
        law = residual + self.arrays.torque
        ok = self.slip & np.isfinite(residual) & (np.abs(law) > 0)
        rel = np.where(ok, -residual / np.where(ok, law, 1.0), 0.0)
        phase = np.full(rel.size, -1)
        for c in range(self.seg.n_cycles):
            idx = np.flatnonzero(ok & (self.cycle_of_sample == c))
            phase[idx] = (PHASE_BINS * np.arange(idx.size)) // max(idx.size, 1)
        for b in range(PHASE_BINS):
            sel = phase == b
            if sel.sum() >= 2:
                rel[sel] -= np.mean(rel[sel])
        ok &= phase >= 0
        noise = float(np.mean((self.noise[1] / law[ok]) ** 2)) if ok.any() else 0.0
        excess = float(np.mean(rel[ok] ** 2)) - noise if ok.sum() > PHASE_BINS else 0.0
        if excess <= 0:
            return 0.0, 0.0
        lags = int(max(2, 5.0 * self.rate))  # up to 5 s
        acf, counts = np.zeros(lags), np.zeros(lags)
        for a, b in zip(*runs(ok)):
            x = rel[a:b]
            for k in range(min(lags, x.size)):
                acf[k] += float(x[:x.size - k] @ x[k:])
                counts[k] += x.size - k
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = acf / counts / excess  # the white noise only in lag 0
        rho[0] = 1.0
        well_counted = counts >= 0.25 * counts[0]  # lags longer than most slip runs are noise
        if np.nanmin(rho[well_counted]) < -PERIODIC_ACF:  # it swings: a forcing, not a random torque
            return 0.0, 0.0
        below = np.flatnonzero(~(rho >= np.exp(-1.0)))
        k = int(below[0]) if below.size else lags - 1
        frac = 0.0
        if below.size and rho[k - 1] > 0 and rho[k] > 0:
            frac = (np.log(rho[k - 1]) + 1.0) / (np.log(rho[k - 1]) - np.log(rho[k]))
        return float(np.sqrt(excess)), float(max(k - 1 + frac, 0.5) / self.rate)

    def fold_masks(self, fold):
        cycles = np.arange(self.seg.n_cycles)
        held = cycles % FOLDS == fold
        in_held = np.isin(self.cycle_of_sample, cycles[held])
        return (self.slip & ~in_held & (self.cycle_of_sample >= 0), self.slip & in_held, ~held, held)

    def gap(self, sim, residual, sample_mask, cycle_mask):
        """The gap of simulation ``sim`` (None: diverged) and the law ``residual`` on the
        samples and cycles of the masks, and its parts."""
        law_part = float(np.sqrt(np.mean(residual[sample_mask] ** 2))) / self.torque_scale
        parts = {"law": law_part}
        if sim is None:  # diverged: as far as a model can be
            far = {**parts, **{k: NO_STICK_SLIP for k in DYNAMIC}, "swa": NO_STICK_SLIP}
            if self.top_swing is not None:
                far["top_swing"] = NO_STICK_SLIP
            return NO_STICK_SLIP, far
        for k in DYNAMIC:
            if sim["cycles"]["period"].size < 2:  # the model does not stick and slip at all
                parts[k] = NO_STICK_SLIP
            else:
                parts[k] = float((np.median(sim["cycles"][k]) - np.median(self.cycles[k][cycle_mask]))
                                 / self.spread[k])
        w, t = self.arrays.speed, self.arrays.torque
        sel = np.isin(self.cycle_of_sample, np.nonzero(cycle_mask)[0])
        grid = np.arange(0.25 * self.omega, np.percentile(w[sel], 99), SWA_WIDTH)
        _, m_meas, _ = sliding_window_average(w[sel], t[sel], SWA_WIDTH, grid=grid, min_count=3)
        _, m_sim, _ = sliding_window_average(sim["speed"], sim["torque"], SWA_WIDTH, grid=grid,
                                             min_count=3)
        both = np.isfinite(m_meas) & np.isfinite(m_sim)
        parts["swa"] = (float(np.sqrt(np.mean((m_meas[both] - m_sim[both]) ** 2))) / self.torque_scale
                        if both.any() else 1.0)
        if self.top_swing is not None:  # a compliant drive's record: its top speed swings
            level, spread = self.top_swing
            swings = top_swing(sim["top_speed"], self.top_window)
            parts["top_swing"] = (float((np.median(swings) - level) / spread) if swings.size
                                  else NO_STICK_SLIP)
        values = np.array(list(parts.values()))
        return float(np.sqrt(np.mean(values**2))), parts
