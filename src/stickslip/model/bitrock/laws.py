"""The reversible law (seed Eq. 11) and the hysteresis effect (seed Eqs. 12-13).

References
----------
.. [1] Eq. 11-13 of the seed paper (a hysteretic bit-rock interaction model for the
   torsional dynamics of a drillstring), ``../shared/seed/``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from stickslip.errors import check
from stickslip.schema import BIT_PARAMETERS, PARAMETER_NAMES, REVERSIBLE_NAMES, SEED_VALUES

KERNEL_PARAMETERS = PARAMETER_NAMES


def reversible_torque(w, a0, a1, a2, a3):
    """Seed Eq. 11, ``a0 [tanh(a1 w) + a2 w / (1 + a3 w^2)]``, on arrays (the one formula:
    laws, identification and diagnosis call it)."""
    return a0 * (np.tanh(a1 * w) + a2 * w / (1.0 + a3 * w * w))


def weakening_ok(a2, a3):
    """Where the law keeps a positive torque at every positive speed: ``a2 >= 0`` (the seed's
    hump), or ``a2 < 0`` (a weakening law: the torque falls from ``a0`` at rest to its least,
    ``a0 (1 + a2 / (2 sqrt(a3)))`` at ``w = 1 / sqrt(a3)``, and recovers) with
    ``a2 > -2 sqrt(a3)``."""
    a2, a3 = np.asarray(a2, float), np.asarray(a3, float)
    return (a2 >= 0.0) | (a2 * a2 < 4.0 * a3)


def peak_excess(a2, a3):
    """The law's peak over ``a0``, less one: ``a2 / (2 sqrt(a3))`` for the seed's hump (at
    ``w = 1 / sqrt(a3)``), 0 where a3 = 0 or a2 <= 0 (the peak is ``a0`` itself, at rest or at
    high speed). The kernels hold the same (``t_static``)."""
    a2, a3 = np.asarray(a2, float), np.asarray(a3, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((a3 > 0.0) & (a2 > 0.0), a2 / (2.0 * np.sqrt(np.where(a3 > 0.0, a3, 1.0))), 0.0)


def falling_slope(a0, a2, g1):
    """The steepest fall of the law's torque with speed (N m s/rad, >= 0), the hysteresis
    factor at its largest (1 + g1): ``a0 a2 / 8`` on the seed's Stribeck branch (the least of
    ``d/dw [w / (1 + a3 w^2)]`` is -1/8), ``-a0 a2`` for a weakening law (its slope at rest)."""
    a0, a2, g1 = (np.asarray(x, float) for x in (a0, a2, g1))
    return a0 * np.maximum(a2 / 8.0, -a2) * (1.0 + g1)


def hysteresis_factor(w, a, g1, g2):
    """Seed Eq. 13 with a floor at zero: ``max(0, 1 + sign(w) g1 tanh(g2 a))``."""
    return np.maximum(0.0, 1.0 + np.sign(w) * g1 * np.tanh(g2 * a))


def linear_hysteresis_factor(w, a, g1g2):
    """:func:`hysteresis_factor` in its linear range, ``tanh(g2 a) = g2 a``: only the product
    ``g1 g2`` enters, which is what slip-phase data identify."""
    return np.maximum(0.0, 1.0 + np.sign(w) * g1g2 * a)


def _as_parameter(name, value, rule_ok, rule):
    arr = np.asarray(value, dtype=float)
    check(bool(np.all(np.isfinite(arr))), name, value, "be finite")
    check(bool(np.all(rule_ok(arr))), name, value, rule)
    return arr if arr.ndim else float(arr)


class BitRockLaw:
    """Base of all laws: ``torque(speed, acceleration)`` in N m, speed in rad/s, acceleration
    in rad/s^2; the torque resists the rotation (same sign as the speed)."""

    def torque(self, speed, acceleration=None):  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def parameters(self) -> dict:
        """Parameter name -> value (float or array over realizations)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "base"}

    def kernel_parameters(self, n: int) -> dict[str, np.ndarray]:
        """Arrays ``a0..g2`` of length ``n`` for the compiled solver, or TypeError."""
        raise TypeError(f"{type(self).__name__} has no compiled-solver form")


@dataclass(frozen=True, kw_only=True)
class ReversibleLaw(BitRockLaw):
    """``T(w) = a0 [tanh(a1 w) + a2 w / (1 + a3 w^2)]`` (seed Eq. 11).

    Parameters
    ----------
    a0 : float or ndarray
        Torque scale, N m (> 0).
    a1 : float or ndarray
        Coulomb regularisation, s/rad (>= 0).
    a2 : float or ndarray
        Stribeck/viscous slope, s/rad (>= 0).
    a3 : float or ndarray
        Stribeck decay, s^2/rad^2 (>= 0).

    Examples
    --------
    >>> law = ReversibleLaw(a0=4705.80, a1=8105.70, a2=4.02, a3=4.00)
    >>> round(float(law.torque(12.57)), 1)
    5079.1
    """

    a0: float = SEED_VALUES["a0"]
    a1: float = SEED_VALUES["a1"]
    a2: float = SEED_VALUES["a2"]
    a3: float = SEED_VALUES["a3"]

    def __post_init__(self):
        for name in REVERSIBLE_NAMES:
            spec = BIT_PARAMETERS[name]
            object.__setattr__(self, name, _as_parameter(name, getattr(self, name), spec.allows,
                                                         f"be {spec.rule}"))
        a2, a3 = (np.ravel(x) for x in np.broadcast_arrays(self.a2, self.a3))
        bad = np.flatnonzero(~weakening_ok(a2, a3))
        if bad.size:
            i = int(bad[0])
            where = f" (realization {i})" if a2.size > 1 else ""
            check(False, "a2", float(a2[i]), f"be >= 0, or > -2 sqrt(a3) = {0.0 - 2.0 * np.sqrt(a3[i]):.4g} "
                  f"with a3 = {a3[i]:.4g}{where} (a weakening law whose torque stays positive)")

    def torque(self, speed, acceleration=None):
        return reversible_torque(np.asarray(speed, dtype=float), self.a0, self.a1, self.a2, self.a3)

    def kernel_parameters(self, n: int) -> dict[str, np.ndarray]:
        out = {k: np.broadcast_to(np.asarray(v, float), (n,)).copy()
               for k, v in self.parameters.items()}
        out.update(g1=np.zeros(n), g2=np.zeros(n))
        return out


@dataclass(frozen=True, kw_only=True)
class Hysteresis(BitRockLaw):
    """Hysteresis effect (seed Eqs. 12-13): ``T = T_base(w) H``, with
    ``H = max(0, 1 + sign(w) g1 tanh(g2 a))`` and ``a`` the bit acceleration.

    The floor at zero is ours: with g1 > 1 the published factor turns negative for
    ``|g2 a| > atanh(1/g1)`` (about |a| > 190 rad/s^2 for the seed's values), which would make
    friction drive the bit; the floor keeps the torque resistive and changes nothing below.

    Parameters
    ----------
    base : BitRockLaw
        The reversible law that is modulated.
    g1 : float or ndarray
        Amplitude of the hysteresis factor (>= 0, dimensionless).
    g2 : float or ndarray
        Acceleration scale, s^2/rad (>= 0).

    Examples
    --------
    >>> law = Hysteresis(base=ReversibleLaw(), g1=1.95, g2=3.0e-3)
    >>> float(law.torque(5.0, 0.0)) == float(law.base.torque(5.0))
    True
    """

    base: BitRockLaw
    g1: float = SEED_VALUES["g1"]
    g2: float = SEED_VALUES["g2"]

    def __post_init__(self):
        check(isinstance(self.base, BitRockLaw), "base", type(self.base).__name__, "be a BitRockLaw")
        for name in ("g1", "g2"):
            spec = BIT_PARAMETERS[name]
            object.__setattr__(self, name, _as_parameter(name, getattr(self, name), spec.allows,
                                                         f"be {spec.rule}"))

    def factor(self, speed, acceleration):
        return hysteresis_factor(np.asarray(speed, dtype=float), np.asarray(acceleration, dtype=float),
                                 self.g1, self.g2)

    def torque(self, speed, acceleration=None):
        if acceleration is None:
            raise TypeError("Hysteresis.torque needs the bit acceleration (rad/s^2)")
        return self.base.torque(speed, acceleration) * self.factor(speed, acceleration)

    @property
    def parameters(self) -> dict:
        return {**self.base.parameters, "g1": self.g1, "g2": self.g2}

    def kernel_parameters(self, n: int) -> dict[str, np.ndarray]:
        if not isinstance(self.base, ReversibleLaw):
            raise TypeError("the compiled solver takes Hysteresis over a ReversibleLaw only")
        out = self.base.kernel_parameters(n)
        out.update(g1=np.broadcast_to(np.asarray(self.g1, float), (n,)).copy(),
                   g2=np.broadcast_to(np.asarray(self.g2, float), (n,)).copy())
        return out


def hysteretic_law(**parameters) -> Hysteresis:
    """The seed's hysteretic law; parameters ``a0 .. g2`` not given take the seed's values."""
    unknown = sorted(set(parameters) - set(PARAMETER_NAMES))
    check(not unknown, "parameters", unknown, f"be among {', '.join(PARAMETER_NAMES)}")
    p = {**SEED_VALUES, **parameters}
    return Hysteresis(base=ReversibleLaw(**{k: p[k] for k in REVERSIBLE_NAMES}), g1=p["g1"], g2=p["g2"])


def law_from_parameters(law: str, **parameters) -> BitRockLaw:
    """``"reversible"`` or ``"hysteretic"`` law from keyword parameters (config keys)."""
    if law == "reversible":
        extra = set(parameters) - set(REVERSIBLE_NAMES)
        reversible = {k: v for k, v in parameters.items() if k not in extra}
        return ReversibleLaw(**reversible)
    if law == "hysteretic":
        return hysteretic_law(**parameters)
    raise check(False, "law", law, "be 'reversible' or 'hysteretic'")
