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
  not shorten it; the residuals clipped at ``CLIP`` robust sds, so a few spikes do not make
  it; on a grid of at most 100 Hz, so a fast record costs what a slow one does). Where the
  lag-1 autocorrelation is not ``SIGNIFICANT`` standard errors above 0 there is no correlated
  fluctuation to instrument against (or the sensor noise hides it) and the least squares'
  intervals are kept;
- the lag is ``LAG_FACTOR tau`` (an Ornstein-Uhlenbeck error keeps e^-3 = 5 % of its
  correlation there, which leaves 5 % of the least squares' bias; 4 tau held the truth less
  often, the instruments being weaker) plus the samples the acceleration's filter reaches
  ahead;
- ``h_t`` is the expected Jacobian row ``E[df/dtheta | z_t]``, ``z_t`` the speed, acceleration
  and torque at that lag and at 1.5 times it, estimated by the mean over the ``NEIGHBOURS``
  nearest samples of the other folds, ``FOLDS`` blocks of consecutive cycles (cross-fitting,
  so that a sample's own fluctuation reaches its instrument only across a block's edge);
  instruments whose R^2 against the Jacobian is below ``MIN_STRENGTH`` are too weak to use;
- the equations take the residuals soft-clipped at ``ROBUST`` robust sds (``u / sqrt(1 +
  (u/s)^2)``: a few spikes do not carry them), are solved within the fit's bounds, and count
  as solved where each is within ``SOLVED`` of its own sampling error; where a bound holds a
  parameter (a2 or a3 along their ridge), the others solve their own equations with it held;
- the covariance is the sandwich ``G^-1 S G^-T`` with ``G = sum h psi' J'`` and ``S`` summed
  over the cycles (the residuals are correlated within one), Student's t at C - 1 degrees of
  freedom.

The point estimates stay the least squares' (the starting point; along a weakly determined
direction they have far the smaller error). On the seed's hump branch each interval is the
set the robust score test does not reject (:func:`score_statistic`, :func:`profile_interval`:
the Anderson-Rubin statistic of the equations, clustered by cycle, minimised over the other
parameters, within Student's t^2 at C - 1), widened to hold the least-squares point and
clipped to the parameter's domain. It does not linearise at the estimate as the sandwich's
interval does, which along the curved a2-a3 ridge (the slip phase determines little more
than their ratio) held the truth on 14 of 20 records of 120 s (t^2 after profiling is exact
for a linear model only); the
ratio's own interval (:func:`ratio_interval`) says what is determined. On the weakening branch
the sandwich's interval is kept, and where two instrumental estimates are correlated beyond
``TIED`` (or a bound holds one) it is the union with the least squares'. The intervals'
coverage is measured (``experiments/identify_coverage.py``,
``experiments/external/identify_intervals.py``). Where the slip phase alone does not determine
a parameter, the interval says so by its width.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, stats
from scipy.spatial import cKDTree

from stickslip.arrays import group_sums, robust_std

LAG_FACTOR = 3.0
NEIGHBOURS = 30
FOLDS = 5
MIN_CYCLES = 5
WIDE = 10.0  # an interval this many times the plain fit's is called weakly determined
ACF_STEP_S = 0.01  # the autocorrelation's grid, s (at most 100 Hz)
CLIP = 4.0  # residuals clipped at this many robust sds for the autocorrelation
SIGNIFICANT = 4.0  # standard errors the first autocorrelation must clear
ROBUST = 3.0  # the moments' residuals are soft-clipped at this many robust sds
MIN_STRENGTH = 0.1  # instruments whose R^2 against the Jacobian falls below: too weak
SOLVED = 0.1  # the equations' residual, in their sampling errors, taken as solved
TIED = 0.98  # estimates correlated beyond: their interval is the union of both methods'
BISECTIONS = 8  # halvings of a score interval's edge
MAX_DOUBLINGS = 40  # steps doubling outward to an edge


def fluctuation_time(resid: np.ndarray, index: np.ndarray, dt: float, max_lag_s: float = 10.0):
    """The residuals' correlation time (s) along runs of consecutive samples (``index``: their
    sample numbers, increasing): the lag over which the autocorrelation falls from its first
    value to 1/e of it, linearly interpolated; ``max_lag_s`` if it never does. The residuals
    are clipped at ``CLIP`` robust sds (a few spikes do not make the time) and taken on a grid
    of at least ``ACF_STEP_S`` (a fast record costs what a 100 Hz one does). None where the
    first autocorrelation is not ``SIGNIFICANT`` standard errors above 0 (white noise, or a
    fluctuation that the sensor noise hides)."""
    stride = max(1, int(round(ACF_STEP_S / dt)))
    on_grid = index % stride == 0
    if on_grid.sum() < 50:
        stride, on_grid = 1, np.ones(index.size, dtype=bool)
    r = resid[on_grid]
    grid = index[on_grid] // stride
    scale = robust_std(r)
    if scale > 0:
        r = np.clip(r, np.median(r) - CLIP * scale, np.median(r) + CLIP * scale)
    r = r - r.mean()
    var = float(np.mean(r * r))
    step = stride * dt
    if not var > 0 or grid.size < 2:
        return None

    def rho(lag):
        at = np.searchsorted(grid, grid + lag)
        ok = at < grid.size
        ok[ok] = grid[at[ok]] == grid[ok] + lag
        n = int(ok.sum())
        return (float(np.mean(r[ok] * r[at[ok]])) / var, n) if n >= 20 else (None, n)

    first, pairs = rho(1)
    if first is None or not first > SIGNIFICANT / np.sqrt(pairs):
        return None
    target, previous = first / np.e, first
    for lag in range(2, max(int(round(max_lag_s / step)), 2) + 1):
        now, _ = rho(lag)
        if now is None:  # the runs end before the decay: at least that long
            return max_lag_s
        if now < target:
            frac = (previous - target) / (previous - now)
            return (lag - 2 + frac) * step
        previous = now
    return max_lag_s


def _jacobian(residual, p):
    jac = np.empty((residual(p).size, p.size))
    for j in range(p.size):
        h = 1e-6 * max(abs(p[j]), 1.0)
        up, down = p.copy(), p.copy()
        up[j] += h
        down[j] -= h
        jac[:, j] = (residual(up) - residual(down)) / (2 * h)
    return jac


def _strength(instrument, column) -> float:
    """The instrument's R^2 against its Jacobian column (0 where they go opposite ways; 1 for a
    constant column, an intercept's, which any constant instrument predicts)."""
    if np.ptp(column) <= 1e-12 * max(float(np.max(np.abs(column))), 1e-300):
        return 1.0
    with np.errstate(all="ignore"):
        r = np.corrcoef(instrument, column)[0, 1]
    return float(r * r) if np.isfinite(r) and r > 0 else 0.0


def cross_fitted_instruments(features, jac0, cycle):
    """Each row's expected Jacobian given its ``features``: the mean of the rows of the
    ``NEIGHBOURS`` nearest samples of the other folds (``FOLDS`` blocks of consecutive cycles,
    so that only a block's two edges lie next to another's)."""
    labels = np.unique(cycle)
    fold = np.searchsorted(labels, cycle) * FOLDS // labels.size  # contiguous blocks of cycles
    inst = np.empty_like(jac0)
    k = min(NEIGHBOURS, int(np.min([np.sum(fold != f) for f in range(FOLDS)])))
    for f in range(FOLDS):
        test = fold == f
        if test.any():
            _, near = cKDTree(features[~test]).query(features[test], k=k)
            inst[test] = jac0[~test][near.reshape(test.sum(), k)].mean(axis=1)
    return inst


def _root(moments, x0, lower, upper):
    """scipy's bounded least squares on the equations, to their root where there is one."""
    with np.errstate(all="ignore"):
        return optimize.least_squares(moments, x0, bounds=(lower, upper), method="trf",
                                      x_scale=np.abs(x0) + 1e-12, max_nfev=200 * np.size(x0),
                                      ftol=1e-12, xtol=1e-12, gtol=1e-12)


def solve_equations(res, x_fit, lower, upper, inst, cycle):
    """The root of the robust estimating equations ``inst' psi(res(p)) = 0`` within the bounds
    and its cycle sandwich covariance: ``(p, cov)``, or the reason it has none. Where a bound
    holds a parameter, it stays there and the others solve their own equations (its
    covariance rows are NaN)."""
    full_inst = inst
    norm = np.sqrt(np.sum(inst * inst, axis=0))
    u0 = res(np.asarray(x_fit, float))
    scale = ROBUST * robust_std(u0) or 1.0

    def psi(u):  # soft clipping: a few spikes do not carry the equations
        return u / np.sqrt(1.0 + (u / scale) ** 2)

    def moments(p):
        return (inst.T @ psi(res(p))) / norm

    sol = _root(moments, x_fit, lower, upper)
    p = sol.x
    if not np.all(np.isfinite(p)):
        return "the instrumental equations did not converge"
    free = sol.active_mask == 0
    if not free.all():  # a bound holds some: the others solve their own equations alone
        if not free.any():
            return "the instrumental solution sits on the bounds"
        inst = inst[:, free]
        norm = norm[free]
        held = p.copy()

        def moments_free(q):
            full = held.copy()
            full[free] = q
            return (inst.T @ psi(res(full))) / norm

        again = _root(moments_free, p[free], np.asarray(lower, float)[free],
                      np.asarray(upper, float)[free])
        if np.any(again.active_mask != 0) or not np.all(np.isfinite(again.x)):
            return "the instrumental solution sits on the bounds"
        p = held
        p[free] = again.x
        fun = again.fun
    else:
        fun = sol.fun
    u = res(p)
    labels = np.unique(cycle)
    scores = group_sums(np.searchsorted(labels, cycle), inst * psi(u)[:, None], labels.size)
    # solved: each equation within a tenth of its own sampling error
    error = np.sqrt(np.sum(scores * scores, axis=0)) / norm
    if not np.all(np.abs(fun) <= SOLVED * error):
        return "the instrumental equations did not converge"
    slope = (1.0 + (u / scale) ** 2) ** -1.5
    try:
        bread = np.linalg.inv(inst.T @ (slope[:, None] * _jacobian(res, p)[:, free]))
    except np.linalg.LinAlgError:
        return "the instruments are collinear"
    cov = np.full((p.size, p.size), np.nan)  # a parameter a bound holds has none
    cov[np.ix_(free, free)] = labels.size / (labels.size - 1) * bread @ (scores.T @ scores) @ bread.T
    if not np.all(np.isfinite(cov[np.ix_(free, free)])):
        return "the instrumental covariance is not finite"
    return p, cov, score_statistic(res, full_inst, cycle, psi)


def score_statistic(res, inst, cycle, psi):
    """``p -> z`` with ``|z|^2`` the robust score statistic of ``p`` (Anderson and Rubin's,
    clustered): ``(C-1)/C m' V^-1 m`` with ``m`` the estimating equations at ``p`` and ``V``
    their cycles' centred scatter, Hotelling's T^2 of the cycles' mean score, which is
    Student's t^2 at C - 1 degrees of freedom for one equation. Its distribution at the truth
    does not depend on how well the data determine the parameters."""
    labels = np.unique(cycle)
    where = np.searchsorted(labels, cycle)
    c = labels.size
    scale = np.sqrt(np.sum(inst * inst, axis=0))

    def statistic(p):
        scores = group_sums(where, inst * psi(res(p))[:, None], c)
        scores /= scale
        if not np.all(np.isfinite(scores)):  # a law the residuals cannot be taken of: rejected
            return np.full(inst.shape[1], 1e150)
        m = scores.sum(axis=0)
        d = scores - m / c
        vals, vecs = np.linalg.eigh(d.T @ d)
        keep = vals > 1e-12 * max(float(vals.max()), 1e-300)
        z = (vecs[:, keep].T @ m) / np.sqrt(vals[keep])
        return np.sqrt((c - 1) / c) * z

    return statistic


def profile_interval(statistic, p, j, lower, upper, critical, step):
    """The confidence interval of ``p[j]`` by inverting the score test: the values ``v`` where
    the statistic, minimised over the other parameters, stays within ``critical``, searched
    from the solution ``p`` outward (steps doubling from ``step``, then ``BISECTIONS``
    halvings; a bound that is reached, or ``MAX_DOUBLINGS`` steps, is the edge), so an
    accepted set in pieces gives the piece that holds ``p``. Unlike the sandwich's interval it
    follows a curved or weakly determined direction (a2 and a3 along their ridge). None where
    the test rejects ``p`` itself (a bound held it, its equation unsolved) or ``step`` is not a
    positive number."""
    p = np.asarray(p, float)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    others = np.arange(p.size) != j
    if not (np.isfinite(step) and step > 0):
        return None

    def minimised(v, start):
        def z(q):
            full = p.copy()
            full[j], full[others] = v, q
            return statistic(full)

        x0 = np.clip(start, lower[others], upper[others])
        with np.errstate(all="ignore"):
            sol = optimize.least_squares(z, x0, bounds=(lower[others], upper[others]),
                                         method="trf", x_scale="jac", max_nfev=50 * x0.size)
        return float(2.0 * sol.cost), sol.x

    def profile(v, start):
        if not others.any():
            full = p.copy()
            full[j] = v
            return float(np.sum(statistic(full) ** 2)), start
        value, x = minimised(v, start)
        if value > critical and not np.array_equal(start, p[others]):  # a rejection, confirmed
            again, y = minimised(v, p[others])  # from the solution too (a warm start's minimum
            if again < value:  # may be a local one)
                value, x = again, y
        return value, x

    if not profile(p[j], p[others])[0] <= critical:
        return None
    edges = []
    for direction in (-1.0, 1.0):
        inside, start, width = p[j], p[others], float(step)
        bound = lower[j] if direction < 0 else upper[j]
        outside = None
        for _ in range(MAX_DOUBLINGS):
            v = float(np.clip(p[j] + direction * width, lower[j], upper[j]))
            value, x = profile(v, start)
            if not (value <= critical):
                outside = v
                break
            inside, start = v, x
            if v == bound:
                break
            width *= 2.0
        if outside is None:  # the bound, or as far as the steps go: unbounded on this side
            edges.append(bound)
            continue
        for _ in range(BISECTIONS):
            mid = 0.5 * (inside + outside)
            value, x = profile(mid, start)
            if value <= critical:
                inside, start = mid, x
            else:
                outside = mid
        edges.append(outside)
    return min(edges), max(edges)


def ratio_interval(statistic, p, i, j, lower, upper, critical):
    """The score-test interval of the ratio ``p[i] / p[j]`` (``p[j] > 0``): the same
    inversion in coordinates where the ratio replaces ``p[i]``; the direction the data
    determine where the two are tied (a2 / a3: the slip tail's height)."""
    p = np.asarray(p, float)
    lower, upper = np.asarray(lower, float).copy(), np.asarray(upper, float).copy()

    def law(q):
        full = np.array(q, float)
        full[i] = q[i] * q[j]
        return full

    if not (np.isfinite(upper[j]) and upper[j] > 0 and p[j] > 0):
        return None
    q = p.copy()
    q[i] = p[i] / p[j]
    ratio_bounds = (lower[i] / upper[j], upper[i] / max(lower[j], 1e-12 * upper[j]))
    lower[i], upper[i] = ratio_bounds
    return profile_interval(lambda x: statistic(law(x)), q, i, lower, upper, critical,
                            0.05 * max(abs(q[i]), 1e-12))


def instrumented(residual_of, x_fit, lower, upper, w_all, a_all, t_all, slip_all, index, cycle,
                 dt, min_lag: int):
    """The instrumental estimate (``min_lag``: the samples the acceleration's filter reaches
    ahead, added to the lag) of the fitted vector and its covariance, with the fluctuation
    time and the lag (s): ``((p, cov, cycles, strength), "", tau, lag)``, or ``(None, reason,
    tau, lag)``.

    ``residual_of(p, samples)`` is the fit's residual (model - torque) at the sample numbers
    ``samples``; ``slip_all`` are every slip sample's numbers (the autocorrelation's runs),
    ``index`` those fitted (``cycle`` their cycles)."""
    tau = fluctuation_time(residual_of(x_fit, slip_all), slip_all, dt)
    if tau is None:
        return None, ("the residuals show no correlated fluctuation (white noise, or one the "
                      "sensor noise hides), so none to instrument against"), float("nan"), float("nan")
    lag = int(np.ceil(LAG_FACTOR * tau / dt)) + min_lag  # past the acceleration's filter too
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
    inst = cross_fitted_instruments(features, jac0, cyc)
    if not np.all(np.sum(inst * inst, axis=0) > 0):
        return None, "an instrument is zero", tau, lag * dt
    strength = min(_strength(inst[:, j], jac0[:, j]) for j in range(jac0.shape[1]))
    if strength < MIN_STRENGTH:
        return None, (f"the instruments are too weak (R^2 {strength:.2g} against the Jacobian, "
                      f"below {MIN_STRENGTH:g})"), tau, lag * dt
    solved = solve_equations(res, x_fit, lower, upper, inst, cyc)
    if isinstance(solved, str):
        return None, solved, tau, lag * dt
    p, cov, statistic = solved
    return (p, cov, np.unique(cyc).size, strength, statistic), "", tau, lag * dt


def t_multiplier(n_clusters: int) -> float:
    return float(stats.t.ppf(0.975, n_clusters - 1))
