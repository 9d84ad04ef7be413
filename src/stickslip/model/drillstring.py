"""Drillstring geometry and material (SI units), and the default field-case well.

The field-case table is a stand-in: the seed paper's Table 1 did not survive in its text,
so the values come from the same research group's public code for a ~5.2 km pre-salt well
(field data at 120 rpm). With the seed's bit parameters this well has its first torsional
mode near 0.13 Hz and stick-slip cycles of about 8 s, like the seed's field cycles (7.9 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from stickslip.errors import check

# physical ranges, wide enough for laboratory rigs and the deepest wells, narrow enough to keep
# every matrix entry and frequency a finite number
LENGTH_RANGE = (1e-3, 1e5)  # m
DIAMETER_RANGE = (1e-4, 10.0)  # m
DENSITY_RANGE = (1.0, 1e6)  # kg/m^3
SHEAR_MODULUS_RANGE = (1e3, 1e13)  # Pa


@dataclass(frozen=True, kw_only=True)
class Section:
    """One tubular section of the string.

    Parameters
    ----------
    length : float
        Length along the string, m (> 0).
    outer_diameter : float
        Outer diameter, m (> 0).
    inner_diameter : float
        Inner diameter, m (0 <= inner < outer).
    name : str
        A label ("drill pipe", "BHA 1", ...).
    shear_modulus, density : float, optional
        This section's material (Pa, kg/m^3), where it differs from the string's (a lab shaft,
        collars of another steel); ``None``: the :class:`Drillstring`'s.
    """

    length: float
    outer_diameter: float
    inner_diameter: float
    name: str = ""
    shear_modulus: float | None = None
    density: float | None = None

    def __post_init__(self):
        check(isinstance(self.name, str), "name", self.name, "be a string")
        where = f"section {self.name!r}" if self.name else None
        for key in ("length", "outer_diameter", "inner_diameter"):
            value = getattr(self, key)
            check(isinstance(value, (int, float)) and not isinstance(value, bool)
                  and math.isfinite(value), key, value, "be a finite number", where)
        check(self.length > 0, "length", self.length, "be > 0 m", where)
        check(self.outer_diameter > 0, "outer_diameter", self.outer_diameter, "be > 0 m", where)
        check(self.inner_diameter >= 0, "inner_diameter", self.inner_diameter, "be >= 0 m", where)
        lo, hi = LENGTH_RANGE
        check(lo <= self.length <= hi, "length", self.length, f"lie in [{lo:g}, {hi:g}] m", where)
        lo, hi = DIAMETER_RANGE
        check(lo <= self.outer_diameter <= hi, "outer_diameter", self.outer_diameter,
              f"lie in [{lo:g}, {hi:g}] m", where)
        check(self.inner_diameter < self.outer_diameter, "inner_diameter", self.inner_diameter,
              f"be < outer_diameter ({self.outer_diameter:g} m)", where)
        for key, (lo, hi), unit in (("density", DENSITY_RANGE, "kg/m^3"),
                                    ("shear_modulus", SHEAR_MODULUS_RANGE, "Pa")):
            value = getattr(self, key)
            if value is not None:
                check(isinstance(value, (int, float)) and not isinstance(value, bool)
                      and math.isfinite(value) and lo <= value <= hi, key, value,
                      f"be a number in [{lo:g}, {hi:g}] {unit}", where)

    @property
    def polar_moment(self) -> float:
        """Polar moment of area ``Ip = pi/32 (Do^4 - Di^4)``, m^4."""
        return math.pi / 32.0 * (self.outer_diameter**4 - self.inner_diameter**4)


@dataclass(frozen=True, kw_only=True)
class Drillstring:
    """A vertical torsion bar of sections listed from the top drive down to the bit.

    Parameters
    ----------
    sections : tuple of Section
        From the top drive down to the bit (at least one).
    density : float
        Steel density rho, kg/m^3.
    shear_modulus : float
        Shear modulus G, Pa.
    bit_inertia : float
        A lumped inertia at the bit (a disc, a motor or bit sub), kg m^2 (>= 0, default 0).
    """

    sections: tuple[Section, ...]
    density: float = 7800.0
    shear_modulus: float = 85.3e9
    bit_inertia: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "sections", tuple(self.sections))
        check(len(self.sections) >= 1, "sections", len(self.sections), "hold at least one section")
        for s in self.sections:
            check(isinstance(s, Section), "sections", type(s).__name__, "hold Section objects")
        for key, (lo, hi), unit in (("density", DENSITY_RANGE, "kg/m^3"),
                                    ("shear_modulus", SHEAR_MODULUS_RANGE, "Pa")):
            value = getattr(self, key)
            check(isinstance(value, (int, float)) and not isinstance(value, bool)
                  and math.isfinite(value) and value > 0, key, value, f"be a finite number > 0 {unit}")
            check(lo <= value <= hi, key, value, f"lie in [{lo:g}, {hi:g}] {unit}")
        check(isinstance(self.bit_inertia, (int, float)) and not isinstance(self.bit_inertia, bool)
              and math.isfinite(self.bit_inertia) and 0 <= self.bit_inertia <= 1e9, "bit_inertia",
              self.bit_inertia, "be a number in [0, 1e9] kg m^2")

    def material(self, section: Section) -> tuple[float, float]:
        """(shear modulus Pa, density kg/m^3) of ``section``."""
        return (self.shear_modulus if section.shear_modulus is None else section.shear_modulus,
                self.density if section.density is None else section.density)

    @property
    def length(self) -> float:
        """Total length, m."""
        return sum(s.length for s in self.sections)

    @property
    def wave_speed(self) -> float:
        """Torsional wave speed ``sqrt(G / rho)``, m/s."""
        return math.sqrt(self.shear_modulus / self.density)

    @property
    def boundaries(self) -> list[float]:
        """Depths of the section ends from the top, m (first 0, last the bit)."""
        out = [0.0]
        for s in self.sections:
            out.append(out[-1] + s.length)
        return out


FIELD_CASE_SECTIONS = (
    Section(name="drill pipe", length=4733.6, outer_diameter=0.140, inner_diameter=0.119),
    Section(name="BHA 1", length=171.30, outer_diameter=0.140, inner_diameter=0.076),
    Section(name="BHA 2", length=267.10, outer_diameter=0.171, inner_diameter=0.071),
    Section(name="BHA 3", length=8.55, outer_diameter=0.171, inner_diameter=0.071),
    Section(name="BHA 4", length=19.25, outer_diameter=0.171, inner_diameter=0.071),
)


def field_case() -> Drillstring:
    """The default ~5.2 km well (a stand-in for the seed's lost Table 1; see module doc)."""
    return Drillstring(sections=FIELD_CASE_SECTIONS, density=7800.0, shear_modulus=85.3e9)
