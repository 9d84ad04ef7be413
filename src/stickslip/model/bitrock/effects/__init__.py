"""The catalogue of named physical effects (DESIGN.md section 5): one class a file.

| name | physics | parameter | level where it shows |
|---|---|---|---|
| ``hysteresis`` | seed Eq. 13, ``T_rev (1 + sign(w) g1 tanh(g2 a))`` | ``g1g2`` (s^2/rad; linear range) | slip-phase law |
| ``viscous_friction`` | ``+ c w`` | ``viscous`` (N m s/rad) | slip-phase law, high speed |
| ``frictional_memory`` | ``tau dT/dt = T_law(w) - T`` | ``memory_time`` (s) | slip-phase law, accelerating/decelerating branches |
| ``static_friction`` | the bit is held at rest (w = 0) until the holding torque exceeds ``T_s = ratio x`` the law's peak ``a0 (1 + a2 / (2 sqrt(a3)))`` (``a0`` where a2 <= 0) | ``static_ratio`` (1) | stick phase and breakaway |
| ``mud_damping`` | distributed viscous torque ``-c_m (Omega + du/dt)`` per metre of string | ``mud_damping`` (N m s/rad/m) | dynamics only |
| ``top_drive_compliance`` | a PI-controlled top-drive inertia (2 x the string's) instead of a stiff speed source | ``top_drive_response_time`` (s, ``J / kp``) | dynamics only |

Adding an effect is one :class:`Effect` subclass in one file, registered here (or by
:func:`register`): the config reads and writes its key, the solver takes its terms, the
diagnosis searches it (``tests/test_effect_contract.py`` adds one from a test).
"""

from __future__ import annotations

from stickslip.model.bitrock.effects.base import LEVELS, Effect, SolverEffects
from stickslip.model.bitrock.effects.hysteresis import HysteresisEffect
from stickslip.model.bitrock.effects.memory import FrictionalMemory
from stickslip.model.bitrock.effects.mud import MudDamping, mud_damping_terms
from stickslip.model.bitrock.effects.static import StaticFriction
from stickslip.model.bitrock.effects.top_drive import TopDriveCompliance
from stickslip.model.bitrock.effects.viscous import ViscousFriction
from stickslip.errors import check

EFFECTS: dict[str, Effect] = {}  # name -> effect, in the order the diagnosis tries them


def register(effect: Effect) -> Effect:
    """Add ``effect`` to the catalogue (its name and config key must be new)."""
    check(isinstance(effect, Effect), "effect", type(effect).__name__, "be an Effect")
    check(effect.level in LEVELS, "level", effect.level, f"be one of {', '.join(LEVELS)}")
    check(effect.name not in EFFECTS, "effect", effect.name, "have a name not in the catalogue")
    check(effect.parameter not in {e.parameter for e in EFFECTS.values()}, "parameter",
          effect.parameter, "not be another effect's parameter")
    EFFECTS[effect.name] = effect
    return effect


def unregister(name: str) -> None:
    """Remove effect ``name`` from the catalogue."""
    EFFECTS.pop(name, None)


def configurable() -> dict[str, Effect]:
    """Effects with a config key of their own: parameter -> effect."""
    return {e.parameter: e for e in EFFECTS.values() if e.table is not None}


def solver_effects(values: dict, *, model=None, top_speed: float = 0.0) -> SolverEffects:
    """The solver terms of the effects in ``values`` (effect name -> value, scalar or array over
    realizations); effects at their neutral value add nothing. ``model`` may be a callable
    that returns the modal model (called only when an effect needs it)."""
    terms = SolverEffects()
    for name, value in values.items():
        effect = EFFECTS[name]
        if not effect.is_on(value):
            continue
        modal = model() if (effect.needs_model and callable(model)) else model
        terms = terms + effect.solver_terms(value, model=modal, top_speed=top_speed)
    return terms


for _effect in (HysteresisEffect(), ViscousFriction(), FrictionalMemory(), StaticFriction(),
                MudDamping(), TopDriveCompliance()):
    register(_effect)

__all__ = ["EFFECTS", "Effect", "SolverEffects", "register", "unregister", "configurable",
           "solver_effects", "mud_damping_terms"]
