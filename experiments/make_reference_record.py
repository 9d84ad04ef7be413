"""Make ``data/field_reference_120rpm.csv``: the project's synthetic field-like record.

The seed's field data are not public, so the project's reference record is made by its own
model: the field-case well at 120 rpm (12.57 rad/s) with the seed's hysteretic law, a
correlated torque-on-bit fluctuation (a lognormal factor of mean 1 whose log is an
Ornstein-Uhlenbeck process, 8 % standard deviation, 0.5 s correlation time) acting inside
the dynamics, and white sensor noise on the recorded channels; 50 Hz like the seed's
field data, 300 s after a 20 s start-up that is cut off. See the data card beside the CSV.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from stickslip.bitrock import hysteretic_law
from stickslip.drillstring import field_case
from stickslip.modal import modal_model
from stickslip.solver import simulate
from stickslip.stochastic import LognormalFactor, OrnsteinUhlenbeck

OUT = Path(__file__).resolve().parents[1] / "data" / "field_reference_120rpm.csv"
SETTINGS = dict(top_speed=12.57, rate=50.0, duration=300.0, start_up=20.0, seed=20261213,
                torque_std=0.08, torque_correlation_time=0.5,
                speed_noise=0.05, torque_noise=30.0, top_speed_noise=0.02)


def make_record(duration=SETTINGS["duration"], seed=SETTINGS["seed"]) -> pd.DataFrame:
    s = SETTINGS
    rng = np.random.default_rng(seed)
    total = duration + s["start_up"]
    n = int(round(total * s["rate"])) + 1
    factor = LognormalFactor(process=OrnsteinUhlenbeck(
        std=s["torque_std"], correlation_time=s["torque_correlation_time"],
        rate=s["rate"])).sample(1, n, rng)[0]
    ds = simulate(modal_model(field_case()), hysteretic_law(), top_speed=s["top_speed"],
                  duration=total, output_rate=s["rate"], torque_factor=factor)
    keep = ds.time.values >= s["start_up"] - 1e-9
    m = int(keep.sum())
    return pd.DataFrame({
        "time": np.round(ds.time.values[keep] - s["start_up"], 6),
        "bit_speed": ds.bit_speed.values[keep] + s["speed_noise"] * rng.standard_normal(m),
        "bit_torque": ds.bit_torque.values[keep] + s["torque_noise"] * rng.standard_normal(m),
        "top_speed": s["top_speed"] + s["top_speed_noise"] * rng.standard_normal(m),
    })


def main(out=OUT, duration=SETTINGS["duration"]) -> Path:
    frame = make_record(duration)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out, index=False, float_format="%.6g")
    print(f"wrote {out}: {len(frame)} rows, {frame.time.iloc[-1]:g} s at {SETTINGS['rate']:g} Hz")
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--duration", type=float, default=SETTINGS["duration"])
    args = parser.parse_args()
    main(args.out, args.duration)
