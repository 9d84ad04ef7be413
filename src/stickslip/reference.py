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


def truth() -> dict:
    """The calibrated parameters that made the reference record (the seed's law, g1 g2 as the
    product, and the torque fluctuation of :data:`SETTINGS`)."""
    from stickslip.model.bitrock import hysteretic_law

    law = hysteretic_law()
    return {"a0": law.base.a0, "a2": law.base.a2, "a3": law.base.a3, "g1g2": law.g1 * law.g2,
            "torque_std": SETTINGS["torque_std"],
            "torque_correlation_time": SETTINGS["torque_correlation_time"]}


def make_record(duration: float = SETTINGS["duration"], seed: int = SETTINGS["seed"]):
    """The reference record as a pandas DataFrame (time, bit_speed, bit_torque, top_speed)."""
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model

    return synthetic_record(modal_model(field_case()), hysteretic_law(), duration=duration,
                            seed=seed)


def synthetic_record(model, law, *, duration: float, seed: int, top_speed: float = SETTINGS["top_speed"],
                     torque_std: float = SETTINGS["torque_std"],
                     torque_correlation_time: float = SETTINGS["torque_correlation_time"],
                     rate: float = SETTINGS["rate"], start_up: float = SETTINGS["start_up"],
                     speed_noise: float = SETTINGS["speed_noise"],
                     torque_noise: float = SETTINGS["torque_noise"],
                     top_speed_noise: float = SETTINGS["top_speed_noise"], effects=None):
    """A record of ``model`` with ``law`` at the bit: a lognormal Ornstein-Uhlenbeck torque
    factor inside the dynamics, white sensor noise, ``start_up`` seconds cut (DataFrame)."""
    import pandas as pd

    from stickslip.solver.scheme import simulate
    from stickslip.stochastic import LognormalFactor, OrnsteinUhlenbeck

    rng = np.random.default_rng(seed)
    total = duration + start_up
    n = int(round(total * rate)) + 1
    factor = LognormalFactor(process=OrnsteinUhlenbeck(
        std=torque_std, correlation_time=torque_correlation_time, rate=rate)).sample(1, n, rng)[0]
    ds = simulate(model, law, top_speed=top_speed, duration=total, output_rate=rate,
                  torque_factor=factor, effects=effects)
    keep = ds.time.values >= start_up - 1e-9
    m = int(keep.sum())
    return pd.DataFrame({
        "time": np.round(ds.time.values[keep] - start_up, 6),
        "bit_speed": ds.bit_speed.values[keep] + speed_noise * rng.standard_normal(m),
        "bit_torque": ds.bit_torque.values[keep] + torque_noise * rng.standard_normal(m),
        "top_speed": top_speed + top_speed_noise * rng.standard_normal(m),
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
