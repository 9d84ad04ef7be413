"""Normal modes of the clamped-top string and the reduced-order (modal) model.

The first ``m`` modes of ``K phi = lambda M phi`` are mass-normalised, so the reduced mass
is the identity and the reduced stiffness ``diag(omega_i^2)``; damping is modal,
``2 xi_i omega_i``. Each mode's sign is chosen so that its bit-node value is positive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from .drillstring import Drillstring
from .errors import check
from .fem import assemble, build_mesh

DEFAULT_DAMPING_RATIOS = (0.005, 0.03, 0.03, 0.005)


@dataclass(frozen=True, kw_only=True)
class ModalModel:
    """Reduced-order model of the string.

    Attributes
    ----------
    omega : ndarray, shape (m,)
        Natural angular frequencies, rad/s.
    damping_ratio : ndarray, shape (m,)
        Modal damping ratios xi_i.
    phi_bit : ndarray, shape (m,)
        Bit-node value of each mass-normalised mode, (kg m^2)^-1/2.
    participation : ndarray, shape (m,)
        Participation factors ``L_i = 1^T M phi_i`` (kg m^2)^1/2.
    top_torque_row, top_torque_bit : ndarray (m,), float
        Torque at the top drive, by the mode-acceleration method (exact with all modes,
        faster to converge than the strain of the top element):
        ``T_top = top_torque_bit * T_bit + top_torque_row @ q``, with
        ``top_torque_bit = 1 - sum L_i phi_i`` and ``top_torque_row = -L_i omega_i^2``;
        positive when the string lags the top drive.
    shapes : ndarray, shape (n_free_nodes, m)
        Mode shapes at the free nodes (top node excluded).
    x : ndarray, shape (n_free_nodes + 1,)
        Node depths including the top node, m.
    """

    omega: np.ndarray
    damping_ratio: np.ndarray
    phi_bit: np.ndarray
    participation: np.ndarray
    top_torque_row: np.ndarray
    top_torque_bit: float
    shapes: np.ndarray
    x: np.ndarray

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Natural frequencies, Hz."""
        return self.omega / (2 * np.pi)

    @property
    def bit_compliance(self) -> float:
        """``B = sum_i phi_bit_i^2``: bit acceleration per unit bit torque, 1/(kg m^2)."""
        return float(np.sum(self.phi_bit**2))

    @property
    def modes(self) -> int:
        return self.omega.size


def expand_damping_ratios(damping_ratios, modes: int) -> np.ndarray:
    """Per-mode ratios from a list whose last value holds for the remaining modes."""
    ratios = np.asarray(damping_ratios, dtype=float).ravel()
    check(ratios.size >= 1, "damping_ratios", list(ratios), "hold at least one value")
    check(bool(np.all((ratios >= 0) & (ratios < 1))), "damping_ratios", ratios.tolist(),
          "lie in [0, 1)")
    if ratios.size >= modes:
        return ratios[:modes].copy()
    return np.concatenate([ratios, np.full(modes - ratios.size, ratios[-1])])


def _generalized_eigh(stiff, mass, modes):
    """Lowest ``modes`` eigenpairs of ``K phi = lambda M phi``, mass-normalised, by Cholesky
    reduction to a standard symmetric problem (NumPy's LAPACK; importing scipy.linalg for
    this alone would cost a simulation 20 MB of memory)."""
    chol = np.linalg.cholesky(mass)  # M = L L^T
    inv_l = np.linalg.solve(chol, np.eye(mass.shape[0]))
    reduced = inv_l @ stiff @ inv_l.T
    lam, y = np.linalg.eigh(0.5 * (reduced + reduced.T))
    return lam[:modes], inv_l.T @ y[:, :modes]


def modal_model(drillstring: Drillstring, elements: int = 100, modes: int = 10,
                damping_ratios=DEFAULT_DAMPING_RATIOS) -> ModalModel:
    """Build the FEM model of ``drillstring`` and reduce it on its first ``modes`` modes."""
    mesh = build_mesh(drillstring, elements)
    n_dof = mesh.h.size
    check(isinstance(modes, int) and not isinstance(modes, bool) and 1 <= modes <= n_dof,
          "modes", modes, f"be an integer in [1, {n_dof}] (the degrees of freedom of "
          f"{elements} elements with the top clamped)")
    mass, stiff = assemble(drillstring, mesh)
    # one LAPACK thread: a multithreaded solve rounds differently from one process to another
    # (joblib workers run single-threaded), and the modes must be the same bits everywhere
    with threadpool_limits(limits=1):
        lam, phi = _generalized_eigh(stiff, mass, modes)
    phi = phi * np.where(phi[-1] < 0, -1.0, 1.0)
    participation = mass.sum(axis=0) @ phi
    return ModalModel(omega=np.sqrt(lam), damping_ratio=expand_damping_ratios(damping_ratios, modes),
                      phi_bit=phi[-1].copy(), participation=participation,
                      top_torque_row=-participation * lam,
                      top_torque_bit=float(1.0 - participation @ phi[-1]), shapes=phi, x=mesh.x)
