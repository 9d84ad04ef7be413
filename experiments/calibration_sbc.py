"""Simulation-based calibration (Talts et al. 2018) of `stickslip calibrate`, and the
posterior-predictive coverage of held-out records against the least-squares recipe it replaces.

For each well (the field case at 120 rpm and a 3.3 km well at 10 rad/s with other law values):
truths are drawn from the calibration's prior (truncated to laws that stick and slip: a record
needs two cycles), a record is simulated (lognormal Ornstein-Uhlenbeck torque factor inside the
dynamics, white sensor noise, 20 s start-up cut), calibrated, and a second record of the same
truth (new fluctuation and noise) is held out. Printed and written to OUT/sbc.json:

- per parameter, how often the 50 % and 90 % central posterior intervals hold the truth, with
  the binomial 95 % acceptance range, and the rank histograms (OUT/sbc_ranks.png);
- the share of the report's 10 indicators of the held-out record inside the 95 % bands of the
  posterior-predictive campaign (MODEL.toml -> Campaign -> report.compare), against the same for
  the least-squares recipe of the former demo (global fit, a0 Gamma from per-cycle fits, the
  fluctuation estimated from the cycles).

    python experiments/calibration_sbc.py --records 20 --duration 120 --out out/sbc
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SECOND_WELL = """
[drillstring]
density = 7800.0
shear_modulus = 79.3e9
[[drillstring.sections]]
name = "drill pipe 5 in"
length = 3000.0
outer_diameter = 0.127
inner_diameter = 0.1086
[[drillstring.sections]]
name = "heavy-weight pipe"
length = 140.0
outer_diameter = 0.127
inner_diameter = 0.0762
[[drillstring.sections]]
name = "collars"
length = 180.0
outer_diameter = 0.1651
inner_diameter = 0.0714
[operation]
top_speed = 10.0
[bit]
law = "hysteretic"
a0 = 3000.0
a2 = 3.0
a3 = 3.0
g1 = 1.5
g2 = 2.5e-3
"""


def wells() -> dict:
    from stickslip.config.parse import load_config, parse_config, example_config_path

    return {"field": load_config(example_config_path()), "3.3km": parse_config(SECOND_WELL, "3.3km well")}


def draw_truth(prior, rng) -> dict:
    return dict(zip(prior.names, prior.sample(1, rng)[0]))


def make_record(config, truth: dict, duration: float, seed: int):
    """A record of ``config``'s well with the truth's law and fluctuation (Dataset)."""
    from stickslip.model.bitrock import law_from_parameters
    from stickslip.identify.calibration_result import law_parameters
    from stickslip.records.read import record_from_arrays
    from stickslip.reference import synthetic_record

    held = {"a1": config.bit.a1, "g1": config.bit.g1}
    law = law_from_parameters(config.bit.law, **{k: float(np.asarray(v)) for k, v in
                                                  law_parameters(truth, config.bit.law, held).items()})
    df = synthetic_record(config.modal_model(), law, duration=duration, seed=seed,
                          top_speed=config.operation.top_speed, torque_std=truth["torque_std"],
                          torque_correlation_time=truth["torque_correlation_time"])
    return record_from_arrays(df.time.values, df.bit_speed.values, df.bit_torque.values,
                              df.top_speed.values, source=f"synthetic seed {seed}")


def sticks_and_slips(record, omega) -> bool:
    from stickslip.cycles.segmentation import segment

    try:
        return segment(record, omega=omega, min_cycles=3).n_cycles >= 3
    except ValueError:
        return False


def least_squares_config(config, record, duration: float):
    """The former demo's recipe: global least squares, a0 ~ Gamma fitted to per-cycle a0,
    the fluctuation estimated from the cycles."""
    from stickslip.config.parse import parse_config
    from stickslip.config.write import replace, write_config
    from stickslip.cycles.segmentation import cycle_grids, cycle_statistics, segment
    from stickslip.identify.least_squares import LawIdentification
    from stickslip.stochastic import estimate_torque_fluctuation, fit_distribution

    seg = segment(record, omega=config.operation.top_speed)
    ident = LawIdentification(law=config.bit.law, a1=config.bit.a1).fit(record, seg)
    a0 = ident.per_cycle_["a0"][np.isfinite(ident.per_cycle_["a0"])]
    gamma = fit_distribution(a0, "gamma", "mle")
    fl = estimate_torque_fluctuation(cycle_statistics(cycle_grids(record, seg)))
    bit = {k: float(v) for k, v in ident.law_.parameters.items()}
    c = replace(config, bit=bit, simulation={"duration": duration},
                uncertainty={"a0": {"distribution": "gamma", "mean": gamma.mean_value,
                                    "dispersion": gamma.dispersion},
                             "torque_factor": {"dispersion": fl.dispersion,
                                               "correlation_length": fl.correlation_length}})
    return parse_config(write_config(c), "least-squares recipe")


def held_out_coverage(config, record, store: Path, samples: int, seed: int) -> dict:
    """Indicators of ``record`` inside the 95 % bands of ``config``'s campaign (the report's
    comparison, sensor noise included)."""
    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.store import open_store
    from stickslip.comparison.report import CampaignData, compare

    Campaign(config, store, samples=samples, seed=seed, n_jobs=2, progress=False).run()
    with open_store(store) as ds:
        data = CampaignData(ds)
    rows = compare(data, record, config.operation.top_speed)["indicators"]
    return {r["indicator"]: r["verdict"] == "consistent" for r in rows}


def binomial_range(n: int, p: float) -> tuple[int, int]:
    from scipy import stats

    return int(stats.binom.ppf(0.025, n, p)), int(stats.binom.ppf(0.975, n, p))


def main(records: int = 20, duration: float = 120.0, out: str = "out/sbc", samples: int = 200,
         wells_to_run=("field", "3.3km"), simulations_per_round: int = 384,
         max_rounds: int = 6, seed: int = 7, skip: int = 0) -> dict:
    from stickslip.identify.calibration import Calibration, default_prior
    from stickslip.config.parse import load_config

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    results, failures = [], []
    started = time.perf_counter()
    for well_name, config in wells().items():
        if well_name not in wells_to_run:
            continue
        bit = {k: getattr(config.bit, k) for k in ("a0", "a2", "a3", "g1", "g2")}
        prior = default_prior(config.bit.law, bit)
        rng = np.random.default_rng([seed, len(well_name)])
        done, tries, skipped = 0, 0, 0
        while done < records and tries < 5 * records:
            tries += 1
            truth = draw_truth(prior, rng)
            rec_seed = int(rng.integers(2**31))
            record = make_record(config, truth, duration, rec_seed)
            if not sticks_and_slips(record, config.operation.top_speed):
                continue
            held_out = make_record(config, truth, duration, rec_seed + 1)
            if not sticks_and_slips(held_out, config.operation.top_speed):
                continue
            if skipped < skip:  # done by an earlier run: the same truths follow in order
                skipped += 1
                done += 1
                continue
            t0 = time.perf_counter()
            try:
                cal = Calibration(config, n_jobs=2, seed=rec_seed, progress=False,
                                  simulations_per_round=simulations_per_round,
                                  max_rounds=max_rounds).fit(record)
            except ValueError as err:  # counted, not hidden: the table reports failures
                failures.append({"well": well_name, "seed": rec_seed, "truth": truth,
                                 "error": str(err)})
                print(f"{well_name}: calibration failed on seed {rec_seed}: {err}", flush=True)
                continue
            wall = time.perf_counter() - t0
            row = {"well": well_name, "seed": rec_seed, "truth": truth, "wall_time_s": wall,
                   "simulations": cal.simulations_ + cal.predictive, "coverage": {}, "rank": {},
                   "prior_widened": bool(np.any(cal.prior_.lower != prior.lower)
                                         or np.any(cal.prior_.upper != prior.upper)),
                   "own_record_consistent": sum(r["verdict"] == "consistent"
                                                for r in cal.predictive_check_)}
            for i, name in enumerate(cal.names_):
                x = cal.samples_[:, i]
                row["rank"][name] = float(np.mean(x < truth[name]))
                row["coverage"][name] = {
                    "50": bool(np.quantile(x, 0.25) <= truth[name] <= np.quantile(x, 0.75)),
                    "90": bool(np.quantile(x, 0.05) <= truth[name] <= np.quantile(x, 0.95))}
            with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
                tmp = Path(tmp)
                model, _ = cal.write_model(tmp / "model.toml")
                row["calibrated"] = held_out_coverage(load_config(model), held_out,
                                                      tmp / "calibrated.zarr", samples, rec_seed)
                try:
                    ls = least_squares_config(config, record, cal.model_config("x").simulation.duration)
                except (ValueError, ArithmeticError) as err:  # the former recipe can fail
                    row["least_squares"] = {"error": str(err)}
                else:
                    row["least_squares"] = held_out_coverage(ls, held_out, tmp / "ls.zarr",
                                                             samples, rec_seed)
            results.append(row)
            done += 1
            cov = sum(row["calibrated"].values())
            ls_cov = sum(v for v in row["least_squares"].values() if isinstance(v, bool))
            print(f"{well_name} #{done}: {wall:.0f} s, {row['simulations']} simulations; held-out "
                  f"indicators in the 95 % bands: calibrated {cov}/10, least squares {ls_cov}/10",
                  flush=True)
            (out_dir / "sbc.json").write_text(json.dumps(results, indent=2, default=float))
    table = summarise(results)
    table["failures"] = failures
    print(f"calibrations that failed: {len(failures)}")
    table["wall_time_s"] = time.perf_counter() - started
    (out_dir / "sbc_summary.json").write_text(json.dumps(table, indent=2))
    if results:
        figure_ranks(results, out_dir / "sbc_ranks.png")
    return table


def summarise(results: list) -> dict:
    table = {"parameters": {}, "predictive": {}}
    for well in sorted({r["well"] for r in results}) + ["all"]:
        rows = [r for r in results if well in ("all", r["well"])]
        n = len(rows)
        if not n:
            continue
        names = list(rows[0]["coverage"])
        lo50, hi50 = binomial_range(n, 0.5)
        lo90, hi90 = binomial_range(n, 0.9)
        table["parameters"][well] = {
            name: {"n": n, "covered_50": sum(r["coverage"][name]["50"] for r in rows),
                   "range_50": [lo50, hi50],
                   "covered_90": sum(r["coverage"][name]["90"] for r in rows),
                   "range_90": [lo90, hi90]} for name in names}
        cal = [v for r in rows for v in r["calibrated"].values()]
        ls = [v for r in rows for v in r["least_squares"].values() if isinstance(v, bool)]
        table["predictive"][well] = {
            "records": n, "least_squares_failed": sum("error" in r["least_squares"] for r in rows),
            "prior_widened": sum(r["prior_widened"] for r in rows), "calibrated_inside": int(sum(cal)), "calibrated_total": len(cal),
            "least_squares_inside": int(sum(ls)), "least_squares_total": len(ls),
            "median_wall_time_s": float(np.median([r["wall_time_s"] for r in rows])),
            "median_simulations": float(np.median([r["simulations"] for r in rows]))}
    print_table(table)
    return table


def print_table(table: dict) -> None:
    for well, params in table["parameters"].items():
        print(f"\nwell {well}: central posterior intervals holding the truth "
              "(binomial 95 % range in brackets)")
        print(f"  {'parameter':<26}{'50 % interval':>18}{'90 % interval':>18}")
        for name, v in params.items():
            ok50 = v["range_50"][0] <= v["covered_50"] <= v["range_50"][1]
            ok90 = v["range_90"][0] <= v["covered_90"] <= v["range_90"][1]
            print(f"  {name:<26}{v['covered_50']:>4}/{v['n']} [{v['range_50'][0]}-{v['range_50'][1]}]"
                  f"{'' if ok50 else ' !':<2}{v['covered_90']:>6}/{v['n']} [{v['range_90'][0]}-"
                  f"{v['range_90'][1]}]{'' if ok90 else ' !'}")
    print("\nheld-out records: indicators inside the 95 % bands of the predictive campaign")
    for well, v in table["predictive"].items():
        c = v["calibrated_inside"] / max(v["calibrated_total"], 1)
        ls = v["least_squares_inside"] / max(v["least_squares_total"], 1)
        print(f"  {well:<8} calibrated {v['calibrated_inside']}/{v['calibrated_total']} "
              f"({100 * c:.0f} %)   least squares {v['least_squares_inside']}/"
              f"{v['least_squares_total']} ({100 * ls:.0f} %; the recipe failed on "
              f"{v['least_squares_failed']} of {v['records']} records)   median "
              f"{v['median_wall_time_s']:.0f} s and {v['median_simulations']:.0f} simulations a "
              f"calibration; prior widened by the start on {v['prior_widened']} records")


def figure_ranks(results: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results[0]["rank"])
    fig, axes = plt.subplots(1, len(names), figsize=(3 * len(names), 2.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        ranks = [r["rank"][name] for r in results]
        ax.hist(ranks, bins=5, range=(0, 1), color="tab:blue", alpha=0.7)
        ax.axhline(len(ranks) / 5, color="k", ls="--", lw=1)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("rank of the truth (fraction of draws below)", fontsize=7)
    fig.suptitle(f"SBC rank histograms over {len(results)} records (flat if calibrated)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=20, help="records per well")
    parser.add_argument("--duration", type=float, default=120.0, help="record length, s")
    parser.add_argument("--samples", type=int, default=200, help="realizations of each campaign")
    parser.add_argument("--wells", default="field,3.3km")
    parser.add_argument("--out", default="out/sbc")
    parser.add_argument("--skip", type=int, default=0,
                        help="skip the first SKIP records of each well (done by an earlier run)")
    parser.add_argument("--combine", nargs="+", metavar="SBC_JSON",
                        help="only print the table (and the rank figure into --out) of the "
                             "records in these sbc.json files of earlier runs")
    a = parser.parse_args()
    if a.combine:
        rows = [r for f in a.combine for r in json.loads(Path(f).read_text())]
        Path(a.out).mkdir(parents=True, exist_ok=True)
        table = summarise(rows)
        (Path(a.out) / "sbc_summary.json").write_text(json.dumps(table, indent=2))
        figure_ranks(rows, Path(a.out) / "sbc_ranks.png")
    else:
        main(a.records, a.duration, a.out, a.samples, tuple(a.wells.split(",")), skip=a.skip)
    sys.exit(0)
