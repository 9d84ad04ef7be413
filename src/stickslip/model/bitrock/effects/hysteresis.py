"""Hysteresis (seed Eq. 13): the torque depends on the bit acceleration."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stickslip.model.bitrock.effects.base import Effect
from stickslip.model.bitrock.laws import linear_hysteresis_factor
from stickslip.schema import SEED_VALUES


@dataclass(frozen=True)
class HysteresisEffect(Effect):
    """``T_rev (1 + sign(w) g1 tanh(g2 a))``, fitted in its linear range by ``g1g2``; simulated
    with ``g1`` at the seed's value and ``g2 = g1g2 / g1``."""

    name: str = "hysteresis"
    parameter: str = "g1g2"
    unit: str = "s2 rad-1"
    level: str = "law"
    description: str = "torque depends on the bit acceleration (seed Eq. 13)"
    table: str | None = None  # written as the law's g1, g2
    fit_bounds: tuple = (-0.05, 0.05)
    fit_start: float = 1e-3

    def law_parameters(self, value) -> dict:
        g1 = SEED_VALUES["g1"]
        if np.ndim(value):
            return {"g1": np.where(value > 0, g1, 0.0), "g2": np.maximum(value, 0.0) / g1}
        return {"g1": g1 if value > 0 else 0.0, "g2": max(value, 0.0) / g1}

    def slip_torque(self, torque, w, a, value, *, rate, measured=None, runs=None):
        return torque * linear_hysteresis_factor(w, a, value)
