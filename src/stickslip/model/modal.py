"""Normal modes of the clamped-top string and the reduced-order (modal) model.

The first ``m`` modes of ``K phi = lambda M phi`` are mass-normalised, so the reduced mass
is the identity and the reduced stiffness ``diag(omega_i^2)``; damping is modal,
``2 xi_i omega_i``. Each mode's sign is chosen so that its bit-node value is positive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from stickslip.model.drillstring import Drillstring
from stickslip.errors import StickslipError, check
from stickslip.model.fem import assemble_banded, banded_product, build_mesh

DEFAULT_DAMPING_RATIOS = (0.005, 0.03, 0.03, 0.005)
DENSE_LIMIT = 600  # degrees of freedom up to which the (exact, fast) dense solve is used
MAX_BANDED_VALUES = 4 * 10**7  # vectors x degrees of freedom of the banded solve (320 MB each)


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
    top_drive_participation : ndarray, shape (m,), optional
        ``Gamma_i = phi_i^T (M_ff 1 + M_ft)``: the modal force per unit top acceleration
        (a top that follows a measured speed, ``q'' + ... = -Gamma a_top``).
    phi_top : ndarray, shape (m,), optional
        Top-node values of the modes of a string whose top is free (a top-drive inertia at the
        top node, :meth:`with_top_inertia`; mode 1 is then the rigid rotation); None for the
        clamped top.
    fem : tuple, optional
        The string's unclamped tridiagonal mass and stiffness (diagonals) from which the modes
        came, kept to rebuild them with a top-drive inertia.
    """

    omega: np.ndarray
    damping_ratio: np.ndarray
    phi_bit: np.ndarray
    participation: np.ndarray
    top_torque_row: np.ndarray
    top_torque_bit: float
    shapes: np.ndarray
    x: np.ndarray
    top_drive_participation: np.ndarray | None = None
    phi_top: np.ndarray | None = None
    fem: tuple | None = None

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

    def with_top_inertia(self, inertia: float) -> "ModalModel":
        """The modes of this string with its top node free and a top-drive ``inertia``
        (kg m^2) there: the rigid rotation (omega 0, undamped) and this model's ``modes``
        elastic modes with its damping ratios; ``phi_top`` holds their top-node values."""
        check(self.fem is not None, "top_drive", "a model without its FEM matrices",
              "come from modal_model() (a top-drive inertia needs the string's matrices)")
        check(self.phi_top is None, "top_drive", "a model whose top is already free",
              "be a clamped-top model")
        key = (id(self.fem), float(inertia), self.modes, self.damping_ratio.tobytes())
        cached = _FREE_TOP.get(key)
        if cached is None or cached[0] is not self.fem:
            if len(_FREE_TOP) > 32:
                _FREE_TOP.clear()
            cached = (self.fem, _free_top_model(self, float(inertia)))
            _FREE_TOP[key] = cached
        return cached[1]


_FREE_TOP: dict = {}


def _free_top_model(model: ModalModel, inertia: float) -> ModalModel:
    check(math.isfinite(inertia) and inertia > 0, "inertia", inertia,
          "be a number > 0 kg m^2 (the top drive's inertia)")
    mass_diag, mass_off, stiff_diag, stiff_off = (np.array(b, float) for b in model.fem)
    mass_diag[0] += inertia
    n, m = mass_diag.size, model.modes + 1
    check(n <= DENSE_LIMIT, "elements", n - 1,
          f"be < {DENSE_LIMIT} with a top-drive inertia (the free-top modes are solved densely)")
    with threadpool_limits(limits=1), np.errstate(all="ignore"):
        mass, stiff = _dense(mass_diag, mass_off), _dense(stiff_diag, stiff_off)
        lam, phi = _generalized_eigh(stiff, mass, min(m, n))
    # the rigid rotation exactly: omega 0, a uniform shape; the elastic modes orthogonal to it
    total = float(np.ones(n) @ mass @ np.ones(n))
    rigid = np.full(n, 1.0 / math.sqrt(total))
    elastic = phi[:, 1:]
    elastic = elastic - np.outer(rigid, rigid @ mass @ elastic)
    elastic = elastic / np.sqrt(np.einsum("ij,ij->j", elastic, mass @ elastic))
    elastic = elastic * np.where(elastic[-1] < 0, -1.0, 1.0)
    phi = np.column_stack([rigid, elastic])
    lam = np.concatenate([[0.0], np.maximum(lam[1:], 0.0)])
    check(bool(np.all(lam[1:] > 0) and np.all(np.isfinite(phi))), "top_drive", inertia,
          "give finite elastic modes (inertia in a physical range)")
    ratios = np.concatenate([[0.0], model.damping_ratio[:lam.size - 1]])
    # the torque at the top is the drive's own (an output of the drive), not a mode sum
    return ModalModel(omega=np.sqrt(lam), damping_ratio=ratios, phi_bit=phi[-1].copy(),
                      participation=np.ones(n) @ mass @ phi, top_torque_row=np.zeros(lam.size),
                      top_torque_bit=0.0, shapes=phi, x=model.x, phi_top=phi[0].copy(),
                      fem=model.fem)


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


def _dense(diag, off):
    out = np.diag(diag)
    i = np.arange(off.size)
    out[i, i + 1] = off
    out[i + 1, i] = off
    return out


def _banded_eigh(stiff_diag, stiff_off, mass_diag, mass_off, modes, tol=1e-10, max_iter=500):
    """Lowest ``modes`` eigenpairs of the tridiagonal pencil ``K phi = lambda M phi``,
    mass-normalised: subspace iteration with the banded Cholesky factor of ``K``
    (O(n) per vector and iteration) and a Rayleigh-Ritz step on ``max(2 m, m + 8)`` vectors,
    until every wanted Ritz pair satisfies ``|K^-1 M x - x / lambda| < tol |x / lambda|``
    (the residual of the inverse, which is well conditioned however fine the mesh), or, on
    fine meshes whose rounding floor lies above ``tol``, until a residual below 1e-7 stops
    falling."""
    from scipy.linalg import cho_solve_banded, cholesky_banded

    n = stiff_diag.size
    p = min(n, max(2 * modes, modes + 8))
    upper = np.zeros((2, n))
    upper[0, 1:] = stiff_off
    upper[1] = stiff_diag
    factor = cholesky_banded(upper)
    x = np.random.default_rng(0).standard_normal((n, p))  # a fixed start: the same bits every run
    lam = None
    residual = np.inf
    history = []
    for _ in range(max_iter):
        y = cho_solve_banded((factor, False), banded_product(mass_diag, mass_off, x))
        if lam is not None:
            target = x[:, :modes] / lam[:modes]
            residual = np.max(np.linalg.norm(y[:, :modes] - target, axis=0)
                              / np.linalg.norm(target, axis=0))
            history.append(residual)
            stalled = len(history) > 6 and residual > 0.5 * min(history[-7:-1])
            if residual < tol or (stalled and residual < 1e-7):
                return lam[:modes], x[:, :modes]
        y /= np.linalg.norm(y, axis=0)
        ky = banded_product(stiff_diag, stiff_off, y)
        my = banded_product(mass_diag, mass_off, y)
        lam, z = _generalized_eigh(y.T @ ky, y.T @ my, p)
        x = y @ z
    raise StickslipError(f"modes: the banded eigensolver did not converge in {max_iter} "
                         f"iterations for {modes} modes of {n} degrees of freedom "
                         f"(residual {residual:.3g})")


def modal_model(drillstring: Drillstring, elements: int = 100, modes: int = 10,
                damping_ratios=DEFAULT_DAMPING_RATIOS) -> ModalModel:
    """Build the FEM model of ``drillstring`` and reduce it on its first ``modes`` modes.

    The matrices are tridiagonal: up to :data:`DENSE_LIMIT` degrees of freedom they are solved
    densely (Cholesky reduction), beyond by banded subspace iteration (:func:`_banded_eigh`),
    so that 10^4-10^5 elements cost O(elements x modes)."""
    mesh = build_mesh(drillstring, elements)
    n_dof = mesh.h.size
    check(isinstance(modes, int) and not isinstance(modes, bool) and 1 <= modes <= n_dof,
          "modes", modes, f"be an integer in [1, {n_dof}] (the degrees of freedom of "
          f"{elements} elements with the top clamped)")
    block = max(2 * modes, modes + 8)
    check(n_dof <= DENSE_LIMIT or n_dof * block <= MAX_BANDED_VALUES, "modes", modes,
          f"be <= {MAX_BANDED_VALUES // (2 * n_dof)} with {elements} elements (the banded "
          f"solve holds {block} vectors of {n_dof} values)")
    mass_diag, mass_off, stiff_diag, stiff_off = bands = assemble_banded(drillstring, mesh)
    with np.errstate(all="ignore"):
        finite = all(np.all(np.isfinite(b)) for b in bands) and np.all(mass_diag > 0)
    if not finite:
        raise StickslipError(f"elements: the mass or stiffness of an element is not a finite "
                             f"number > 0 (element lengths {mesh.h.min():.3g} to "
                             f"{mesh.h.max():.3g} m, polar moments {mesh.polar_moment.min():.3g} "
                             f"to {mesh.polar_moment.max():.3g} m^4); check the sections")
    # one LAPACK thread: a multithreaded solve rounds differently from one process to another
    # (joblib workers run single-threaded), and the modes must be the same bits everywhere
    with threadpool_limits(limits=1), np.errstate(all="ignore"):
        if n_dof <= DENSE_LIMIT:
            mass = _dense(mass_diag, mass_off)
            lam, phi = _generalized_eigh(_dense(stiff_diag, stiff_off), mass, modes)
            column_sums = mass.sum(axis=0)
        else:
            lam, phi = _banded_eigh(stiff_diag, stiff_off, mass_diag, mass_off, modes)
            column_sums = banded_product(mass_diag, mass_off, np.ones(n_dof))
    if not (np.all(np.isfinite(lam)) and np.all(lam > 0) and np.all(np.isfinite(phi))):
        raise StickslipError(f"modes: the natural frequencies of this drillstring are not finite "
                             f"numbers > 0 (eigenvalues {lam.min():.3g} to {lam.max():.3g} "
                             "rad^2/s^2): the sections' lengths, diameters or material are out of "
                             "any physical range")
    phi = phi * np.where(phi[-1] < 0, -1.0, 1.0)
    participation = column_sums @ phi
    full = assemble_banded(drillstring, mesh, clamp_top=False)
    # M_ft: the top node's mass coupling with the first free node
    coupling = np.zeros(n_dof)
    coupling[0] = full[1][0]
    return ModalModel(omega=np.sqrt(lam), damping_ratio=expand_damping_ratios(damping_ratios, modes),
                      phi_bit=phi[-1].copy(), participation=participation,
                      top_torque_row=-participation * lam,
                      top_torque_bit=float(1.0 - participation @ phi[-1]), shapes=phi, x=mesh.x,
                      top_drive_participation=participation + coupling @ phi, fem=full)
