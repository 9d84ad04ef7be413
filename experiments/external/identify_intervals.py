"""How often identify's 95 % intervals hold the external simulator's truth (instrumental and
plain least squares), on the records of ``run_chain.py --records-only``:

    python experiments/external/run_chain.py --wells w3km,w2km --seeds 1-6 --records-only --out RUNS
    python experiments/external/identify_intervals.py RUNS
"""
import json
import sys
from pathlib import Path

from stickslip.identify.least_squares import LawIdentification
from stickslip.records.read import load_record


def main(runs: Path):
    held = {"least squares": {}, "instrumental": {}}
    for run in sorted(p for p in runs.iterdir() if (p / "A.csv").exists()):
        truth = json.loads((run / "truth.json").read_text())
        fit = LawIdentification(law="hysteretic", per_cycle=False).fit(load_record(run / "A.csv"))
        shown = []
        for name in ("a0", "a2", "a3", "g1g2", "g1", "g2"):
            if name not in fit.intervals_:
                continue
            for method, intervals in (("least squares", fit.least_squares_intervals_),
                                      ("instrumental", fit.intervals_)):
                lo, hi = intervals[name]
                count = held[method].setdefault(name, [0, 0])
                count[0] += int(lo <= truth[name] <= hi)
                count[1] += 1
            lo, hi = fit.intervals_[name]
            shown.append(f"{name} {truth[name]:.4g}: {fit.parameters_[name]:.4g} [{lo:.4g}, {hi:.4g}]")
        tau = fit.instruments_.get("fluctuation_time_s", float("nan"))
        print(f"{run.name}: fluctuation time {tau:.3g} s (truth {truth['torque_corr_time']:.3g}); "
              + "; ".join(shown), flush=True)
    for method, counts in held.items():
        total = sum(c[0] for c in counts.values()), sum(c[1] for c in counts.values())
        print(f"  {method:14s} intervals hold the truth: "
              + ", ".join(f"{k} {c[0]}/{c[1]}" for k, c in counts.items())
              + f"; all {total[0]}/{total[1]}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
