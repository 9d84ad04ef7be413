"""Is the torque factor's shape why calibrate's law intervals miss on this simulator's records?

The same truths, wells and seeds as run_chain.py, with the simulator's Gaussian-correlated
factor replaced by an Ornstein-Uhlenbeck one (the project's model) of the same std and the
truth's correlation time; then calibrate on A, as run_chain does, and the intervals against the
truth. If the misses go with the shape, the law's intervals are conditional on the factor model.

    python factor_shape_probe.py --wells w1km --seeds 1-3 --out /tmp/work/ou
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import simulator  # noqa: E402
from run_chain import STICKSLIP, make_records, parse_seeds  # noqa: E402

NAMES = ("a0", "a2", "a3", "g1g2", "torque_std")


def ou_factor_paths(times_list, std, corr_time, rng, components=None):
    """F = exp(X - std^2/2) with X an OU process (std, correlation time corr_time), exact on
    the union of the times."""
    times = np.concatenate(times_list)
    order = np.argsort(times, kind="stable")
    t = times[order]
    decay = np.exp(-np.diff(t) / corr_time)
    x = np.empty(t.size)
    x[0] = std * rng.standard_normal()
    noise = std * np.sqrt(1.0 - decay ** 2) * rng.standard_normal(t.size - 1)
    for k in range(1, t.size):
        x[k] = decay[k - 1] * x[k - 1] + noise[k - 1]
    out = np.empty(times.size)
    out[order] = np.exp(x - 0.5 * std ** 2)
    edges = np.cumsum([0] + [len(a) for a in times_list])
    return [out[a:b] for a, b in zip(edges[:-1], edges[1:])]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--wells", default="w1km")
    ap.add_argument("--seeds", default="1-3")
    ap.add_argument("--out", default="/tmp/work/ou")
    args = ap.parse_args(argv)
    simulator.torque_factor_paths = ou_factor_paths  # simulate() looks it up at each call
    held = {name: 0 for name in NAMES}
    runs = 0
    for well in args.wells.split(","):
        for seed in parse_seeds(args.seeds):
            run = Path(args.out) / f"{well}_s{seed}"
            run.mkdir(parents=True, exist_ok=True)
            truth = make_records(run, well, seed, 250.0, 100.0, 1.0e-3)
            if not (run / "summary.json").exists():
                subprocess.run([STICKSLIP, "calibrate", "A.csv", "--config",
                                str(HERE / "configs" / f"{well}.toml"), "--out", "model.toml",
                                "--json", "summary.json", "--jobs", "2", "--seed", str(seed),
                                "--quiet"], cwd=run, check=True, capture_output=True)
            post = json.loads((run / "summary.json").read_text())["posterior"]
            row = []
            for name in NAMES:
                q = post[name]
                inside = q["q025"] <= truth[name] <= q["q975"]
                held[name] += inside
                row.append(f"{name} {truth[name]:.4g} [{q['q025']:.4g}, {q['q975']:.4g}]"
                           + ("" if inside else " OUT"))
            runs += 1
            print(f"{run.name}: " + "; ".join(row), flush=True)
    print("held: " + ", ".join(f"{k} {v}/{runs}" for k, v in held.items())
          + f" ({sum(held.values())}/{runs * len(NAMES)})")


if __name__ == "__main__":
    main()
