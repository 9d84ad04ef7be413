"""Stationary random processes in time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import check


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
