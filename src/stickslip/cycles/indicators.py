"""Indicators of stick-slip series, quantile envelopes, Monte Carlo convergence."""

from __future__ import annotations

import numpy as np

from stickslip.arrays import transitions
from stickslip.cycles.phases import stick_mask

INDICATORS = {
    "period": ("s", "median stick-slip period"),
    "period_spectrum": ("s", "period of the bit-speed spectrum's peak"),
    "speed_max": ("rad s-1", "median over cycles of the maximum bit speed"),
    "speed_min": ("rad s-1", "median over cycles of the minimum bit speed"),
    "speed_mean": ("rad s-1", "mean bit speed over whole cycles"),
    "severity": ("1", "stick-slip severity (max - min) / (2 mean)"),
    "stick_fraction": ("1", "fraction of time in the stick phase (whole cycles)"),
    "torque_mean": ("N m", "mean torque on bit over whole cycles"),
    "torque_range": ("N m", "median over cycles of the torque range (max - min)"),
    "breakaway_torque": ("N m", "median over cycles of the peak torque at breakaway"),
}
CYCLE_INDICATORS = {
    "period": ("s", "stick-slip period"),
    "speed_max": ("rad s-1", "maximum bit speed in the cycle"),
    "speed_min": ("rad s-1", "minimum bit speed in the cycle"),
    "stick_duration": ("s", "stick-phase duration"),
    "breakaway_torque": ("N m", "peak torque at breakaway"),
    "torque_mean": ("N m", "mean torque on bit in the cycle"),
    "torque_range": ("N m", "torque range in the cycle"),
}


def spectral_period(speed, rate: float) -> float:
    """Period (s) of the highest peak of the bit-speed periodogram (mean removed, Hann window,
    parabolic interpolation of the peak)."""
    x = np.asarray(speed, float)
    x = x - x.mean()
    n = x.size
    if n < 8 or not np.any(x):
        return np.nan
    spec = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2
    k = int(np.argmax(spec[1:]) + 1)
    if 1 <= k < spec.size - 1:
        a, b, c = np.log(spec[k - 1: k + 2] + 1e-300)
        shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
    else:
        shift = 0.0
    return float(n / (rate * (k + shift)))


def cycle_indicators(time, speed, torque, omega: float, stick_level: float = 0.05,
                     slip_level: float = 0.25) -> dict[str, np.ndarray]:
    """Indicators of every complete cycle (breakaway to breakaway) of one series.

    The breakaway torque of a cycle is the peak torque over its closing stick phase and the
    first tenth of the next slip (the torque peaks as the bit breaks free)."""
    time = np.asarray(time, float)
    speed = np.asarray(speed, float)
    torque = np.asarray(torque, float)
    starts, onsets = transitions(stick_mask(speed, omega, stick_level, slip_level))
    out = {k: [] for k in CYCLE_INDICATORS}
    for a, b in zip(starts[:-1], starts[1:]):
        inside = onsets[(onsets > a) & (onsets < b)]
        onset = inside[-1] if inside.size else b
        period = time[b] - time[a]
        tail = min(speed.size, b + max(1, int(0.1 * (b - a))))
        out["period"].append(period)
        out["speed_max"].append(speed[a:b].max())
        out["speed_min"].append(speed[a:b].min())
        out["torque_range"].append(torque[a:b].max() - torque[a:b].min())
        out["stick_duration"].append(time[b] - time[onset])
        out["breakaway_torque"].append(torque[onset:tail].max())
        out["torque_mean"].append(torque[a:b].mean())
    return {k: np.asarray(v, float) for k, v in out.items()}


def indicators(time, speed, torque, omega: float, transient: float = 10.0) -> dict[str, np.ndarray]:
    """Indicators per row of ``speed`` and ``torque`` (shape (n, n_time) or (n_time,)) over
    ``time >= transient`` (see :data:`INDICATORS`). They are taken over whole cycles (first to
    last breakaway, Schmitt trigger as in :mod:`stickslip.cycles.segmentation`) and extremes as medians
    over cycles, so they do not depend on the record's length or where it was cut; NaN
    without two breakaways. ``period_spectrum`` is that of the bit-speed periodogram's peak."""
    speed = np.atleast_2d(speed)
    torque = np.atleast_2d(torque)
    keep = np.asarray(time) >= transient
    t = np.asarray(time)[keep]
    out = {name: np.full(speed.shape[0], np.nan) for name in INDICATORS}
    for r in range(speed.shape[0]):
        w, q = speed[r, keep], torque[r, keep]
        if not np.all(np.isfinite(w)) or w.size < 2:
            continue
        out["period_spectrum"][r] = spectral_period(w, 1.0 / (t[1] - t[0]))
        cyc = cycle_indicators(t, w, q, omega)
        if cyc["period"].size == 0:
            continue
        starts, _ = transitions(stick_mask(w, omega))
        whole = slice(starts[0], starts[-1])
        out["period"][r] = np.median(cyc["period"])
        for name in ("speed_max", "speed_min", "torque_range", "breakaway_torque"):
            out[name][r] = np.median(cyc[name])
        out["speed_mean"][r] = w[whole].mean()
        out["torque_mean"][r] = q[whole].mean()
        out["stick_fraction"][r] = cyc["stick_duration"].sum() / cyc["period"].sum()
        mean = out["speed_mean"][r]
        out["severity"][r] = (out["speed_max"][r] - out["speed_min"][r]) / (2 * mean) if mean else np.nan
    return out


def envelope(values: np.ndarray, quantiles=(0.025, 0.5, 0.975)) -> np.ndarray:
    """Quantiles over the first axis (realizations); rows with NaN (failed or diverged
    realizations) are left out."""
    good = np.all(np.isfinite(values), axis=1)
    if not good.any():
        return np.full((len(quantiles), values.shape[1]), np.nan)
    return np.quantile(values[good], quantiles, axis=0)


def mean_interval(values, confidence: float = 0.95) -> tuple[float, float]:
    """Mean and the half-width of its normal confidence interval."""
    from scipy import stats

    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return float(np.mean(x)) if x.size else np.nan, np.nan
    return float(x.mean()), float(stats.norm.ppf(0.5 + confidence / 2) * x.std(ddof=1) / np.sqrt(x.size))


def convergence_table(values, sizes=None, quantiles=(0.025, 0.5, 0.975)) -> dict:
    """Monte Carlo convergence of the mean (with its 95 % half-width) and quantiles of
    ``values`` over the first N realizations, for N in ``sizes`` (default: doubling)."""
    x = np.asarray(values, float)
    n = x.size
    if sizes is None:
        sizes = sorted({int(v) for v in np.unique(np.geomspace(min(10, n), n, 8).astype(int))} | {n})
    rows = []
    for size in sizes:
        head = x[:size]
        mean, half = mean_interval(head)
        rows.append({"n": int(size), "mean": mean, "half_width_95": half,
                     **{f"q{q:g}": float(np.nanquantile(head, q)) for q in quantiles}})
    return {"rows": rows, "final_mean": rows[-1]["mean"]}


def plot_convergence(tables: dict, path=None):
    """One panel per indicator: mean with its 95 % band and the quantiles against N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(tables)
    if not names:  # no indicator with two finite values (e.g. no realization in stick-slip)
        fig, ax = plt.subplots(figsize=(6, 2))
        ax.text(0.5, 0.5, "no indicator has two finite values: nothing converges", ha="center")
        ax.set_axis_off()
        axes = None
    else:
        fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0] if axes is not None else (), names):
        rows = tables[name]["rows"]
        n = np.array([r["n"] for r in rows])
        mean = np.array([r["mean"] for r in rows])
        half = np.array([r["half_width_95"] for r in rows])
        ax.fill_between(n, mean - half, mean + half, alpha=0.3, label="mean, 95 % CI")
        ax.plot(n, mean, "o-")
        for key in [k for k in rows[0] if k.startswith("q")]:
            ax.plot(n, [r[key] for r in rows], "--", lw=1, label=f"quantile {key[1:]}")
        unit, label = INDICATORS.get(name, ("", name))
        ax.set(xscale="log", xlabel="realizations N", ylabel=f"{label} ({unit})")
        ax.legend(fontsize=7)
    fig.suptitle("Monte Carlo convergence")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
