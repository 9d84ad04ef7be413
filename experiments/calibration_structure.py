"""Structure identified with the law (issue 13, item 3): a record of the field-case well made
with a string 30 % stiffer and a first mode three times more damped than the config says,
calibrated with ``structure=("stiffness", "inertia", "damping")`` on the nominal config.
Printed: each unknown's posterior median and 95 % interval against the truth, and the
identifiability the calibration reports.

    python experiments/calibration_structure.py            # ~3-5 min on 2 cores
"""

from __future__ import annotations

import argparse
import json

import numpy as np

TRUTH = {"stiffness_scale": 1.3, "inertia_scale": 1.0, "damping_ratio_1": 0.015}


def record(duration: float, seed: int):
    import dataclasses

    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import DEFAULT_DAMPING_RATIOS, modal_model
    from stickslip.records.read import record_from_arrays
    from stickslip.reference import synthetic_record

    string = field_case()
    string = dataclasses.replace(string, shear_modulus=string.shear_modulus * TRUTH["stiffness_scale"])
    ratios = (TRUTH["damping_ratio_1"],) + tuple(DEFAULT_DAMPING_RATIOS[1:])
    frame = synthetic_record(modal_model(string, damping_ratios=ratios), hysteretic_law(),
                             duration=duration, seed=seed)
    return record_from_arrays(frame.time.values, frame.bit_speed.values, frame.bit_torque.values,
                              12.57, source="stiffer field case")


def main(duration: float = 200.0, n_jobs: int = 2, seed: int = 3, rounds: int = 5,
         per_round: int = 384) -> dict:
    from stickslip.config.parse import example_config_path, load_config
    from stickslip.identify.calibration import Calibration

    config = load_config(example_config_path())
    cal = Calibration(config, n_jobs=n_jobs, seed=seed, max_rounds=rounds,
                      simulations_per_round=per_round, progress=False,
                      structure=("stiffness", "inertia", "damping")).fit(record(duration, seed))
    rows = {}
    for name, truth in TRUTH.items():
        p = cal.posterior_[name]
        rows[name] = {"truth": truth, "median": p["median"], "q025": p["q025"], "q975": p["q975"],
                      "covered": bool(p["q025"] <= truth <= p["q975"]),
                      "identifiability": cal.identifiability_["parameters"][name]}
        print(f"{name:16s} truth {truth:<7.4g} median {p['median']:.4g}  95 % [{p['q025']:.4g}, "
              f"{p['q975']:.4g}]  {'covered' if rows[name]['covered'] else 'NOT covered'}; "
              f"{rows[name]['identifiability']}")
    pairs = cal.identifiability_["strongly_correlated_pairs"]
    print("strongly correlated pairs:", json.dumps(pairs))
    print(f"predictive check: {cal.summary()['predictive_consistent']} indicators consistent; "
          f"{cal.simulations_ + cal.predictive} simulations, {cal.wall_time_s_:.0f} s")
    return {"rows": rows, "pairs": pairs}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=200.0)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    main(duration=args.duration, n_jobs=args.jobs)
