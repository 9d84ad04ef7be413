"""Least-squares identification of the bit-rock laws on the slip phase of a record.

Only slip-phase samples enter (in the stick phase the torque is set by the string, not by
the law). In the slip phase ``a1 w`` is far beyond tanh's knee (a1 ~ 8e3 s/rad at speeds of
rad/s), so ``a1`` is not identifiable there: it is held at its given value and reported as
such. The reversible law then fits ``a0, a2, a3``; the hysteretic law adds ``g1, g2``.

When ``g2 a`` stays within tanh's linear range, ``T_rev (1 + sign(w) g1 tanh(g2 a)) ~
T_rev (1 + sign(w) g1 g2 a)`` and only the product ``g1 g2`` is determined. This is detected
(the 95th percentile of ``|g2 a|`` below 0.3 at the fit, or a correlation of the g1 and g2
estimates beyond 0.98) and then the product is fitted and reported alone, not an arbitrary
split. For simulation such a law is built with ``g1`` at the seed's 1.95 and
``g2 = (g1 g2) / 1.95``, which is the same law over the accelerations the record holds.

Two branches of the law are fitted, each on its own: the seed's hump (``a2 >= 0``: the torque
rises from ``a0`` at rest to a peak and falls back) and the weakening law (``a2 < 0`` with
``a2 > -2 sqrt(a3)``: the torque falls from ``a0`` at rest to its least at ``1 / sqrt(a3)`` and
recovers), which a record whose slip torque falls from rest needs (the test rig's: about
3 N m near rest to 0.5-1 N m at 20 rad/s). The weakening branch is kept only where its
residual sd is below 0.9 x the hump's (``branch`` and ``branch_residual_std`` in the JSON).

The fit: ``scipy.optimize.least_squares`` with a soft-L1 loss (scale from the MAD of a
first fit's residuals), bounds, several starts. Its own confidence intervals are the
Jacobian's, robust to residuals correlated within a cycle (``least_squares_intervals_``); the
reported ones are instrumental (:mod:`stickslip.identify.instruments`), since the torque's
fluctuation moves the regressors and biases the fit; and the spread of the per-cycle fits
gives a t interval of the mean over cycles.

References
----------
.. [1] Seed paper, Sect. 6: identified a0 = 4705.80, a1 = 8105.70, a2 = 4.02, a3 = 4.00,
   g1 = 1.95, g2 = 3.00e-3 (hysteresis parameters averaged over cycles).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy import optimize, stats

from stickslip.arrays import group_sums
from stickslip.model.bitrock import (Hysteresis, ReversibleLaw, hysteresis_factor,
                                     linear_hysteresis_factor, reversible_torque)
from stickslip.cycles.segmentation import Segmentation, segment
from stickslip.errors import StickslipError, check
from stickslip.schema import SEED_VALUES

SEED_G1 = SEED_VALUES["g1"]
HELD_A1 = SEED_VALUES["a1"]  # s/rad: held (slip data cannot identify it)
LINEAR_TANH = 0.3  # |g2 a| below this: tanh(x) = x within 3 %
MAX_FIT_SAMPLES = 10_000  # slip samples of the global fit (the reference record has 9802)
MAX_CYCLE_SAMPLES = 1_000  # and of each per-cycle fit (a 1 kHz record has ~5000 a cycle)


MODELS = {
    "reversible": (("a0", "a2", "a3"),
                   lambda p, w, a, a1: reversible_torque(w, p[0], a1, p[1], p[2])),
    "hysteretic": (("a0", "a2", "a3", "g1", "g2"),
                   lambda p, w, a, a1: reversible_torque(w, p[0], a1, p[1], p[2])
                   * hysteresis_factor(w, a, p[3], p[4])),
    "hysteretic_linear": (("a0", "a2", "a3", "g1g2"),
                          lambda p, w, a, a1: reversible_torque(w, p[0], a1, p[1], p[2])
                          * linear_hysteresis_factor(w, a, p[3])),
}
BOUNDS = {"a0": (1e-12, np.inf), "a2": (0.0, 1e3), "a3": (0.0, 1e3), "g1": (0.0, 20.0),
          "g2": (0.0, 10.0), "g1g2": (-1.0, 1.0)}


# The law's two branches, fitted each on its own: the seed's hump (a2 >= 0) and the weakening
# law (a2 < 0: the torque falls from rest), there with a3 = r + WEAKENING_EDGE a2^2, r >= 0, so
# that every iterate keeps a2 > -2 sqrt(a3) (laws.weakening_ok)
WEAKENING_EDGE = 0.25 * (1.0 + 1e-6)
# g1 and g2 apart only where a saturating tanh's residual sd is below 0.95 x the linear
# product's: the residuals are correlated over a cycle (the torque's fluctuation), so a 1 %
# better fit (the reference record: 396 against 401 N m, g1 0.074 against the truth's 1.95,
# and a2, a3 biased with it) is little evidence (experiments/identify_coverage.py)
SATURATION_MARGIN = 0.95
MIN_CLUSTERS = 5  # cycles below which the intervals take the residuals as independent
WEAKENING_MARGIN = 0.9  # the weakening branch is taken where its residual sd is below 0.9 x the hump's


def law_point(p, branch):
    """The parameters (a0, a2, a3, ...) of the fitted vector ``p`` (``r`` for a3 on the
    weakening branch) and the Jacobian of that map."""
    if branch == "hump":
        return p, None
    x = np.array(p, float)
    x[2] = p[2] + WEAKENING_EDGE * p[1] ** 2
    jac = np.eye(len(p))
    jac[2, 1] = 2.0 * WEAKENING_EDGE * p[1]
    return x, jac


def cluster_covariance(jac, resid, clusters, fallback):
    """The least squares' covariance robust to residuals correlated within a cluster (a
    stick-slip cycle: the torque's fluctuation is), the sandwich
    ``(J'J)^-1 (sum_c u_c u_c') (J'J)^-1 C / (C - 1)``, ``u_c = J_c' r_c`` (Liang and Zeger
    1986); ``fallback`` (the independent residuals' covariance) below MIN_CLUSTERS clusters."""
    labels, index = np.unique(clusters, return_inverse=True)
    if labels.size < MIN_CLUSTERS:
        return fallback
    scores = group_sums(index, jac * resid[:, None], labels.size)
    try:
        bread = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return fallback
    return labels.size / (labels.size - 1) * bread @ (scores.T @ scores) @ bread


def interval_multiplier(n_clusters: int | None) -> float:
    """The 97.5 % point of Student's t with C - 1 degrees of freedom (C clusters), or of the
    normal without clusters."""
    from scipy import stats

    if n_clusters is None or n_clusters < MIN_CLUSTERS:
        return float(stats.norm.ppf(0.975))
    return float(stats.t.ppf(0.975, n_clusters - 1))


def fit_bounds(kind, branch="hump"):
    """The fitted vector's bounds (lower, upper) of a law's form and branch."""
    names = MODELS[kind][0]
    lower = [BOUNDS[n][0] for n in names]
    upper = [BOUNDS[n][1] for n in names]
    if branch == "weakening":
        lower[1], upper[1] = -BOUNDS["a2"][1], 0.0
    return lower, upper


def fitted_vector(params: dict, names, branch="hump") -> np.ndarray:
    """The fitted vector of a law's parameters (``r = a3 - WEAKENING_EDGE a2^2`` for a3 on the
    weakening branch): the inverse of :func:`law_point`."""
    x = np.array([params[n] for n in names], float)
    if branch == "weakening":
        x[2] = max(x[2] - WEAKENING_EDGE * x[1] ** 2, 0.0)
    return x


def _fit(kind, w, a, torque, a1, starts, branch="hump", clusters=None):
    names, model = MODELS[kind]
    lower, upper = fit_bounds(kind, branch)
    best = None
    for x0 in starts:
        x0 = np.clip(x0, np.array(lower) + 1e-12, np.array(upper) - 1e-12)

        def residual(p):
            return model(law_point(p, branch)[0], w, a, a1) - torque

        first = optimize.least_squares(residual, x0, bounds=(lower, upper), method="trf")
        scale = 1.4826 * np.median(np.abs(first.fun - np.median(first.fun))) or 1.0
        res = optimize.least_squares(residual, first.x, bounds=(lower, upper), loss="soft_l1",
                                     f_scale=scale, method="trf")
        if best is None or res.cost < best.cost:
            best = res
    p, to_law = law_point(best.x, branch)
    resid = best.fun
    dof = max(resid.size - p.size, 1)
    s2 = float(np.sum(resid**2) / dof)
    jac = best.jac
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((p.size, p.size), np.nan)
    if to_law is not None:
        cov_law = lambda c: to_law @ c @ to_law.T  # noqa: E731
    else:
        cov_law = lambda c: c  # noqa: E731
    fitted = dict(zip(names, p.tolist())), cov_law(cov), float(np.sqrt(s2)), names
    if clusters is None:
        return fitted
    # with clusters: the cycle-robust covariance in place, the independent one after (the
    # identifiability rules read the problem's geometry from it, as before)
    return fitted[0], cov_law(cluster_covariance(jac, resid, clusters, cov)), fitted[2], names, fitted[1]


def weakening_starts(kind, w, torque):
    """Deterministic starts of the weakening branch: the slip torque's straight line
    ``A + B w`` (a0 = A, a2 = B / A) and a fall to half at the top slip speed; the
    hysteresis at the seed's (fitted vector: r in place of a3)."""
    slope, level = np.polyfit(w, torque, 1) if np.ptp(w) > 0 else (0.0, float(np.median(torque)))
    level = max(float(level), float(np.median(np.abs(torque))))
    top = max(float(np.max(np.abs(w))), 1e-6)
    out = []
    for a2 in (min(slope / level, -1e-3 / top), -1.0 / top):
        base = [level, a2, a2 * a2]
        if kind == "hysteretic":
            base += [SEED_G1, SEED_VALUES["g2"]]
        elif kind == "hysteretic_linear":
            base += [5e-3]
        out.append(np.array(base))
    return out


def _fit_branches(kind, w, a, torque, a1, starts, clusters=None):
    """The branch's fit, the branch and both branches' residual sd: the weakening branch only
    where it fits clearly better (residual sd below ``WEAKENING_MARGIN`` x the hump's). On
    records of the seed's law whose slip speeds lie past the hump's peak the two fit alike
    (within 0.1 %, seen on 2 of 16 such records), and the seed's hump is kept."""
    hump = _fit(kind, w, a, torque, a1, starts, clusters=clusters)
    weak = _fit(kind, w, a, torque, a1, weakening_starts(kind, w, torque), branch="weakening",
                clusters=clusters)
    sds = {"hump": hump[2], "weakening": weak[2]}
    return (weak, "weakening", sds) if weak[2] < WEAKENING_MARGIN * hump[2] else (hump, "hump", sds)


def _starts(kind, torque, rng, n_starts):
    scale = float(np.median(np.abs(torque)))
    out = []
    for i in range(n_starts):
        a2, a3 = (4.0, 4.0) if i == 0 else 10.0 ** rng.uniform(-1.5, 1.5, 2)
        base = [scale / (1 + a2 / (2 * np.sqrt(a3))), a2, a3]
        if kind == "hysteretic":
            base += [SEED_G1 if i == 0 else rng.uniform(0.1, 3.0),
                     SEED_VALUES["g2"] if i == 0 else 10.0 ** rng.uniform(-4, -1)]
        elif kind == "hysteretic_linear":
            base += [5e-3 if i == 0 else 10.0 ** rng.uniform(-4, -2)]
        out.append(np.array(base))
    return out


MIN_SAMPLES_PER_CYCLE = 30  # fewer and the slip phase's acceleration is not resolved: at 2 Hz
# (17 a cycle) the fuzz run's intervals were narrow and excluded the truth, at 5 Hz (42) wide


def check_samples_per_cycle(seg, record) -> None:
    """A one-line error naming the record where its median cycle holds too few samples for a
    law's fit (:data:`MIN_SAMPLES_PER_CYCLE`)."""
    per_cycle = float(np.median(np.diff(seg.starts))) if len(seg.starts) > 1 else np.inf
    if per_cycle >= MIN_SAMPLES_PER_CYCLE:
        return
    rate = float(record.attrs.get("sampling_rate", np.nan))
    raise StickslipError(
        f"{record.attrs.get('source', 'record')}: {per_cycle:.0f} samples per median stick-slip "
        f"cycle ({per_cycle / rate:.3g} s at {rate:.3g} Hz); a law's fit needs at least "
        f"{MIN_SAMPLES_PER_CYCLE}, or the slip phase's acceleration is not resolved and the "
        f"intervals are narrow and wrong: use a record sampled at >= "
        f"{MIN_SAMPLES_PER_CYCLE * rate / per_cycle:.2g} Hz (stickslip calibrate simulates at "
        "the record's rate and takes coarser records)")


def check_slip_torque(torque, source: str) -> None:
    """A one-line error naming ``source`` unless the slip phase's torque (finite samples) has a
    positive median and varies: a law cannot be identified otherwise."""
    median, spread = float(np.median(torque)), float(np.std(torque))
    if not median > 0:
        raise StickslipError(f"{source}: column 'bit_torque' has a slip-phase median of "
                             f"{median:.4g} N m; it must be > 0 (the torque on bit resists "
                             "the rotation: is its sign flipped?)")
    if not spread > 1e-6 * median:
        raise StickslipError(f"{source}: column 'bit_torque' is constant over the slip phase "
                             f"({median:.4g} N m); a law cannot be identified from it")


def law_domain(kind, branch) -> dict:
    """Each parameter's (lower, upper) of a law's form and branch."""
    names = MODELS[kind][0]
    domain = dict(zip(names, zip(*fit_bounds(kind, branch))))
    if branch == "weakening":
        domain["a3"] = BOUNDS["a3"]
    return domain


def instrumental_intervals(ident, seg, w_all, a_all, t_all, slip_samples, samples, cycle, kind,
                           branch, names, params):
    """Set ``ident``'s (a :class:`LawIdentification` being fitted) intervals from the
    instrumental estimate (:mod:`stickslip.identify.instruments`); the least-squares ones kept,
    and the reason said, where it cannot be made."""
    from stickslip.identify import instruments as iv
    from stickslip.records.read import savgol_window

    model = MODELS[kind][1]

    def residual_of(p, at):
        return model(law_point(p, branch)[0], w_all[at], a_all[at], ident.a1) - t_all[at]

    lower, upper = fit_bounds(kind, branch)
    x_fit = fitted_vector(params, names, branch)
    min_lag = savgol_window(seg.rate) // 2 + 1
    with np.errstate(all="ignore"):
        try:
            out, why, tau, lag = iv.instrumented(residual_of, x_fit, lower, upper, w_all,
                                                 a_all, t_all, slip_samples, samples, cycle,
                                                 1.0 / seg.rate, min_lag)
        except (ValueError, np.linalg.LinAlgError) as err:
            out, why, tau, lag = None, str(err).splitlines()[0], float("nan"), float("nan")
    ident.instruments_ = {"used": out is not None, "fluctuation_time_s": float(tau),
                          "lag_s": float(lag)}
    domain = law_domain(kind, branch)
    if out is None:
        ident.instruments_["reason"] = why
        ident.interval_method_ = "least squares (cycle-robust)"
        return
    p, cov, n_cycles, strength, statistic = out
    point, to_law = law_point(p, branch)
    if to_law is not None:
        cov = to_law @ cov @ to_law.T
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))  # NaN where a bound holds the parameter
    half = iv.t_multiplier(n_cycles) * sd
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    ident.instruments_.update(cycles=int(n_cycles), strength=float(strength),
                              estimate=dict(zip(names, map(float, point))))
    ident.interval_method_ = (f"instrumental: regressors lagged {lag:.3g} s "
                              f"({iv.LAG_FACTOR:g} x the fluctuation's {tau:.3g} s)")
    if branch == "hump":  # the fitted vector is the law's: invert the score test
        ident.interval_method_ += "; intervals by inverting the robust score test"
        refused = _score_intervals(ident, statistic, p, names, params, lower, upper, n_cycles,
                                   half, domain)
        if refused:
            _sandwich_intervals(ident, point, names, params, half, corr, domain, only=refused)
    else:
        _sandwich_intervals(ident, point, names, params, half, corr, domain)


def _score_intervals(ident, statistic, p, names, params, lower, upper, n_cycles, half, domain):
    """Each parameter's interval from the score test (widened to hold the least-squares
    point, clipped to the domain), and a2 / a3's; the sandwich's where the test cannot give
    one (it rejects the solution, as where a bound holds a parameter; fewer cycles than the
    equations need to be told apart; a numerical failure), which ``score_test_refused`` names."""
    from stickslip.identify import instruments as iv

    critical = iv.t_multiplier(n_cycles) ** 2
    refused = []
    for i, n in enumerate(names):
        plain = ident.least_squares_intervals_[n]
        width = 0.5 * (plain[1] - plain[0])
        step = half[i] if np.isfinite(half[i]) and half[i] > 0 else \
            width if np.isfinite(width) and width > 0 else 1e-3 * max(abs(p[i]), 1e-9)
        found = None
        if n_cycles >= len(names) + 2:
            try:
                found = iv.profile_interval(statistic, p, i, lower, upper, critical, step)
            except (ValueError, np.linalg.LinAlgError):
                found = None
        if found is None:
            refused.append(n)
            continue
        lo, hi = min(found[0], params[n]), max(found[1], params[n])
        ident.intervals_[n] = [float(max(lo, domain[n][0])), float(min(hi, domain[n][1]))]
        _note_wide(ident, n, ident.intervals_[n][1] - ident.intervals_[n][0], iv.WIDE)
    if refused:
        ident.instruments_["score_test_refused"] = refused
    if {"a2", "a3"} <= set(names) and not {"a2", "a3"} & set(refused):
        _note_ratio(ident, statistic, p, names, lower, upper, critical)
    return refused


def _sandwich_intervals(ident, point, names, params, half, corr, domain, only=None):
    """Each parameter's (of ``only``, if given) instrumental sandwich interval, widened to hold
    the least-squares point; the union with the least squares' where estimates are tied or a
    bound holds one."""
    from stickslip.identify import instruments as iv

    for i, (n, c, h) in enumerate(zip(names, point, half)):
        if only is not None and n not in only:
            continue
        lo, hi = min(c - h, params[n]), max(c + h, params[n])
        tied = any(j != i and abs(corr[i, j]) > iv.TIED for j in range(len(names))
                   if np.isfinite(corr[i, j]))
        if not np.isfinite(h):  # a bound holds it: from the plain fit's interval to the bound
            lo, hi = min(c, params[n]), max(c, params[n])
        tied |= not np.all(np.isfinite(half))  # with one held, the others' equations are not theirs
        if tied:  # a weak direction, where neither interval can be trusted alone: the union
            lo = min(lo, ident.least_squares_intervals_[n][0])
            hi = max(hi, ident.least_squares_intervals_[n][1])
        lo, hi = max(lo, domain[n][0]), min(hi, domain[n][1])
        ident.intervals_[n] = [float(lo), float(hi)]
        _note_wide(ident, n, hi - lo, iv.WIDE)


def _note_ratio(ident, statistic, p, names, lower, upper, critical):
    """The score-test interval of a2 / a3 in ``instruments_`` and, where a2 or a3 alone is
    weakly identified, in their identifiability: the slip phase determines the ratio."""
    from stickslip.identify import instruments as iv

    i, j = names.index("a2"), names.index("a3")
    try:
        found = iv.ratio_interval(statistic, p, i, j, lower, upper, critical)
    except (ValueError, np.linalg.LinAlgError):
        found = None
    if found is None:
        return
    lo, hi = found
    point = ident.parameters_["a2"] / ident.parameters_["a3"] if ident.parameters_["a3"] > 0 else np.nan
    lo, hi = (min(lo, point), max(hi, point)) if np.isfinite(point) else (lo, hi)
    ident.instruments_["a2_over_a3"] = {"estimate": float(point), "interval_95": [float(lo), float(hi)]}
    for n in ("a2", "a3"):
        if ident.identifiability_[n].startswith("weakly"):
            ident.identifiability_[n] += (f"; their ratio a2/a3 = {point:.3g} [{lo:.3g}, {hi:.3g}] "
                                          "(95 %) is what the slip phase determines")


def _note_wide(ident, name, width, wide):
    """Call ``name`` weakly identified where its interval is ``wide`` times the plain fit's."""
    plain = ident.least_squares_intervals_[name][1] - ident.least_squares_intervals_[name][0]
    known = ident.identifiability_[name]
    if plain > 0 and width > wide * plain and not known.startswith(("held", "only", "not physical")):
        ident.identifiability_[name] = (known + "; and " if known.startswith("weakly") else
                                        "weakly identified: ") + (
            f"with the torque's fluctuation feeding back on the speed the slip phase hardly "
            f"determines it (its instrumental 95 % interval is {width / plain:.0f} x the plain "
            f"fit's); stickslip calibrate simulates the fluctuation and does")


class LawIdentification:
    """Identify a bit-rock law from a record (scikit-learn style: work in ``fit``).

    The cost is linear in the record's length: beyond :data:`MAX_FIT_SAMPLES` slip samples
    (global fit) and :data:`MAX_CYCLE_SAMPLES` a cycle (per-cycle fits) the samples are
    thinned evenly, which leaves records at the usual rates (50 Hz, 300 s) untouched.

    Parameters
    ----------
    law : {"hysteretic", "reversible"}
    a1 : float
        The held Coulomb regularisation (s/rad), not identifiable from slip data.
    n_starts : int
        Starts of the multi-start least squares.
    per_cycle : bool
        Also fit each cycle alone (spread and confidence interval over cycles).
    rng : int or numpy.random.Generator
        For the random starts.
    saturation_margin : float
        g1 and g2 are fitted apart only where the saturating tanh's residual sd is below this
        times the linear product's (default ``SATURATION_MARGIN``); 1 keeps the best-fitting
        law whenever tanh reaches saturation (calibrate's start, the rig's hysteresis cap),
        marked weakly identified where it is not below ``SATURATION_MARGIN`` x it.
    instruments : bool
        The intervals from the instrumental estimate (``identify.instruments``), which hold
        the truth where the torque's fluctuation feeds back on the speed (default); False
        keeps the least squares' own (calibrate's start, which needs none).

    Attributes
    ----------
    parameters_ : dict
        Identified parameters (``g1g2`` instead of ``g1, g2`` when only the product is
        determined), ``a1`` included (held).
    intervals_ : dict
        95 % confidence intervals: the instrumental ones (``interval_method_`` says which were
        made, ``instruments_`` the lag and the fluctuation time), widened to hold the point
        estimate; where they cannot be made, ``least_squares_intervals_``.
    least_squares_intervals_ : dict
        The least squares' own, from the Jacobian of the global fit, robust to residuals
        correlated within a cycle (the cluster sandwich over the cycles, Student's t), but
        centred on its bias where the fluctuation moves the regressors.
    per_cycle_ : dict of ndarray
        Per-cycle estimates (NaN where a cycle's fit failed).
    cycle_intervals_ : dict
        95 % t intervals of the per-cycle mean.
    identifiability_ : dict
        Parameter -> "identified", "held (...)" or "only the product g1*g2 (...)".
    residual_std_ : float
        Standard deviation of the torque residuals, N m.
    law_ : BitRockLaw
        The identified law, ready to simulate.
    """

    def __init__(self, law: str = "hysteretic", a1: float = HELD_A1, n_starts: int = 6,
                 per_cycle: bool = True, rng=0, saturation_margin: float = None,
                 instruments: bool = True):
        self.instruments = instruments
        self.saturation_margin = SATURATION_MARGIN if saturation_margin is None else saturation_margin
        self.law = law
        self.a1 = a1
        self.n_starts = n_starts
        self.per_cycle = per_cycle
        self.rng = rng

    def fit(self, record: xr.Dataset, segmentation: Segmentation | None = None):
        check(self.law in ("hysteretic", "reversible"), "law", self.law,
              "be 'hysteretic' or 'reversible'")
        rng = np.random.default_rng(self.rng)
        seg = segmentation or segment(record)
        check_samples_per_cycle(seg, record)
        w_all = record.bit_speed.values
        a_all = record.bit_acceleration.values
        t_all = record.bit_torque.values
        inside = np.zeros(w_all.size, dtype=bool)
        inside[seg.starts[0]:seg.starts[-1]] = True
        slip = inside & ~seg.stick & np.isfinite(w_all) & np.isfinite(a_all) & np.isfinite(t_all)
        self.slip_samples_ = int(slip.sum())
        check(self.slip_samples_ >= 10, "slip samples", self.slip_samples_,
              "number at least 10 (the record has too little slip phase to fit a law)")
        w, a, torque = w_all[slip], a_all[slip], t_all[slip]
        samples = slip_samples = np.flatnonzero(slip)
        cycle = np.searchsorted(seg.starts, samples, side="right") - 1
        check_slip_torque(torque, record.attrs.get("source", "record"))
        if w.size > MAX_FIT_SAMPLES:  # the fit's cost is linear in the samples: thin evenly
            keep = np.linspace(0, w.size - 1, MAX_FIT_SAMPLES).round().astype(int)
            w, a, torque, cycle, samples = w[keep], a[keep], torque[keep], cycle[keep], samples[keep]
        self.interval_cycles_ = int(np.unique(cycle).size)
        self.fit_samples_ = int(w.size)
        identifiability = {"a1": f"held at {self.a1:g} (tanh(a1 w) = 1 to 1e-6 over the slip "
                                 f"phase: min |a1 w| = {np.min(np.abs(self.a1 * w)):.3g})"}
        kind = self.law
        check(bool(np.isfinite(self.a1)) and self.a1 > 0, "a1", self.a1, "be a finite number > 0 s/rad")
        with np.errstate(over="raise", invalid="raise"):
            try:
                np.sum(torque * torque), np.sum(a * a), np.sum(w * w)
            except FloatingPointError:
                raise StickslipError(f"{record.attrs.get('source', 'record')}: the slip-phase "
                                     "speeds, accelerations or torques are too large to fit "
                                     f"(max |torque| {np.max(np.abs(torque)):.3g} N m)") from None
        try:
            (params, cov, sd, names, cov_independent), branch, self.branch_residual_std_ = _fit_branches(
                kind, w, a, torque, self.a1, _starts(kind, torque, rng, self.n_starts),
                clusters=cycle)
        except (ValueError, np.linalg.LinAlgError) as err:
            raise StickslipError(f"{record.attrs.get('source', 'record')}: the least-squares fit "
                                 f"failed ({str(err).splitlines()[0]})") from None
        if kind == "hysteretic":
            g2a = float(np.percentile(np.abs(params["g2"] * a), 95))
            i, j = names.index("g1"), names.index("g2")
            with np.errstate(invalid="ignore"):
                corr = cov_independent[i, j] / np.sqrt(cov_independent[i, i] * cov_independent[j, j])
            self.g2a_p95_ = g2a
            linear = _fit("hysteretic_linear", w, a, torque, self.a1, _starts(
                "hysteretic_linear", torque, rng, self.n_starts) if branch == "hump" else
                weakening_starts("hysteretic_linear", w, torque), branch=branch, clusters=cycle)
            self.linear_residual_std_ = float(linear[2])
            close = (f"a saturating tanh fits almost as well as the linear product: residual sd "
                     f"{sd:.4g} against {linear[2]:.4g}")
            if g2a < LINEAR_TANH or not np.isfinite(corr) or abs(corr) > 0.98 \
                    or sd > self.saturation_margin * linear[2]:
                why = (f"95th percentile of |g2 a| = {g2a:.3g} < {LINEAR_TANH}, tanh is linear there"
                       if g2a < LINEAR_TANH else f"corr(g1, g2) = {corr:.3f}"
                       if not np.isfinite(corr) or abs(corr) > 0.98
                       else f"{close}, not below {self.saturation_margin:g} x it")
                kind = "hysteretic_linear"
                params, cov, sd, names = linear[:4]
                identifiability["g1"] = identifiability["g2"] = f"only the product g1*g2 ({why})"
            elif sd > SATURATION_MARGIN * linear[2]:
                identifiability["g1"] = identifiability["g2"] = (
                    f"weakly identified: the linear product g1*g2 = {linear[0]['g1g2']:.3g} fits "
                    f"almost as well (residual sd {linear[2]:.4g} against {sd:.4g}, within "
                    f"{100 * (1 - SATURATION_MARGIN):.0f} %), so g1 and g2 apart rest on that "
                    f"difference; g1*g2 here {params['g1'] * params['g2']:.3g}")
            else:
                identifiability["g1"] = identifiability["g2"] = "identified"
        sd_est = np.sqrt(np.clip(np.diag(cov), 0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(sd_est, sd_est)
        for i, name in enumerate(names):
            partners = [f"{names[j]} (r = {corr[i, j]:+.3f})" for j in range(len(names))
                        if j != i and np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.98]
            if partners and name not in identifiability:
                identifiability[name] = "weakly identified: its estimate is tied to " + ", ".join(partners)
            identifiability.setdefault(name, "identified")
        self.correlation_ = {a: {b: float(corr[i, j]) for j, b in enumerate(names)}
                             for i, a in enumerate(names)}
        half = interval_multiplier(self.interval_cycles_) * np.sqrt(np.clip(np.diag(cov), 0, None))
        self.kind_, self.branch_ = kind, branch
        if branch == "weakening":
            identifiability["a2"] = (identifiability.get("a2", "identified")
                                     + " (weakening branch: the torque falls from rest, a2 < 0)")
        if kind == "hysteretic_linear" and params["g1g2"] < 0:
            identifiability["g1g2"] = (f"not physical: g1*g2 = {params['g1g2']:.3g} < 0 (the torque "
                                       "falls as the bit accelerates); law_for_simulation holds it "
                                       "at 0, no hysteresis")
        self.parameters_ = {**params, "a1": float(self.a1)}
        self.least_squares_intervals_ = {n: [params[n] - h, params[n] + h] for n, h in zip(names, half)}
        domain = law_domain(kind, branch)  # reported within the law's domain
        self.intervals_ = {n: [float(max(lo, domain[n][0])), float(min(hi, domain[n][1]))]
                           for n, (lo, hi) in self.least_squares_intervals_.items()}
        self.identifiability_ = identifiability
        if self.instruments:
            instrumental_intervals(self, seg, w_all, a_all, t_all, slip_samples, samples, cycle,
                                   kind, branch, names, params)
        else:
            self.interval_method_ = "least squares (cycle-robust)"
            self.instruments_ = {"used": False, "reason": "not asked for"}
        self.residual_std_ = sd
        self.per_cycle_, self.cycle_intervals_ = {}, {}
        if self.per_cycle:
            self._fit_cycles(seg, w_all, a_all, t_all, slip, kind, names, params, branch)
        self.law_ = self._law(params)
        return self

    def _fit_cycles(self, seg, w_all, a_all, t_all, slip, kind, names, params, branch):
        estimates = {n: [] for n in names}
        x0 = fitted_vector(params, names, branch)
        for c in range(seg.n_cycles):
            lo, hi = seg.starts[c], seg.starts[c + 1]  # slices: O(cycle), not O(record)
            sel = slip[lo:hi]
            if sel.sum() < 3 * len(names):
                values = [np.nan] * len(names)
            else:
                index = np.nonzero(sel)[0]
                if index.size > MAX_CYCLE_SAMPLES:
                    index = index[np.linspace(0, index.size - 1, MAX_CYCLE_SAMPLES).round().astype(int)]
                index += lo
                try:
                    p, _, _, _ = _fit(kind, w_all[index], a_all[index], t_all[index], self.a1, [x0],
                                      branch=branch)
                    values = [p[n] for n in names]
                except (ValueError, np.linalg.LinAlgError):
                    values = [np.nan] * len(names)
            for n, v in zip(names, values):
                estimates[n].append(v)
        self.per_cycle_ = {n: np.array(v) for n, v in estimates.items()}
        for n, v in self.per_cycle_.items():
            v = v[np.isfinite(v)]
            if v.size >= 2:
                half = stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
                self.cycle_intervals_[n] = [float(v.mean() - half), float(v.mean() + half)]

    def _law(self, params):
        base = ReversibleLaw(a0=params["a0"], a1=self.a1, a2=params["a2"], a3=params["a3"])
        if self.kind_ == "reversible":
            return base
        if self.kind_ == "hysteretic":
            return Hysteresis(base=base, g1=params["g1"], g2=params["g2"])
        product = max(params["g1g2"], 0.0)
        return Hysteresis(base=base, g1=SEED_G1, g2=product / SEED_G1)

    def summary(self) -> dict:
        """The JSON of ``stickslip identify``."""
        out = {
            "law": self.law,
            "form": self.kind_,
            "branch": self.branch_,
            "branch_residual_std": self.branch_residual_std_,
            "parameters": self.parameters_,
            "confidence_intervals_95": self.intervals_,
            "interval_method": self.interval_method_,
            "least_squares_intervals_95": self.least_squares_intervals_,
            "instruments": self.instruments_,
            "identifiability": self.identifiability_,
            "residual_std": self.residual_std_,
            "estimate_correlation": self.correlation_,
            "slip_samples": self.slip_samples_,
            "law_for_simulation": {k: float(v) for k, v in self.law_.parameters.items()},
        }
        if self.per_cycle_:
            out["per_cycle"] = {n: [None if not np.isfinite(x) else float(x) for x in v]
                                for n, v in self.per_cycle_.items()}
            some = {n: np.asarray(v, float)[np.isfinite(v)] for n, v in self.per_cycle_.items()}
            out["per_cycle_mean"] = {n: float(np.mean(v)) if v.size else None for n, v in some.items()}
            out["per_cycle_median"] = {n: float(np.median(v)) if v.size else None
                                       for n, v in some.items()}
            out["per_cycle_std"] = {n: float(np.nanstd(v, ddof=1)) if np.sum(np.isfinite(v)) > 1
                                    else None for n, v in self.per_cycle_.items()}
            out["per_cycle_mean_interval_95"] = self.cycle_intervals_
        return out
