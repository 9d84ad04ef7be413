"""Structural uncertainty: a modal model per realization, from random fields of the string's
properties along its length and from random reduced matrices.

Two models of the uncertain structure (issue 17), which compose:

- **Random fields** (parametric): the shear modulus, the density and the outer diameter
  (wear) along the string, each a lognormal field (:class:`stickslip.stochastic.processes.
  LognormalField`) over the element mid-depths, of mean the nominal value, coefficient of
  variation ``dispersion`` and exponential correlation of ``correlation_length`` (m). Each
  realization gets its own FEM assembly (element-wise ``rho Ip h / 6 [[2,1],[1,2]]`` and
  ``G Ip / h [[1,-1],[-1,1]]``) and modal reduction.
- **Random reduced matrices** (nonparametric, Soize): the reduced mass ``I`` and stiffness
  ``diag(omega^2)`` replaced by ``G_M`` and ``diag(omega) G_K diag(omega)``, with ``G_M``,
  ``G_K`` of the maximum-entropy positive-definite ensemble (:mod:`stickslip.stochastic.
  matrices`, dispersions ``mass_dispersion`` and ``stiffness_dispersion``), re-diagonalised:
  ``K_r psi = lambda M_r psi``, ``psi^T M_r psi = I``; the bit values become ``psi^T phi_bit``.
  The top torque's rigid-body part keeps the nominal participation, carried by ``psi``
  (``L psi``): in the nonparametric model there is no physical mass matrix to take it from.
- **Modal damping ratios**: Gamma-distributed about the nominal ratio of each mode
  (``[uncertainty.damping_ratios] distribution = "gamma"``, ``dispersion``), independent.

The reduction
-------------
The matrices are tridiagonal and the string is clamped at the top, so the stiffness is
``D^T diag(k_e) D`` (``D`` the element difference) and ``K^-1 f`` is two cumulative sums: the
torque in element e is the sum of the nodal loads below it, the twist the sum of the element
twists ``t_e / k_e`` above the node (O(n), no factorisation). The lowest modes follow by the
Lanczos method on ``K^-1 M`` (:func:`lanczos_modes`), all realizations of a batch at once
(arrays over realizations, every operation per realization, so a realization's modes do not
depend on its batch; tested), with a residual test and a dense solve for a realization that
fails it. A subspace iteration from the nominal modes (tried first) needed 7-12 Ritz steps
at a dispersion of 0.1 and cost 5x more.

References
----------
C. Soize, Probabilistic Engineering Mechanics 15 (2000) 277-294.
T. G. Ritto, C. Soize, R. Sampaio, Int. J. Non-Linear Mech. 44 (2009) 865-876.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from stickslip.errors import StickslipError, check
from stickslip.model.fem import build_mesh
from stickslip.model.bitrock.laws import falling_slope
from stickslip.model.modal import ModalModel, expand_damping_ratios
from stickslip.stochastic.matrices import germ_draws, germs_from_draws

FIELD_PROPERTIES = ("shear_modulus", "density", "outer_diameter")
FIELD_KEYS = ("field", "dispersion", "correlation_length")
MATRIX_KEYS = ("mass_dispersion", "stiffness_dispersion")
DAMPING_KEYS = ("distribution", "dispersion")
STRUCTURE_TABLES = (*FIELD_PROPERTIES, "matrices", "damping_ratios")
FIELD_ATTRS = {"shear_modulus": {"units": "Pa", "long_name": "shear modulus along the string"},
               "density": {"units": "kg m-3", "long_name": "density along the string"},
               "outer_diameter": {"units": "m", "long_name": "outer diameter along the string"}}
MAX_FIELD_DISPERSION = 1.0
REORTHOGONALISE = 1  # passes of full reorthogonalisation a Lanczos step


@dataclass(frozen=True, kw_only=True)
class ModalBatch:
    """Per-realization modal data: arrays over (realization, mode), ``top_torque_bit`` over
    realization; the meaning of each as in :class:`stickslip.model.modal.ModalModel`."""

    omega: np.ndarray
    damping_ratio: np.ndarray
    phi_bit: np.ndarray
    top_torque_row: np.ndarray
    top_torque_bit: np.ndarray
    top_drive_participation: np.ndarray | None = None
    phi_top: np.ndarray | None = None  # a free top's modes (a PI drive's): the top-node values

    @property
    def realizations(self) -> int:
        return self.omega.shape[0]

    @property
    def modes(self) -> int:
        return self.omega.shape[1]

    @property
    def frequencies_hz(self) -> np.ndarray:
        return self.omega / (2 * np.pi)

    @property
    def bit_compliance(self) -> np.ndarray:
        return np.sum(self.phi_bit**2, axis=1)

    def rows(self, index) -> "ModalBatch":
        """The realizations ``index`` (an index array or slice)."""
        optional = {k: None if getattr(self, k) is None else np.ascontiguousarray(getattr(self, k)[index])
                    for k in ("top_drive_participation", "phi_top")}
        return ModalBatch(**{k: np.ascontiguousarray(getattr(self, k)[index]) for k in
                             ("omega", "damping_ratio", "phi_bit", "top_torque_row", "top_torque_bit")},
                          **optional)

    @classmethod
    def repeat(cls, model: ModalModel, n: int) -> "ModalBatch":
        """``n`` copies of one modal model."""
        rep = lambda x: np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), (n, model.modes)))  # noqa: E731
        optional = {k: None if getattr(model, k) is None else rep(getattr(model, k))
                    for k in ("top_drive_participation", "phi_top")}
        return cls(omega=rep(model.omega), damping_ratio=rep(model.damping_ratio),
                   phi_bit=rep(model.phi_bit), top_torque_row=rep(model.top_torque_row),
                   top_torque_bit=np.full(n, float(model.top_torque_bit)), **optional)


MAX_DAMPING_RATIO = 0.95  # a Rayleigh ratio is held below critical ([model] needs < 1)


def rayleigh_ratios(omega, alpha, beta):
    """Rayleigh damping's modal ratios ``alpha / (2 omega) + beta omega / 2`` (``C = alpha M +
    beta K``: a mass- and a stiffness-proportional part), held below critical damping."""
    omega = np.asarray(omega, float)
    with np.errstate(divide="ignore"):
        ratio = 0.5 * np.asarray(alpha, float) / omega + 0.5 * np.asarray(beta, float) * omega
    return np.minimum(ratio, MAX_DAMPING_RATIO)


def scaled_batch(model: ModalModel, stiffness, inertia, damping_1=None, rayleigh=None) -> ModalBatch:
    """The modes of ``model`` with every stiffness scaled by ``stiffness`` and every inertia by
    ``inertia`` (arrays over realizations): ``omega sqrt(s_k / s_j)``, mass-normalised shapes
    ``phi / sqrt(s_j)``, participations ``sqrt(s_j) Gamma``; ``damping_1`` replaces the first
    elastic mode's damping ratio. Exact for a uniform scaling of G (and of the densities and the
    bit inertia, and a free top's drive inertia), the equivalent stiffness and inertia a
    calibration identifies. ``rayleigh`` = (alpha, beta), arrays over realizations, replaces
    every elastic mode's ratio by :func:`rayleigh_ratios` at its scaled frequency; a row whose
    alpha is NaN keeps ``model``'s ratios (a draw pooled from the config's damping)."""
    s_k, s_j = (np.asarray(v, float)[:, None] for v in (stiffness, inertia))
    n = s_k.shape[0]
    base = ModalBatch.repeat(model, n)
    ratio = base.damping_ratio.copy()
    if damping_1 is not None:  # a free top's first mode is the rigid rotation
        ratio[:, int(np.argmax(model.omega > 0))] = np.asarray(damping_1, float)
    omega = base.omega * np.sqrt(s_k / s_j)
    elastic = base.omega > 0  # a rigid rotation's top-torque row is 0
    if rayleigh is not None:
        alpha, beta = (np.asarray(v, float)[:, None] for v in rayleigh)
        drawn = elastic & np.isfinite(alpha)
        with np.errstate(invalid="ignore"):
            ratio = np.where(drawn, rayleigh_ratios(np.where(elastic, omega, 1.0), alpha, beta), ratio)
    with np.errstate(divide="ignore", invalid="ignore"):
        participation = np.where(elastic, -base.top_torque_row / (base.omega * base.omega), 0.0) * np.sqrt(s_j)
    row = -participation * omega * omega
    gamma, phi_top = base.top_drive_participation, base.phi_top
    return ModalBatch(omega=omega, damping_ratio=ratio, phi_bit=base.phi_bit / np.sqrt(s_j),
                      top_torque_row=row, top_torque_bit=base.top_torque_bit.copy(),
                      top_drive_participation=None if gamma is None else gamma * np.sqrt(s_j),
                      phi_top=None if phi_top is None else phi_top / np.sqrt(s_j))


# structural unknowns a calibration leaves in its posterior draws (a PI drive's kp aside)
POSTERIOR_STRUCTURE_COLUMNS = ("stiffness_scale", "inertia_scale", "damping_ratio_1",
                               "rayleigh_alpha", "rayleigh_beta")


def calibrated_batch(model: ModalModel, values: dict, n: int, reference: dict | None = None):
    """Per-row modes for calibrated structural unknowns ``values`` (arrays over rows, any of
    :data:`POSTERIOR_STRUCTURE_COLUMNS`), None without any. ``reference`` holds the scales
    ``model`` has already (a MODEL.toml's medians): its rows are scaled by value / reference;
    ratios are absolute."""
    if not any(name in values for name in POSTERIOR_STRUCTURE_COLUMNS):
        return None
    reference = reference or {}
    one = np.ones(n)

    def scale(name):
        return np.asarray(values.get(name, one), float) / float(reference.get(name, 1.0))

    rayleigh = ((values["rayleigh_alpha"], values["rayleigh_beta"]) if "rayleigh_alpha" in values
                else None)
    return scaled_batch(model, scale("stiffness_scale"), scale("inertia_scale"),
                        values.get("damping_ratio_1"), rayleigh)


# -- the reduction ---------------------------------------------------------------------------

def _bands(h, density, shear_modulus, polar_moment, tip_inertia=0.0):
    """Tridiagonal mass and stiffness of the clamped string, over (realization, node), with a
    lumped ``tip_inertia`` (kg m^2) at the bit node."""
    me = density * polar_moment * h / 6.0
    ke = shear_modulus * polar_moment / h
    zero = np.zeros(me.shape[:-1] + (1,))
    md = 2 * me + np.concatenate([2 * me[..., 1:], zero], axis=-1)
    if tip_inertia:
        md[..., -1] += tip_inertia
    mo = me[..., 1:]
    return md, mo, ke


def _lanczos(md, mo, ke, k):
    """``k`` Lanczos steps on ``K^-1 M`` in the M inner product, full reorthogonalisation,
    from ``K^-1 e_bit``: the tridiagonal's ``alpha``, ``beta`` (R, k) and the basis (R, k, n)."""
    r, n = md.shape
    mdc, moc, kec = md[:, None, :], mo[:, None, :], ke[:, None, :]

    def mass(x):  # x (R, j, n)
        y = mdc * x
        y[..., :-1] += moc * x[..., 1:]
        y[..., 1:] += moc * x[..., :-1]
        return y

    def flex(f):  # K^-1 f: element torques (loads below), then twists summed from the top
        t = np.cumsum(f[..., ::-1], axis=-1)[..., ::-1]
        return np.cumsum(t / kec, axis=-1)

    v, mv = np.zeros((r, k, n)), np.zeros((r, k, n))
    alpha, beta = np.zeros((r, k)), np.zeros((r, k))
    e = np.zeros((r, 1, n))
    e[..., -1] = 1.0
    w = flex(e)
    mw = mass(w)
    norm = np.sqrt(np.sum(w * mw, axis=-1, keepdims=True))
    v[:, :1], mv[:, :1] = w / norm, mw / norm
    for j in range(k):
        w = flex(mv[:, j:j + 1])
        alpha[:, j] = np.sum(w[:, 0] * mv[:, j], axis=-1)
        for _ in range(REORTHOGONALISE):  # full reorthogonalisation (classical Gram-Schmidt)
            c = np.einsum("rjn,rn->rj", mv[:, :j + 1], w[:, 0])  # v_i^T M w
            w = w - np.einsum("rj,rjn->rn", c, v[:, :j + 1])[:, None]
        mw = mass(w)
        b = np.sqrt(np.sum(w * mw, axis=-1))[:, 0]
        beta[:, j] = b
        if j + 1 < k:
            v[:, j + 1], mv[:, j + 1] = w[:, 0] / b[:, None], mw[:, 0] / b[:, None]
    return alpha, beta, v


def _dense_modes(md, mo, ke, modes):
    """One string's lowest modes by a dense generalized solve (Cholesky reduction)."""
    kd = ke + np.concatenate([ke[1:], [0.0]])
    kk = np.diag(kd) - np.diag(ke[1:], 1) - np.diag(ke[1:], -1)
    mm = np.diag(md) + np.diag(mo, 1) + np.diag(mo, -1)
    inv_l = np.linalg.inv(np.linalg.cholesky(mm))
    lam, y = np.linalg.eigh(inv_l @ kk @ inv_l.T)
    return lam[:modes], (inv_l.T @ y)[:, :modes]


def lanczos_modes(h, density, shear_modulus, polar_moment, modes: int, steps: int | None = None,
                  tol: float = 1e-7, tip_inertia: float = 0.0):
    """The lowest ``modes`` modes of strings given element by element, by the Lanczos method
    on ``K^-1 M`` (self-adjoint in the M inner product) with full reorthogonalisation, started
    from the static twist under a unit bit torque (``K^-1 e_bit``, Wilson's load-dependent
    start: every mode with a bit value is in it).

    ``K^-1`` is two cumulative sums (:func:`_flexibility`), so a step costs O(n) a realization;
    the ``steps`` x ``steps`` tridiagonal matrix (default ``modes + 16``) is solved densely.
    The Ritz pairs' residuals ``|K^-1 M x - x / lambda|_M`` are ``|beta_k s_k|`` (Lanczos):
    a realization whose wanted pairs miss ``tol`` (relative to ``1 / lambda``) is solved
    again densely. All realizations at once; every operation is per realization (elementwise,
    or one matrix of a stack), so a realization's result does not depend on the batch.

    Parameters
    ----------
    h : ndarray, shape (n_el,)
        Element lengths, m.
    density, shear_modulus, polar_moment : ndarray, shape (R, n_el)
        Element-wise rho (kg m-3), G (Pa) and Ip (m^4).
    modes : int

    Returns
    -------
    lam : ndarray, shape (R, modes)
        omega^2 (rad2 s-2), ascending.
    shapes : ndarray, shape (R, n_el, modes)
        Mass-normalised shapes at the free nodes (the last is the bit), bit value > 0.
    column_sums : ndarray, shape (R, n_el)
        ``1^T M`` (for the participation factors).
    refined : ndarray of bool, shape (R,)
        The realizations solved again densely.
    """
    density, shear_modulus, polar_moment = (np.atleast_2d(np.asarray(a, float)) for a in
                                            (density, shear_modulus, polar_moment))
    r, n = density.shape
    k = min(n, steps or modes + 16)
    md, mo, ke = _bands(np.asarray(h, float), density, shear_modulus, polar_moment, tip_inertia)

    with threadpool_limits(limits=1), np.errstate(all="ignore"):
        alpha, beta, v = _lanczos(md, mo, ke, k)
        t = np.zeros((r, k, k))
        idx = np.arange(k)
        t[:, idx, idx] = alpha
        t[:, idx[:-1], idx[1:]] = beta[:, :-1]
        t[:, idx[1:], idx[:-1]] = beta[:, :-1]
        theta, s = np.linalg.eigh(t)  # ascending theta = 1 / lambda: the wanted are last
        theta, s = theta[:, ::-1][:, :modes], s[:, :, ::-1][:, :, :modes]
        residual = np.abs(beta[:, -1:] * s[:, -1, :]) / np.abs(theta)
        lam = 1.0 / theta
        shapes = np.swapaxes(v, 1, 2) @ s
        refined = ~np.all(residual < tol, axis=1) | ~np.all(np.isfinite(lam), axis=1)
        for i in np.flatnonzero(refined):
            lam[i], shapes[i] = _dense_modes(md[i], mo[i], ke[i], modes)
    shapes = shapes * np.where(shapes[:, -1:, :] < 0, -1.0, 1.0)
    column_sums = md.copy()
    column_sums[:, :-1] += mo
    column_sums[:, 1:] += mo
    return lam, shapes, column_sums, refined


def rediagonalise(omega, phi_bit, participation, mass_germ, stiffness_germ):
    """The nonparametric model of one batch: reduced mass ``G_M`` and stiffness
    ``diag(omega) G_K diag(omega)`` re-diagonalised, ``K_r psi = lambda M_r psi`` with
    ``psi^T M_r psi = I``; the bit values ``psi^T phi_bit`` (made > 0) and the participation
    ``L psi``.

    Parameters
    ----------
    omega, phi_bit, participation : ndarray, shape (R, m)
    mass_germ, stiffness_germ : ndarray, shape (R, m, m)
        Draws of :func:`stickslip.stochastic.matrices.germ_matrices`.

    Returns
    -------
    omega, phi_bit, participation : ndarray, shape (R, m)
        Ascending frequencies (rad/s) and the new modes' values.
    """
    swap = lambda a: np.swapaxes(a, 1, 2)  # noqa: E731
    kr = omega[:, :, None] * stiffness_germ * omega[:, None, :]
    inv_l = np.linalg.inv(np.linalg.cholesky(mass_germ))
    c = inv_l @ kr @ swap(inv_l)
    lam, u = np.linalg.eigh(0.5 * (c + swap(c)))
    psi = swap(inv_l) @ u
    phi = (swap(psi) @ phi_bit[:, :, None])[:, :, 0]
    sign = np.where(phi < 0, -1.0, 1.0)
    part = (participation[:, None, :] @ psi)[:, 0, :] * sign
    return np.sqrt(lam), phi * sign, part


def stability_limits(omega, damping_ratio):
    """The explicit part's stability limit (s) of every (realization, mode): the bisection of
    :func:`stickslip.solver.scheme.stability_limit`, vectorised. ``|R(dt lambda)| <= 1``,
    ``R(z) = 1 + z + z^2/2``, ``lambda = omega (-xi + i sqrt(1 - xi^2))``; a rigid rotation
    (omega 0, a free top's) has none (inf)."""
    om, xi = np.asarray(omega, float), np.asarray(damping_ratio, float)
    rigid = om == 0.0
    om = np.where(rigid, 1.0, om)
    lam = om * (-xi + 1j * np.sqrt(1.0 - xi * xi))
    lo, hi = 1e-6 / om, 4.0 / om
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        z = mid * lam
        stable = np.abs(1.0 + z + 0.5 * z * z) - 1.0 <= 0.0
        lo, hi = np.where(stable, mid, lo), np.where(stable, hi, mid)
    return np.where(rigid, np.inf, np.where(xi > 0, lo, 0.0))


def check_batch_time_step(batch: ModalBatch, dt: float, law_parameters: dict | None = None,
                          gamma: float = 1.0 - 1.0 / math.sqrt(2.0)) -> None:
    """:func:`stickslip.solver.scheme.check_time_step` for per-realization modes: refuse a dt
    beyond the stability limit of any realization's retained modes (one-line error)."""
    check(isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0, "dt", dt,
          "be a finite number > 0 s")
    limits = stability_limits(batch.omega, batch.damping_ratio)
    r, mode = np.unravel_index(np.argmin(limits), limits.shape)
    if limits[r, mode] == 0.0:
        raise StickslipError(f"damping_ratios: realization {r} mode {mode + 1} has damping ratio "
                             "0, for which every explicit step grows; use a ratio > 0")
    if dt > limits[r, mode]:
        whose = "the realization's" if batch.realizations == 1 else f"realization {r}'s of the batch"
        raise StickslipError(
            f"dt must be <= {limits[r, mode]:.4g} s, the stability limit of {whose} retained modes "
            f"(mode {mode + 1} at {batch.frequencies_hz[r, mode]:.4g} Hz, damping ratio "
            f"{batch.damping_ratio[r, mode]:.3g}), got {dt:.4g} s; reduce dt, the number of modes "
            "or the structural dispersion, or damp that mode more")
    if law_parameters is not None:
        slope = falling_slope(law_parameters["a0"], law_parameters["a2"], law_parameters["g1"])
        c = gamma * dt * batch.bit_compliance * slope
        if np.max(c) >= 1.0:
            worst = int(np.argmax(c))
            raise StickslipError(f"dt must be < {dt / c[worst]:.4g} s for the negative friction "
                                 f"slope of this law (realization {worst}), got {dt:.4g} s")


def lognormal_values(field, xi) -> np.ndarray:
    """A :class:`stickslip.stochastic.processes.LognormalField`'s values for the standard
    normal Karhunen-Loeve coordinates ``xi`` (n, n_modes): ``mean exp(G - s^2 / 2)`` with
    ``G = scale sum_k xi_k phi_k``, summed in einsum's fixed order (each row's bits its own,
    whatever the batch), the point scale making the marginal variance exact."""
    basis = field.gaussian.basis
    scale = field.gaussian.std / np.sqrt(np.sum(basis**2, axis=1))
    g = np.einsum("rk,nk->rn", xi, basis)  # einsum's own loop (no BLAS): one order a row
    return field.mean * np.exp(g * scale - 0.5 * field.log_std**2)


# -- the sampled structure of a config ---------------------------------------------------------

def structure_rng(seed: int, index: int) -> np.random.Generator:
    """Realization ``index``'s generator of structural draws: its own child of the campaign's
    ``SeedSequence(seed)`` (spawn key ``(index, 1)``), apart from the bit-law draws (key
    ``(index,)``), so adding structural uncertainty leaves the bit-law draws as they were."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, 1)))


def has_structure(uncertainty: dict) -> bool:
    """Whether a config's ``[uncertainty]`` holds a structural table."""
    return any(name in uncertainty for name in STRUCTURE_TABLES)


@dataclass(frozen=True, kw_only=True)
class Structure:
    """The nominal mesh, its element properties and the laws of the structural uncertainty of
    a config (:func:`structure_of`); :meth:`sample` draws realizations."""

    h: np.ndarray                      # (n_el,) element lengths, m
    x: np.ndarray                      # (n_el,) element mid-depths from the top, m
    nominal: dict                      # property -> (n_el,) nominal values
    inner_diameter: np.ndarray         # (n_el,) m
    fields: dict                       # property -> LognormalField of the factor (mean 1)
    modes: int
    damping_ratios: np.ndarray         # (m,) nominal
    damping_dispersion: float
    mass_dispersion: float
    stiffness_dispersion: float
    nominal_model: ModalModel
    tables: tuple[str, ...] = ()       # the config's structural tables
    bit_inertia: float = 0.0           # kg m^2, lumped at the bit

    @property
    def active(self) -> bool:
        """Whether anything is random (all dispersions 0: the nominal model, today's bits)."""
        return bool(self.fields) or self.damping_dispersion > 0 or self.mass_dispersion > 0 \
            or self.stiffness_dispersion > 0

    @property
    def nominal_fields(self) -> dict:
        """The properties that have a field table (stored over (realization, x))."""
        return {k: v for k, v in self.nominal.items() if k in self.tables}

    def sample(self, seed: int, start: int, stop: int) -> dict:
        """Realizations ``start..stop-1``: ``fields`` (property -> (n, n_el)), ``batch`` (a
        :class:`ModalBatch`), ``natural_frequency`` (n, m) Hz, ``damping_ratio`` (n, m) and
        ``valid`` (n,) (False where a sampled outer diameter fell to the inner one)."""
        n = stop - start
        n_el = self.h.size
        values = {k: np.broadcast_to(v, (n, n_el)).copy() for k, v in self.nominal.items()}
        ratios = np.broadcast_to(self.damping_ratios, (n, self.modes)).copy()
        m_germ = np.broadcast_to(np.eye(self.modes), (n, self.modes, self.modes)).copy()
        k_germ = m_germ.copy()
        xi = {name: np.empty((n, field.gaussian.n_modes)) for name, field in self.fields.items()}
        m_draws = [np.zeros((n, self.modes, self.modes)), np.ones((n, self.modes))]
        k_draws = [np.zeros((n, self.modes, self.modes)), np.ones((n, self.modes))]
        for j in range(n):  # realization j's draws from its own generator, in a fixed order
            rng = structure_rng(seed, start + j)
            for name in FIELD_PROPERTIES:
                if name in self.fields:
                    xi[name][j] = rng.standard_normal(self.fields[name].gaussian.n_modes)
            if self.damping_dispersion > 0:  # Gamma, mean the nominal ratio, cv the dispersion
                shape = 1.0 / self.damping_dispersion**2
                ratios[j] = rng.standard_gamma(shape, self.modes) * (self.damping_ratios / shape)
            for disp, draws in ((self.mass_dispersion, m_draws), (self.stiffness_dispersion, k_draws)):
                if disp > 0:
                    draws[0][j], draws[1][j] = germ_draws(self.modes, disp, rng)
        for name, field in self.fields.items():  # the lognormal factor, mean 1
            values[name] = self.nominal[name] * lognormal_values(field, xi[name])
        if self.mass_dispersion > 0:
            m_germ = germs_from_draws(*m_draws, self.mass_dispersion)
        if self.stiffness_dispersion > 0:
            k_germ = germs_from_draws(*k_draws, self.stiffness_dispersion)
        outer = values["outer_diameter"]
        valid = np.all(outer > self.inner_diameter, axis=1) & np.all(ratios < 1, axis=1)
        ip = np.pi / 32 * (outer**4 - self.inner_diameter**4)
        ip[~valid] = np.pi / 32 * (self.nominal["outer_diameter"]**4 - self.inner_diameter**4)
        lam, shapes, column_sums, _ = lanczos_modes(self.h, values["density"],
                                                    values["shear_modulus"], ip, self.modes,
                                                    tip_inertia=self.bit_inertia)
        participation = (column_sums[:, None, :] @ shapes)[:, 0, :]
        phi = shapes[:, -1, :].copy()
        omega = np.sqrt(lam)
        if self.mass_dispersion > 0 or self.stiffness_dispersion > 0:
            omega, phi, participation = rediagonalise(omega, phi, participation, m_germ, k_germ)
        ratios[~valid] = self.damping_ratios
        lam = omega * omega
        batch = ModalBatch(omega=omega, damping_ratio=ratios, phi_bit=phi,
                           top_torque_row=-participation * lam,
                           top_torque_bit=1.0 - np.sum(participation * phi, axis=1))
        return {"fields": {k: values[k] for k in self.tables if k in FIELD_PROPERTIES},
                "batch": batch, "natural_frequency": batch.frequencies_hz, "damping_ratio": ratios,
                "valid": valid}


def structure_of(config) -> Structure | None:
    """The structural uncertainty of a :class:`stickslip.config.parse.Config` (None without a
    structural table in its ``[uncertainty]``)."""
    from stickslip.stochastic.processes import LognormalField

    unc = config.uncertainty
    if not has_structure(unc):
        return None
    ds = config.drillstring
    mesh = build_mesh(ds, config.model.elements)
    counts = mesh.elements_per_section
    outer = np.repeat([s.outer_diameter for s in ds.sections], counts)
    inner = np.repeat([s.inner_diameter for s in ds.sections], counts)
    x = 0.5 * (mesh.x[:-1] + mesh.x[1:])
    nominal = {"shear_modulus": np.asarray(mesh.shear_modulus, float),
               "density": np.asarray(mesh.density, float), "outer_diameter": outer}
    fields = {}
    for name in FIELD_PROPERTIES:
        spec = unc.get(name)
        if spec is not None and float(spec["dispersion"]) > 0:
            fields[name] = LognormalField(x, mean=1.0, dispersion=float(spec["dispersion"]),
                                          correlation_length=float(spec["correlation_length"]))
    model = config.modal_model()
    mat = unc.get("matrices", {})
    return Structure(h=mesh.h, x=x, nominal=nominal, inner_diameter=inner, fields=fields,
                     modes=config.model.modes,
                     damping_ratios=expand_damping_ratios(config.model.damping_ratios,
                                                          config.model.modes),
                     damping_dispersion=float(unc.get("damping_ratios", {}).get("dispersion", 0.0)),
                     mass_dispersion=float(mat.get("mass_dispersion", 0.0)),
                     stiffness_dispersion=float(mat.get("stiffness_dispersion", 0.0)),
                     nominal_model=model, tables=tuple(k for k in STRUCTURE_TABLES if k in unc),
                     bit_inertia=float(ds.bit_inertia))


def structure_table(name: str, spec, where: str) -> dict:
    """Check one structural ``[uncertainty.<name>]`` table (``where`` prefixes the one-line
    errors); returns it as a dict. Fields: ``field = "lognormal"``, ``dispersion`` in [0, 1]
    (coefficient of variation), ``correlation_length`` > 0 m. ``matrices``:
    ``mass_dispersion``, ``stiffness_dispersion`` in [0, 1) (the modes' own limit is checked
    with the config). ``damping_ratios``: ``distribution = "gamma"``, ``dispersion`` in [0, 1]."""
    if not isinstance(spec, dict):
        raise StickslipError(f"{where} must be a table, got {type(spec).__name__}")
    allowed = FIELD_KEYS if name in FIELD_PROPERTIES else MATRIX_KEYS if name == "matrices" \
        else DAMPING_KEYS
    for key in spec:
        if key not in allowed:
            raise StickslipError(f"{where} unknown key {key!r}; allowed: " + ", ".join(allowed))
    needs = {"matrices": ()}.get(name, ("dispersion", "correlation_length") if name in
                                 FIELD_PROPERTIES else ("dispersion",))
    for key in needs:
        if key not in spec:
            raise StickslipError(f"{where} missing key {key!r}")
    if name in FIELD_PROPERTIES and spec.get("field") != "lognormal":
        raise StickslipError(f"{where} field must be 'lognormal', got {spec.get('field')!r}")
    if name == "damping_ratios" and spec.get("distribution", "gamma") != "gamma":
        raise StickslipError(f"{where} distribution must be 'gamma', got {spec.get('distribution')!r}")

    def number(key, ok, rule):
        value = spec[key]
        good = isinstance(value, (int, float)) and not isinstance(value, bool) \
            and math.isfinite(value) and ok(value)
        if not good:
            shown = f"{value:.6g}" if isinstance(value, float) else repr(value)
            raise StickslipError(f"{where} {key} must {rule}, got {shown}")

    for key in spec:
        if key in ("dispersion",):
            number(key, lambda v: 0 <= v <= MAX_FIELD_DISPERSION, "be a number in [0, 1]")
        elif key == "correlation_length":
            number(key, lambda v: v > 0, "be a number > 0 m")
        elif key in MATRIX_KEYS:
            number(key, lambda v: 0 <= v < 1, "be a number in [0, 1)")
    return dict(spec)


def check_matrix_dispersions(spec: dict, modes: int, where: str) -> None:
    """The SG+ ensemble's limit for ``modes`` retained modes: dispersion < sqrt((m+1)/(m+5))."""
    from stickslip.stochastic.matrices import max_dispersion

    limit = max_dispersion(modes)
    for key in MATRIX_KEYS:
        if key in spec and spec[key] >= limit:
            raise StickslipError(f"{where} {key} must be < {limit:.4g} (sqrt((m+1)/(m+5)) for "
                                 f"m = {modes} modes, the positive-definite ensemble's limit), "
                                 f"got {spec[key]:.6g}")


def kernel_modes(model: ModalModel, batch: ModalBatch | None, n: int, dt: float,
                 law_parameters: dict, gamma: float) -> dict:
    """The kernel's modal arguments (:func:`stickslip.solver.kernel.run`): the shared model's
    vectors, or, with a ``batch`` of ``n`` realizations (checked: its shape, and ``dt`` against
    every realization's stability limit), its (realization, mode) arrays in the lanes."""
    contiguous = lambda x: np.ascontiguousarray(x, dtype=float)  # noqa: E731
    if batch is None:
        return {"omega": contiguous(model.omega), "damping_ratio": contiguous(model.damping_ratio),
                "phi": contiguous(model.phi_bit), "top_row": contiguous(model.top_torque_row)}
    check(batch.realizations == n and batch.modes == model.modes, "modal_batch",
          (batch.realizations, batch.modes), f"hold ({n}, {model.modes}) (realizations, modes)")
    check_batch_time_step(batch, dt, law_parameters, gamma)
    return {"modal_per_real": 1, "top_bits": contiguous(batch.top_torque_bit),
            "omega": contiguous(batch.omega), "damping_ratio": contiguous(batch.damping_ratio),
            "phi": contiguous(batch.phi_bit), "top_row": contiguous(batch.top_torque_row)}
