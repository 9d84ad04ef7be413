"""The project's synthetic field-like reference record (see ``data/field_reference_120rpm.md``).

The seed's field data are not public, so the reference record is made by the project's own
model: the field-case well at 120 rpm with the seed's hysteretic law, a correlated torque
fluctuation inside the dynamics and white sensor noise, 50 Hz, 300 s after a 20 s start-up.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SETTINGS = dict(top_speed=12.57, rate=50.0, duration=300.0, start_up=20.0, seed=20261213,
                torque_std=0.08, torque_correlation_time=0.5,
                speed_noise=0.05, torque_noise=30.0, top_speed_noise=0.02)
FILENAME = "field_reference_120rpm.csv"


def make_record(duration: float = SETTINGS["duration"], seed: int = SETTINGS["seed"]):
    """The reference record as a pandas DataFrame (time, bit_speed, bit_torque, top_speed)."""
    import pandas as pd

    from .bitrock import hysteretic_law
    from .drillstring import field_case
    from .modal import modal_model
    from .solver import simulate
    from .stochastic import LognormalFactor, OrnsteinUhlenbeck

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


def write_record(path, duration: float = SETTINGS["duration"]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    make_record(duration).to_csv(path, index=False, float_format="%.6g")
    return path


def shipped_record() -> Path | None:
    """``data/field_reference_120rpm.csv`` of the source tree, if this is one."""
    candidate = Path(__file__).resolve().parents[2] / "data" / FILENAME
    return candidate if candidate.exists() else None
