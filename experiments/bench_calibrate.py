"""Benchmark: `stickslip calibrate` on a 300 s record at 50 Hz on 2 cores (goal: < 3 minutes).

Prints the wall time, the number of simulations and the share of the time spent in the
simulations' kernel and summaries, with the posterior of the reference record beside its truth.

    python experiments/bench_calibrate.py [--jobs 2] [--duration 300]
"""

from __future__ import annotations

import argparse
import time


def main(duration: float = 300.0, jobs: int = 2, simulations_per_round: int = 384,
         max_rounds: int = 6) -> dict:
    import numpy as np

    from stickslip.identify.calibration import Calibration
    from stickslip.config.parse import example_config_path, load_config
    from stickslip.records.read import record_from_arrays
    from stickslip.reference import make_record, truth as reference_truth

    df = make_record(duration=duration)
    record = record_from_arrays(df.time.values, df.bit_speed.values, df.bit_torque.values,
                                df.top_speed.values, source="reference recipe")
    config = load_config(example_config_path())
    started = time.perf_counter()
    cal = Calibration(config, n_jobs=jobs, seed=1, progress=False,
                      simulations_per_round=simulations_per_round, max_rounds=max_rounds).fit(record)
    wall = time.perf_counter() - started
    n_sims = cal.simulations_ + cal.predictive
    truth = reference_truth()
    print(f"calibrate: {duration:g} s record at 50 Hz, {jobs} jobs: {wall:.1f} s wall "
          f"(goal < 180 s), {n_sims} simulations of {duration + 10:g} s "
          f"({len(cal.rounds_)} rounds), {1e3 * wall * jobs / n_sims:.1f} ms of a core per "
          "simulation, summaries included")
    print(f"  {'parameter':<26}{'truth':>10}{'median':>11}{'2.5 %':>11}{'97.5 %':>11}")
    for name, post in cal.posterior_.items():
        t = truth.get(name, np.nan)
        print(f"  {name:<26}{t:>10.4g}{post['median']:>11.4g}{post['q025']:>11.4g}"
              f"{post['q975']:>11.4g}")
    consistent = sum(r["verdict"] == "consistent" for r in cal.predictive_check_)
    print(f"  posterior-predictive check on the record: {consistent} of 10 indicators consistent")
    return {"wall_s": wall, "simulations": n_sims, "consistent": consistent}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--jobs", type=int, default=2)
    a = parser.parse_args()
    main(a.duration, a.jobs)
