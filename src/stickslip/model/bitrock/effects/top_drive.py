"""Top-drive compliance: a PI-controlled top-drive inertia instead of a stiff speed source."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stickslip.model.bitrock.effects.base import Effect, SolverEffects

INERTIA_RATIO = 2.0  # the drive's inertia, in units of the string's own rotary inertia


@dataclass(frozen=True)
class TopDriveCompliance(Effect):
    """A PI top drive (:mod:`stickslip.model.top_drive`) of inertia ``J`` = 2 x the string's
    rotary inertia (Aarsnes and Shor's Well A: 2900 kg m2 on a string of about 1400) whose speed
    loop is critically damped with response time ``tau`` = ``J / kp`` (s; ``ki = J / (4
    tau^2)``): one parameter from the stiff drive (``tau = 0``) to a soft one. Written into a
    config as ``[top_drive] model = "pi"`` with its inertia and gains."""

    name: str = "top_drive_compliance"
    parameter: str = "top_drive_response_time"
    unit: str = "s"
    level: str = "dynamics"
    description: str = "a PI-controlled top-drive inertia instead of a stiff speed source"
    table: str | None = None
    rule: str = "be a number >= 0 s"
    maximum: float = 100.0
    grid: tuple = tuple(np.geomspace(0.01, 1.0, 9))
    needs_model: bool = True

    def drive(self, value, model):
        from stickslip.model.top_drive import critically_damped

        return critically_damped(INERTIA_RATIO * string_inertia(model), value)

    def solver_terms(self, value, *, model=None, top_speed=0.0) -> SolverEffects:
        return SolverEffects(top_drive=self.drive(value, model))

    def config_tables(self, value, model) -> dict:
        drive = self.drive(float(value), model)
        return {"top_drive": {"model": "pi", "inertia": drive.inertia, "kp": float(drive.kp),
                              "ki": float(drive.ki)}}


def string_inertia(model) -> float:
    """The string's rotary inertia ``1^T M 1`` (kg m^2), top node included."""
    mass_diag, mass_off = model.fem[0], model.fem[1]
    return float(np.sum(mass_diag) + 2.0 * np.sum(mass_off))
