"""Static friction: a breakaway torque above the dynamic law."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stickslip.model.bitrock.effects.base import Effect, SolverEffects


@dataclass(frozen=True)
class StaticFriction(Effect):
    """The bit is held at rest (w = 0) until the holding torque exceeds ``T_s = ratio x`` the
    law's peak ``a0 (1 + a2 / (2 sqrt(a3)))`` (``a0`` for a weakening law, a2 <= 0);
    ``ratio`` = ``[bit] static_ratio`` (>= 1)."""

    name: str = "static_friction"
    parameter: str = "static_ratio"
    unit: str = "1"
    level: str = "stick"
    description: str = "a breakaway torque above the dynamic law"
    neutral: float = 1.0
    minimum: float = 1.0
    rule: str = "be a number >= 1"
    maximum: float = 20.0
    grid: tuple = tuple(np.round(np.linspace(1.0, 2.6, 17), 3))

    def solver_terms(self, value, *, model=None, top_speed=0.0) -> SolverEffects:
        return SolverEffects(static_ratio=value)
