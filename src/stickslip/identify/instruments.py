"""Intervals of the least-squares law that hold the truth although the torque fluctuates.

The rock's torque fluctuation acts inside the dynamics: a high torque slows the bit, so the
speed and acceleration that the torque is regressed on move with the error. Least squares is
then biased (on the reference recipe's records a2 and a3 25 % low, g1 g2 15 % low), and its
intervals, however robust to correlated residuals, are centred on the biased value
(``experiments/identify_coverage.py``).

The cure of a regression whose regressors move with its error is instrumental variables
(e.g. Wooldridge, *Econometric Analysis of Cross Section and Panel Data*, ch. 5 and 14): the
estimating equations ``sum_t h_t (T_t - f(theta; w_t, a_t)) = 0`` with instruments ``h_t``
that depend on the record only through samples older than the fluctuation's memory. Here:

- the fluctuation's time ``tau`` is read off the residuals' autocorrelation along runs of
  consecutive slip samples (its decay from lag 1 to 1/e of that, so white sensor noise does
  not shorten it); the lag is ``LAG_FACTOR tau`` (an Ornstein-Uhlenbeck error keeps e^-3 =
  5 % of its correlation there, which leaves 5 % of the least squares' bias; 4 tau held the
  truth less often, the instruments being weaker) and at least past the acceleration's
  filter;
- ``h_t`` is the expected Jacobian row ``E[df/dtheta | z_t]``, ``z_t`` the speed, acceleration
  and torque at that lag and at 1.5 times it, estimated by the mean over the ``NEIGHBOURS``
  nearest samples of the *other* cycles (cross-fitting by cycle, so that a sample's own
  fluctuation cannot reach its instrument);
- the covariance is the sandwich ``G^-1 S G^-T`` with ``G = sum h J'`` and ``S`` summed over
  the cycles (the residuals are correlated within one), Student's t at C - 1 degrees of
  freedom.

The point estimates stay the least squares' (the starting point; along a weakly determined
direction they have far the smaller error); each interval is the instrumental one, widened
where needed to hold the least-squares point, and clipped to the parameter's domain. Where
the slip phase alone does not determine a parameter (a2 and a3 apart on the seed's law) the
interval says so by its width.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, stats
from scipy.spatial import cKDTree

LAG_FACTOR = 3.0
NEIGHBOURS = 30
FOLDS = 5
MIN_CYCLES = 5
WIDE = 10.0  # an interval this many times the plain fit's is called weakly determined


def fluctuation_time(resid: np.ndarray, index: np.ndarray, dt: float, max_lag: int) -> float:
    """The residuals' correlation time (s) along runs of consecutive samples (``index``: their
    sample numbers, increasing): the lag over which the autocorrelation falls from its lag-1
    value to 1/e of it, linearly interpolated; ``max_lag`` samples if it never does."""
    r = resid - resid.mean()
    var = float(np.mean(r * r))
    if not var > 0 or index.size < 2:
        return dt

    def rho(lag):
        at = np.searchsorted(index, index + lag)
        ok = at < index.size
        ok[ok] = index[at[ok]] == index[ok] + lag
        return (float(np.mean(r[ok] * r[at[ok]])) / var) if ok.sum() >= 20 else None

    first = rho(1)
    if first is None or not first > 0:
        return dt
    target, previous = first / np.e, first
    for lag in range(2, max_lag + 1):
        now = rho(lag)
        if now is None:
            return lag * dt
        if now < target:
            frac = (previous - target) / (previous - now)
            return (lag - 2 + frac) * dt
        previous = now
    return max_lag * dt


def _jacobian(residual, p):
    jac = np.empty((residual(p).size, p.size))
    for j in range(p.size):
        h = 1e-6 * max(abs(p[j]), 1e-8)
        up, down = p.copy(), p.copy()
        up[j] += h
        down[j] -= h
        jac[:, j] = (residual(up) - residual(down)) / (2 * h)
    return jac


def instrumented(residual_of, x_fit, lower, upper, w_all, a_all, t_all, slip_all, index, cycle,
                 dt, min_lag: int):
    """The instrumental estimate of the fitted vector and its covariance, with the fluctuation
    time and the lag (s): ``((p, cov, cycles, strength), "", tau, lag)``, or ``(None, reason,
    tau, lag)``.

    ``residual_of(p, samples)`` is the fit's residual (model - torque) at the sample numbers
    ``samples``; ``slip_all`` are every slip sample's numbers (the autocorrelation's runs),
    ``index`` those fitted (``cycle`` their cycles)."""
    tau = fluctuation_time(residual_of(x_fit, slip_all), slip_all, dt,
                           max_lag=max(int(round(10.0 / dt)), 2))
    lag = max(int(np.ceil(LAG_FACTOR * tau / dt)), min_lag)
    second = lag + max(lag // 2, 1)
    keep = index >= second
    if np.unique(cycle[keep]).size < MIN_CYCLES or keep.sum() < 20 * x_fit.size:
        return None, (f"too few slip samples of {MIN_CYCLES} cycles past the instruments' lag "
                      f"({lag * dt:.3g} s)"), tau, lag * dt
    idx, cyc = index[keep], cycle[keep]
    features = np.column_stack([v[idx - k] for k in (lag, second) for v in (w_all, a_all, t_all)])
    spread = features.std(axis=0)
    features = (features - features.mean(axis=0)) / np.where(spread > 0, spread, 1.0)

    def res(p):
        return residual_of(p, idx)

    jac0 = _jacobian(res, np.asarray(x_fit, float))
    labels = np.unique(cyc)
    fold = np.searchsorted(labels, cyc) % FOLDS
    inst = np.empty_like(jac0)
    k = min(NEIGHBOURS, int(np.min([np.sum(fold != f) for f in range(FOLDS)])))
    for f in range(FOLDS):
        test = fold == f
        if not test.any():
            continue
        _, near = cKDTree(features[~test]).query(features[test], k=k)
        inst[test] = jac0[~test][near.reshape(test.sum(), k)].mean(axis=1)
    norm = np.sqrt(np.sum(inst * inst, axis=0))
    if not np.all(norm > 0):
        return None, "an instrument is zero", tau, lag * dt

    def moments(p):
        return (inst.T @ res(p)) / norm

    with np.errstate(all="ignore"):
        sol = optimize.least_squares(moments, x_fit, bounds=(lower, upper), method="trf",
                                     x_scale=np.abs(x_fit) + 1e-12)
    p = sol.x
    u = res(p)
    gram = inst.T @ _jacobian(res, p)
    scores = np.zeros((labels.size, p.size))
    np.add.at(scores, np.searchsorted(labels, cyc), inst * u[:, None])
    try:
        bread = np.linalg.inv(gram)
    except np.linalg.LinAlgError:
        return None, "the instruments are collinear", tau, lag * dt
    cov = labels.size / (labels.size - 1) * bread @ (scores.T @ scores) @ bread.T
    if not np.all(np.isfinite(cov)):
        return None, "the instrumental covariance is not finite", tau, lag * dt
    with np.errstate(all="ignore"):
        strength = [np.corrcoef(inst[:, j], jac0[:, j])[0, 1] ** 2 for j in range(p.size)]
    strength = [float(r) if np.isfinite(r) else 1.0 for r in strength]  # a constant column
    return (p, cov, labels.size, min(strength)), "", tau, lag * dt


def t_multiplier(n_clusters: int) -> float:
    return float(stats.t.ppf(0.975, n_clusters - 1))
