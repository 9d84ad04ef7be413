"""Figures and the HTML reports of maps and sensitivity studies."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

MAP_FILES = ("index.html", "map.json", "*.png")
SENSITIVITY_FILES = ("index.html", "sensitivity.png")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _axes_of(ds):
    return [d for d in ds.probability.dims]


def _label(ds, dim):
    coord = ds[dim]
    return f"{coord.attrs.get('long_name', dim)} ({coord.attrs.get('units', '1')})"


def plot_probability(ds, path=None):
    """The probability of stick-slip: a filled contour with its 5/50/95 % contours and the
    linear stability boundary over it (two keys), or a curve with its 95 % band (one key)."""
    plt = _plt()
    dims = _axes_of(ds)
    fig, ax = plt.subplots(figsize=(7.2, 5.4))
    if len(dims) == 1:
        x = ds[dims[0]].values
        ax.fill_between(x, ds.probability_low, ds.probability_high, alpha=0.3,
                        label="95 % Wilson interval")
        ax.plot(x, ds.probability, "o-", label="stick-slip")
        ax.plot(x, ds.oscillation_probability, "s--", lw=1, label="oscillation without stick")
        ax.plot(x, ds.steady_probability, "^:", lw=1, label="steady rotation")
        growth = ds.linear_growth_rate.values
        for i in np.nonzero(np.diff(np.sign(growth)) != 0)[0]:  # linear interpolation of 0
            x0 = x[i] - growth[i] * (x[i + 1] - x[i]) / (growth[i + 1] - growth[i])
            ax.axvline(x0, color="k", ls="--", lw=1.2, label="linear stability boundary")
        ax.set(xlabel=_label(ds, dims[0]), ylabel="probability", ylim=(-0.02, 1.02))
        ax.legend(fontsize=8)
    else:
        y, x = ds[dims[0]].values, ds[dims[1]].values
        p = ds.probability.values
        filled = ax.contourf(x, y, p, levels=np.linspace(0, 1, 11), cmap="viridis")
        fig.colorbar(filled, ax=ax, label="probability of stick-slip")
        if np.nanmax(p) > np.nanmin(p):
            lines = ax.contour(x, y, p, levels=[0.05, 0.5, 0.95], colors="w",
                               linewidths=[0.8, 1.6, 0.8])
            ax.clabel(lines, fmt=lambda v: f"{v:.0%}", fontsize=8)
        growth = ds.linear_growth_rate.values
        if np.nanmin(growth) < 0 < np.nanmax(growth):
            ax.contour(x, y, growth, levels=[0.0], colors="r", linewidths=2, linestyles="--")
            ax.plot([], [], "r--", lw=2, label="linear stability boundary (growth rate 0)")
        bistable = ds.stability_class.values == 2
        if bistable.any():
            yy, xx = np.meshgrid(y, x, indexing="ij")
            ax.plot(xx[bistable], yy[bistable], "wx", ms=6, label="bistable (stable, yet sticks from start-up)")
        ax.set(xlabel=_label(ds, dims[1]), ylabel=_label(ds, dims[0]))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"Probability of stick-slip ({int(ds.attrs.get('samples_per_point', 0))} "
                 "realizations a point)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def plot_severity(ds, path=None):
    """The severity median (two keys), or its median and 5-95 % band (one key)."""
    plt = _plt()
    dims = _axes_of(ds)
    q = ds.severity_quantile
    fig, ax = plt.subplots(figsize=(7.2, 5.4))
    if len(dims) == 1:
        x = ds[dims[0]].values
        ax.fill_between(x, q.sel(quantile=0.05), q.sel(quantile=0.95), alpha=0.3,
                        label="5-95 % of realizations")
        ax.plot(x, q.sel(quantile=0.5), "o-", label="median")
        ax.plot(x, ds.deterministic_severity, "k--", lw=1, label="run at the mean parameters")
        ax.set(xlabel=_label(ds, dims[0]), ylabel="severity (max - min) / (2 mean)")
        ax.legend(fontsize=8)
    else:
        y, x = ds[dims[0]].values, ds[dims[1]].values
        filled = ax.contourf(x, y, q.sel(quantile=0.5).values, levels=12, cmap="magma")
        fig.colorbar(filled, ax=ax, label="median severity (max - min) / (2 mean)")
        ax.set(xlabel=_label(ds, dims[1]), ylabel=_label(ds, dims[0]))
    ax.set_title("Stick-slip severity (median over realizations)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def plot_regimes(ds, path=None):
    """Each regime's probability (two keys: one panel a regime)."""
    plt = _plt()
    dims = _axes_of(ds)
    if len(dims) == 1:
        return plot_probability(ds, path)
    y, x = ds[dims[0]].values, ds[dims[1]].values
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharey=True, constrained_layout=True)
    for ax, (name, title) in zip(axes, (("steady_probability", "steady rotation"),
                                        ("oscillation_probability", "oscillation without stick"),
                                        ("probability", "stick-slip"))):
        filled = ax.contourf(x, y, ds[name].values, levels=np.linspace(0, 1, 11), cmap="viridis")
        ax.set(title=title, xlabel=_label(ds, dims[1]))
    axes[0].set_ylabel(_label(ds, dims[0]))
    fig.colorbar(filled, ax=axes, label="probability")
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def map_summary(ds) -> dict:
    """A JSON-ready summary of a map (its keys, the probability grid, the boundary)."""
    dims = _axes_of(ds)
    return {"keys": [ds[d].attrs.get("long_name", d) for d in dims],
            "coordinates": {d: ds[d].values.tolist() for d in dims},
            "samples_per_point": int(ds.attrs.get("samples_per_point", 0)),
            "probability": ds.probability.values.tolist(),
            "probability_low": ds.probability_low.values.tolist(),
            "probability_high": ds.probability_high.values.tolist(),
            "oscillation_probability": ds.oscillation_probability.values.tolist(),
            "linear_growth_rate": ds.linear_growth_rate.values.tolist(),
            "stability_class": ds.stability_class.values.tolist(),
            "deterministic_regime": ds.deterministic_regime.values.tolist(),
            "wall_time_s": float(ds.attrs.get("wall_time_s", float("nan")))}


def write_map_report(ds, folder) -> Path:
    """``folder/index.html`` (self-contained), its PNG figures and ``map.json``."""
    from stickslip.comparison.htmlpage import image, page
    from stickslip.schema import finite_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    figures = {"probability.png": plot_probability, "severity.png": plot_severity}
    if len(_axes_of(ds)) == 2:
        figures["regimes.png"] = plot_regimes
    for name, plot in figures.items():
        plot(ds, folder / name)
    (folder / "map.json").write_text(finite_json(map_summary(ds)) + "\n")
    dims = _axes_of(ds)
    keys = ", ".join(html.escape(ds[d].attrs.get("long_name", d)) for d in dims)
    m = int(ds.attrs.get("samples_per_point", 0))
    duration = float(ds.attrs.get("duration_s", float("nan")))
    klass = ds.stability_class.values
    if len(dims) == 2:
        how_to_read = (f"Colours: the fraction of the {m} runs that stick and slip. White lines: "
                       "where that fraction is 5 %, 50 % and 95 %. Red dashed line: the linear "
                       "stability boundary (unstable below it when the friction's fall feeds "
                       "the string). Points marked x are bistable.")
    else:
        how_to_read = (f"Blue: the fraction of the {m} runs that stick and slip, with its 95 % "
                       "band; orange and green: the runs that oscillate without sticking and "
                       "those that rotate smoothly. Black dashed line: the linear stability "
                       "boundary.")
    body = f"""
<p class="summary">How likely is stick-slip when {keys} change{"s" if len(dims) == 1 else ""}? Each point of the grid was
simulated {m} times, each time with other values of the uncertain model parameters drawn from
their laws (the same draws at every point, so neighbouring points differ only by the varied
setting). A run counts as <b>stick-slip</b> when the bit stops at least once after the first
{ds.attrs.get('transient_s', 0):g} s (start-up): its speed falls below 5 % of the top speed.
Each run lasts {duration:g} s: a slowly growing oscillation that has not yet stopped the bit by
then counts as an oscillation.</p>
<h2>Probability of stick-slip</h2>
<p>{how_to_read} The <b>linear stability boundary</b> separates the settings where a small
disturbance of smooth rotation grows (the bit-rock friction falls with speed and feeds the
first torsional mode) from those where it dies out. A <b>bistable</b> setting is one where
smooth rotation would be stable, yet the string started from rest sticks and slips
({int(np.sum(klass == 2))} such points here). The 95 % interval of
each probability (Wilson) is in the store as <code>probability_low</code> /
<code>probability_high</code>; with {m} runs it is about &plusmn;{100 * 1.96 * 0.5 / max(m, 1) ** 0.5:.0f}
percentage points wide at 50 %.</p>
{image(folder / 'probability.png')}
<h2>Severity</h2>
<p>Severity is the bit-speed swing (max - min) / (2 mean) after the start-up: about 0 for smooth
rotation, above 1 when the bit stops and then spins up to more than twice the top speed.</p>
{image(folder / 'severity.png')}
"""
    if "regimes.png" in figures:
        body += f"""<h2>Three regimes</h2><p>Each run is one of: smooth (steady) rotation, an
oscillation that never stops the bit (its speed still swings by more than
{100 * float(ds.attrs.get('swing_level', 0.05)):g} % of the top speed at the end of the run), or
stick-slip.</p>{image(folder / 'regimes.png')}"""
    body += (f"<h2>Counts</h2><p>{int(np.sum(klass == 1))} points linearly unstable, "
             f"{int(np.sum(klass == 0))} stable, {int(np.sum(klass == 2))} bistable; "
             f"{int(np.sum(ds.valid_realizations.values))} runs in all "
             f"(runs that diverged are left out of the probabilities).</p>")
    (folder / "index.html").write_text(page("Stick-slip stability map", body), encoding="utf-8")
    return folder / "index.html"


def plot_sensitivity(ds, path=None):
    """First-order and total indices with their bootstrap intervals, a panel an indicator."""
    plt = _plt()
    names = list(ds.indicator.values)
    params = list(ds.parameter.values)
    cols = 5
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
    x = np.arange(len(params))
    for ax, name in zip(axes.flat, names):
        for offset, key, label in ((-0.18, "first_order", "first order"), (0.18, "total_order", "total")):
            v = ds[key].sel(indicator=name).values
            err = np.vstack([v - ds[f"{key}_low"].sel(indicator=name).values,
                             ds[f"{key}_high"].sel(indicator=name).values - v])
            ax.bar(x + offset, v, 0.36, yerr=err, capsize=2, label=label)
        ax.set_xticks(x, params, rotation=60, fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.axhline(0, color="k", lw=0.5)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig


def write_sensitivity_report(ds, folder) -> Path:
    from stickslip.comparison.htmlpage import image, page, table

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    plot_sensitivity(ds, folder / "sensitivity.png")
    rows = []
    for name in ds.indicator.values:
        st = ds.total_order.sel(indicator=name)
        lead = str(ds.parameter.values[int(np.nanargmax(st.values))]) if np.isfinite(st.values).any() else "n/a"
        rows.append([str(name), lead, float(st.max()), float(ds.first_order_sum.sel(indicator=name))])
    body = f"""<p class="summary">Which uncertain input causes how much of the scatter of each
indicator? The <b>first-order index</b> of an input is the share of the indicator's variance it
causes alone; its <b>total index</b> adds its share through interactions with the others. An input
whose total index is 0 (within its interval) can be fixed at any value of its law without
changing the indicator's scatter. {int(ds.attrs['runs'])} runs ({int(ds.attrs['base_samples'])}
base samples); bars are the 95 % bootstrap intervals.</p>
{table(['indicator', 'largest total index', 'its value', 'sum of first-order indices'], rows)}
{image(folder / 'sensitivity.png')}"""
    (folder / "index.html").write_text(page("Global sensitivity (Sobol indices)", body), encoding="utf-8")
    return folder / "index.html"
