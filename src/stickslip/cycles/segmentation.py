"""Stick/slip segmentation, stick-slip cycles on regular grids, sliding-window statistics.

Segmentation is a Schmitt trigger on the bit speed relative to the top speed Omega: the bit
*sticks* when its speed falls below ``stick_level * Omega`` and *slips* again only when it
rises above ``slip_level * Omega`` (defaults 0.05 and 0.25), so noise near zero speed cannot
split a cycle. A cycle runs from one breakaway (stick -> slip) to the next; the parts of
the record before the first and after the last breakaway are incomplete and dropped, as
the seed does. Omega is the median of the record's ``top_speed`` outside glitches, or,
without that channel, the mean bit speed (the mean speeds of top and bit agree when the
twist of the string does not drift).

References
----------
.. [1] Seed paper, Sect. 5 and Figs. 3-4: cycles on a regular grid of 395 records over
   [0, 7.9] s at 50 Hz and the sliding-window average in the bit-speed domain (0.01 rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from stickslip.errors import StickslipError, check
from stickslip.arrays import transitions
from stickslip.cycles.phases import stick_mask
from stickslip.records.read import RECORD_ATTRS


def reference_speed(record: xr.Dataset) -> float:
    """Omega (rad/s) of a record: the median top speed (robust to glitches, which are a
    minority), or the mean bit speed without that channel; a one-line error where it is not
    > 0."""
    omega, what = float("nan"), "the mean of its bit_speed column"
    if "top_speed" in record:
        top = record.top_speed.values
        top = top[np.isfinite(top)]
        if top.size:
            omega, what = float(np.median(top)), "the median of its top_speed column"
    if not np.isfinite(omega):
        omega = float(np.nanmean(record.bit_speed.values))
    if not (np.isfinite(omega) and omega > 0):
        raise StickslipError(f"{record.attrs.get('source', 'record')}: the top speed, {what}, must "
                             f"be > 0 rad/s, got {omega:.6g}; pass --top-speed")
    return omega


@dataclass(frozen=True)
class Segmentation:
    """Cycle boundaries of a record: sample indices of the breakaways (``starts``), the stick
    onsets inside each cycle (``stick_onsets``), the stick mask and the reference speed."""

    starts: np.ndarray
    stick_onsets: np.ndarray
    stick: np.ndarray
    omega: float
    rate: float
    time: np.ndarray

    @property
    def n_cycles(self) -> int:
        return max(self.starts.size - 1, 0)

    @property
    def periods(self) -> np.ndarray:
        return np.diff(self.time[self.starts])

    @property
    def stick_durations(self) -> np.ndarray:
        return (self.time[self.starts[1:]] - self.time[self.stick_onsets])


STUCK_FRACTION = 0.8  # a record stuck this much of its time with too few cycles: said so


def segment(record: xr.Dataset, *, omega: float | None = None, stick_level: float = 0.05,
            slip_level: float = 0.25, min_cycles: int = 2) -> Segmentation:
    """Find the stick-slip cycles of ``record`` (see module doc).

    Raises
    ------
    StickslipError
        When fewer than ``min_cycles`` complete cycles are found (the record is too short or
        shows no stick-slip).
    """
    speed = record.bit_speed.values
    time = record.time.values
    source = record.attrs.get("source", "record")
    if omega is not None:
        omega = float(omega)
        check(np.isfinite(omega) and omega > 0, "top speed (--top-speed)", omega,
              "be a finite number > 0 rad/s")
    else:
        omega = reference_speed(record)
    for name, level in (("stick_level", stick_level), ("slip_level", slip_level)):
        check(np.isfinite(level) and 0 <= level <= 1, name, level,
              "be a fraction of the top speed in [0, 1]")
    stick = stick_mask(speed, omega, stick_level, slip_level)
    breakaways, onsets = transitions(stick)  # stick -> slip, slip -> stick
    if not stick.any():
        raise StickslipError(f"{source}: no stick-slip: the bit speed never falls below "
                             f"{stick_level * omega:.3g} rad/s (stick level {stick_level:g} x the top "
                             f"speed {omega:.3g} rad/s; its least is {np.nanmin(speed):.3g}): the "
                             "record has no cycles to cut")
    if stick.mean() > STUCK_FRACTION and breakaways.size - 1 < min_cycles:
        raise StickslipError(f"{source}: the bit is stuck {100 * stick.mean():.0f} % of the record "
                             f"(below {stick_level * omega:.3g} rad/s) and breaks away "
                             f"{breakaways.size} time{'s' if breakaways.size != 1 else ''}: fewer "
                             f"than {min_cycles} complete stick-slip cycles to cut")
    if breakaways.size - 1 < min_cycles:
        raise StickslipError(f"{source}: too short: {max(breakaways.size - 1, 0)} complete "
                             f"stick-slip cycles found, need at least {min_cycles} (top speed "
                             f"{omega:.3g} rad/s, stick below {stick_level * omega:.3g} rad/s)")
    # the stick onset inside each cycle: the last slip -> stick change before the next breakaway
    pos = np.searchsorted(onsets, breakaways[1:]) - 1
    stick_onsets = onsets[np.clip(pos, 0, None)]
    return Segmentation(starts=breakaways, stick_onsets=stick_onsets, stick=stick, omega=omega,
                        rate=float(record.attrs.get("sampling_rate", 1 / np.median(np.diff(time)))),
                        time=time)


def cycle_grids(record: xr.Dataset, seg: Segmentation, *, duration: float | None = None,
                phase_points: int = 200,
                variables=("bit_speed", "bit_torque", "bit_acceleration")) -> xr.Dataset:
    """Cycles on the seed's regular grid and on a phase-normalised grid.

    ``cycle_time`` runs from 0 at the breakaway at the sampling interval up to ``duration``
    (default: the longest cycle), NaN past a cycle's end; ``phase`` runs over [0, 1) of each
    cycle with ``phase_points`` points (linear interpolation).
    """
    rate = seg.rate
    periods = seg.periods
    if duration is not None:
        span = 2.0 * float(seg.time[-1] - seg.time[0])  # bounds the grid's memory
        check(np.isfinite(duration) and 1.0 / rate <= duration <= span, "cycle_duration",
              duration, f"be a finite number in [{1.0 / rate:.3g}, {span:.6g}] s (one "
              "sample to twice the record's length)")
    duration = float(periods.max()) if duration is None else float(duration)
    n_time = int(np.floor(duration * rate + 1e-9))
    cycle_time = np.arange(n_time) / rate
    phase = np.arange(phase_points) / phase_points
    time = seg.time
    out = {}
    for name in variables:
        values = record[name].values
        on_time = np.full((seg.n_cycles, n_time), np.nan)
        on_phase = np.empty((seg.n_cycles, phase_points))
        for c in range(seg.n_cycles):
            a, b = seg.starts[c], seg.starts[c + 1]
            length = min(b - a, n_time)
            on_time[c, :length] = values[a:a + length]
            local = time[a:b + 1] - time[a]
            on_phase[c] = np.interp(phase * periods[c], local, values[a:b + 1])
        attrs = RECORD_ATTRS.get(name, {})
        out[name] = (("cycle", "cycle_time"), on_time, attrs)
        out[f"{name}_phase"] = (("cycle", "phase"), on_phase, attrs)
    out["period"] = ("cycle", periods, {"units": "s", "long_name": "stick-slip period"})
    out["stick_duration"] = ("cycle", seg.stick_durations, {"units": "s",
                                                             "long_name": "stick-phase duration"})
    out["start_time"] = ("cycle", time[seg.starts[:-1]], {"units": "s",
                                                           "long_name": "breakaway time"})
    return xr.Dataset(out, coords={
        "cycle": ("cycle", np.arange(seg.n_cycles, dtype=np.int32)),
        "cycle_time": ("cycle_time", cycle_time, {"units": "s",
                                                   "long_name": "time since the cycle start"}),
        "phase": ("phase", phase, {"units": "1", "long_name": "fraction of the cycle"})},
        attrs={"omega": seg.omega, "sampling_rate": rate,
               "source": record.attrs.get("source", "")})


def sliding_window_average(speed, values, width: float = 0.01, grid=None, min_count: int = 1):
    """Sliding-window average (SWA) of ``values`` in the bit-speed domain, O(n log n).

    At each grid speed s, the mean of ``values`` over the samples with
    ``|speed - s| <= width / 2`` (seed Figs. 3-4, width 0.01 rad/s). One sort, cumulative sums
    and two binary searches per grid point.

    Parameters
    ----------
    speed, values : ndarray, shape (n,)
        Bit speed (rad/s) and the quantity to average (torque, acceleration, ...).
    width : float
        Window width in rad/s.
    grid : ndarray, optional
        Speeds at which to evaluate (default: from min to max speed in steps of ``width``).
    min_count : int
        Grid points with fewer samples in their window get NaN.

    Returns
    -------
    grid, mean, count : ndarray
    """
    check(width > 0, "width", width, "be > 0 rad/s")
    speed = np.asarray(speed, float).ravel()
    values = np.asarray(values, float).ravel()
    ok = np.isfinite(speed) & np.isfinite(values)
    speed, values = speed[ok], values[ok]
    order = np.argsort(speed, kind="stable")
    s, v = speed[order], values[order]
    if grid is None:
        grid = np.arange(s[0], s[-1] + width / 2, width) if s.size else np.array([])
    grid = np.asarray(grid, float)
    csum = np.concatenate([[0.0], np.cumsum(v)])
    lo = np.searchsorted(s, grid - width / 2, side="left")
    hi = np.searchsorted(s, grid + width / 2, side="right")
    count = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count >= min_count, (csum[hi] - csum[lo]) / count, np.nan)
    return grid, mean, count


def swa_at(speed, values, width: float = 0.01):
    """The SWA curve evaluated at each sample's own speed (for fluctuations about it)."""
    grid, mean, _ = sliding_window_average(speed, values, width)
    return np.interp(speed, grid[np.isfinite(mean)], mean[np.isfinite(mean)])


def cycle_statistics(cycles: xr.Dataset, quantiles=(0.025, 0.5, 0.975), swa_width: float = 0.01,
                     covariance_points: int = 400, slip_level: float = 0.25) -> xr.Dataset:
    """Statistics across cycles on the cycle grid.

    Mean, standard deviation and quantiles over ``cycle`` of speed, torque and acceleration
    at each ``cycle_time``; the torque fluctuation (torque minus its SWA at the sample's speed,
    taken over all cycles) and its covariance and correlation between cycle times (the seed
    notes these fluctuations are correlated), on at most ``covariance_points`` evenly spaced
    cycle times where every cycle has data (the seed's grid has 395). The relative
    fluctuation (fluctuation / SWA torque) is kept on the slip phase only (speed above
    ``slip_level`` times the top speed), where the torque is the law's.
    """
    out = {}
    for name in ("bit_speed", "bit_torque", "bit_acceleration"):
        if name not in cycles:
            continue
        da = cycles[name]
        attrs = da.attrs
        out[f"{name}_mean"] = da.mean("cycle", skipna=True).assign_attrs(attrs)
        out[f"{name}_std"] = da.std("cycle", skipna=True, ddof=1).assign_attrs(attrs)
        out[f"{name}_quantile"] = da.quantile(list(quantiles), dim="cycle", skipna=True).assign_attrs(attrs)
    speed = cycles.bit_speed.values
    torque = cycles.bit_torque.values
    ok = np.isfinite(speed) & np.isfinite(torque)
    fluct = np.full(speed.shape, np.nan)
    mean_torque = swa_at(speed[ok], torque[ok], swa_width)
    fluct[ok] = torque[ok] - mean_torque
    relative = np.full(speed.shape, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        relative[ok] = fluct[ok] / mean_torque
    # in the stick phase the torque is set by the string, not the law: no relative fluctuation
    omega = cycles.attrs.get("omega", np.nanmean(speed))
    relative[~(speed > slip_level * omega)] = np.nan
    # covariance over cycles at each pair of cycle times, where all cycles have data
    full = np.all(np.isfinite(fluct), axis=0)
    columns = np.nonzero(full)[0]
    if columns.size > covariance_points:
        columns = columns[np.linspace(0, columns.size - 1, covariance_points).round().astype(int)]
    full = np.zeros_like(full)
    full[columns] = True
    f = fluct[:, full]
    n_full = int(full.sum())
    if f.shape[0] >= 2 and n_full >= 2:
        cov = np.cov(f, rowvar=False)
        sd = np.sqrt(np.diag(cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(sd, sd)
    else:
        cov = corr = np.full((n_full, n_full), np.nan)
    lag_time = cycles.cycle_time.values[full]
    ds = xr.Dataset(out)
    ds["torque_fluctuation"] = (("cycle", "cycle_time"), fluct,
                                {"units": "N m", "long_name": "torque minus its SWA at the same speed"})
    ds["relative_torque_fluctuation"] = (("cycle", "cycle_time"), relative,
                                         {"units": "1", "long_name": "torque fluctuation / SWA torque"})
    ds = ds.assign_coords(cycle_time_a=("cycle_time_a", lag_time, {"units": "s"}),
                          cycle_time_b=("cycle_time_b", lag_time, {"units": "s"}))
    ds["torque_fluctuation_covariance"] = (("cycle_time_a", "cycle_time_b"), cov,
                                           {"units": "N2 m2", "long_name": "covariance over cycles"})
    ds["torque_fluctuation_correlation"] = (("cycle_time_a", "cycle_time_b"), corr,
                                            {"units": "1", "long_name": "correlation over cycles"})
    ds.attrs["swa_width"] = swa_width
    return ds


def segment_summary(seg: Segmentation, cycles: xr.Dataset | None = None) -> dict:
    """The JSON of ``stickslip segment``."""
    periods = seg.periods
    summary = {
        "cycles": int(seg.n_cycles),
        "period_median": float(np.median(periods)),
        "periods": periods.tolist(),
        "period_mean": float(np.mean(periods)),
        "period_std": float(np.std(periods, ddof=1)) if periods.size > 1 else 0.0,
        "start_times": seg.time[seg.starts[:-1]].tolist(),
        "stick_durations": seg.stick_durations.tolist(),
        "stick_fraction": float(np.sum(seg.stick_durations) / np.sum(periods)),
        "top_speed": seg.omega,
        "sampling_rate": seg.rate,
    }
    if cycles is not None:
        summary["max_bit_speed"] = np.nanmax(cycles.bit_speed.values, axis=1).tolist()
    return summary
