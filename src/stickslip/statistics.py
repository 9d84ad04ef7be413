"""Indicators of stick-slip series, quantile envelopes, Monte Carlo convergence."""

from __future__ import annotations

import numpy as np

from .phases import stick_mask

INDICATORS = {
    "period": ("s", "median stick-slip period"),
    "speed_max": ("rad s-1", "maximum bit speed"),
    "speed_min": ("rad s-1", "minimum bit speed"),
    "speed_mean": ("rad s-1", "mean bit speed"),
    "severity": ("1", "stick-slip severity (max - min) / (2 mean)"),
    "stick_fraction": ("1", "fraction of time in the stick phase"),
    "torque_mean": ("N m", "mean torque on bit"),
    "torque_range": ("N m", "torque on bit range (max - min)"),
}


def indicators(time, speed, torque, omega: float, transient: float = 10.0) -> dict[str, np.ndarray]:
    """Indicators per row of ``speed`` and ``torque`` (shape (n, n_time) or (n_time,)),
    over ``time >= transient``. The period is the median time between breakaways (stick
    -> slip, Schmitt trigger as in :mod:`stickslip.cycles`); NaN without two breakaways."""
    speed = np.atleast_2d(speed)
    torque = np.atleast_2d(torque)
    keep = np.asarray(time) >= transient
    t = np.asarray(time)[keep]
    out = {name: np.full(speed.shape[0], np.nan) for name in INDICATORS}
    for r in range(speed.shape[0]):
        w, q = speed[r, keep], torque[r, keep]
        if not np.all(np.isfinite(w)) or w.size < 2:
            continue
        stick = stick_mask(w, omega)
        breakaways = np.nonzero(np.diff(stick.astype(np.int8)) == -1)[0] + 1
        if breakaways.size >= 2:
            out["period"][r] = np.median(np.diff(t[breakaways]))
        out["speed_max"][r], out["speed_min"][r], out["speed_mean"][r] = w.max(), w.min(), w.mean()
        out["severity"][r] = (w.max() - w.min()) / (2 * w.mean()) if w.mean() != 0 else np.nan
        out["stick_fraction"][r] = stick.mean()
        out["torque_mean"][r] = q.mean()
        out["torque_range"][r] = q.max() - q.min()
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
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names):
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
