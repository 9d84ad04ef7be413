"""The effect contract: what a catalogued physical effect declares, and the one typed record
of solver terms (:class:`SolverEffects`) that effects produce and the solver takes."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from stickslip.errors import StickslipError, check

LEVELS = ("law", "stick", "dynamics")  # where the effect shows in a record


@dataclass(frozen=True)
class SolverEffects:
    """What effects add to the solver: per-realization scalars or arrays ``viscous``
    (N m s/rad), ``static_ratio`` (T_s / law peak, >= 1), ``memory_time`` (s), and model-level
    ``extra_damping`` (m, m) and ``extra_force`` (m,) in modal coordinates, scaled per
    realization by ``extra_scale``; ``top_drive`` a :class:`stickslip.model.top_drive.TopDrive`
    (None: the stiff drive)."""

    viscous: object = 0.0
    static_ratio: object = 1.0
    memory_time: object = 0.0
    extra_damping: np.ndarray | None = None
    extra_force: np.ndarray | None = None
    extra_scale: object = 1.0
    top_drive: object = None

    RULES = {"viscous": (0.0, "be >= 0"), "static_ratio": (1.0, "be >= 1"),
             "memory_time": (0.0, "be >= 0")}  # kernel key -> (neutral value = minimum, rule)

    @classmethod
    def from_mapping(cls, effects) -> "SolverEffects":
        """A record from a record, ``None`` or a dict of its field names (the older form)."""
        if isinstance(effects, cls):
            return effects
        effects = dict(effects or {})
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(effects) - set(names))
        check(not unknown, "effects", unknown, "name only " + ", ".join(names))
        return cls(**effects)

    @property
    def has_extra(self) -> bool:
        return self.extra_damping is not None or self.extra_force is not None

    def per_realization(self, n: int) -> dict[str, np.ndarray]:
        """The kernel's per-realization arrays (length ``n``), checked."""
        out = {}
        for key, (minimum, rule) in self.RULES.items():
            values = np.broadcast_to(np.asarray(getattr(self, key), float), (n,)).copy()
            ok = values >= minimum
            check(bool(np.all(ok & np.isfinite(values))), key,
                  values[~ok][:1].tolist() or values[:1].tolist(), rule)
            out[key] = values
        out["extra_scale"] = np.broadcast_to(np.asarray(self.extra_scale, float), (n,)).copy()
        return out

    def rows(self, rows) -> "SolverEffects":
        """The terms of realizations ``rows`` (per-realization arrays sliced)."""
        def cut(v):
            return np.asarray(v)[rows] if np.ndim(v) == 1 else v

        drive = None if self.top_drive is None else self.top_drive.rows(rows)
        return dataclasses.replace(self, top_drive=drive, **{k: cut(getattr(self, k)) for k in
                                                             (*self.RULES, "extra_scale")})

    @property
    def drive(self):
        """The top drive, or None for the stiff one."""
        return None if self.top_drive is None or self.top_drive.is_stiff else self.top_drive

    def __add__(self, other: "SolverEffects") -> "SolverEffects":
        changes = {}
        for key, (neutral, _) in self.RULES.items():
            mine, theirs = getattr(self, key), getattr(other, key)
            if np.any(np.asarray(theirs) != neutral):
                if np.any(np.asarray(mine) != neutral):
                    raise StickslipError(f"effects: two effects set the solver's {key}; "
                                         "each solver term belongs to one effect")
                changes[key] = theirs
        if other.drive is not None:
            if self.drive is not None:
                raise StickslipError("effects: two effects set the top drive; the top is driven "
                                     "by one model")
            changes["top_drive"] = other.top_drive
        if other.has_extra:
            if not self.has_extra:
                changes.update(extra_damping=other.extra_damping, extra_force=other.extra_force,
                               extra_scale=other.extra_scale)
            elif np.ndim(self.extra_scale) or np.ndim(other.extra_scale) or \
                    self.extra_scale != other.extra_scale:
                raise StickslipError("effects: two effects with distributed (modal) terms need "
                                     "the same scalar extra_scale to be added")
            else:
                def total(a, b):
                    return b if a is None else a if b is None else a + b
                changes.update(extra_damping=total(self.extra_damping, other.extra_damping),
                               extra_force=total(self.extra_force, other.extra_force))
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Effect:
    """A catalogued physical effect. Subclasses (one a file) set the fields and say how the
    effect enters the solver (:meth:`solver_terms`), the law (:meth:`law_parameters`) and, for
    law-level effects, the slip-phase torque the diagnosis fits (:meth:`slip_torque`).

    ``table`` is the config table of its key ``parameter`` (``None``: no config key of its own,
    the effect is written through the law's parameters); ``neutral`` is the value that switches
    it off; ``minimum``/``rule`` the admissible values; ``grid`` the candidate values of a
    simulation-level fit; ``fit_bounds``/``fit_start`` those of a slip-phase fit."""

    name: str
    parameter: str
    unit: str
    level: str
    description: str
    table: str | None = "bit"
    neutral: float = 0.0
    minimum: float = 0.0
    maximum: float = 1e6  # beyond it no value is physical (and the solver's products overflow)
    rule: str = "be a number >= 0"
    grid: tuple = ()
    fit_bounds: tuple = (0.0, math.inf)
    fit_start: float = 0.0
    needs_model: bool = False  # solver_terms needs the modal model

    def check(self, value) -> float:
        """``value`` as a float, or a one-line error naming the key and its rule."""
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
              and math.isfinite(value) and value >= self.minimum)
        check(ok, self.parameter, value, self.rule)
        check(value <= self.maximum, self.parameter, value, f"be <= {self.maximum:g} {self.unit}")
        return float(value)

    def is_on(self, value) -> bool:
        return bool(np.any(np.asarray(value) != self.neutral))

    def solver_terms(self, value, *, model=None, top_speed: float = 0.0) -> SolverEffects:
        """The solver terms of this effect at ``value`` (scalar or array over realizations)."""
        return SolverEffects()

    def config_tables(self, value, model) -> dict:
        """Config tables this effect writes when it has no key of its own (``table`` None and
        not a law parameter): table -> {key: value}."""
        return {}

    def law_parameters(self, value) -> dict:
        """Law parameters (``g1``, ``g2``) this effect sets."""
        return {}

    def slip_torque(self, torque, w, a, value, *, rate, measured=None, runs=None):
        """The slip-phase torque with this effect applied to ``torque`` (law-level effects)."""
        return torque
