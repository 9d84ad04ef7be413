"""Which model-discrepancy rule holds the held-out records: the external pairs' stores, offline.

For each pair made by run_chain.py (RUN/P.zarr: the campaign of the calibrated model; RUN/summary.json:
calibrate's predictive check on record A), record B is compared as `stickslip report` does, with
the simulated indicator values first moved by the gap d = A - predictive median by each rule:

- none: the model's own bands;
- out95 / out80: moved by d and widened by sqrt(2) where A lies outside its central 95 % / 80 %;
- shrink: the positive-part James-Stein gap k d, k = max(0, 1 - s^2 / d^2) with s the predictive
  sd, widened by sqrt(1 + k);
- every: moved by d and widened by sqrt(2) about the median on every indicator (what report did
  with [discrepancy] until the pairs rule);
- pairs: the median moved by d plus the differences of two model draws, on every indicator
  (what report does now, stickslip.comparison.report.with_discrepancy: the same as "every" for a
  normal indicator, and right for skewed ones too, whose new records' deviation from median +
  gap is the symmetric X - X'; chosen on theory and a synthetic test, not on
  these pairs).

    python experiments/external/discrepancy_rules.py [--runs experiments/external/runs]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def moved(rule, sim, check):
    med = np.median(sim)
    d = check["measured"] - check["predictive_median"]
    p = check["percentile"]
    if rule == "none":
        return sim
    if rule == "pairs":
        from stickslip.comparison.report import INDICATOR_DOMAINS, with_discrepancy

        return with_discrepancy(sim, d, 1, INDICATOR_DOMAINS.get(check["indicator"], (-np.inf, np.inf)))
    if rule == "shrink":
        sd = (check["predictive_q975"] - check["predictive_q025"]) / (2 * 1.96)
        k = max(0.0, 1.0 - sd ** 2 / d ** 2) if d else 0.0
        return med + k * d + np.sqrt(1 + k) * (sim - med)
    edge = {"out95": 2.5, "out80": 10.0, "every": 50.0}[rule]
    if rule == "every" or not (edge <= p <= 100 - edge):
        return med + d + np.sqrt(2.0) * (sim - med)
    return sim


def main():
    import xarray as xr

    from stickslip import load_record
    from stickslip.comparison.report import CampaignData, compare, percentile_rank

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(HERE / "runs"))
    args = ap.parse_args()
    rules = ("none", "out95", "out80", "shrink", "every", "pairs")
    inside = {r: [0, 0] for r in rules}
    outside = {r: {} for r in rules}
    for run in sorted(Path(args.runs).glob("w*_s*")):
        if not (run / "P.zarr").exists():
            continue
        checks = {r["indicator"]: r for r in json.loads((run / "summary.json").read_text())["predictive_check"]}
        campaign = CampaignData(xr.open_zarr(run / "P.zarr"))
        with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rows = compare(campaign, load_record(str(run / "B.csv")), discrepancy=False)["indicators"]
        for row in rows:
            name = row["indicator"]
            sim = campaign.indicators[name][np.isfinite(campaign.indicators[name])]
            for rule in rules:
                ok = 2.5 <= percentile_rank(moved(rule, sim, checks[name]), row["measured"]) <= 97.5
                inside[rule][0] += ok
                inside[rule][1] += 1
                if not ok:
                    outside[rule][name] = outside[rule].get(name, 0) + 1
    for rule in rules:
        k, n = inside[rule]
        print(f"{rule:7s} held-out inside {k}/{n} = {100 * k / max(n, 1):.0f} %   outside: "
              + ", ".join(f"{a} {b}" for a, b in sorted(outside[rule].items(), key=lambda x: -x[1])))


if __name__ == "__main__":
    main()
