"""Linear two-node torsion elements and the global mass and stiffness matrices.

The mesh respects the section boundaries: every section gets a whole number of equal
elements (at least one), so no element straddles a change of cross-section. Elements are
handed out one at a time to the section whose elements are currently the longest, which
minimises the longest element for the given total.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stickslip.model.drillstring import Drillstring
from stickslip.errors import check

MAX_ELEMENTS = 200_000  # the banded modal solve: about 4 s and 0.4 kB a retained mode an element


@dataclass(frozen=True, kw_only=True)
class Mesh:
    """Element lengths ``h`` (m), polar moments ``polar_moment`` (m^4), shear moduli (Pa) and
    densities (kg/m^3), node depths ``x`` (m), and the lumped inertia at the bit (kg m^2)."""

    h: np.ndarray
    polar_moment: np.ndarray
    x: np.ndarray
    elements_per_section: tuple[int, ...]
    shear_modulus: np.ndarray = None
    density: np.ndarray = None
    bit_inertia: float = 0.0


def elements_per_section(drillstring: Drillstring, elements: int) -> list[int]:
    """Split ``elements`` over the sections, at least one each, minimising the longest element."""
    n_sections = len(drillstring.sections)
    check(isinstance(elements, (int, np.integer)) and not isinstance(elements, bool)
          and elements >= n_sections, "elements", elements,
          f"be an integer >= the number of sections ({n_sections})")
    check(elements <= MAX_ELEMENTS, "elements", elements,
          f"be <= {MAX_ELEMENTS} (the banded modal solve's time and memory)")
    lengths = np.array([s.length for s in drillstring.sections])
    counts = np.ones(n_sections, dtype=int)
    if elements > 10**4:
        # a start below the greedy allocation (each count is at least L_i (E - n) / L), from
        # which the greedy steps below end where they would from ones
        counts = np.maximum(1, np.floor(lengths * (elements - n_sections) / lengths.sum()).astype(int))
    for _ in range(elements - int(counts.sum())):
        counts[np.argmax(lengths / counts)] += 1
    return counts.tolist()


def build_mesh(drillstring: Drillstring, elements: int) -> Mesh:
    """Mesh ``drillstring`` with ``elements`` linear elements that respect section boundaries."""
    counts = elements_per_section(drillstring, elements)
    h, ip, g, rho = [], [], [], []
    for section, count in zip(drillstring.sections, counts):
        h += [section.length / count] * count
        ip += [section.polar_moment] * count
        shear, density = drillstring.material(section)
        g += [shear] * count
        rho += [density] * count
    h = np.array(h)
    return Mesh(h=h, polar_moment=np.array(ip), x=np.concatenate([[0.0], np.cumsum(h)]),
                elements_per_section=tuple(counts), shear_modulus=np.array(g),
                density=np.array(rho), bit_inertia=float(drillstring.bit_inertia))


def element_matrices(drillstring: Drillstring, mesh: Mesh):
    """Element mass ``rho Ip h / 6`` and stiffness ``G Ip / h`` factors (per element)."""
    density = drillstring.density if mesh.density is None else mesh.density
    shear = drillstring.shear_modulus if mesh.shear_modulus is None else mesh.shear_modulus
    return density * mesh.polar_moment * mesh.h / 6.0, shear * mesh.polar_moment / mesh.h


def assemble_banded(drillstring: Drillstring, mesh: Mesh, clamp_top: bool = True):
    """The tridiagonal mass (kg m^2) and stiffness (N m/rad) matrices as their diagonals.

    Returns
    -------
    mass_diag, mass_off, stiff_diag, stiff_off : ndarray, shapes (n,), (n - 1,), (n,), (n - 1,)
        Main and first off-diagonals, n the number of nodes (the top node removed with
        ``clamp_top``); the same values, summed in the same order, as :func:`assemble`.
    """
    me, ke = element_matrices(drillstring, mesh)
    zero = np.zeros(1)
    mass_diag = np.concatenate([2 * me, zero]) + np.concatenate([zero, 2 * me])
    if mesh.bit_inertia:
        mass_diag[-1] += mesh.bit_inertia
    stiff_diag = np.concatenate([ke, zero]) + np.concatenate([zero, ke])
    mass_off, stiff_off = me.copy(), -ke
    if clamp_top:
        return mass_diag[1:], mass_off[1:], stiff_diag[1:], stiff_off[1:]
    return mass_diag, mass_off, stiff_diag, stiff_off


def banded_product(diag: np.ndarray, off: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for the symmetric tridiagonal ``A`` of main ``diag`` and first ``off`` diagonals
    (``x`` of shape (n,) or (n, k))."""
    d = diag if x.ndim == 1 else diag[:, None]
    o = off if x.ndim == 1 else off[:, None]
    y = d * x
    y[:-1] += o * x[1:]
    y[1:] += o * x[:-1]
    return y


def assemble(drillstring: Drillstring, mesh: Mesh, clamp_top: bool = True):
    """Global mass ``M`` (kg m^2) and stiffness ``K`` (N m/rad) of the torsion bar.

    Element matrices: ``rho Ip h / 6 [[2, 1], [1, 2]]`` and ``G Ip / h [[1, -1], [-1, 1]]``;
    a lumped ``bit_inertia`` adds to the bit node's mass.
    With ``clamp_top`` the top node (driven at constant speed, rotating frame) is removed,
    so the last row/column is the bit node.

    Returns
    -------
    M, K : ndarray, shape (n_nodes - 1, n_nodes - 1) (or n_nodes without clamping)
    """
    n = mesh.h.size
    mass = np.zeros((n + 1, n + 1))
    stiff = np.zeros((n + 1, n + 1))
    me, ke = element_matrices(drillstring, mesh)
    e = np.arange(n)
    mass[e, e] += 2 * me
    mass[e + 1, e + 1] += 2 * me
    mass[e, e + 1] += me
    mass[e + 1, e] += me
    stiff[e, e] += ke
    stiff[e + 1, e + 1] += ke
    stiff[e, e + 1] -= ke
    stiff[e + 1, e] -= ke
    mass[n, n] += mesh.bit_inertia
    if clamp_top:
        return mass[1:, 1:], stiff[1:, 1:]
    return mass, stiff
