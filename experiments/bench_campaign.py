"""Campaign speed and memory (issue: Monte Carlo). Prints its figures.

1. 1000 realizations x 60 s of the field case (a0 random) through ``stickslip campaign``, wall
   time of the whole command (start-up included) on 1 and 2 jobs, best of five interleaved
   runs each (and from the medians, and the median over the run pairs), and the parallel
   efficiency ``t1 / (2 t2)``.
2. A large campaign (10,000 realizations by default) streamed to its store: peak resident
   memory of the command and of its worker processes.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stickslip.config.parse import example_config_path


def run(samples: int, jobs: int, store: Path, config: Path) -> float:
    """Wall time (s) of the whole ``stickslip campaign`` command."""
    cmd = [sys.executable, "-m", "stickslip.cli", "campaign", str(config), "--samples",
           str(samples), "--jobs", str(jobs), "--seed", "1", "--out", str(store), "--no-progress"]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - start


def peak_memory(samples: int, jobs: int, store: Path, config: Path) -> tuple[float, float]:
    """Peak RSS (MB) of the campaign command itself and the largest of its worker processes."""
    code = ("import resource, sys; from stickslip.campaign.runner import Campaign;"
            "from stickslip.config.parse import load_config;"
            f"s = Campaign(load_config({str(config)!r}), {str(store)!r}, samples={samples}, seed=1,"
            f" n_jobs={jobs}, progress=False).run();"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, s['worker_peak_mb'])")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout.split()
    return float(out[-2]), float(out[-1])


def main(samples: int = 1000, big: int = 10_000, duration: float | None = None,
         repeats: int = 5) -> dict:
    config = example_config_path()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if duration is not None:  # tiny runs for the smoke test
            text = config.read_text().replace("duration = 60.0", f"duration = {duration}")
            config = tmp / "short.toml"
            config.write_text(text)
        run(8, 1, tmp / "warm.zarr", config)  # warm the file cache, not timed
        times = {1: [], 2: []}
        for k in range(repeats):  # interleaved; the best of each (this machine is shared)
            for jobs in (1, 2):
                times[jobs].append(run(samples, jobs, tmp / f"j{jobs}-{k}.zarr", config))
        t1, t2 = min(times[1]), min(times[2])
        efficiency = t1 / (2 * t2)
        median_efficiency = float(np.median(times[1]) / (2 * np.median(times[2])))
        # each 1-job run with the 2-job run right after it: a slow phase of the machine
        # (seconds long) then tends to hit both
        pair_efficiency = float(np.median(np.array(times[1]) / (2 * np.array(times[2]))))
        own, workers = peak_memory(big, 2, tmp / "big.zarr", config)
        store_mb = sum(f.stat().st_size for f in (tmp / "big.zarr").rglob("*") if f.is_file()) / 2**20
    label = f"{duration:g} s" if duration is not None else "60 s"
    print(f"{samples} realizations x {label} of the field case, whole `stickslip campaign` command:")
    runs = lambda j: ", ".join(f"{t:.2f}" for t in times[j])
    print(f"  1 job : {t1:6.2f} s wall (best of {repeats}: {runs(1)})")
    print(f"  2 jobs: {t2:6.2f} s wall (best of {repeats}: {runs(2)})   (goal < 8 s)")
    print(f"  parallel efficiency 1 -> 2 jobs: {efficiency:.0%} from the best runs, "
          f"{median_efficiency:.0%} from the medians, {pair_efficiency:.0%} median of the "
          f"run pairs   (goal >= 85 %)")
    print(f"{big} realizations streamed to the store ({store_mb:.0f} MB on disk): peak resident "
          f"{own:.0f} MB in the command, {workers:.0f} MB in the largest worker (goal < 1.5 GB)")
    return {"t1": t1, "t2": t2, "efficiency": efficiency, "median_efficiency": median_efficiency,
            "pair_efficiency": pair_efficiency,
            "peak_mb": own, "worker_mb": workers}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--big", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    main(args.samples, args.big, repeats=args.repeats)
