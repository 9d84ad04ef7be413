"""The report's section on structural uncertainty (issue 17): the spread of the sampled
natural frequencies and how the indicators move with the first one. Only for a store that
holds ``natural_frequency`` (a campaign with a structural ``[uncertainty]`` table)."""

from __future__ import annotations

import numpy as np

SHOWN_MODES = 3


def _rank(x):
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.size)
    ranks[order] = np.arange(x.size)
    return ranks


def structure_summary(natural_frequency, indicators: dict) -> dict:
    """``natural_frequency`` (ok realizations, mode) Hz and the indicators of the same
    realizations: the 2.5 / 50 / 97.5 % quantiles of the first modes' frequencies, and each
    indicator's Spearman rank correlation with the first frequency."""
    f = np.asarray(natural_frequency, float)
    modes = {}
    for i in range(min(SHOWN_MODES, f.shape[1])):
        q = np.quantile(f[:, i], [0.025, 0.5, 0.975])
        modes[str(i + 1)] = {"q025": float(q[0]), "median": float(q[1]), "q975": float(q[2]),
                             "cv": float(np.std(f[:, i]) / np.mean(f[:, i]))}
    corr = {}
    for name, values in indicators.items():
        v = np.asarray(values, float)
        keep = np.isfinite(v)
        if keep.sum() >= 3 and np.ptp(v[keep]) > 0 and np.ptp(f[keep, 0]) > 0:
            corr[name] = float(np.corrcoef(_rank(f[keep, 0]), _rank(v[keep]))[0, 1])
    return {"natural_frequency_hz": modes, "spearman_with_first_frequency": corr}


def figure_structure(natural_frequency, indicators: dict, path) -> None:
    """Histograms of the first frequencies and the period and stick fraction against the
    first frequency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.asarray(natural_frequency, float)
    shown = [k for k in ("period", "stick_fraction") if k in indicators]
    fig, axes = plt.subplots(1, 1 + len(shown), figsize=(4.2 * (1 + len(shown)), 3.6))
    axes = np.atleast_1d(axes)
    for i in range(min(SHOWN_MODES, f.shape[1])):
        axes[0].hist(f[:, i] / np.median(f[:, i]), bins=30, histtype="step", label=f"mode {i + 1}")
    axes[0].set_xlabel("natural frequency / its median")
    axes[0].set_ylabel("realizations")
    axes[0].legend(fontsize=8)
    for ax, name in zip(axes[1:], shown):
        ax.plot(f[:, 0], indicators[name], ".", ms=3)
        ax.set_xlabel("first natural frequency (Hz)")
        ax.set_ylabel(name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
