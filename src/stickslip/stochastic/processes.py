"""Stationary random processes in time."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from stickslip.arrays import runs
from stickslip.errors import StickslipError, check


@dataclass(frozen=True, kw_only=True)
class OrnsteinUhlenbeck:
    """Zero-mean Gaussian process with covariance ``std^2 exp(-|dt| / correlation_time)``,
    sampled exactly on a regular grid (an AR(1) recursion).

    Parameters
    ----------
    std : float
        Standard deviation (> 0).
    correlation_time : float
        Correlation time, s (> 0).
    rate : float
        Sampling rate of the grid, Hz (> 0).

    Examples
    --------
    >>> x = OrnsteinUhlenbeck(std=0.1, correlation_time=0.5, rate=50.0).sample(2, 1000, rng=1)
    >>> x.shape
    (2, 1000)
    """

    std: float
    correlation_time: float
    rate: float

    def __post_init__(self):
        check(self.std > 0, "std", self.std, "be > 0")
        check(self.correlation_time > 0, "correlation_time", self.correlation_time, "be > 0 s")
        check(self.rate > 0, "rate", self.rate, "be > 0 Hz")

    def sample(self, n: int, n_times: int, rng=None) -> np.ndarray:
        """``n`` paths of ``n_times`` samples, shape (n, n_times)."""
        rng = np.random.default_rng(rng)
        rho = np.exp(-1.0 / (self.rate * self.correlation_time))
        shocks = rng.standard_normal((n, n_times))
        out = np.empty((n, n_times))
        out[:, 0] = self.std * shocks[:, 0]
        innovation = self.std * np.sqrt(1.0 - rho * rho)
        for k in range(1, n_times):
            out[:, k] = rho * out[:, k - 1] + innovation * shocks[:, k]
        return out


@dataclass(frozen=True, kw_only=True)
class LognormalFactor:
    """A positive multiplicative factor ``exp(X - s^2/2)`` of mean 1, X an
    :class:`OrnsteinUhlenbeck` process of standard deviation ``s`` (translation to a
    lognormal marginal, so the factor stays positive)."""

    process: OrnsteinUhlenbeck

    def sample(self, n: int, n_times: int, rng=None) -> np.ndarray:
        s = self.process.std
        return np.exp(self.process.sample(n, n_times, rng) - 0.5 * s * s)


MIN_POINT_SHARE = 0.5  # least share of a point's variance a truncated expansion may keep


def exponential_correlation(lag, correlation_length):
    """``exp(-|lag| / correlation_length)``."""
    return np.exp(-np.abs(lag) / correlation_length)


def squared_exponential_correlation(lag, correlation_length):
    """``exp(-(lag / correlation_length)^2)``."""
    return np.exp(-((np.asarray(lag) / correlation_length) ** 2))


CORRELATIONS = {"exponential": exponential_correlation,
                "squared_exponential": squared_exponential_correlation}


def _combine(xi, basis):
    """``xi @ basis.T`` summed in a fixed order, one mode at a time: BLAS may pick its kernel
    by memory alignment, which would make a realization's bits depend on the batch it is
    drawn in."""
    out = np.zeros((xi.shape[0], basis.shape[0]))
    for k in range(xi.shape[1]):
        out += xi[:, k:k + 1] * basis[:, k]
    return out


class KarhunenLoeve:
    """Zero-mean Gaussian process or field on a grid by a truncated Karhunen-Loeve expansion.

    The covariance matrix ``std^2 rho(|x_i - x_j|)`` on the grid is decomposed once
    (``numpy.linalg.eigh``); the expansion keeps the fewest modes that capture
    ``captured_variance`` of the total variance, and a draw is ``sum_k sqrt(l_k) xi_k phi_k``
    with independent standard normal ``xi_k``. The truncated expansion's variance is
    ``captured_variance`` of the target's; ``scale_to_target`` rescales each point so the
    marginal variance is exact (the correlation then differs from the target by less than
    the truncation).

    Parameters
    ----------
    grid : ndarray, shape (n,)
        Times (s) or positions (m).
    std : float
        Standard deviation.
    correlation : callable or str
        ``rho(lag)`` (vectorised) or ``"exponential"`` / ``"squared_exponential"`` with
        ``correlation_length``.
    captured_variance : float
        Fraction of the variance to keep, in (0, 1].

    Examples
    --------
    >>> kl = KarhunenLoeve(np.linspace(0, 10, 201), std=1.0, correlation="exponential",
    ...                    correlation_length=1.0)
    >>> kl.sample(3, rng=0).shape
    (3, 201)
    """

    def __init__(self, grid, std: float, correlation="exponential", correlation_length=None,
                 captured_variance: float = 0.95, scale_to_target: bool = True):
        self.grid = np.asarray(grid, dtype=float)
        check(self.grid.ndim == 1 and self.grid.size >= 2, "grid", self.grid.shape,
              "be one-dimensional with at least 2 points")
        check(std > 0, "std", std, "be > 0")
        check(0 < captured_variance <= 1, "captured_variance", captured_variance, "lie in (0, 1]")
        if isinstance(correlation, str):
            check(correlation in CORRELATIONS, "correlation", correlation,
                  f"be one of {', '.join(CORRELATIONS)} or a function")
            check(correlation_length is not None and correlation_length > 0,
                  "correlation_length", correlation_length, "be > 0")
            kind, length = CORRELATIONS[correlation], correlation_length
            correlation = lambda lag: kind(lag, length)  # noqa: E731
        self.std = float(std)
        self.captured_variance = captured_variance
        lag = self.grid[:, None] - self.grid[None, :]
        cov = self.std**2 * correlation(lag)
        with threadpool_limits(limits=1):  # same bits in every process (see modal.py)
            values, vectors = np.linalg.eigh(cov)
        order = np.argsort(values)[::-1]
        values, vectors = np.clip(values[order], 0, None), vectors[:, order]
        share = np.cumsum(values) / values.sum()
        self.n_modes = int(np.searchsorted(share, captured_variance - 1e-12) + 1)
        kept = np.sum(vectors[:, : self.n_modes] ** 2 * values[: self.n_modes], axis=1)
        if np.min(kept / np.diag(cov)) < MIN_POINT_SHARE:
            # a correlation length far below the grid's spacing: the covariance is nearly
            # diagonal, its eigenvalues nearly equal, and a truncation would leave points
            # without variance; every mode is kept (each point's own value)
            self.n_modes = int(values.size)
        self.eigenvalues = values[: self.n_modes]
        self.basis = vectors[:, : self.n_modes] * np.sqrt(self.eigenvalues)
        self._basis_c = np.ascontiguousarray(self.basis)
        self.target_covariance = cov
        point_var = np.sum(self.basis**2, axis=1)
        self._scale = np.sqrt(self.std**2 / point_var) if scale_to_target else np.ones(self.grid.size)

    def sample(self, n: int, rng=None) -> np.ndarray:
        """``n`` draws on the grid, shape (n, grid size)."""
        rng = np.random.default_rng(rng)
        xi = rng.standard_normal((n, self.n_modes))
        return _combine(xi, self._basis_c) * self._scale


class SpectralProcess:
    """Stationary Gaussian process by spectral representation (Shinozuka):
    ``X(t) = sum_k sqrt(2 S(w_k) dw) cos(w_k t + phi_k)``, random phases, evaluated with
    one FFT per path. The one-sided spectrum comes from the correlation function on the
    grid (its cosine transform), so the process is periodic with period twice the grid length
    and its covariance matches the target for lags up to the grid length.

    Parameters
    ----------
    n_times : int
        Grid points; ``rate`` Hz sampling.
    std, correlation, correlation_length :
        As in :class:`KarhunenLoeve`.
    """

    def __init__(self, n_times: int, rate: float, std: float, correlation="exponential",
                 correlation_length=None):
        check(n_times >= 2, "n_times", n_times, "be >= 2")
        check(rate > 0, "rate", rate, "be > 0 Hz")
        if isinstance(correlation, str):
            kind, length = CORRELATIONS[correlation], correlation_length
            check(length is not None and length > 0, "correlation_length", length, "be > 0")
            correlation = lambda lag: kind(lag, length)  # noqa: E731
        self.n_times, self.rate, self.std = n_times, rate, float(std)
        m = 2 * n_times  # circulant embedding length
        lag = np.minimum(np.arange(m), m - np.arange(m)) / rate
        two_sided = np.clip(np.fft.rfft(self.std**2 * correlation(lag)).real / m, 0, None)
        power = two_sided.copy()
        power[1:-1] *= 2.0  # one-sided power P_k; sum(P_k) = std^2
        power *= self.std**2 / power.sum()  # exact variance despite clipped negative values
        self.amplitude = np.sqrt(2.0 * power)  # X = sum_k a_k cos(w_k t + phi_k)

    def sample(self, n: int, rng=None) -> np.ndarray:
        rng = np.random.default_rng(rng)
        m = 2 * self.n_times
        phases = rng.uniform(0, 2 * np.pi, (n, self.amplitude.size))
        coeffs = (m / 2) * self.amplitude * np.exp(1j * phases)
        coeffs[:, 0] = m * self.amplitude[0] * np.cos(phases[:, 0])
        coeffs[:, -1] = m * self.amplitude[-1] * np.cos(phases[:, -1])
        return np.fft.irfft(coeffs, n=m, axis=1)[:, : self.n_times]


def translate(gaussian: np.ndarray, marginal, std: float = 1.0) -> np.ndarray:
    """Translation to a non-Gaussian marginal: ``F^-1(Phi(g / std))`` (a memoryless map, so the
    correlation changes slightly; for a lognormal marginal it is exact in closed form)."""
    from scipy import stats

    u = stats.norm.cdf(np.asarray(gaussian) / std)
    return marginal.ppf(np.clip(u, 1e-15, 1 - 1e-15))


@dataclass(frozen=True, kw_only=True)
class TorqueFluctuation:
    """Multiplicative torque-on-bit factor ``F(t) > 0`` with mean 1: a stationary Gaussian process
    (Karhunen-Loeve) translated to a Gamma marginal of the given dispersion.

    Parameters
    ----------
    dispersion : float
        Coefficient of variation of the factor (its std).
    correlation_length : float
        Correlation time of the underlying Gaussian process, s.
    correlation : str
        ``"exponential"`` or ``"squared_exponential"``.
    captured_variance : float
        Karhunen-Loeve truncation.
    """

    dispersion: float
    correlation_length: float
    correlation: str = "exponential"
    captured_variance: float = 0.95

    def __post_init__(self):
        check(self.dispersion > 0, "dispersion", self.dispersion, "be > 0")
        check(self.correlation_length > 0, "correlation_length", self.correlation_length, "be > 0 s")

    def expansion(self, n_times: int, rate: float) -> KarhunenLoeve:
        return cached_expansion(self.correlation, self.correlation_length,
                                self.captured_variance, int(n_times), float(rate))

    def sample(self, n: int, n_times: int, rate: float, rng=None, expansion=None) -> np.ndarray:
        """``n`` factor paths on ``n_times`` samples at ``rate`` Hz, shape (n, n_times)."""
        from stickslip.stochastic.distributions import Gamma

        kl = expansion or self.expansion(n_times, rate)
        return translate(kl.sample(n, rng), Gamma(mean=1.0, dispersion=self.dispersion))


@functools.lru_cache(maxsize=2)  # a map runs many configs of one fluctuation: decomposed once
def cached_expansion(correlation, correlation_length, captured_variance, n_times, rate):
    """The (read-only) Karhunen-Loeve expansion of a :class:`TorqueFluctuation`."""
    return KarhunenLoeve(np.arange(n_times) / rate, 1.0, correlation, correlation_length,
                         captured_variance)


def estimate_torque_fluctuation(statistics, max_lag: float | None = None) -> TorqueFluctuation:
    """Estimate a :class:`TorqueFluctuation` from measured cycles.

    ``statistics`` is the output of :func:`stickslip.cycles.segmentation.cycle_statistics`: its relative
    torque fluctuation (torque minus the SWA mean, divided by the SWA mean) is pooled over
    cycles; the dispersion is its standard deviation and the correlation time the e-folding
    lag of its autocorrelation within cycles (pooled over cycles, one mean removed for all),
    searched up to ``max_lag`` (default: a quarter of the shortest cycle).
    """
    rel = statistics["relative_torque_fluctuation"].values
    rate = 1.0 / float(np.diff(statistics.cycle_time.values[:2])[0])
    dispersion = float(np.nanstd(rel))
    centre = float(np.nanmean(rel))  # one mean for all cycles: no per-cycle bias
    lengths = np.sum(np.isfinite(rel), axis=1)
    n_lag = int(max(2, (max_lag * rate) if max_lag else lengths[lengths > 0].min() // 4))
    acf = np.zeros(n_lag)
    counts = np.zeros(n_lag)
    for row in rel:
        finite = np.isfinite(row)
        for a, b in zip(*runs(finite)):
            x = row[a:b] - centre  # lags within contiguous runs only (slip phases)
            for k in range(min(n_lag, x.size)):
                acf[k] += np.sum(x[: x.size - k] * x[k:])
                counts[k] += x.size - k
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (acf / counts) / (acf[0] / counts[0])
    below = np.nonzero(~(rho >= np.exp(-1.0)))[0]
    if below.size == 0 or below[0] == 0:
        raise StickslipError("the torque fluctuation's autocorrelation does not fall below 1/e "
                             f"within {n_lag / rate:.3g} s; pass a larger max_lag")
    k = below[0]  # e-folding lag, interpolated in log(rho)
    frac = (np.log(rho[k - 1]) + 1.0) / (np.log(rho[k - 1]) - np.log(rho[k]))
    length = (k - 1 + frac) / rate
    return TorqueFluctuation(dispersion=dispersion, correlation_length=float(length))


class LognormalField:
    """A positive random field along the string, for example the shear modulus or a damping
    coefficient per element: ``mean * exp(G - s^2/2)``, G a Gaussian Karhunen-Loeve field with
    ``s^2 = log(1 + dispersion^2)`` and the given correlation length (m).

    Examples
    --------
    >>> field = LognormalField(np.linspace(0, 5000, 100), mean=85.3e9, dispersion=0.05,
    ...                        correlation_length=500.0)
    >>> field.sample(4, rng=0).shape
    (4, 100)
    """

    def __init__(self, positions, mean: float, dispersion: float, correlation_length: float,
                 correlation: str = "exponential", captured_variance: float = 0.99):
        check(mean > 0, "mean", mean, "be > 0")
        check(dispersion > 0, "dispersion", dispersion, "be > 0")
        self.mean = float(mean)
        self.log_std = float(np.sqrt(np.log1p(dispersion**2)))
        self.gaussian = KarhunenLoeve(positions, self.log_std, correlation, correlation_length,
                                      captured_variance)

    def sample(self, n: int, rng=None) -> np.ndarray:
        g = self.gaussian.sample(n, rng)
        return self.mean * np.exp(g - 0.5 * self.log_std**2)
