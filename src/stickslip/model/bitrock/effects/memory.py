"""Frictional memory: the torque lags the steady law by a time constant."""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy import signal

from stickslip.model.bitrock.effects.base import Effect, SolverEffects


@dataclass(frozen=True)
class FrictionalMemory(Effect):
    """``tau dT/dt = T_law(w) - T``, ``tau`` = ``[bit] memory_time`` (s)."""

    name: str = "frictional_memory"
    parameter: str = "memory_time"
    unit: str = "s"
    level: str = "law"
    description: str = "the torque lags the steady law by a time constant"
    rule: str = "be a number >= 0 s"
    maximum: float = 100.0
    fit_bounds: tuple = (0.0, 2.0)
    fit_start: float = 0.05

    def solver_terms(self, value, *, model=None, top_speed=0.0) -> SolverEffects:
        return SolverEffects(memory_time=value)

    def slip_torque(self, torque, w, a, value, *, rate, measured=None, runs=None):
        """The law torque filtered by the lag; with ``runs`` (slip-phase runs) the filter
        restarts at each run from the ``measured`` torque, so the stick phase (where the law
        of a noisy speed near zero is meaningless) does not leak into the slip."""
        if value <= 0:
            return torque
        beta = 1 - math.exp(-1.0 / (rate * value))
        if runs is None:
            return signal.lfilter([beta], [1, beta - 1], torque, zi=[torque[0] * (1 - beta)])[0]
        out = torque.copy()
        for s0, s1 in zip(*runs):
            out[s0:s1] = signal.lfilter([beta], [1, beta - 1], torque[s0:s1],
                                        zi=[measured[s0] * (1 - beta)])[0]
        return out
