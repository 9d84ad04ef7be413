"""The catalogue of named physical effects (DESIGN.md section 5), as solver augmentations.

| name | physics | parameter | level where it shows |
|---|---|---|---|
| ``hysteresis`` | seed Eq. 13, ``T_rev (1 + sign(w) g1 tanh(g2 a))`` | ``g1g2`` (s^2/rad; linear range) | slip-phase law |
| ``viscous_friction`` | ``+ c w`` | ``viscous`` (N m s/rad) | slip-phase law, high speed |
| ``frictional_memory`` | ``tau dT/dt = T_law(w) - T`` | ``memory_time`` (s) | slip-phase law, accelerating/decelerating branches |
| ``static_friction`` | the bit is held at rest (w = 0) until the holding torque exceeds ``T_s = ratio x`` the law's peak ``a0 (1 + a2 / (2 sqrt(a3)))`` | ``static_ratio`` (1) | stick phase and breakaway |
| ``mud_damping`` | distributed viscous torque ``-c_m (Omega + du/dt)`` per metre of string | ``mud_damping`` (N m s/rad/m) | dynamics only |

Extend by adding an entry to :data:`EFFECTS` and, if it needs the solver, a kernel term.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Effect:
    name: str
    parameter: str
    unit: str
    level: str  # "law", "stick" or "dynamics"
    grid: tuple = ()  # candidate values for simulation-level fits
    description: str = ""


EFFECTS = {
    "hysteresis": Effect("hysteresis", "g1g2", "s2 rad-1", "law",
                         description="torque depends on the bit acceleration (seed Eq. 13)"),
    "viscous_friction": Effect("viscous_friction", "viscous", "N m s rad-1", "law",
                               description="a torque growing linearly with bit speed"),
    "frictional_memory": Effect("frictional_memory", "memory_time", "s", "law",
                                description="the torque lags the steady law by a time constant"),
    "static_friction": Effect("static_friction", "static_ratio", "1", "stick",
                              grid=tuple(np.round(np.linspace(1.0, 2.6, 17), 3)),
                              description="a breakaway torque above the dynamic law"),
    "mud_damping": Effect("mud_damping", "mud_damping", "N m s rad-1 m-1", "dynamics",
                          grid=(0.0,) + tuple(np.geomspace(2e-4, 0.1, 16)),
                          description="viscous drag of the mud along the string"),
}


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
