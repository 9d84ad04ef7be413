"""Calibration on records the calibrated model did not make: a finer string model, another
fluctuation law, another time step and other sensor noise.

Records: the field-case well on 300 elements and 30 modes (the calibration uses 100 and 10),
dt 0.256 ms, the seed's hysteretic law, a torque factor with a Gamma marginal and a
squared-exponential correlation (Karhunen-Loeve, `stickslip.stochastic.TorqueFluctuation`; the
calibration assumes a lognormal Ornstein-Uhlenbeck factor), speed and torque noise of 0.1 rad/s
and 60 N m. For each record a second one of the same truth is held out and the share of its
indicators inside the 95 % bands of the predictive campaign is counted, for the calibration and
for the former least-squares recipe.

    python experiments/calibration_mismatch.py --records 8 --duration 120 --out out/mismatch
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def mismatched_record(duration: float, seed: int, dispersion: float, correlation: float):
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model
    from stickslip.records.read import record_from_arrays
    from stickslip.solver.scheme import simulate
    from stickslip.stochastic import TorqueFluctuation

    rng = np.random.default_rng(seed)
    rate, start_up = 50.0, 20.0
    n = int(round((duration + start_up) * rate)) + 1
    factor = TorqueFluctuation(dispersion=dispersion, correlation_length=correlation,
                               correlation="squared_exponential").sample(1, n, rate, rng)[0]
    ds = simulate(modal_model(field_case(), 300, 30), hysteretic_law(), top_speed=12.57,
                  duration=duration + start_up, dt=0.256e-3, output_rate=rate, torque_factor=factor)
    keep = ds.time.values >= start_up - 1e-9
    m = int(keep.sum())
    t = np.round(ds.time.values[keep] - start_up, 6)
    return record_from_arrays(t, ds.bit_speed.values[keep] + 0.1 * rng.standard_normal(m),
                              ds.bit_torque.values[keep] + 60.0 * rng.standard_normal(m),
                              12.57 + 0.02 * rng.standard_normal(m), source=f"mismatch {seed}")


def main(records: int = 8, duration: float = 120.0, out: str = "out/mismatch", samples: int = 200,
         simulations_per_round: int = 384, max_rounds: int = 6) -> dict:
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from calibration_sbc import held_out_coverage, least_squares_config

    from stickslip.identify.calibration import Calibration
    from stickslip.config.parse import example_config_path, load_config

    config = load_config(example_config_path())
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(99)
    rows = []
    for i in range(records):
        dispersion, correlation = float(rng.uniform(0.03, 0.12)), float(rng.uniform(0.2, 1.5))
        seed = 1000 + 2 * i
        record = mismatched_record(duration, seed, dispersion, correlation)
        held_out = mismatched_record(duration, seed + 1, dispersion, correlation)
        t0 = time.perf_counter()
        cal = Calibration(config, n_jobs=2, seed=seed, progress=False,
                          simulations_per_round=simulations_per_round, max_rounds=max_rounds).fit(record)
        row = {"seed": seed, "dispersion": dispersion, "correlation": correlation,
               "wall_time_s": time.perf_counter() - t0,
               "posterior": {k: [v["q025"], v["median"], v["q975"]] for k, v in cal.posterior_.items()}}
        with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
            tmp = Path(tmp)
            model, _ = cal.write_model(tmp / "model.toml")
            row["calibrated"] = held_out_coverage(load_config(model), held_out, tmp / "c.zarr",
                                                  samples, seed)
            try:
                ls = least_squares_config(config, record, cal.model_config("x").simulation.duration)
            except (ValueError, ArithmeticError) as err:
                row["least_squares"] = {"error": str(err)}
            else:
                row["least_squares"] = held_out_coverage(ls, held_out, tmp / "ls.zarr", samples, seed)
        rows.append(row)
        c = sum(row["calibrated"].values())
        ls_n = sum(v for v in row["least_squares"].values() if isinstance(v, bool))
        print(f"record {i + 1}: factor dispersion {dispersion:.3f}, correlation {correlation:.2f} s; "
              f"held-out indicators inside: calibrated {c}/10, least squares {ls_n}/10; "
              f"a0 {row['posterior']['a0'][1]:.0f} [{row['posterior']['a0'][0]:.0f}, "
              f"{row['posterior']['a0'][2]:.0f}] (truth 4706)", flush=True)
        (out_dir / "mismatch.json").write_text(json.dumps(rows, indent=2))
    cal_in = sum(sum(r["calibrated"].values()) for r in rows)
    ls_in = sum(sum(v for v in r["least_squares"].values() if isinstance(v, bool)) for r in rows)
    ls_total = sum(sum(isinstance(v, bool) for v in r["least_squares"].values()) for r in rows)
    a0_cov = sum(r["posterior"]["a0"][0] <= 4705.8 <= r["posterior"]["a0"][2] for r in rows)
    g_cov = sum(r["posterior"]["g1g2"][0] <= 1.95 * 3e-3 <= r["posterior"]["g1g2"][2] for r in rows)
    summary = {"records": len(rows), "calibrated_inside": cal_in, "calibrated_total": 10 * len(rows),
               "least_squares_inside": ls_in, "least_squares_total": ls_total,
               "a0_in_95": a0_cov, "g1g2_in_95": g_cov}
    print(f"\nmismatched records: held-out indicators inside the 95 % bands: calibrated "
          f"{cal_in}/{10 * len(rows)}, least squares {ls_in}/{ls_total}; the 95 % interval holds "
          f"the true a0 on {a0_cov}/{len(rows)} and g1g2 on {g_cov}/{len(rows)} records")
    (out_dir / "mismatch_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=8)
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--out", default="out/mismatch")
    a = parser.parse_args()
    main(a.records, a.duration, a.out, a.samples)
