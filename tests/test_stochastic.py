import math

import numpy as np
import pytest
from scipy import stats

from stickslip.model.bitrock import Hysteresis
from stickslip.errors import StickslipError
from stickslip.stochastic import (Beta, Gamma, KarhunenLoeve, Lognormal, LognormalField,
                                  SpectralProcess, StochasticBitModel, TorqueFluctuation,
                                  TruncatedNormal, Uniform, estimate_torque_fluctuation,
                                  fit_distribution, from_spec)

N = 200_000


def moment_tolerances(frozen, n, k=4.0):
    """k standard errors of the sample mean and of the sample variance (from the law's
    own kurtosis: Var(s^2) ~ sigma^4 (kurt_excess + 2) / n)."""
    var = frozen.var()
    excess = float(frozen.stats(moments="k"))
    return k * math.sqrt(var / n), k * var * math.sqrt((excess + 2) / n)


LAWS = [
    Gamma(mean=4705.8, dispersion=0.1),
    Lognormal(mean=2.0, dispersion=0.3),
    Uniform(lower=1.0, upper=3.0),
    TruncatedNormal(mean=1.0, dispersion=0.8, lower=0.0),
    Beta(mean=1.5, dispersion=0.2, lower=1.0, upper=3.0),
]


@pytest.mark.parametrize("law", LAWS, ids=lambda d: d.name)
def test_samplers_reproduce_their_moments_within_monte_carlo_error(law):
    x = law.sample(N, rng=11)
    mean_tol, var_tol = moment_tolerances(law.frozen(), N)
    assert abs(x.mean() - law.mean) < mean_tol
    assert abs(x.var(ddof=1) - law.std**2) < var_tol


def test_parametrisations_give_the_asked_mean_and_dispersion():
    for law in (Gamma(mean=4705.8, dispersion=0.1), Lognormal(mean=2.0, dispersion=0.3),
                Beta(mean=1.5, dispersion=0.2, lower=1.0, upper=3.0)):
        assert law.mean == pytest.approx(law.mean_value, rel=1e-12)
        assert law.std / law.mean == pytest.approx(law.dispersion, rel=1e-12)
    # the truncated normal's mean and dispersion are its parent's: the truncation shifts it
    tn = TruncatedNormal(mean=1.0, dispersion=0.8)
    alpha = (0.0 - 1.0) / 0.8  # textbook: mean = mu + sigma phi(alpha) / (1 - Phi(alpha))
    assert tn.mean == pytest.approx(1.0 + 0.8 * stats.norm.pdf(alpha) / stats.norm.sf(alpha), rel=1e-9)


def test_same_seed_same_draws_and_no_global_state():
    np.random.seed(0)
    before = np.random.random()
    np.random.seed(0)
    a = Gamma(mean=1.0, dispersion=0.2).sample(10, rng=5)
    after = np.random.random()
    assert before == after  # the global generator was not touched
    np.testing.assert_array_equal(a, Gamma(mean=1.0, dispersion=0.2).sample(10, rng=5))


@pytest.mark.parametrize("family", ["gamma", "lognormal", "truncated_normal", "uniform", "beta"])
@pytest.mark.parametrize("method", ["moments", "mle"])
def test_fits_recover_the_generating_law(family, method):
    truth = {"gamma": Gamma(mean=5.0, dispersion=0.2), "lognormal": Lognormal(mean=5.0, dispersion=0.2),
             "truncated_normal": TruncatedNormal(mean=5.0, dispersion=0.2, lower=0.0),
             "uniform": Uniform(lower=4.0, upper=6.0),
             "beta": Beta(mean=5.0, dispersion=0.1, lower=3.0, upper=7.0)}[family]
    x = truth.sample(20_000, rng=3)
    kwargs = {"lower": 3.0, "upper": 7.0} if family == "beta" else {}
    fitted = fit_distribution(x, family, method, **kwargs)
    assert fitted.mean == pytest.approx(truth.mean, rel=0.01)
    assert fitted.std == pytest.approx(truth.std, rel=0.05)


def test_from_spec_errors_name_the_table():
    assert isinstance(from_spec({"distribution": "gamma", "mean": 1.0, "dispersion": 0.1}), Gamma)
    with pytest.raises(StickslipError, match=r"\[uncertainty.a0\] missing key 'dispersion'"):
        from_spec({"distribution": "gamma", "mean": 1.0}, "[uncertainty.a0]")
    with pytest.raises(StickslipError, match="dispersion must be < "):
        Beta(mean=1.5, dispersion=2.0, lower=1.0, upper=3.0)


def empirical_correlation(paths, i, j):
    return float(np.corrcoef(paths[:, i], paths[:, j])[0, 1])


def test_karhunen_loeve_variance_and_correlation():
    grid = np.arange(500) / 50.0
    kl = KarhunenLoeve(grid, std=2.0, correlation="exponential", correlation_length=0.5,
                       captured_variance=0.99)
    x = kl.sample(20_000, rng=4)
    n = x.shape[0]
    assert abs(x[:, 250].var() - 4.0) < 4 * 4.0 * math.sqrt(2 / n)
    for lag in (5, 25, 50):
        rho = math.exp(-lag / 50.0 / 0.5)
        se = (1 - rho**2) / math.sqrt(n)
        # the truncation removes the finest scales: a small, known, one-sided bias
        assert abs(empirical_correlation(x, 200, 200 + lag) - rho) < 4 * se + 0.02
    assert 0 < kl.n_modes < grid.size


def test_spectral_representation_matches_the_target_covariance():
    sp = SpectralProcess(1000, 50.0, std=1.5, correlation="exponential", correlation_length=0.4)
    x = sp.sample(20_000, rng=6)
    n = x.shape[0]
    assert abs(x[:, 400].var() - 2.25) < 4 * 2.25 * math.sqrt(2 / n)
    for lag in (4, 20, 40):
        rho = math.exp(-lag / 50.0 / 0.4)
        assert abs(empirical_correlation(x, 300, 300 + lag) - rho) < 4 * (1 - rho**2) / math.sqrt(n) + 0.01


def test_torque_fluctuation_is_positive_with_mean_one_and_its_dispersion():
    f = TorqueFluctuation(dispersion=0.15, correlation_length=0.5).sample(4000, 300, 50.0, rng=7)
    assert f.min() > 0
    n = f.shape[0]
    assert abs(f[:, 150].mean() - 1.0) < 4 * 0.15 / math.sqrt(n)
    assert abs(f[:, 150].std() - 0.15) < 4 * 0.15 / math.sqrt(2 * n) + 0.15 * 0.02


def test_lognormal_field_along_the_string():
    x = np.linspace(0, 5000, 100)
    field = LognormalField(x, mean=85.3e9, dispersion=0.05, correlation_length=1000.0)
    g = field.sample(20_000, rng=8)
    n = g.shape[0]
    assert g.min() > 0
    assert abs(g[:, 50].mean() / 85.3e9 - 1) < 4 * 0.05 / math.sqrt(n)
    logs = np.log(g)
    rho = math.exp(-abs(x[60] - x[50]) / 1000.0)
    assert abs(empirical_correlation(logs, 50, 60) - rho) < 4 * (1 - rho**2) / math.sqrt(n) + 0.01


def test_a_correlation_length_far_below_the_spacing_gives_independent_points():
    # 52 m between points, 0.1 m correlation: the covariance is diagonal (exp(-520) off it), so
    # every point is its own lognormal of the asked dispersion (a truncation left some at 0/0)
    x = np.linspace(0, 5200, 101)
    field = LognormalField(x, mean=85.3e9, dispersion=0.1, correlation_length=0.1)
    g = field.sample(4000, rng=3)
    assert np.isfinite(g).all() and g.min() > 0
    log_std = math.sqrt(math.log1p(0.1**2))
    sd = np.log(g).std(axis=0)
    assert np.all(np.abs(sd / log_std - 1) < 5 / math.sqrt(2 * g.shape[0]))
    assert abs(empirical_correlation(np.log(g), 0, 1)) < 5 / math.sqrt(g.shape[0])


def test_stochastic_bit_model_draws_ordinary_laws():
    model = StochasticBitModel(parameters={"a0": Gamma(mean=4705.8, dispersion=0.1)})
    law = model.sample(16, rng=9)
    assert isinstance(law, Hysteresis) and law.base.a0.shape == (16,)
    assert np.all(law.base.a2 == 4.02)
    assert model.random_names == ["a0"]
    np.testing.assert_array_equal(model.sample(16, rng=9).base.a0, law.base.a0)


def test_fluctuation_estimated_from_cycles_of_a_known_process():
    """Cycles whose torque is a known SWA curve times a known fluctuation process."""
    from stickslip.cycles.segmentation import cycle_grids, cycle_statistics, segment
    from stickslip.records.read import record_from_arrays

    rate, period = 50.0, 8.0
    n_cycles = 60
    t = np.arange(int(n_cycles * period * rate)) / rate
    phase = (t % period) / period
    speed = np.where(phase < 0.7, 30 * np.sin(np.pi * phase / 0.7), 0.0)
    from stickslip.stochastic import OrnsteinUhlenbeck

    gaussian = OrnsteinUhlenbeck(std=0.1, correlation_time=0.3, rate=rate).sample(1, t.size, rng=10)[0]
    torque = (4000 + 500 * np.tanh(speed)) * (1 + gaussian)
    rec = record_from_arrays(t, speed, torque, top_speed=10.0)
    stats_ = cycle_statistics(cycle_grids(rec, segment(rec)))
    est = estimate_torque_fluctuation(stats_)
    assert est.dispersion == pytest.approx(0.1, rel=0.1)
    assert est.correlation_length == pytest.approx(0.3, rel=0.15)
