"""Linear two-node torsion elements and the global mass and stiffness matrices.

The mesh respects the section boundaries: every section gets a whole number of equal
elements (at least one), so no element straddles a change of cross-section. Elements are
handed out one at a time to the section whose elements are currently the longest, which
minimises the longest element for the given total.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .drillstring import Drillstring
from .errors import check


@dataclass(frozen=True, kw_only=True)
class Mesh:
    """Element lengths ``h`` (m), polar moments ``polar_moment`` (m^4) and node depths ``x`` (m)."""

    h: np.ndarray
    polar_moment: np.ndarray
    x: np.ndarray
    elements_per_section: tuple[int, ...]


def elements_per_section(drillstring: Drillstring, elements: int) -> list[int]:
    """Split ``elements`` over the sections, at least one each, minimising the longest element."""
    n_sections = len(drillstring.sections)
    check(isinstance(elements, int) and not isinstance(elements, bool) and elements >= n_sections,
          "elements", elements, f"be an integer >= the number of sections ({n_sections})")
    lengths = np.array([s.length for s in drillstring.sections])
    counts = np.ones(n_sections, dtype=int)
    for _ in range(elements - n_sections):
        counts[np.argmax(lengths / counts)] += 1
    return counts.tolist()


def build_mesh(drillstring: Drillstring, elements: int) -> Mesh:
    """Mesh ``drillstring`` with ``elements`` linear elements that respect section boundaries."""
    counts = elements_per_section(drillstring, elements)
    h, ip = [], []
    for section, count in zip(drillstring.sections, counts):
        h += [section.length / count] * count
        ip += [section.polar_moment] * count
    h = np.array(h)
    return Mesh(h=h, polar_moment=np.array(ip), x=np.concatenate([[0.0], np.cumsum(h)]),
                elements_per_section=tuple(counts))


def assemble(drillstring: Drillstring, mesh: Mesh, clamp_top: bool = True):
    """Global mass ``M`` (kg m^2) and stiffness ``K`` (N m/rad) of the torsion bar.

    Element matrices: ``rho Ip h / 6 [[2, 1], [1, 2]]`` and ``G Ip / h [[1, -1], [-1, 1]]``.
    With ``clamp_top`` the top node (driven at constant speed, rotating frame) is removed,
    so the last row/column is the bit node.

    Returns
    -------
    M, K : ndarray, shape (n_nodes - 1, n_nodes - 1) (or n_nodes without clamping)
    """
    n = mesh.h.size
    mass = np.zeros((n + 1, n + 1))
    stiff = np.zeros((n + 1, n + 1))
    me = drillstring.density * mesh.polar_moment * mesh.h / 6.0
    ke = drillstring.shear_modulus * mesh.polar_moment / mesh.h
    e = np.arange(n)
    mass[e, e] += 2 * me
    mass[e + 1, e + 1] += 2 * me
    mass[e, e + 1] += me
    mass[e + 1, e] += me
    stiff[e, e] += ke
    stiff[e + 1, e + 1] += ke
    stiff[e, e + 1] -= ke
    stiff[e + 1, e] -= ke
    if clamp_top:
        return mass[1:, 1:], stiff[1:, 1:]
    return mass, stiff
