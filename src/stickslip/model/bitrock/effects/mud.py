"""Mud damping: a viscous drag of the mud distributed along the string."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stickslip.model.bitrock.effects.base import Effect, SolverEffects


@dataclass(frozen=True)
class MudDamping(Effect):
    """A distributed viscous torque ``-c_m (Omega + du/dt)`` per metre of string,
    ``c_m`` = ``[operation] mud_damping`` (N m s/rad/m). Per-realization values scale one
    unit matrix (``extra_scale``); a scalar value is folded into the matrices."""

    name: str = "mud_damping"
    parameter: str = "mud_damping"
    unit: str = "N m s rad-1 m-1"
    level: str = "dynamics"
    description: str = "viscous drag of the mud along the string"
    table: str | None = "operation"
    rule: str = "be a number >= 0 N m s/rad/m"
    maximum: float = 10.0
    grid: tuple = (0.0,) + tuple(np.geomspace(2e-4, 0.1, 16))
    needs_model: bool = True

    def solver_terms(self, value, *, model=None, top_speed=0.0) -> SolverEffects:
        if np.ndim(value) == 0:
            damping, force = mud_damping_terms(model, float(value), top_speed)
            return SolverEffects(extra_damping=damping, extra_force=force)
        damping, force = mud_damping_terms(model, 1.0, top_speed)
        return SolverEffects(extra_damping=damping, extra_force=force,
                             extra_scale=np.asarray(value, float))


def mud_damping_terms(model, coefficient: float, top_speed: float):
    """Modal damping matrix and constant modal force of a uniform distributed drag
    ``-coefficient (Omega + du/dt)`` per metre: ``C = c int N^T N dx``, ``F = c Omega int N dx``
    on the linear-element mesh, projected on the retained modes."""
    from stickslip.model.fem import banded_product

    h = np.diff(np.asarray(model.x))
    zero = np.zeros(1)
    # the tridiagonal c = int N^T N dx and f = int N dx, without the clamped top node
    diag = (np.concatenate([h / 3, zero]) + np.concatenate([zero, h / 3]))[1:]
    off = (h / 6)[1:]
    f = (np.concatenate([h / 2, zero]) + np.concatenate([zero, h / 2]))[1:]
    phi = model.shapes  # free nodes (top clamped)
    damping = coefficient * phi.T @ banded_product(diag, off, phi)
    force = coefficient * top_speed * phi.T @ f
    return damping, force
