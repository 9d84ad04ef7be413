"""How often identify's 95 % intervals hold the law that made the record.

Records of the seed's hysteretic law with the reference recipe (a lognormal Ornstein-Uhlenbeck
torque fluctuation inside the dynamics, white sensor noise; ``stickslip.reference``), each
identified by least squares. The intervals are counted twice: as the independent residuals'
(``s^2 (J'J)^-1``, normal quantile), as the least squares', robust to residuals correlated
within a cycle (the cluster sandwich, Student's t with C - 1 degrees of freedom), and as
identify's, the instrumental ones (``stickslip.identify.instruments``).

    python experiments/identify_coverage.py [--records 20] [--duration 300]
    python experiments/identify_coverage.py --bias-sources [--records 4]

``--bias-sources`` instead averages the estimates over the records with each source of error
switched off in turn (sensor noise on speed or torque, the torque fluctuation), to tell which
one biases the fit.
"""

import argparse

import numpy as np

from stickslip.identify import least_squares as ls
from stickslip.records.read import record_from_arrays
from stickslip.model.bitrock import hysteretic_law
from stickslip.model.drillstring import field_case
from stickslip.model.modal import modal_model
from stickslip.reference import make_record, synthetic_record
from stickslip.schema import SEED_VALUES

TRUTH = {"a0": SEED_VALUES["a0"], "a2": SEED_VALUES["a2"], "a3": SEED_VALUES["a3"],
         "g1g2": SEED_VALUES["g1"] * SEED_VALUES["g2"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=20)
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--first-seed", type=int, default=1001,
                        help="records are synthetic_record seeds first-seed .. first-seed + records - 1")
    parser.add_argument("--bias-sources", action="store_true",
                        help="mean estimates with each source of error switched off in turn")
    args = parser.parse_args()
    if args.bias_sources:
        return bias_sources(args.records, args.duration)
    held = {"independent": dict.fromkeys(TRUTH, 0), "cluster": dict.fromkeys(TRUTH, 0),
            "instrumental": dict.fromkeys(TRUTH, 0)}
    widths = {"independent": [], "cluster": [], "instrumental": []}
    real_cluster = ls.cluster_covariance
    n = 0
    for seed in range(args.first_seed, args.first_seed + args.records):
        frame = make_record(duration=args.duration, seed=seed)
        record = record_from_arrays(frame.time.values, frame.bit_speed.values,
                                    frame.bit_torque.values, frame.top_speed.values)
        for name in ("independent", "cluster"):
            ls.cluster_covariance = real_cluster if name == "cluster" else \
                (lambda jac, resid, clusters, fallback: fallback)
            fit = ls.LawIdentification(law="hysteretic", per_cycle=False).fit(record)
            if name == "independent":  # the normal quantile of the old intervals
                scale = ls.interval_multiplier(None) / ls.interval_multiplier(fit.interval_cycles_)
                lo_hi = {k: (fit.parameters_[k] - scale * (fit.parameters_[k] - v[0]),
                             fit.parameters_[k] + scale * (v[1] - fit.parameters_[k]))
                         for k, v in fit.least_squares_intervals_.items()}
            else:
                lo_hi = fit.least_squares_intervals_
            for tag, intervals in ((name, lo_hi), ("instrumental", fit.intervals_)):
                if tag == "instrumental" and name != "cluster":
                    continue
                for k, truth in TRUTH.items():
                    if k in intervals:
                        held[tag][k] += int(intervals[k][0] <= truth <= intervals[k][1])
                widths[tag].append((intervals["a0"][1] - intervals["a0"][0]) / TRUTH["a0"])
        ls.cluster_covariance = real_cluster
        n += 1
        print(f"record {seed}: {fit.interval_cycles_} cycles, kind {fit.kind_}; a0 {fit.parameters_['a0']:.0f}"
              f" [{fit.intervals_['a0'][0]:.0f}, {fit.intervals_['a0'][1]:.0f}]", flush=True)
    print(f"{n} records of {args.duration:g} s (truth: " + ", ".join(f"{k} {v:.4g}" for k, v in TRUTH.items()) + ")")
    for name in held:
        print(f"  {name:12s} intervals hold the truth: " + ", ".join(f"{k} {v}/{n}" for k, v in held[name].items())
              + f"; a0's interval width, median {100 * np.median(widths[name]):.2f} % of a0")


BIAS_CASES = {"reference recipe": {}, "no speed noise": {"speed_noise": 0.0},
              "no torque noise": {"torque_noise": 0.0}, "no fluctuation": {"torque_std": 1e-6},
              "no noise, no fluctuation": {"speed_noise": 0.0, "torque_noise": 0.0, "torque_std": 1e-6}}


def bias_sources(records, duration):
    model, law = modal_model(field_case()), hysteretic_law()
    print(f"mean estimates over {records} records of {duration:g} s (truth: "
          + ", ".join(f"{k} {v:.4g}" for k, v in TRUTH.items()) + ")")
    for name, settings in BIAS_CASES.items():
        estimates = []
        for seed in range(1001, 1001 + records):
            frame = synthetic_record(model, law, duration=duration, seed=seed, **settings)
            record = record_from_arrays(frame.time.values, frame.bit_speed.values,
                                        frame.bit_torque.values, frame.top_speed.values)
            p = ls.LawIdentification(law="hysteretic", per_cycle=False).fit(record).parameters_
            estimates.append([p["a0"], p["a2"], p["a3"], p.get("g1g2", p.get("g1", np.nan) * p.get("g2", np.nan))])
        mean = np.mean(estimates, axis=0)
        print(f"  {name:26s} " + ", ".join(f"{k} {v:.4g} ({100 * (v / TRUTH[k] - 1):+.1f} %)"
                                             for k, v in zip(TRUTH, mean)), flush=True)


if __name__ == "__main__":
    main()
