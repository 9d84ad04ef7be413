"""Random reduced matrices of the positive-definite maximum-entropy ensemble (Soize's
nonparametric approach to model uncertainty).

The ensemble SG+ of Soize (2000): a random symmetric positive-definite n x n matrix
``G = L^T L`` with mean ``E[G] = I`` and dispersion ``delta = (E ||G - I||_F^2 / n)^(1/2)``
(the one parameter besides n), the maximum-entropy law under these constraints and
``E ||G^-1||_F^2 < inf``. ``L`` is upper triangular with independent entries:

    L_jk = sigma U_jk (j < k),  U_jk standard normal,
    L_jj = sigma sqrt(2 V_j),   V_j ~ Gamma((n + 1) / (2 delta^2) + (1 - j) / 2, 1)  (j = 1..n),
    sigma = delta / sqrt(n + 1),

which needs ``delta < sqrt((n + 1) / (n + 5))``. A nominal reduced matrix ``A = L_A^T L_A``
(Cholesky) becomes ``L_A^T G L_A``: positive definite, of mean ``A``. Ritto, Soize and
Sampaio (2009) apply it to the reduced mass, damping and stiffness of a drillstring.

References
----------
C. Soize, "A nonparametric model of random uncertainties for reduced matrix models in
structural dynamics", Probabilistic Engineering Mechanics 15 (2000) 277-294.
T. G. Ritto, C. Soize, R. Sampaio, "Non-linear dynamics of a drill-string with uncertain
model of the bit-rock interaction", Int. J. Non-Linear Mech. 44 (2009) 865-876.
"""

from __future__ import annotations

import math

import numpy as np

from stickslip.errors import check


def max_dispersion(n: int) -> float:
    """The largest dispersion (exclusive) of the SG+ ensemble of size ``n``: sqrt((n+1)/(n+5))."""
    return math.sqrt((n + 1) / (n + 5))


def germ_matrices(n: int, dispersion: float, count: int, rng=None) -> np.ndarray:
    """``count`` draws of the normalised germ ``G`` (mean I, dispersion ``dispersion``).

    Parameters
    ----------
    n : int
        Matrix size (the retained modes).
    dispersion : float
        delta in [0, sqrt((n + 1)/(n + 5))); 0 gives the identity.
    count : int
    rng : numpy.random.Generator or seed

    Returns
    -------
    ndarray, shape (count, n, n)
        Symmetric positive-definite matrices ``L^T L``.
    """
    check(isinstance(n, (int, np.integer)) and n >= 1, "n", n, "be an integer >= 1")
    limit = max_dispersion(n)
    check(isinstance(dispersion, (int, float)) and 0 <= dispersion < limit, "dispersion",
          dispersion, f"lie in [0, {limit:.4g}) (sqrt((n+1)/(n+5)) for n = {n} modes)")
    rng = np.random.default_rng(rng)
    if dispersion == 0:
        return np.broadcast_to(np.eye(n), (count, n, n)).copy()
    draws = [germ_draws(n, dispersion, rng) for _ in range(count)]  # one draw after the other
    return germs_from_draws(np.array([d[0] for d in draws]), np.array([d[1] for d in draws]),
                            dispersion)


def germ_draws(n: int, dispersion: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """The random numbers of one germ: n x n standard normals (the strict upper triangle is
    used) and the n Gamma variates ``V_j`` of the diagonal, drawn from ``rng`` in this order."""
    j = np.arange(1, n + 1)
    normals = rng.standard_normal((n, n))
    gammas = rng.standard_gamma((n + 1) / (2 * dispersion**2) + (1 - j) / 2)
    return normals, gammas


def germs_from_draws(normals, gammas, dispersion: float) -> np.ndarray:
    """Germs ``L^T L`` of a stack of draws (:func:`germ_draws`): normals (count, n, n), gammas
    (count, n). Each germ's values depend on its own draws only."""
    count, n = gammas.shape
    sigma = dispersion / math.sqrt(n + 1)
    upper = np.triu(normals, 1) * sigma
    idx = np.arange(n)
    upper[:, idx, idx] = sigma * np.sqrt(2 * gammas)
    return np.swapaxes(upper, 1, 2) @ upper


def random_matrix(nominal, dispersion: float, count: int, rng=None) -> np.ndarray:
    """``count`` draws ``L_A^T G L_A`` around the positive-definite ``nominal = L_A^T L_A``
    (mean ``nominal``), shape (count, n, n)."""
    a = np.asarray(nominal, dtype=float)
    check(a.ndim == 2 and a.shape[0] == a.shape[1], "nominal", a.shape, "be a square matrix")
    la = np.linalg.cholesky(a).T  # upper: a = la^T la
    g = germ_matrices(a.shape[0], dispersion, count, rng)
    return la.T @ g @ la


def dispersion_of(samples, nominal) -> float:
    """The sample dispersion ``(mean ||A_k - A||_F^2 / ||A||_F^2)^(1/2)`` of ``samples``
    (count, n, n) around ``nominal``; for ``nominal = I`` the ensemble's delta."""
    a = np.asarray(nominal, dtype=float)
    diff = np.asarray(samples, dtype=float) - a
    return float(np.sqrt(np.mean(np.sum(diff**2, axis=(1, 2))) / np.sum(a**2)))
