"""The laboratory record end to end (issue 13): the test-rig record of ``../shared/data/rig``
calibrated on 30-39 s (law, torque fluctuation and the rig's equivalent stiffness, inertia and
first-mode damping: its geometry is not published), its posterior-predictive campaign over the
held-out 39-48 s, the comparison report against that window and its diagnosis.

    python experiments/rig/run_rig.py --out DIR        # about 2-4 minutes on 2 cores

leaves ``DIR/model.toml`` (the calibrated model) and ``DIR/predictive.zarr`` (its campaign for
the held-out window), so that anyone can run::

    stickslip report DIR/predictive.zarr ../shared/data/rig/175_completo_1.mat --speed-unit rpm \\
        --start 39 --end 48 --map time=Time_Sample_175_complete ... --out DIR/report

The rig's motor is no stiff speed source (its speed swings within every cycle). By default the
top is held at the record's mean top speed (``--drive stiff``); ``--drive measured`` makes the
model's top follow the record's top-speed channel (dropouts cleaned, 20 Hz low-pass), from 10 s
(the simulations' start-up) before each window. On this record the measured drive fits worse
(``docs/top_drive.md``, ``experiments/RESULTS.md``): driven by the encoder's top speed, the
stand-in's bit torque swings about 3 times the measured one.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RIG = HERE.parents[2] / "shared" / "data" / "rig" / "175_completo_1.mat"
MAP = {"time": "Time_Sample_175_complete", "bit_speed": "Bit_Speed_Sample_175_complete",
       "bit_torque": "Bit_Torque_Sample_175_complete", "top_speed": "Top_Speed_Sample_175_complete"}
CALIBRATE, HELD_OUT = (30.0, 39.0), (39.0, 48.0)


def _drive(config, start: float, drive: str):
    """``config`` with the top following the record's top speed from record time ``start``."""
    from stickslip.config.write import replace

    if drive == "stiff":
        return config
    return replace(config, top_drive={"model": "measured", "record": str(RIG), "map": dict(MAP),
                                      "speed_unit": "rpm", "start": float(start)})


def main(out="rig-out", n_jobs: int = 2, samples: int = 200, seed: int = 1, rounds: int = 6,
         per_round: int = 384, drive: str = "stiff") -> dict:
    import numpy as np

    from stickslip.campaign.runner import Campaign
    from stickslip.comparison.report import build_report
    from stickslip.config.parse import load_config
    from stickslip.config.write import replace
    from stickslip.identify.calibration import Calibration
    from stickslip.identify.calibration_result import TRANSIENT
    from stickslip.records.read import load_record

    if not RIG.exists():
        print(f"rig record not found at {RIG}: skipped (the pipeline needs ../shared/data/rig)")
        return {}
    started = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fit = load_record(RIG, mapping=MAP, speed_unit="rpm", start=CALIBRATE[0], end=CALIBRATE[1])
    test = load_record(RIG, mapping=MAP, speed_unit="rpm", start=HELD_OUT[0], end=HELD_OUT[1])
    stand_in = load_config(HERE / "rig_standin.toml")
    # the stiff drive turns at the record's mean top speed (dropouts cleaned): over many cycles
    # the bit's mean speed is the top's (8.69 and 8.75 rad/s on 30-39 s; the median, 8.26, is not)
    def mean_top_speed(window):
        return float(np.mean(load_record(RIG, mapping=MAP, speed_unit="rpm", start=window[0],
                                         end=window[1], clean=True, nan="interpolate").top_speed.values))

    top = mean_top_speed(CALIBRATE)
    config = _drive(replace(stand_in, operation={"top_speed": top}), CALIBRATE[0] - TRANSIENT, drive)
    cal = Calibration(config, n_jobs=n_jobs, seed=seed, max_rounds=rounds,
                      simulations_per_round=per_round, progress=False,
                      structure=("stiffness", "inertia", "damping")).fit(fit)
    model_path, _ = cal.write_model(out / "model.toml")
    (out / "calibration.json").write_text(json.dumps(cal.summary(), indent=1, default=str))
    store = out / "predictive.zarr"
    # the held-out window runs at its own operating speed (an input the driller sets, as the
    # measured drive follows the window's own channel): 8.57 rad/s against 8.75 on 30-39 s
    predictive = _drive(replace(load_config(model_path),
                                operation={"top_speed": mean_top_speed(HELD_OUT)}),
                        HELD_OUT[0] - TRANSIENT, drive)
    (out / "predictive.toml").write_text(predictive.text)
    Campaign(load_config(out / "predictive.toml"), store, samples=samples, seed=seed,
             n_jobs=n_jobs, progress=False).run()
    build_report(store, test, out / "report", title="Test rig: held-out 39-48 s against the "
                 "model calibrated on 30-39 s")
    comparison = json.loads((out / "report" / "comparison.json").read_text())
    rows = {r["indicator"]: r for r in comparison["indicators"]}
    inside = [n for n, r in rows.items() if r["verdict"] == "consistent"]
    period, peak = rows["period"], rows["speed_max"]
    result = {
        "inside": len(inside), "indicators": len(rows), "outside": sorted(set(rows) - set(inside)),
        "period_error": period["simulated_median"] / period["measured"] - 1,
        "peak_speed_error": peak["simulated_median"] / peak["measured"] - 1,
        "top_speed": top, "held_out_top_speed": predictive.operation.top_speed, "posterior": {k: cal.posterior_[k]["median"] for k in cal.posterior_},
        "wall_s": time.perf_counter() - started}
    print(f"rig, held-out 39-48 s: {result['inside']} of {result['indicators']} indicators inside "
          f"the 95 % bands; outside: {', '.join(result['outside']) or '-'}")
    print(f"  period {period['measured']:.4g} s measured, {period['simulated_median']:.4g} s simulated "
          f"median ({100 * result['period_error']:+.1f} %); peak bit speed {peak['measured']:.4g} "
          f"measured, {peak['simulated_median']:.4g} rad/s simulated ({100 * result['peak_speed_error']:+.1f} %)")
    print("  posterior medians: " + ", ".join(f"{k} {v:.4g}" for k, v in result["posterior"].items()))
    shown = ("the record's top speed" if drive == "measured" else
             f"held at the windows' mean top speeds, {top:.3g} and {predictive.operation.top_speed:.3g} rad/s")
    print(f"  top: {shown}; {result['wall_s']:.0f} s; outputs in {out}")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="rig-out")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--drive", choices=("stiff", "measured"), default="stiff",
                        help="hold the top at the record's mean speed (default) or follow the "
                             "record's top-speed channel")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    main(out=args.out, n_jobs=args.jobs, drive=args.drive, seed=args.seed)
