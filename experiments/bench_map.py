"""Benchmark and verification of stability maps and Sobol sensitivity (issue 14).

Prints, and writes figures into ``--out`` (default experiments/results/maps):

1. speed: a 21 x 21 map of 64 realizations of 60 s a point (the field case with a Gamma a0,
   over the top speed and the mean of a0), and a Sobol study of 1,024 base samples of six
   parameters (a0..g2), on ``--jobs`` cores;
2. the linear stability boundary against the onset of growth in a direct simulation (scipy
   DOP853 of the nonlinear model with the reversible law, and with the hysteretic law and its
   exact acceleration; tests/reference/direct_growth.py);
3. a deterministic config's map: probabilities 0 or 1 only;
4. the Wilson intervals of one point as the realizations grow (1/sqrt(M));
5. Sobol indices of the Ishigami function against their analytic values.

``python experiments/bench_map.py [--jobs 2] [--out DIR] [--tiny]``
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # tests.reference holds the independent references

from stickslip.config.parse import example_config_path, load_config, parse_config  # noqa: E402
from stickslip.config.write import replace  # noqa: E402
from stickslip.maps.figures import plot_probability, plot_severity, plot_regimes  # noqa: E402
from stickslip.maps.grid import override  # noqa: E402
from stickslip.maps.map import StabilityMap  # noqa: E402
from stickslip.maps.sensitivity import saltelli_design, sensitivity, sobol_indices  # noqa: E402
from stickslip.maps.stability import linear_stability  # noqa: E402
from stickslip.solver.kernel import resolve  # noqa: E402
from tests.reference.direct_growth import growth_rate, onset  # noqa: E402

SIX = "".join(f'[uncertainty.{k}]\ndistribution = "gamma"\nmean = {m}\ndispersion = 0.1\n'
              for k, m in (("a0", 4705.8), ("a2", 4.02), ("a3", 4.0), ("g1", 1.95), ("g2", 3e-3)))
A1 = '[uncertainty.a1]\ndistribution = "uniform"\nlower = 4000.0\nupper = 12000.0\n'


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the forked workers), s."""
    import resource

    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def speed_map(work: Path, jobs: int, tiny: bool) -> dict:
    config = load_config(example_config_path())  # Gamma a0, cv 0.1; hysteretic; 60 s
    n, m = (2, 4) if tiny else (21, 64)
    if tiny:
        config = override(config, {"simulation.duration": 4.0})
    vary = [f"operation.top_speed=5:45:{n}", f"uncertainty.a0.mean=2500:7500:{n}"]
    started, cpu = time.perf_counter(), cpu_seconds()
    ds = StabilityMap(config, vary, work / "speed.zarr", samples=m, seed=1, n_jobs=jobs).run()
    wall = time.perf_counter() - started
    return {"ds": ds, "points": n * n, "samples": m, "realizations": n * n * m,
            "duration_s": config.simulation.duration, "wall_s": wall, "cpu_s": cpu_seconds() - cpu}


FLUCTUATION = "[uncertainty.torque_factor]\ndispersion = 0.1\ncorrelation_length = 0.5\n"


def speed_sobol(jobs: int, tiny: bool, fluctuation: bool = False) -> dict:
    duration, n = (4.0, 4) if tiny else (60.0, 256 if fluctuation else 1024)
    config = parse_config(f"[simulation]\nduration = {duration}\n" + SIX + A1
                          + (FLUCTUATION if fluctuation else ""), "<six parameters>")
    started, cpu = time.perf_counter(), cpu_seconds()
    ds = sensitivity(config, samples=n, seed=1, n_jobs=jobs)
    return {"ds": ds, "base": n, "runs": int(ds.attrs["runs"]), "wall_s": time.perf_counter() - started,
            "cpu_s": cpu_seconds() - cpu}


def stability_check(tiny: bool, law: str = "reversible") -> dict:
    """Eigenvalue boundary vs the growth of a perturbation in a direct simulation."""
    base = load_config(example_config_path())
    base = replace(base, bit={"law": law}, uncertainty={})
    if tiny:
        base = override(base, {"model.modes": 4})
    model = base.modal_model()
    speeds = np.arange(28.0, 40.0, 4.0) if tiny else np.arange(20.0, 52.0, 2.0)
    linear, direct = [], []
    for speed in speeds:
        cfg = override(base, {"operation.top_speed": float(speed)})
        linear.append(linear_stability(cfg, model)["growth_rate"])
        direct.append(growth_rate(model, cfg.bit.parameters, float(speed),
                                  duration=150.0 if tiny else 300.0,
                                  hysteretic=law == "hysteretic"))
    return {"speeds": speeds, "linear": np.array(linear), "direct": np.array(direct),
            "linear_onset": [tuple(map(float, p)) for p in onset(speeds, linear)],
            "direct_onset": [tuple(map(float, p)) for p in onset(speeds, direct)],
            "same_step": onset(speeds, linear) == onset(speeds, direct),
            "max_rate_difference": float(np.max(np.abs(np.subtract(linear, direct)))),
            "modes": model.modes, "law": law}


def deterministic_map(work: Path, jobs: int, tiny: bool) -> dict:
    config = replace(load_config(example_config_path()), uncertainty={})
    if tiny:
        config = override(config, {"simulation.duration": 6.0})
    n, m = (3, 2) if tiny else (17, 16)
    ds = StabilityMap(config, [f"operation.top_speed=5:45:{n}"], work / "det.zarr", samples=m,
                      seed=2, n_jobs=jobs).run()
    clearly = ds.linear_growth_rate.values > 1.0 / 30  # e-fold within 30 s
    return {"ds": ds, "probabilities": set(np.unique(ds.probability.values).tolist()),
            "clearly_unstable": int(clearly.sum()),
            "clearly_unstable_all_stick": bool(np.all(ds.deterministic_regime.values[clearly] == 2))}


def long_runs(work: Path, jobs: int, tiny: bool) -> dict:
    """The regimes of the mean-parameter run over the top speed with 60 s and 900 s runs."""
    base = replace(load_config(example_config_path()), uncertainty={})
    out = {}
    for duration in ((4.0, 8.0) if tiny else (60.0, 900.0)):
        cfg = override(base, {"simulation.duration": duration})
        ds = StabilityMap(cfg, [f"operation.top_speed=20:50:{3 if tiny else 7}"], work / f"long{duration:g}.zarr",
                          samples=2, seed=1, n_jobs=jobs, transient=min(100.0, duration / 4)).run()
        out[duration] = {"top_speed": ds.top_speed.values.tolist(),
                         "regime": ds.deterministic_regime.values.tolist(),
                         "swing": ds.deterministic_severity.values.tolist(),
                         "growth_rate": ds.linear_growth_rate.values.tolist()}
    return out


def shrinkage(work: Path, jobs: int, tiny: bool) -> dict:
    """Wilson interval width at two points near P = 0.5 as M grows."""
    config = load_config(example_config_path())
    config = override(config, {"uncertainty.a0.dispersion": 0.2})
    if tiny:
        config = override(config, {"simulation.duration": 4.0})
    sizes = (4, 8) if tiny else (16, 64, 256)
    rows = []
    for m in sizes:
        ds = StabilityMap(config, ["operation.top_speed=22:24:2"], work / f"shrink{m}.zarr",
                          samples=m, seed=3, n_jobs=jobs).run()
        rows.append({"samples": m, "probability": ds.probability.values.tolist(),
                     "width": (ds.probability_high - ds.probability_low).values.tolist()})
    return {"rows": rows}


def ishigami(tiny: bool) -> dict:
    """SALib design and estimators on the Ishigami function against the analytic indices."""
    a, b = 7.0, 0.1
    pi4, pi8 = math.pi ** 4, math.pi ** 8
    v1, v2, v13 = 0.5 * (1 + b * pi4 / 5) ** 2, a * a / 8, b * b * pi8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    first, total = np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v
    names = ("x1", "x2", "x3")
    u = saltelli_design(names, 1024 if tiny else 8192, seed=5)
    x = -math.pi + 2 * math.pi * u
    y = np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])
    got = sobol_indices(names, {"f": y}, seed=5)["f"]
    return {"analytic_first": first, "analytic_total": total, "first": got["S1"],
            "first_conf": got["S1_conf"], "total": got["ST"], "total_conf": got["ST_conf"],
            "max_error": float(max(np.abs(got["S1"] - first).max(), np.abs(got["ST"] - total).max()))}


def figures(out: Path, results: dict) -> None:
    plt = _plt()
    plot_probability(results["map"]["ds"], out / "map_probability.png")
    plot_severity(results["map"]["ds"], out / "map_severity.png")
    plot_regimes(results["map"]["ds"], out / "map_regimes.png")
    plot_probability(results["deterministic"]["ds"], out / "map_deterministic.png")
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for st, style in ((results["stability"], "C0"), (results["stability_hysteretic"], "C1")):
        ax.plot(st["speeds"], st["linear"], "-", color=style,
                label=f"{st['law']}: eigenvalues of the linearised model")
        ax.plot(st["speeds"], st["direct"], "o", color=style, mfc="none",
                label=f"{st['law']}: direct simulation (DOP853)")
    ax.axhline(0, color="k", lw=0.6)
    ax.set(xlabel="top speed (rad/s)", ylabel="growth rate of a small perturbation (1/s)",
           title=f"Linear stability of steady rotation ({st['modes']} modes)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "stability_boundary.png", dpi=110)
    plt.close(fig)
    ish = results["ishigami"]
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    x = np.arange(3)
    ax.bar(x - 0.2, ish["first"], 0.2, yerr=ish["first_conf"], label="S1 (SALib)")
    ax.bar(x, ish["total"], 0.2, yerr=ish["total_conf"], label="ST (SALib)")
    ax.plot(x - 0.2, ish["analytic_first"], "k_", ms=20, mew=2, label="analytic")
    ax.plot(x, ish["analytic_total"], "k_", ms=20, mew=2)
    ax.set_xticks(x, ["x1", "x2", "x3"])
    ax.set_title("Ishigami function: Sobol indices")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ishigami.png", dpi=110)
    plt.close(fig)
    from stickslip.maps.figures import plot_sensitivity

    plot_sensitivity(results["sobol"]["ds"], out / "sobol_solver.png")


def main(tiny: bool = False, jobs: int = 2, out: str | None = None) -> dict:
    out = Path(out) if out else Path(tempfile.mkdtemp(prefix="bench_map_")) if tiny else \
        ROOT / "experiments" / "results" / "maps"
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench_map_work_"))
    load = os.getloadavg()
    print(f"bench_map: kernel {resolve()}, {jobs} job(s) on a machine of {os.cpu_count()} cores "
          f"SHARED with other sessions (load average {load[0]:.2f} at the start): wall times "
          "are upper bounds of an idle machine's")
    try:
        # the Sobol studies first: zarr (the map's store) leaves threads running, after which
        # "auto" no longer forks workers (a fork copies one thread) and takes loky's
        results = {"sobol": speed_sobol(jobs, tiny)}
        s = results["sobol"]
        ds = s["ds"]
        print(f"sobol: {s['base']} base samples x 6 parameters = {s['runs']} runs in "
              f"{s['wall_s']:.1f} s (goal: 1,024 base samples in < 60 s); CPU time "
              f"{s['cpu_s']:.1f} s, i.e. {s['cpu_s'] / jobs:.1f} s on {jobs} idle cores")
        print("  total indices (rows: indicators; columns: " + ", ".join(ds.parameter.values) + ")")
        for name in ds.indicator.values:
            st = ds.total_order.sel(indicator=name).values
            conf = (ds.total_order_high - ds.total_order).sel(indicator=name).values
            print(f"  {name:>17}: " + "  ".join(f"{v:6.3f}±{c:.3f}" for v, c in zip(st, conf))
                  + f"   sum S1 {float(ds.first_order_sum.sel(indicator=name)):.3f}"
                  f"±{float(ds.first_order_sum_half_width.sel(indicator=name)):.3f}")
        for name in ("speed_max", "torque_mean"):
            lo = float(ds.total_order_low.sel(indicator=name, parameter="a1"))
            hi = float(ds.total_order_high.sel(indicator=name, parameter="a1"))
            st = float(ds.total_order.sel(indicator=name, parameter="a1"))
            print(f"  a1 total index for {name}: {st:.2e}, interval [{lo:.2e}, {hi:.2e}] "
                  f"({'contains' if lo <= 0 <= hi else 'does not contain'} 0; upper end "
                  f"{'<' if hi < 1e-6 else '>='} 1e-6)")
        results["sobol_group"] = speed_sobol(jobs, tiny, fluctuation=True)
        s = results["sobol_group"]
        ds = s["ds"]
        print(f"sobol with the torque fluctuation as a group: {s['base']} base samples x 7 inputs "
              f"= {s['runs']} runs in {s['wall_s']:.1f} s (CPU {s['cpu_s']:.1f} s); total indices "
              "of the fluctuation:")
        print("  " + ", ".join(
            f"{name} {float(ds.total_order.sel(indicator=name, parameter='torque_fluctuation')):.3f}"
            f"±{float((ds.total_order_high - ds.total_order).sel(indicator=name, parameter='torque_fluctuation')):.3f}"
            for name in ds.indicator.values))
        missing = {str(k): int(v) for k, v in zip(ds.indicator.values, ds.missing_runs.values) if v}
        print(f"  runs with an undefined indicator (no two breakaways; those indices are NaN): "
              f"{missing or 'none'}; diverged runs: {int((ds.status.values != 0).sum())}")
        results["map"] = speed_map(work, jobs, tiny)
        r = results["map"]
        print(f"map: {r['points']} points x {r['samples']} realizations of {r['duration_s']:g} s "
              f"= {r['realizations']} realizations in {r['wall_s']:.1f} s "
              f"({1e3 * r['wall_s'] / r['realizations']:.2f} ms a realization; goal: 21x21x64 "
              f"in < 120 s); CPU time {r['cpu_s']:.1f} s, i.e. {r['cpu_s'] / jobs:.1f} s on "
              f"{jobs} idle cores")
        results["stability"] = stability_check(tiny)
        results["stability_hysteretic"] = stability_check(tiny, "hysteretic")
        for st in (results["stability"], results["stability_hysteretic"]):
            print(f"stability boundary ({st['modes']} modes, {st['law']} law, top speed step "
                  f"{st['speeds'][1] - st['speeds'][0]:g} rad/s): eigenvalues change sign in "
                  f"{st['linear_onset']}, the direct simulation's growth in {st['direct_onset']} "
                  f"(same step: {st['same_step']}); largest rate difference "
                  f"{st['max_rate_difference']:.2e} 1/s")
        results["deterministic"] = deterministic_map(work, jobs, tiny)
        d = results["deterministic"]
        print(f"deterministic config (no uncertainty): probabilities found {sorted(d['probabilities'])}; "
              f"{d['clearly_unstable']} points with e-fold growth within 30 s, all stick-slip: "
              f"{d['clearly_unstable_all_stick']}")
        results["long"] = long_runs(work, jobs, tiny)
        names = {0: "steady", 1: "oscillation", 2: "stick-slip", -1: "diverged"}
        for duration, row in results["long"].items():
            print(f"  runs of {duration:g} s at the mean parameters, top speed "
                  f"{row['top_speed'][0]:g}..{row['top_speed'][-1]:g} rad/s: "
                  + ", ".join(f"{names[r]} ({w:.2f})" for r, w in zip(row["regime"], row["swing"]))
                  + "  [regime (speed swing)]")
        print("  linear growth rates (1/s): " + ", ".join(f"{g:.1e}" for g in row["growth_rate"]))
        results["shrinkage"] = shrinkage(work, jobs, tiny)
        for row in results["shrinkage"]["rows"]:
            print(f"  M = {row['samples']:4d}: P = {row['probability']}, Wilson widths "
                  f"{[round(w, 3) for w in row['width']]}, width x sqrt(M) "
                  f"{[round(w * math.sqrt(row['samples']), 2) for w in row['width']]}")
        results["ishigami"] = ish = ishigami(tiny)
        print("ishigami: S1 " + ", ".join(f"{a:.3f} (analytic {b:.3f})" for a, b in
                                          zip(ish["first"], ish["analytic_first"])))
        print("          ST " + ", ".join(f"{a:.3f} (analytic {b:.3f})" for a, b in
                                          zip(ish["total"], ish["analytic_total"])))
        print(f"          largest error {ish['max_error']:.4f}")
        figures(out, results)
        print(f"figures in {out}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    results["deterministic_probabilities"] = results["deterministic"]["probabilities"]
    return results


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out")
    parser.add_argument("--tiny", action="store_true")
    args = parser.parse_args()
    main(tiny=args.tiny, jobs=args.jobs, out=args.out)
