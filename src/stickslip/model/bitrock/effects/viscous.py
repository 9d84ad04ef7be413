"""Viscous friction at the bit: a torque growing linearly with the bit speed."""

from __future__ import annotations

from dataclasses import dataclass

from stickslip.model.bitrock.effects.base import Effect, SolverEffects


@dataclass(frozen=True)
class ViscousFriction(Effect):
    """``T + c w``, ``c`` = ``[bit] viscous`` (N m s/rad)."""

    name: str = "viscous_friction"
    parameter: str = "viscous"
    unit: str = "N m s rad-1"
    level: str = "law"
    description: str = "a torque growing linearly with bit speed"
    rule: str = "be a number >= 0 N m s/rad"
    fit_bounds: tuple = (0.0, 2e3)
    fit_start: float = 10.0

    def solver_terms(self, value, *, model=None, top_speed=0.0) -> SolverEffects:
        return SolverEffects(viscous=value)

    def slip_torque(self, torque, w, a, value, *, rate, measured=None, runs=None):
        return torque + value * w
