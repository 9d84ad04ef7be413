"""identify's instrumental intervals (stickslip.identify.instruments)."""

import json
from pathlib import Path

import numpy as np
import pytest

from stickslip.identify import instruments as iv

ROOT = Path(__file__).parents[1]


def ar1(n, tau, dt, rng):
    phi = np.exp(-dt / tau)
    x = np.empty(n)
    x[0] = rng.standard_normal()
    shocks = np.sqrt(1 - phi**2) * rng.standard_normal(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + shocks[k]
    return x


def test_the_fluctuation_time_is_read_through_white_noise_along_runs_of_samples():
    # reference: the Ornstein-Uhlenbeck process's correlation exp(-t / tau), tau 0.5 s, sampled
    # at 50 Hz with as much white noise again, seen in runs of 3 s with gaps between them
    rng = np.random.default_rng(3)
    dt, tau = 0.02, 0.5
    x = ar1(60_000, tau, dt, rng) + rng.standard_normal(60_000)
    index = np.flatnonzero((np.arange(60_000) % 250) < 150)
    assert iv.fluctuation_time(x[index], index, dt) == pytest.approx(tau, rel=0.12)
    # white noise alone: no correlated fluctuation to instrument against
    white = rng.standard_normal(index.size)
    assert iv.fluctuation_time(white, index, dt) is None


def endogenous_record(rng, periods=40, dt=0.02, period=5.0, tau=0.3):
    """A periodic regressor moved by the regression's own correlated error: w = s - 2 xi,
    T = 100 + 10 w + 20 xi + noise; least squares' slope is biased, the truth is (100, 10)."""
    n = int(periods * period / dt)
    t = np.arange(n) * dt
    xi = ar1(n, tau, dt, rng)
    s = 5.0 + 3.0 * np.sin(2 * np.pi * t / period)
    w = s - 2.0 * xi + 0.1 * rng.standard_normal(n)
    a = np.gradient(w, dt)
    torque = 100.0 + 10.0 * w + 20.0 * xi + 5.0 * rng.standard_normal(n)
    phase = (t % period) / period
    samples = np.flatnonzero(phase < 0.6)  # the "slip" part of each cycle
    cycle = (t[samples] // period).astype(int)
    return w, a, torque, samples, cycle, dt


def test_instrumental_intervals_hold_the_truth_where_least_squares_is_biased():
    rng = np.random.default_rng(5)
    truth = np.array([100.0, 10.0])
    held_iv = held_ls = held_score = 0
    reps = 40
    for _ in range(reps):
        w, a, torque, samples, cycle, dt = endogenous_record(rng)
        x = np.column_stack([np.ones(samples.size), w[samples]])
        ls, *_ = np.linalg.lstsq(x, torque[samples], rcond=None)
        r = x @ ls - torque[samples]
        from stickslip.identify.least_squares import cluster_covariance, interval_multiplier
        cov = cluster_covariance(x, r, cycle, None)
        half = interval_multiplier(np.unique(cycle).size) * np.sqrt(np.diag(cov))
        held_ls += int(abs(ls[1] - truth[1]) <= half[1])

        def residual_of(p, at):
            return p[0] + p[1] * w[at] - torque[at]

        out, why, tau, lag = iv.instrumented(residual_of, ls, [-np.inf, -np.inf], [np.inf, np.inf],
                                             w, a, torque, samples, samples, cycle, dt, min_lag=2)
        assert out is not None, why
        p, cov_iv, n_cycles, strength, statistic = out
        half_iv = iv.t_multiplier(n_cycles) * np.sqrt(np.diag(cov_iv))
        held_iv += int(abs(p[1] - truth[1]) <= half_iv[1])
        lo, hi = iv.profile_interval(statistic, p, 1, [-np.inf, -np.inf], [np.inf, np.inf],
                                     iv.t_multiplier(n_cycles) ** 2, half_iv[1])
        held_score += int(lo <= truth[1] <= hi)
        # the score interval of a linear model is the sandwich's, up to the centring of V
        assert 0.7 * half_iv[1] <= 0.5 * (hi - lo) <= 1.3 * half_iv[1]
        assert 0.25 <= tau <= 1.0  # the error's 0.3 s, read long by the biased fit's misfit
    assert held_ls <= reps // 4  # the bias the instruments are for
    assert held_iv >= 0.85 * reps  # nominal 95 %
    assert held_score >= 0.85 * reps


def test_identify_reports_instrumental_intervals_that_hold_the_reference_truth(tmp_path):
    from stickslip.reference import truth

    from stickslip.cli import main

    out = tmp_path / "ident.json"
    assert main(["identify", str(ROOT / "data" / "field_reference_120rpm.csv"), "--law",
                 "hysteretic", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["interval_method"].startswith("instrumental")
    assert result["instruments"]["used"]
    assert result["instruments"]["fluctuation_time_s"] == pytest.approx(0.5, rel=0.3)
    for name, value in truth().items():
        if name in result["confidence_intervals_95"]:
            lo, hi = result["confidence_intervals_95"][name]
            assert lo <= value <= hi, (name, value, lo, hi)
            plain = result["least_squares_intervals_95"][name]
            assert lo <= plain[0] or hi >= plain[1]  # never narrower on both sides
            assert lo <= result["parameters"][name] <= hi


def test_without_instruments_the_least_squares_intervals_are_kept():
    from stickslip.identify.least_squares import LawIdentification
    from stickslip.records.read import load_record

    rec = load_record(ROOT / "data" / "field_reference_120rpm.csv")
    plain = LawIdentification(per_cycle=False, instruments=False).fit(rec)
    assert plain.intervals_ == plain.least_squares_intervals_
    assert plain.interval_method_.startswith("least squares")
    with_iv = LawIdentification(per_cycle=False).fit(rec)
    assert with_iv.parameters_ == plain.parameters_  # the points are the least squares'


def test_a_few_torque_spikes_do_not_carry_the_instrumental_equations(tmp_path):
    # a fuzz run's record: four -1e7 N m samples in the reference record had made the
    # fluctuation time one sample and the equations' solution a0 = 5 N m
    import pandas as pd

    from stickslip.identify.least_squares import LawIdentification
    from stickslip.records.read import load_record
    from stickslip.reference import truth

    frame = pd.read_csv(ROOT / "data" / "field_reference_120rpm.csv")
    frame.loc[[1000, 5000, 9000, 12000], "bit_torque"] = -1e7
    frame.to_csv(tmp_path / "spiked.csv", index=False)
    fit = LawIdentification(per_cycle=False).fit(load_record(tmp_path / "spiked.csv"))
    assert fit.instruments_["used"], fit.instruments_
    assert fit.instruments_["fluctuation_time_s"] == pytest.approx(0.5, rel=0.3)
    for name, value in truth().items():
        if name in fit.intervals_:
            lo, hi = fit.intervals_[name]
            assert lo <= value <= hi, (name, value, lo, hi)


def test_intervals_stay_in_the_law_s_domain_where_the_instruments_cannot_be_made(tmp_path):
    from stickslip.identify.least_squares import LawIdentification
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model
    from stickslip.records.read import record_from_arrays
    from stickslip.reference import synthetic_record

    # 27 s: four cycles, too few past the instruments' lag; the plain fit's a2 and a3 intervals
    # reach below 0, where the hump branch has no law
    frame = synthetic_record(modal_model(field_case()), hysteretic_law(), duration=27.0, seed=1)
    rec = record_from_arrays(frame.time.values, frame.bit_speed.values, frame.bit_torque.values,
                             frame.top_speed.values)
    fit = LawIdentification(per_cycle=False).fit(rec)
    assert not fit.instruments_["used"] and "too few" in fit.instruments_["reason"]
    assert min(fit.least_squares_intervals_["a2"][0], fit.least_squares_intervals_["a3"][0]) < 0
    assert fit.intervals_["a2"][0] == 0.0 and fit.intervals_["a3"][0] == 0.0
    assert fit.intervals_["a2"][1] == fit.least_squares_intervals_["a2"][1]


def test_score_interval_of_a_quadratic_statistic_is_the_analytic_one():
    # reference: z = ((p0 - 0.5 p1 + 2.5), (p1 - 5) / s) has min over p0 of |z|^2 = ((p1 - 5)/s)^2,
    # so the interval is 5 -+ s sqrt(critical); p0 must move from its start 0 to get there
    s, critical = 0.3, 4.0

    def statistic(p):
        return np.array([p[0] - 0.5 * p[1] + 2.5, (p[1] - 5.0) / s])

    lo, hi = iv.profile_interval(statistic, [0.0, 5.0], 1, [-np.inf, -np.inf], [np.inf, np.inf],
                                 critical, step=0.01)
    assert lo == pytest.approx(5.0 - 2 * s, abs=2e-3) and hi == pytest.approx(5.0 + 2 * s, abs=2e-3)


def test_score_interval_refuses_a_rejected_start_and_says_unbounded():
    def held(p):  # the solver held p1 at a bound of 8 where its equation wants 10
        return np.array([p[0], p[1] - 10.0])

    assert iv.profile_interval(held, [0.0, 8.0], 1, [-np.inf, 0.0], [np.inf, 8.0], 3.84, 0.1) is None
    assert iv.profile_interval(held, [0.0, 10.0], 1, [-np.inf, 0.0], [np.inf, 8.0], 3.84, np.nan) is None

    def flat(p):
        return np.zeros(2)

    assert iv.profile_interval(flat, [1.0, 2.0], 0, [0.0, 0.0], [np.inf, 5.0], 3.84, 0.5) == (0.0, np.inf)
