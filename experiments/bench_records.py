"""Record tools on a one-hour record at 1 kHz (3.6 M samples). Prints its figures.

The record is the field case simulated for 3,600 s with 1 kHz output plus sensor noise
(made in this run). Timed: writing it as CSV (not a goal), loading the CSV with every check
and glitch scan (goal < 5 s), then segmentation + SWA + cycle statistics (goal < 10 s,
one core).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from stickslip.model.bitrock import hysteretic_law
from stickslip.cycles.segmentation import cycle_grids, cycle_statistics, segment, sliding_window_average
from stickslip.model.drillstring import field_case
from stickslip.model.modal import modal_model
from stickslip.records.read import load_record
from stickslip.solver.scheme import simulate


def make_csv(path: Path, duration: float, rate: float) -> int:
    ds = simulate(modal_model(field_case()), hysteretic_law(), top_speed=12.57, duration=duration,
                  output_rate=rate)
    rng = np.random.default_rng(0)
    n = ds.sizes["time"]
    pd.DataFrame({"time": ds.time.values,
                  "bit_speed": ds.bit_speed.values + 0.05 * rng.standard_normal(n),
                  "bit_torque": ds.bit_torque.values + 30 * rng.standard_normal(n),
                  "top_speed": 12.57 + 0.02 * rng.standard_normal(n)}).to_csv(
        path, index=False, float_format="%.9g")
    return n


def main(duration: float = 3600.0, rate: float = 1000.0) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hour.csv"
        start = time.perf_counter()
        n = make_csv(path, duration, rate)
        made = time.perf_counter() - start
        start = time.perf_counter()
        record = load_record(path)
        load = time.perf_counter() - start
    start = time.perf_counter()
    seg = segment(record)
    t_seg = time.perf_counter() - start
    start = time.perf_counter()
    sliding_window_average(record.bit_speed.values, record.bit_torque.values, 0.01)
    sliding_window_average(record.bit_speed.values, record.bit_acceleration.values, 0.01)
    t_swa = time.perf_counter() - start
    start = time.perf_counter()
    cycles = cycle_grids(record, seg)
    cycle_statistics(cycles)
    t_stats = time.perf_counter() - start
    analysis = t_seg + t_swa + t_stats
    print(f"one record of {duration:g} s at {rate:g} Hz: {n:,} samples, {seg.n_cycles} cycles "
          f"(simulated and written as CSV in {made:.1f} s)")
    print(f"  load CSV with checks and glitch scan : {load:6.2f} s   (goal < 5 s)")
    print(f"  segmentation                         : {t_seg:6.2f} s")
    print(f"  SWA of torque and acceleration       : {t_swa:6.2f} s")
    print(f"  cycle grids + statistics             : {t_stats:6.2f} s")
    print(f"  segmentation + SWA + statistics      : {analysis:6.2f} s   (goal < 10 s, one core)")
    return {"samples": n, "load_s": load, "analysis_s": analysis, "cycles": seg.n_cycles}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    args = parser.parse_args()
    main(args.duration, args.rate)
