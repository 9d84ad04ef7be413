"""Figures and the HTML page of a calibration: posterior marginals and pairs, the
posterior-predictive check, the rounds."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from stickslip.comparison.htmlpage import image, page, table

LABELS = {"a0": "a0 (N m)", "a2": "a2 (s/rad)", "a3": "a3 (s²/rad²)", "g1g2": "g1·g2 (s²/rad)",
          "torque_std": "torque std (1)", "torque_correlation_time": "torque corr. time (s)"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_pairs(cal, truth: dict | None, path) -> None:
    """Marginals on the diagonal (with the prior's bounds and the least-squares start), pairs
    of posterior draws below it."""
    plt = _plt()
    names, x = cal.names_, cal.samples_
    k = len(names)
    fig, axes = plt.subplots(k, k, figsize=(2.1 * k, 2.1 * k), squeeze=False)
    thin = x[:: max(1, x.shape[0] // 1500)]
    for i in range(k):
        for j in range(k):
            ax = axes[i, j]
            if j > i:
                ax.axis("off")
                continue
            if i == j:
                drawn = x[:, i][np.isfinite(x[:, i])]  # pooled: Rayleigh's only where drawn
                ax.hist(drawn, bins=40, color="tab:blue", alpha=0.7, density=True)
                ax.axvline(cal.start_[names[i]], color="tab:orange", lw=1, label="least squares")
                if truth and names[i] in truth:
                    ax.axvline(truth[names[i]], color="k", lw=1.2, ls="--", label="truth")
                ax.set_yticks([])
            else:
                ax.plot(thin[:, j], thin[:, i], ".", ms=1.5, alpha=0.4)
            if i == k - 1:
                ax.set_xlabel(LABELS.get(names[j], names[j]), fontsize=8)
            if j == 0 and i > 0:
                ax.set_ylabel(LABELS.get(names[i], names[i]), fontsize=8)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6)
    pooled = getattr(getattr(cal, "result_", None), "pooled_damping", False)
    fig.suptitle("Posterior: marginals and pairs (orange: least-squares start)"
                 + ("\npooled half each from the config's damping and Rayleigh damping "
                    "(Rayleigh's pairs: its half)" if pooled else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure_predictive(cal, path) -> None:
    """Each report indicator: predictive histogram, its 95 % band and the measured value."""
    plt = _plt()
    rows = cal.predictive_check_
    fig, axes = plt.subplots(2, (len(rows) + 1) // 2, figsize=(16, 6), squeeze=False)
    for ax, row in zip(axes.ravel(), rows):
        v = cal.predictive_indicators_[row["indicator"]]
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=30, color="tab:blue", alpha=0.6)
        ax.axvspan(row["predictive_q025"], row["predictive_q975"], color="tab:green", alpha=0.15)
        ax.axvline(row["measured"], color="k" if row["verdict"] == "consistent" else "tab:red", lw=2)
        ax.set_title(f"{row['indicator']} ({row['unit']})", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(rows):]:
        ax.axis("off")
    fig.suptitle("Posterior-predictive check: simulated records (histogram, green: 95 %) "
                 "against the measured record (line)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def figure_series(cal, record, path, window: float = 60.0) -> None:
    """The measured bit speed and torque over a window, with three predictive records."""
    plt = _plt()
    speed, torque = cal.predictive_series_
    rate = cal.rate_
    n = int(min(window * rate, speed.shape[1], record.sizes["time"]))
    t = np.arange(n) / rate
    fig, axes = plt.subplots(2, 1, figsize=(12, 5.5), sharex=True)
    for r in range(min(3, speed.shape[0])):
        axes[0].plot(t, speed[r, :n], lw=0.7, alpha=0.8, label=f"predictive {r + 1}")
        axes[1].plot(t, torque[r, :n], lw=0.7, alpha=0.8)
    axes[0].plot(t, record.bit_speed.values[:n], "k", lw=1, label="measured")
    axes[1].plot(t, record.bit_torque.values[:n], "k", lw=1)
    axes[0].set_ylabel("bit speed (rad/s)")
    axes[1].set_ylabel("torque on bit (N m)")
    axes[1].set_xlabel("time since the window's start (s)")
    axes[0].legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(cal, record, out_dir, title: str = "stickslip calibration",
                 truth: dict | None = None) -> Path:
    """``index.html``, the figures and ``calibration.json`` in ``out_dir``; ``truth`` (the
    parameters that made a synthetic record) is drawn on the marginals when known."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    caption = "Posterior marginals and pairs" + (" (dashed: the truth that made the record)"
                                                 if truth else "")
    figures = {"pairs": (caption, figure_pairs, (cal, truth)),
               "predictive": ("Posterior-predictive check of the report's indicators",
                              figure_predictive, (cal,)),
               "series": ("Measured record and posterior-predictive records", figure_series,
                          (cal, record))}
    for key, (_, fn, args) in figures.items():
        fn(*args, out / f"{key}.png")
    summary = cal.summary()
    (out / "calibration.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    post_rows = [[n, v["mean"], v["median"], v["q025"], v["q975"],
                  summary["identifiability"]["parameters"][n]] for n, v in summary["posterior"].items()]
    check_rows = [[r["indicator"], r["unit"], r["measured"], r["predictive_q025"],
                   r["predictive_median"], r["predictive_q975"], r["percentile"], r["verdict"]]
                  for r in summary["predictive_check"]]
    classes = ["ok" if r["verdict"] == "consistent" else "bad" for r in summary["predictive_check"]]
    body = (f"<p class='summary'>Record <code>{html.escape(str(record.attrs.get('source', '')))}"
            f"</code>, {summary['record_length_s']:.4g} s at {summary['sampling_rate']:.4g} Hz. "
            f"{summary['simulations']} simulations in {summary['wall_time_s']:.0f} s "
            f"({len(summary['rounds'])} rounds). Posterior predictive: "
            f"<b>{summary['predictive_consistent']}</b> indicators of the record inside the "
            "simulated 95 % bands.</p><h2>Posterior</h2>"
            + table(["parameter", "mean", "median", "2.5 %", "97.5 %", "identifiability"], post_rows)
            + "<h2>Posterior-predictive check</h2>"
            + table(["indicator", "unit", "measured", "2.5 %", "median", "97.5 %", "percentile",
                     "verdict"], check_rows, classes)
            + "".join(f"<h2>{html.escape(c)}</h2>{image(out / f'{k}.png')}"
                      for k, (c, _, _) in figures.items()))
    index = out / "index.html"
    index.write_text(page(title, body), encoding="utf-8")
    return index
