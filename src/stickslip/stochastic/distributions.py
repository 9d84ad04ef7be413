"""Parameter distributions chosen by the maximum-entropy principle for the information at hand.

| information | maximum-entropy law | class |
|---|---|---|
| bounds only | uniform | :class:`Uniform` |
| positive, mean and dispersion (and E[log X] finite) | Gamma | :class:`Gamma` |
| bounded, mean and dispersion | (scaled) beta | :class:`Beta` |
| mean and variance of log X | lognormal | :class:`Lognormal` |
| mean and variance, bounds | truncated normal | :class:`TruncatedNormal` |

``dispersion`` is the coefficient of variation (std / mean). Every class is a frozen
dataclass with ``sample(n, rng=...)``, ``mean``, ``std`` and ``frozen()`` (the scipy.stats
distribution); :func:`from_spec` builds one from a config table ``[uncertainty.<param>]``,
:func:`fit_distribution` fits one to data (moments or maximum likelihood).

Examples
--------
>>> d = Gamma(mean=4705.8, dispersion=0.1)
>>> x = d.sample(100_000, rng=0)
>>> abs(x.mean() / 4705.8 - 1) < 0.002, abs(x.std() / x.mean() - 0.1) < 0.002
(True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from stickslip.errors import StickslipError, check


@lru_cache(maxsize=256)
def _frozen(distribution):
    return distribution._freeze()


class Distribution:
    """Base: ``frozen()`` gives the scipy.stats distribution (built once per distinct law:
    the classes are frozen dataclasses, hence hashable); the rest derives from it."""

    def _freeze(self):  # pragma: no cover - interface
        raise NotImplementedError

    def frozen(self):
        return _frozen(self)

    def sample(self, n: int, rng=None) -> np.ndarray:
        """``n`` independent draws, shape (n,)."""
        rng = np.random.default_rng(rng)
        return self._draw(n, rng)

    def _draw(self, n, rng):
        return np.asarray(self.frozen().rvs(size=n, random_state=rng), dtype=float)

    @property
    def mean(self) -> float:
        return float(self.frozen().mean())

    @property
    def std(self) -> float:
        return float(self.frozen().std())

    def ppf(self, q):
        return self.frozen().ppf(q)

    def cdf(self, x):
        return self.frozen().cdf(x)

    def pdf(self, x):
        return self.frozen().pdf(x)

    @property
    def name(self) -> str:
        return type(self).__name__.lower()


def _positive(name, value):
    check(isinstance(value, (int, float)) and math.isfinite(value) and value > 0, name, value,
          "be a finite number > 0")


@dataclass(frozen=True, kw_only=True)
class _MeanDispersion(Distribution):
    """A positive law given by its mean and dispersion (coefficient of variation)."""

    mean_value: float
    dispersion: float

    def __init__(self, *, mean: float, dispersion: float):
        object.__setattr__(self, "mean_value", mean)
        object.__setattr__(self, "dispersion", dispersion)
        _positive("mean", mean)
        _positive("dispersion", dispersion)


@dataclass(frozen=True, kw_only=True, init=False)
class Gamma(_MeanDispersion):
    """Gamma law of a positive parameter: shape ``1/dispersion^2``, scale ``mean dispersion^2``."""

    def _freeze(self):
        from scipy import stats

        k = 1.0 / self.dispersion**2
        return stats.gamma(a=k, scale=self.mean_value / k)

    def _draw(self, n, rng):
        k = 1.0 / self.dispersion**2
        return rng.gamma(k, self.mean_value / k, size=n)


@dataclass(frozen=True, kw_only=True, init=False)
class Lognormal(_MeanDispersion):
    """Lognormal law with the given mean and dispersion: ``sigma^2 = log(1 + dispersion^2)``."""

    def _freeze(self):
        from scipy import stats

        s2 = math.log1p(self.dispersion**2)
        return stats.lognorm(s=math.sqrt(s2), scale=self.mean_value * math.exp(-s2 / 2))

    def _draw(self, n, rng):
        s2 = math.log1p(self.dispersion**2)
        return rng.lognormal(math.log(self.mean_value) - s2 / 2, math.sqrt(s2), size=n)


@dataclass(frozen=True, kw_only=True)
class Uniform(Distribution):
    """Uniform law on [lower, upper] (only bounds known)."""

    lower: float
    upper: float

    def __post_init__(self):
        check(math.isfinite(self.lower) and math.isfinite(self.upper), "lower", self.lower,
              "and upper be finite")
        check(self.upper > self.lower, "upper", self.upper, f"be > lower ({self.lower:g})")

    def _freeze(self):
        from scipy import stats

        return stats.uniform(loc=self.lower, scale=self.upper - self.lower)

    def _draw(self, n, rng):
        return rng.uniform(self.lower, self.upper, size=n)


@dataclass(frozen=True, kw_only=True)
class TruncatedNormal(Distribution):
    """Normal law of location ``mean`` and scale ``mean * dispersion`` (the parent's), truncated
    to [lower, upper] (default [0, inf): a positive parameter)."""

    mean_value: float
    dispersion: float
    lower: float = 0.0
    upper: float = math.inf

    def __init__(self, *, mean: float, dispersion: float, lower: float = 0.0,
                 upper: float = math.inf):
        for k, v in dict(mean_value=mean, dispersion=dispersion, lower=lower, upper=upper).items():
            object.__setattr__(self, k, v)
        _positive("dispersion", dispersion)
        check(upper > lower, "upper", upper, f"be > lower ({lower:g})")
        check(lower <= mean <= upper, "mean", mean, f"lie in [lower, upper] = [{lower:g}, {upper:g}]")

    def _freeze(self):
        from scipy import stats

        scale = abs(self.mean_value) * self.dispersion
        return stats.truncnorm((self.lower - self.mean_value) / scale,
                               (self.upper - self.mean_value) / scale,
                               loc=self.mean_value, scale=scale)


@dataclass(frozen=True, kw_only=True)
class Beta(Distribution):
    """Beta law on [lower, upper] with the given mean and dispersion (bounded parameter)."""

    mean_value: float
    dispersion: float
    lower: float
    upper: float

    def __init__(self, *, mean: float, dispersion: float, lower: float, upper: float):
        for k, v in dict(mean_value=mean, dispersion=dispersion, lower=lower, upper=upper).items():
            object.__setattr__(self, k, v)
        _positive("dispersion", dispersion)
        check(upper > lower, "upper", upper, f"be > lower ({lower:g})")
        check(lower < mean < upper, "mean", mean, f"lie inside ({lower:g}, {upper:g})")
        m, s = self._unit_moments()
        check(s * s < m * (1 - m), "dispersion", dispersion,
              f"be < {math.sqrt(m * (1 - m)) * (upper - lower) / mean:.4g} for a beta law with "
              "this mean on these bounds")

    def _unit_moments(self):
        width = self.upper - self.lower
        return (self.mean_value - self.lower) / width, self.mean_value * self.dispersion / width

    def _shapes(self):
        m, s = self._unit_moments()
        common = m * (1 - m) / (s * s) - 1
        return m * common, (1 - m) * common

    def _freeze(self):
        from scipy import stats

        a, b = self._shapes()
        return stats.beta(a, b, loc=self.lower, scale=self.upper - self.lower)

    def _draw(self, n, rng):
        a, b = self._shapes()
        return self.lower + (self.upper - self.lower) * rng.beta(a, b, size=n)


FAMILIES = {"gamma": Gamma, "lognormal": Lognormal, "uniform": Uniform,
            "truncated_normal": TruncatedNormal, "beta": Beta}


def from_spec(spec: dict, where: str = "[uncertainty]") -> Distribution:
    """A distribution from a config table (keys: distribution, mean, dispersion, lower, upper)."""
    kind = spec.get("distribution")
    if kind not in FAMILIES:
        raise StickslipError(f"{where} distribution must be one of {', '.join(FAMILIES)}, got {kind!r}")
    needs = {"gamma": ("mean", "dispersion"), "lognormal": ("mean", "dispersion"),
             "uniform": ("lower", "upper"), "truncated_normal": ("mean", "dispersion"),
             "beta": ("mean", "dispersion", "lower", "upper")}[kind]
    for key in needs:
        if key not in spec:
            raise StickslipError(f"{where} missing key {key!r} for a {kind} distribution")
    allowed = needs + (("lower", "upper") if kind == "truncated_normal" else ())
    kwargs = {k: float(spec[k]) for k in allowed if k in spec}
    try:
        return FAMILIES[kind](**kwargs)
    except StickslipError as err:
        raise StickslipError(f"{where} {err}") from None


def fit_distribution(values, family: str, method: str = "mle", lower: float | None = None,
                     upper: float | None = None) -> Distribution:
    """Fit ``family`` to ``values`` by moments or maximum likelihood (location fixed).

    For ``beta`` and ``truncated_normal`` the bounds are taken as given (default: the data's
    range widened by 5 % for beta, [0, inf) for the truncated normal).
    """
    from scipy import stats

    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    check(x.size >= 3, "values", x.size, "hold at least 3 finite values")
    check(method in ("moments", "mle"), "method", method, "be 'moments' or 'mle'")
    mean, std = float(x.mean()), float(x.std(ddof=1))
    if family == "uniform":
        if method == "moments":
            half = math.sqrt(3) * std
            return Uniform(lower=mean - half, upper=mean + half)
        return Uniform(lower=float(x.min()), upper=float(x.max()))
    if family == "gamma":
        if method == "moments":
            return Gamma(mean=mean, dispersion=std / mean)
        a, _, scale = stats.gamma.fit(x, floc=0.0)
        return Gamma(mean=a * scale, dispersion=1 / math.sqrt(a))
    if family == "lognormal":
        if method == "moments":
            return Lognormal(mean=mean, dispersion=std / mean)
        s, _, scale = stats.lognorm.fit(x, floc=0.0)
        return Lognormal(mean=scale * math.exp(s * s / 2), dispersion=math.sqrt(math.expm1(s * s)))
    if family == "truncated_normal":
        lo = 0.0 if lower is None else lower
        hi = math.inf if upper is None else upper
        if method == "moments":
            return TruncatedNormal(mean=mean, dispersion=std / mean, lower=lo, upper=hi)

        def nll(p):
            loc, log_scale = p
            scale = math.exp(log_scale)
            return -np.sum(stats.truncnorm.logpdf(x, (lo - loc) / scale, (hi - loc) / scale,
                                                  loc=loc, scale=scale))

        from scipy.optimize import minimize

        res = minimize(nll, [mean, math.log(std)], method="Nelder-Mead")
        return TruncatedNormal(mean=float(res.x[0]), dispersion=math.exp(res.x[1]) / res.x[0],
                               lower=lo, upper=hi)
    if family == "beta":
        span = float(x.max() - x.min())
        lo = float(x.min() - 0.05 * span) if lower is None else lower
        hi = float(x.max() + 0.05 * span) if upper is None else upper
        if method == "moments":
            return Beta(mean=mean, dispersion=std / mean, lower=lo, upper=hi)
        a, b, _, _ = stats.beta.fit(x, floc=lo, fscale=hi - lo)
        m = a / (a + b)
        s = math.sqrt(a * b / ((a + b) ** 2 * (a + b + 1)))
        return Beta(mean=lo + m * (hi - lo), dispersion=s * (hi - lo) / (lo + m * (hi - lo)),
                    lower=lo, upper=hi)
    raise StickslipError(f"family must be one of {', '.join(FAMILIES)}, got {family!r}")


def goodness_of_fit(values, distribution: Distribution) -> dict:
    """Kolmogorov-Smirnov statistic and p-value of ``values`` against ``distribution``
    (the p-value is optimistic when the distribution was fitted to the same values)."""
    from scipy import stats

    res = stats.kstest(np.asarray(values, float), distribution.cdf)
    return {"ks_statistic": float(res.statistic), "ks_pvalue": float(res.pvalue)}


def plot_fit(values, distributions: dict, ax=None, label: str = "value"):
    """Goodness-of-fit figure: histogram with fitted densities, and a Q-Q panel per fit."""
    import matplotlib.pyplot as plt

    x = np.sort(np.asarray(values, float))
    if ax is None:
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    else:
        fig = ax[0].figure
    ax[0].hist(x, bins=max(8, int(np.sqrt(x.size))), density=True, color="0.8", label="data")
    grid = np.linspace(x[0] - 0.1 * np.ptp(x), x[-1] + 0.1 * np.ptp(x), 300)
    q = (np.arange(1, x.size + 1) - 0.5) / x.size
    for name, dist in distributions.items():
        gof = goodness_of_fit(x, dist)
        ax[0].plot(grid, dist.pdf(grid), label=f"{name} (KS {gof['ks_statistic']:.3f})")
        ax[1].plot(dist.ppf(q), x, ".", label=name)
    ax[1].plot([x[0], x[-1]], [x[0], x[-1]], "k--", lw=1)
    ax[0].set(xlabel=label, ylabel="density", title="fitted densities")
    ax[1].set(xlabel=f"fitted quantile of {label}", ylabel=f"observed {label}", title="Q-Q")
    ax[0].legend(fontsize=8)
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    return fig
