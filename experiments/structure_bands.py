"""How structural uncertainty widens the bands of the field-case indicators (issue 17).

Four campaigns of the field case (60 s realizations, the same seed, so the bit-law draws are
the same in all four: the structural draws come from their own child of each realization's
seed):

- ``bit law``: the example config's uncertainty only (a0 Gamma, coefficient of variation 0.1);
- ``+ fields``: lognormal fields of the shear modulus (dispersion 0.1, correlation length
  500 m), density (0.05, 300 m) and outer diameter (0.02, 1000 m), Gamma damping ratios (0.2);
- ``+ matrices``: random reduced mass and stiffness (SG+, dispersions 0.1 and 0.1);
- ``+ both``.

Prints the 95 % band (2.5 % to 97.5 % quantiles over realizations) of each indicator and its
width relative to the bit-law campaign's; writes ``OUT/structure_bands.json`` and
``OUT/structure_bands.png`` (band widths; the period against the first natural frequency).
Run ``python experiments/structure_bands.py --samples 400``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from stickslip.campaign.runner import Campaign
from stickslip.campaign.store import open_store
from stickslip.config.parse import example_config_path, parse_config

FIELDS = """
[uncertainty.shear_modulus]
field = "lognormal"
dispersion = 0.1
correlation_length = 500.0
[uncertainty.density]
field = "lognormal"
dispersion = 0.05
correlation_length = 300.0
[uncertainty.outer_diameter]
field = "lognormal"
dispersion = 0.02
correlation_length = 1000.0
[uncertainty.damping_ratios]
distribution = "gamma"
dispersion = 0.2
"""
MATRICES = """
[uncertainty.matrices]
mass_dispersion = 0.1
stiffness_dispersion = 0.1
"""
CASES = {"bit law": "", "+ fields": FIELDS, "+ matrices": MATRICES, "+ both": FIELDS + MATRICES}
SHOWN = ("period", "speed_max", "stick_fraction", "torque_mean", "torque_range", "breakaway_torque")


def main(samples: int = 400, duration: float = 60.0, out: str = "experiments/results",
         jobs: int = 2, seed: int = 17, figure: bool = True) -> dict:
    base = example_config_path().read_text().replace("duration = 60.0", f"duration = {duration}")
    work = Path(tempfile.mkdtemp(prefix="structure-bands-"))
    result = {"samples": samples, "duration_s": duration, "seed": seed, "cases": {}}
    data = {}
    try:
        for name, tables in CASES.items():
            store = work / f"{len(data)}.zarr"
            started = time.perf_counter()
            summary = Campaign(parse_config(base + tables, f"{name}.toml"), store, samples=samples,
                               seed=seed, n_jobs=jobs, progress=False).run()
            wall = time.perf_counter() - started
            with open_store(store) as ds:
                values = {k: ds[k].values for k in SHOWN}
                values["f1"] = ds["natural_frequency"].values[:, 0] if "natural_frequency" in ds \
                    else None
                values["a0"] = ds["a0"].values
            data[name] = values
            bands = {}
            for key in SHOWN:
                v = values[key][np.isfinite(values[key])]
                lo, mid, hi = np.quantile(v, [0.025, 0.5, 0.975]) if v.size else (np.nan,) * 3
                bands[key] = {"q025": float(lo), "median": float(mid), "q975": float(hi),
                              "finite": int(v.size)}
            result["cases"][name] = {"bands": bands, "ok": summary["ok"], "wall_time_s": wall}
            if values["f1"] is not None:
                f1 = values["f1"]
                result["cases"][name]["f1_hz"] = {"mean": float(np.mean(f1)),
                                                  "cv": float(np.std(f1) / np.mean(f1))}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    ref = result["cases"]["bit law"]["bands"]
    for name, case in result["cases"].items():
        case["width_ratio"] = {k: (case["bands"][k]["q975"] - case["bands"][k]["q025"])
                               / (ref[k]["q975"] - ref[k]["q025"]) for k in SHOWN}
    print(f"field case, {samples} realizations of {duration:g} s a campaign, seed {seed} "
          "(the same bit-law draws in every case); 95 % bands, and their width / the bit-law band's")
    for key in SHOWN:
        line = f"  {key:17s}"
        for name, case in result["cases"].items():
            b = case["bands"][key]
            line += f" | {name}: [{b['q025']:.4g}, {b['q975']:.4g}] x{case['width_ratio'][key]:.2f}"
        print(line)
    for name, case in result["cases"].items():
        if "f1_hz" in case:
            print(f"  first natural frequency, {name}: mean {case['f1_hz']['mean']:.4f} Hz, "
                  f"coefficient of variation {100 * case['f1_hz']['cv']:.2f} %")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "structure_bands.json").write_text(json.dumps(result, indent=2))
    if figure:
        _figure(result, data, out / "structure_bands.png")
    return result


def _figure(result, data, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    names = list(result["cases"])
    x = np.arange(len(SHOWN))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        ax.bar(x + (i - (len(names) - 1) / 2) * width,
               [result["cases"][name]["width_ratio"][k] for k in SHOWN], width, label=name)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(x, SHOWN, rotation=30, ha="right")
    ax.set_ylabel("95 % band width / bit-law band width")
    ax.set_title(f"field case, {result['samples']} realizations of {result['duration_s']:g} s")
    ax.legend(fontsize=8)
    both = data["+ both"]
    ok = np.isfinite(both["period"])
    sc = bx.scatter(both["f1"][ok], both["period"][ok], c=both["a0"][ok], s=8, cmap="viridis")
    fig.colorbar(sc, ax=bx, label="a0 (N m)")
    bx.set_xlabel("first natural frequency of the realization (Hz)")
    bx.set_ylabel("median stick-slip period (s)")
    bx.set_title("+ both: the period moves with the first frequency")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=400)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="experiments/results")
    args = parser.parse_args()
    main(args.samples, args.duration, args.out, args.jobs)
