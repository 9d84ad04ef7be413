"""Calibration: its pieces against analytic references, and the whole against a known truth."""

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from stickslip.identify.calibration import (Calibration, Emulator, SummarySpec, default_prior, metropolis,
                                   split_rhat, summaries)
from stickslip.config.parse import example_config_path, load_config, parse_config
from stickslip.config.write import write_config
from stickslip.records.read import record_from_arrays
from stickslip.reference import synthetic_record
from stickslip.errors import StickslipError
from stickslip.stochastic import PosteriorBitModel, lognormal_ou_paths

SEED_BIT = {"a0": 4705.80, "a2": 4.02, "a3": 4.00, "g1": 1.95, "g2": 3.0e-3}


def test_prior_maps_round_trip_and_its_z_density_is_logistic():
    prior = default_prior("hysteretic", SEED_BIT)
    rng = np.random.default_rng(0)
    x = prior.sample(20000, rng)
    assert np.all((x >= prior.lower) & (x <= prior.upper))
    z = prior.to_z(x)
    np.testing.assert_allclose(prior.from_z(z), x, rtol=1e-9)
    # uniform on the (log) scale <=> standard logistic on z: check each margin by KS
    for i in range(z.shape[1]):
        assert stats.kstest(z[:, i], "logistic").pvalue > 1e-3
    # and log_density_z is that density (scipy's logistic logpdf, summed over coordinates)
    np.testing.assert_allclose(prior.log_density_z(z[:5]), stats.logistic.logpdf(z[:5]).sum(axis=1))


def test_prior_widens_to_hold_a_starting_estimate_far_from_the_config():
    prior = default_prior("reversible", SEED_BIT, start={"a0": 30000.0})
    i = prior.names.index("a0")
    assert prior.upper[i] == pytest.approx(45000.0)
    assert prior.lower[i] == pytest.approx(SEED_BIT["a0"] / 2)


def test_a_weakening_start_gives_a2_a_negative_box_and_only_laws_inside_the_edge_are_drawn():
    from stickslip.identify.calibration import _propose
    from stickslip.model.bitrock.laws import weakening_ok

    start = {"a0": 3.0, "a2": -0.036, "a3": 0.00033}  # the rig's least squares, at the edge
    prior = default_prior("reversible", SEED_BIT, start=start)
    i, j = prior.names.index("a2"), prior.names.index("a3")
    # the record's branch: a2's box on its magnitude about the start, a3's about the start
    assert prior.lower[i] == pytest.approx(-0.036 * 2) and prior.upper[i] == pytest.approx(-0.036 / 2)
    assert prior.lower[j] == pytest.approx(0.00033 / 2) and prior.upper[j] == pytest.approx(0.00033 * 2)
    assert "magnitude" in prior.table()["a2"]["law"]
    rng = np.random.default_rng(4)
    x = prior.sample(20000, rng)
    assert np.all((x >= prior.lower) & (x <= prior.upper))
    np.testing.assert_allclose(prior.from_z(prior.to_z(x)), x, rtol=1e-9)
    # log-uniform on |a2|: the log-magnitude's quartiles are the box's
    q = np.quantile(np.log(-x[:, i]), [0.25, 0.75])
    np.testing.assert_allclose(q, np.log(0.036) + np.log(2.0) * np.array([-0.5, 0.5]), atol=0.02)
    valid = prior.valid(x)
    np.testing.assert_array_equal(valid, x[:, i] ** 2 < 4 * x[:, j])
    assert 0.2 < valid.mean() < 0.9  # the box crosses the edge ...
    z = _propose(0, 400, prior.to_z(np.clip([start[k] if k in start else x[0, n] for n, k in
                                             enumerate(prior.names)], prior.lower, prior.upper)),
                 None, None, prior, rng)
    drawn = prior.from_z(z)
    assert np.all(weakening_ok(drawn[:, i], drawn[:, j]))  # ... and only laws inside it are drawn
    # a start on the config's branch leaves the documented box unchanged
    same = default_prior("reversible", SEED_BIT, start={"a2": 4.0, "a3": 4.0})
    assert same.lower[i] == pytest.approx(4.02 / 2) and same.valid(same.sample(10, rng)).all()


def test_a_summary_the_model_cannot_reach_has_its_variance_adjusted():
    rng = np.random.default_rng(6)
    z = rng.standard_normal((3000, 2))
    s = np.column_stack([z[:, 0], z[:, 1], z[:, 0] + z[:, 1]]) + 0.1 * rng.standard_normal((3000, 3))
    em = Emulator.fit(z, s, np.ones(len(z)))
    at = np.zeros(2)
    near = em.mean(at)[0] * em.s_scale + em.s_mean
    same, far = em.variance_adjusted(at, near + 0.1 * np.array([1.0, -1.0, 0.5]))
    assert same is em and not far.any()  # within 3 sd: the emulator as it was
    off = near + np.array([0.0, 0.0, 5.0])  # 50 sd off in the third summary only
    adjusted, far = em.variance_adjusted(at, off)
    assert far.tolist() == [False, False, True]
    cov, cov0 = np.linalg.inv(adjusted.precision), np.linalg.inv(em.precision)
    r = (em.mean(at)[0] - (off - em.s_mean) / em.s_scale)[2]
    assert cov[2, 2] == pytest.approx(r * r, rel=1e-9)  # its residual is now one sd
    np.testing.assert_allclose(cov[:2, :2], cov0[:2, :2], rtol=1e-12)
    assert adjusted.log_likelihood(at[None], off)[0] > em.log_likelihood(at[None], off)[0]


def test_emulator_recovers_a_linear_gaussian_model():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((3, 5))
    cov = np.diag([0.1, 0.2, 0.3, 0.4, 0.5]) ** 2
    z = rng.standard_normal((4000, 3))
    s = z @ a + rng.multivariate_normal(np.zeros(5), cov, size=4000)
    em = Emulator.fit(z, s, np.ones(len(z)))
    zt = rng.uniform(-1, 1, (10, 3))  # where the quadratic terms' estimation error is small
    np.testing.assert_allclose(em.mean(zt) * em.s_scale + em.s_mean, zt @ a, atol=0.05)
    fitted = np.linalg.inv(em.precision) * np.outer(em.s_scale, em.s_scale)
    np.testing.assert_allclose(np.diag(fitted), np.diag(cov), rtol=0.1)


def test_metropolis_samples_a_correlated_gaussian():
    mean = np.array([1.0, -2.0])
    cov = np.array([[1.0, 0.8], [0.8, 2.0]])
    prec = np.linalg.inv(cov)
    log_post = lambda x: -0.5 * np.einsum("ij,jk,ik->i", x - mean, prec, x - mean)  # noqa: E731
    rng = np.random.default_rng(2)
    draws, acceptance = metropolis(log_post, rng.standard_normal((32, 2)), 3000, rng)
    flat = draws.reshape(-1, 2)
    np.testing.assert_allclose(flat.mean(axis=0), mean, atol=0.1)
    np.testing.assert_allclose(np.cov(flat.T), cov, rtol=0.12, atol=0.05)
    assert 0.15 < acceptance < 0.6
    assert np.all(split_rhat(draws) < 1.02)


def test_lognormal_ou_factor_has_mean_one_and_the_ou_autocorrelation():
    rate, tau, s = 50.0, 0.5, 0.1
    rngs = [np.random.default_rng(i) for i in range(40)]
    f = lognormal_ou_paths(np.full(40, s), np.full(40, tau), 20000, rate, rngs)
    assert f.mean() == pytest.approx(1.0, abs=3e-3)
    x = np.log(f) + 0.5 * s * s
    assert x.std() == pytest.approx(s, rel=0.02)
    for k in (5, 25):
        r = np.mean(x[:, :-k] * x[:, k:]) / np.mean(x * x)
        assert r == pytest.approx(np.exp(-k / (rate * tau)), abs=0.02)


def test_summaries_are_finite_with_and_without_stick_slip():
    spec = SummarySpec(omega=12.57, rate=50.0, swa_centres=(5.0, 10.0, 15.0, 20.0, 25.0, 30.0))
    from stickslip.reference import make_record

    df = make_record(duration=60.0, seed=3)
    s = summaries(df.bit_speed.values, df.bit_torque.values, spec)
    assert s.shape == (len(spec.names),) and np.all(np.isfinite(s))
    assert 0.2 < s[spec.names.index("stick_fraction")] < 0.45
    assert np.exp(s[spec.names.index("log_period")]) == pytest.approx(8.3, rel=0.1)
    steady = summaries(np.full(3000, 12.57), np.full(3000, 5000.0), spec)
    assert np.all(np.isfinite(steady)) and steady[spec.names.index("stick_fraction")] == 0.0


def test_config_writer_round_trips():
    config = load_config(example_config_path())
    again = parse_config(write_config(config), "written")
    for table in ("drillstring", "model", "operation", "bit", "simulation", "uncertainty"):
        assert getattr(again, table) == getattr(config, table)


def test_posterior_model_draws_whole_rows():
    import pandas as pd

    table = pd.DataFrame({"a0": [4000.0, 5000.0, 6000.0], "a1": 8105.7, "a2": [3.0, 4.0, 5.0],
                          "a3": [4.0, 4.0, 4.0], "g1": 1.95, "g2": [1e-3, 2e-3, 3e-3],
                          "torque_std": [0.05, 0.06, 0.07], "torque_correlation_time": 0.5})
    model = PosteriorBitModel("hysteretic", table)
    p = model.sample_parameters(200, rng=4)
    rows = {tuple(r) for r in table[["a0", "a2", "g2", "torque_std"]].to_numpy()}
    assert {tuple(r) for r in np.column_stack([p["a0"], p["a2"], p["g2"], p["torque_std"]])} <= rows
    assert len(set(p["a0"])) == 3
    with pytest.raises(ValueError, match="missing column"):
        PosteriorBitModel("hysteretic", table.drop(columns="torque_std"))
    text = table.astype(object)
    text.loc[1, "a2"] = "abc"
    with pytest.raises(StickslipError, match=r"s.csv: column a2, data row 2: 'abc' is not a finite number"):
        PosteriorBitModel("hysteretic", text, "s.csv")
    for column, value, rule in (("a0", -4000.0, "a0 must be > 0"), ("a2", -50.0, r"a2 must be >= 0, or > -2 sqrt")):
        bad = table.copy()
        bad.loc[2, column] = value
        with pytest.raises(StickslipError, match=rf"s.csv: data row 3: {rule}"):
            PosteriorBitModel("hysteretic", bad, "s.csv")
    for column, value, rule in (("g1", 1e9, r"1e\+09 must be of magnitude <= 1000 \(the config's limit of g1\)"),
                                ("torque_std", -1.0, "-1 must be > 0"),
                                ("torque_correlation_time", 0.0, "0 must be > 0")):
        bad = table.copy()
        bad.loc[1, column] = value
        with pytest.raises(StickslipError, match=rf"s.csv: column {column}, data row 2: {rule}"):
            PosteriorBitModel("hysteretic", bad, "s.csv")


def _truth_record(duration, seed, torque_std=0.08):
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model

    df = synthetic_record(modal_model(field_case()), hysteretic_law(), duration=duration,
                          seed=seed, torque_std=torque_std)
    return record_from_arrays(df.time.values, df.bit_speed.values, df.bit_torque.values,
                              df.top_speed.values, source=f"truth seed {seed}")


@pytest.mark.slow
def test_calibration_finds_a_known_truth_and_its_model_runs_as_a_campaign(tmp_path):
    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.store import open_store

    config = load_config(example_config_path())
    record = _truth_record(80.0, seed=11)
    cal = Calibration(config, simulations_per_round=192, max_rounds=4, predictive=100,
                      n_jobs=2, seed=5, progress=False).fit(record)
    truth = {"a0": 4705.80, "g1g2": 1.95 * 3e-3, "torque_std": 0.08,
             "torque_correlation_time": 0.5, "a2": 4.02, "a3": 4.0}
    for name, value in truth.items():
        post = cal.posterior_[name]
        # a wide check (the 99.9 % interval would do; these hold at 95 % in SBC, see RESULTS.md)
        width = post["q975"] - post["q025"]
        assert post["q025"] - 0.5 * width <= value <= post["q975"] + 0.5 * width, name
    assert cal.posterior_["a0"]["q975"] - cal.posterior_["a0"]["q025"] < 0.1 * 4705.8
    consistent = sum(r["verdict"] == "consistent" for r in cal.predictive_check_)
    assert consistent >= 8
    summary = cal.summary()
    json.dumps(summary, allow_nan=False)
    # rounds that did not settle pool their last three posteriors (docs/calibration.md)
    assert summary["pooled_rounds"] == (1 if summary["settled"] else min(3, len(summary["rounds"])))
    assert cal.samples_.shape[0] == cal.posterior_size
    assert set(summary["posterior"]) == {"a0", "a2", "a3", "g1g2", "torque_std",
                                         "torque_correlation_time"}
    model, samples = cal.write_model(tmp_path / "model.toml")
    model_config = load_config(model)
    assert model_config.simulation.duration == pytest.approx(90.0, abs=0.05)
    # the predictive campaign leaves out the start-up the calibration left out
    from stickslip.identify.calibration_result import TRANSIENT

    assert model_config.simulation.start_up == TRANSIENT
    # a record's rate read off a time column written to 6 digits is written as its rate
    from dataclasses import replace as with_field

    odd = with_field(cal.result_, rate=100.0000000000199)
    assert load_config(odd.write_model(tmp_path / "rounded.toml")[0]).simulation.output_rate == 100.0
    # the model discrepancy on the record: its value minus the predictive median, every indicator
    gaps = {r["indicator"]: r["measured"] - r["predictive_median"] for r in cal.predictive_check_}
    from stickslip.records.read import record_fingerprint

    assert model_config.discrepancy.pop("record") == record_fingerprint(record)
    assert summary["discrepancy"].pop("record") == record_fingerprint(record)
    assert model_config.discrepancy.pop("top_speed") == config.operation.top_speed
    span = [float(record.time.values[0]), float(record.time.values[-1])]
    assert model_config.discrepancy.pop("record_span") == summary["discrepancy"].pop("record_span") == span
    assert model_config.discrepancy.pop("record_file") == summary["discrepancy"].pop("record_file")
    assert summary["discrepancy"].pop("top_speed") == config.operation.top_speed
    assert summary["discrepancy"] == model_config.discrepancy
    assert model_config.discrepancy == pytest.approx({"records": 1, **gaps}, rel=1e-12)
    store = tmp_path / "pred.zarr"
    Campaign(model_config, store, samples=16, seed=1, n_jobs=1, progress=False).run()
    with open_store(store) as ds:
        drawn = ds.a0.values
        table = cal.posterior_table()
        assert set(np.round(drawn, 6)) <= set(np.round(table.a0.values, 6))
        assert np.all(ds.status.values == 0)
    # the samples file is part of the model: a changed file refuses the store's resume
    samples.write_text(samples.read_text().replace("1.95", "1.9", 1))
    with pytest.raises(ValueError, match="other posterior samples"):
        Campaign(load_config(model), store, samples=16, seed=1, n_jobs=1, progress=False).run()


def test_calibration_refuses_bad_settings():
    config = load_config(example_config_path())
    record = _truth_record(30.0, seed=1)
    with pytest.raises(ValueError, match=r"simulations_per_round must be an integer >= 96 \(the fewest "
                                         r"a round takes\), got 4"):
        Calibration(config, simulations_per_round=4).fit(record)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        Calibration(config, seed=-1).fit(record)
    short = record.isel(time=slice(0, 100))
    with pytest.raises(ValueError, match="no stick-slip: the bit speed never falls below"):
        Calibration(config).fit(short)


def test_calibrate_cli_names_its_structure_flag_in_the_error(tmp_path, capsys):
    from stickslip.cli import main
    from stickslip.config.parse import example_config_path

    from pathlib import Path

    record = Path(__file__).resolve().parents[1] / "data" / "field_reference_120rpm.csv"
    code = main(["calibrate", str(record), "--end", "60", "--config",
                 str(example_config_path()), "--out", str(tmp_path / "m.toml"), "--json",
                 str(tmp_path / "s.json"), "--structure", "drive_gain"])
    assert code == 2
    assert "stickslip calibrate: error: --structure must name drive_gain only with [top_drive] model" \
        in capsys.readouterr().err


def test_calibrate_cli_refuses_to_overwrite_its_input(tmp_path, capsys):
    from stickslip.cli import main

    rec = tmp_path / "r.csv"
    rec.write_text("time,bit_speed,bit_torque\n0,1,1\n")
    for option in ("--json", "--out"):
        args = {"--out": str(tmp_path / "m.toml"), "--json": str(tmp_path / "s.json"), option: str(rec)}
        code = main(["calibrate", str(rec), "--config", str(example_config_path()),
                     "--out", args["--out"], "--json", args["--json"]])
        assert code == 2
        assert rec.read_text() == "time,bit_speed,bit_torque\n0,1,1\n"
    err = capsys.readouterr().err
    assert err.count("an output never replaces an input") == 2


def test_calibrate_follows_the_records_top_speed_and_its_model_runs(tmp_path):
    # a measured drive without a record follows the command line's, from 10 s before it; the
    # run ends one output sample past the record's last (its coverage check allows that)
    import pandas as pd

    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.store import open_store
    from stickslip.cli import main

    reference = Path(__file__).resolve().parents[1] / "data" / "field_reference_120rpm.csv"
    frame = pd.read_csv(reference)
    frame[frame.time < 30.0].to_csv(tmp_path / "r.csv", index=False)
    (tmp_path / "c.toml").write_text(example_config_path().read_text()
                                     + '\n[top_drive]\nmodel = "measured"\n')
    code = main(["calibrate", str(tmp_path / "r.csv"), "--config", str(tmp_path / "c.toml"),
                 "--out", str(tmp_path / "m.toml"), "--json", str(tmp_path / "s.json"),
                 "--simulations-per-round", "96", "--max-rounds", "1", "--jobs", "2", "--quiet"])
    assert code == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["simulations"] >= 96 and summary["predictive_check"]
    model = load_config(tmp_path / "m.toml")
    assert model.top_drive.model == "measured" and model.top_drive.start == pytest.approx(-10.0)
    Campaign(model, tmp_path / "p.zarr", samples=2, seed=1, n_jobs=1, progress=False).run()
    assert (open_store(tmp_path / "p.zarr").status.values == 0).all()


def test_calibration_takes_the_config_effects_along(tmp_path):
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.store import open_store

    config = parse_config("[bit]\nviscous = 20.0\n[operation]\nmud_damping = 0.01\n", "eff.toml")
    df = synthetic_record(config.modal_model(), hysteretic_law(), duration=30.0, seed=3,
                          effects=config.solver_effects())
    record = record_from_arrays(df.time.values, df.bit_speed.values, df.bit_torque.values)
    cal = Calibration(config, simulations_per_round=160, max_rounds=1, predictive=20, n_jobs=2,
                      progress=False).fit(record)
    assert cal.names_[-2:] == ("viscous", "mud_damping")
    assert {"viscous", "mud_damping"} <= set(cal.summary()["posterior"])
    lo, hi = cal.prior_.lower[-2:], cal.prior_.upper[-2:]
    np.testing.assert_allclose([lo[0], hi[0], lo[1], hi[1]], [10.0, 40.0, 0.005, 0.02])
    model, _ = cal.write_model(tmp_path / "m.toml")
    model_config = load_config(model)
    assert model_config.effects["viscous"] == pytest.approx(cal.posterior_["viscous"]["median"])
    assert model_config.effects["mud_damping"] == pytest.approx(cal.posterior_["mud_damping"]["median"])
    Campaign(model_config, tmp_path / "s.zarr", samples=8, seed=1, n_jobs=1, progress=False).run()
    with open_store(tmp_path / "s.zarr") as ds:
        assert np.all(ds.status.values == 0)
    with pytest.raises(ValueError, match="simulations_per_round must be an integer >= 135 for 8 parameters"):
        Calibration(config, simulations_per_round=100).fit(record)
    # the floor is said once, before the record is read: 64 names 135 too, not 96 first
    with pytest.raises(ValueError, match="simulations_per_round must be an integer >= 135 for 8 parameters"):
        Calibration(config, simulations_per_round=64).fit(record.isel(time=slice(0, 10)))


def test_calibration_step_reads_fast_records_coarser():
    from stickslip.identify.calibration import calibration_step

    assert calibration_step(50.0, 0.512e-3, 8.0) == 1  # the field case: every sample
    assert calibration_step(1000.0, 0.512e-3, 8.0) == 10  # 1 kHz, slow cycles: 100 Hz
    assert calibration_step(1000.0, 0.512e-3, 0.37) == 1  # rig cycles: 540 Hz wanted
    assert calibration_step(5000.0, 0.512e-3, 0.37) == 9  # beyond 1/dt, and 200 a cycle


def test_structural_unknowns_scale_the_modes_as_a_reassembled_string_would():
    from stickslip.config.parse import parse_config
    from stickslip.config.write import replace
    from stickslip.identify.calibration_result import structure_at
    from stickslip.model.random_structure import scaled_batch

    config = parse_config("[drillstring]\nbit_inertia = 500.0\n")
    batch = scaled_batch(config.modal_model(), np.array([1.3]), np.array([0.8]), np.array([0.01]))
    values = {"stiffness_scale": 1.3, "inertia_scale": 0.8, "damping_ratio_1": 0.01}
    # an independent model: the FEM of the string with scaled materials and disc, reduced again
    again = replace(config, **structure_at(config, values)).modal_model()
    np.testing.assert_allclose(batch.omega[0], again.omega, rtol=1e-10)
    np.testing.assert_allclose(batch.phi_bit[0], again.phi_bit, rtol=1e-10)
    np.testing.assert_allclose(batch.top_torque_row[0], again.top_torque_row, rtol=1e-10)
    np.testing.assert_allclose(batch.damping_ratio[0], again.damping_ratio, rtol=0)
    with pytest.raises(ValueError, match="structure must name only stiffness, inertia, damping"):
        Calibration(config, structure=("mass",))._check()


def test_a_pi_drives_gain_is_a_structural_unknown_only_with_a_pi_drive():
    from stickslip.config.write import replace
    from stickslip.errors import StickslipError
    from stickslip.identify.calibration_result import structure_at

    stiff = load_config(example_config_path())
    with pytest.raises(StickslipError, match=r"structure must name drive_gain only with \[top_drive\] model = \"pi\""):
        Calibration(stiff, structure=("drive_gain",))._check()
    unset = replace(stiff, top_drive={"model": "pi", "inertia": 2900.0, "kp": 0.0, "ki": 0.0})
    with pytest.raises(StickslipError, match=r"\[top_drive\] kp must be > 0 with structure drive_gain"):
        Calibration(unset, structure=("drive_gain",))._check()
    pi = replace(stiff, top_drive={"model": "pi", "inertia": 2900.0, "kp": 38e3, "ki": 100e3})
    prior = default_prior("hysteretic", {k: getattr(pi.bit, k) for k in ("a0", "a2", "a3", "g1", "g2")},
                          structure=("drive_gain",), kp=38e3)
    i = prior.names.index("drive_kp")
    assert (prior.lower[i], prior.upper[i]) == (38e3 / 4, 38e3 * 4) and prior.log[i]
    # the calibrated model: the drive's inertia scales with every other inertia, kp is written
    written = structure_at(pi, {"inertia_scale": 2.0, "drive_kp": 5e4})["top_drive"]
    assert written == {"model": "pi", "inertia": 5800.0, "kp": 5e4, "ki": 100e3}


def test_the_simulations_do_not_depend_on_how_the_rows_are_cut_into_kernel_calls(monkeypatch):
    """The NumPy kernel takes a round's rows in as few calls as the workers allow (its cost a
    step is mostly fixed), the C kernel in calls of 64: the same bits either way."""
    import dataclasses

    from stickslip.identify import calibration as calibration_module
    from stickslip.solver import kernel

    assert kernel.rows_per_call(384, 2, "numpy") == 192 and kernel.rows_per_call(5000, 2, "numpy") == 1024
    assert kernel.rows_per_call(384, 2, "numpy", samples=3600 * 50) == 64  # 64 MB an output array
    if "c" in kernel.available():
        assert kernel.rows_per_call(384, 2, "c") == 64
    config = load_config(example_config_path())
    cal = Calibration(config, n_jobs=1, seed=1, progress=False)
    record, setup = cal._setup(_truth_record(30.0, seed=1))
    setup = dataclasses.replace(setup, duration=14.0)
    start = cal._start(record, config.bit.law)
    theta = np.array([[start[k] for k in setup.names]] * 7)
    theta *= np.random.default_rng(3).uniform(0.8, 1.2, theta.shape)
    keys = [(0, i) for i in range(7)]
    whole = calibration_module._parallel_simulate(setup, theta, 5, keys, 1, want_series=True)
    asked = []
    monkeypatch.setattr(kernel, "rows_per_call", lambda n, n_jobs=1, kernel=None, samples=0:
                        asked.append((n, n_jobs, samples)) or 3)  # 3 + 3 + 1
    cut = calibration_module._parallel_simulate(setup, theta, 5, keys, 1, want_series=True)
    assert asked == [(7, 1, 14 * 50 + 1)]  # the series' samples: 14 s at 50 Hz
    assert np.isfinite(whole[2][0]).all()
    for a, b in zip(whole[2], cut[2]):
        assert np.array_equal(a, b)
    assert np.array_equal(whole[0], cut[0], equal_nan=True)


def test_an_interrupted_calibration_resumes_from_its_finished_rounds_with_the_same_bits(tmp_path, monkeypatch):
    from stickslip.identify import calibration as calibration_module

    config = load_config(example_config_path())
    record = _truth_record(30.0, seed=1)
    settings = dict(simulations_per_round=96, max_rounds=3, n_jobs=1, seed=4, progress=False)
    whole = Calibration(config, **settings).fit(record)

    real = calibration_module._parallel_simulate
    calls = []

    def stopping(setup, theta, entropy, keys, n_jobs, want_series=False):
        calls.append(keys[0][0])
        if keys[0][0] == 2:  # the third round: interrupted as by Ctrl-C
            raise KeyboardInterrupt
        return real(setup, theta, entropy, keys, n_jobs, want_series)

    kept = tmp_path / "m.rounds.npz"
    monkeypatch.setattr(calibration_module, "_parallel_simulate", stopping)
    with pytest.raises(KeyboardInterrupt):
        Calibration(config, checkpoint=kept, **settings).fit(record)
    assert kept.is_file() and calls == [0, 1, 2]
    monkeypatch.setattr(calibration_module, "_parallel_simulate", real)
    resumed_calls = []
    monkeypatch.setattr(calibration_module, "_parallel_simulate",
                        lambda setup, theta, entropy, keys, n_jobs, want_series=False:
                        resumed_calls.append(keys[0][0]) or real(setup, theta, entropy, keys, n_jobs, want_series))
    resumed = Calibration(config, checkpoint=kept, **settings).fit(record)
    assert resumed_calls[0] == 2  # rounds 0 and 1 read back, not run again
    assert np.array_equal(resumed.samples_, whole.samples_)
    resumed.forget_checkpoint()
    assert not kept.exists()


def test_round_cache_refuses_another_calibrations_file_and_other_parameters(tmp_path):
    from stickslip.checkpoint import RoundCache

    path = tmp_path / "r.npz"
    z, s = np.arange(6.0).reshape(3, 2), np.ones((3, 4))
    RoundCache(path, "key-a").put(0, z, s)
    again = RoundCache(path, "key-a")
    assert np.array_equal(again.get(0, z), s) and again.get(0, z + 1e-12) is None
    other = RoundCache(path, "key-b")
    assert other.stale and not other.rounds
    path.write_bytes(b"not a npz file")
    assert RoundCache(path, "key-a").stale


def test_calibrate_says_when_its_rounds_did_not_settle_and_what_its_own_record_falls_outside(capsys):
    from stickslip.cli import _calibration_warnings

    check = [{"indicator": "period", "percentile": 40.0, "verdict": "consistent"},
             {"indicator": "torque_range", "percentile": 100.0,
              "verdict": "measured above the simulated 95 % band"}]
    _calibration_warnings({"settled": False, "pooled_rounds": 3, "predictive_check": check,
                           "rounds": [{"mean_shift_sd": 1.7, "variance_adjusted": ["log_torque_range"]}]})
    err = capsys.readouterr().err
    assert "did not settle" in err and "1.7 posterior sd" in err and "last 3 rounds" in err
    assert "torque_range (percentile 100.0)" in err and "log_torque_range" in err
    assert "period" not in err.split("own record's")[1].split("in its")[0]
    assert "the model lacks something" in err  # percentile 100: beyond chance
    _calibration_warnings({"settled": True, "pooled_rounds": 1, "rounds": [{"mean_shift_sd": 0.1}],
                           "predictive_check": check[:1]})
    assert capsys.readouterr().err == ""
    # pooled dampings: the figure is the last round of the one that did not settle
    _calibration_warnings({"settled": False, "pooled_rounds": 3, "predictive_check": check[:1],
                           "damping_retry": {"settled": {"config": False, "rayleigh": True},
                                             "pooled_rounds": {"config": 2, "rayleigh": 1}},
                           "rounds": [{"mean_shift_sd": 0.4, "damping": "config"},
                                      {"mean_shift_sd": 0.1, "damping": "rayleigh"}]})
    err = capsys.readouterr().err
    assert "the rounds with the config's damping did not settle (the last moved the posterior mean " \
           "by 0.4 posterior sd" in err and "pools the last 2 rounds" in err
    _calibration_warnings({"settled": False, "pooled_rounds": 3, "predictive_check": check,
                           "damping_retry": {"settled": {"config": False, "rayleigh": False},
                                             "pooled_rounds": {"config": 2, "rayleigh": 3}},
                           "rounds": [{"mean_shift_sd": 0.4, "damping": "config",
                                       "variance_adjusted": ["log_period"]},
                                      {"mean_shift_sd": 0.6, "damping": "rayleigh",
                                       "variance_adjusted": ["log_torque_range"]}]})
    err = capsys.readouterr().err
    assert "with the config's damping and with Rayleigh damping did not settle" in err
    assert "by 0.4 and 0.6 posterior sd" in err and "pools the last 2 and 3 rounds" in err
    assert "could not reach: log_period, log_torque_range" in err
    # one indicator just outside its band may be chance, and is said so
    near = [check[0], {**check[1], "percentile": 98.0}]
    _calibration_warnings({"settled": True, "rounds": [{}], "predictive_check": near})
    err = capsys.readouterr().err
    assert "may be chance" in err and "lacks something" not in err
    # a posterior at its prior's bound (a record without fluctuation: torque_std at 0.01)
    _calibration_warnings({"settled": True, "rounds": [{}], "predictive_check": check[:1],
                           "posterior": {"torque_std": {"q025": 0.0101, "q975": 0.0168},
                                         "a0": {"q025": 4600.0, "q975": 4800.0}},
                           "prior": {"torque_std": {"lower": 0.01, "upper": 0.3, "law": "log-uniform"},
                                     "a0": {"lower": 2000.0, "upper": 9000.0, "law": "uniform"}}})
    err = capsys.readouterr().err
    assert "torque_std's posterior reaches its prior's bound 0.01" in err and "a0" not in err


def test_rayleigh_damping_sets_every_modes_ratio_in_the_runs_and_in_model_toml():
    from stickslip.config.parse import parse_config
    from stickslip.config.write import replace
    from stickslip.errors import StickslipError
    from stickslip.identify.calibration_result import structure_at
    from stickslip.model.random_structure import rayleigh_ratios, scaled_batch

    assert rayleigh_ratios(2.0, 0.04, 0.01) == pytest.approx(0.04 / 4 + 0.01)  # alpha/2w + beta w/2
    assert rayleigh_ratios(1e4, 0.0, 1.0) == 0.95  # held below critical
    config = parse_config("[model]\nmodes = 12\n")
    alpha, beta = 0.02, 3e-3
    batch = scaled_batch(config.modal_model(), np.array([1.2]), np.array([1.0]),
                         rayleigh=(np.array([alpha]), np.array([beta])))
    omega = batch.omega[0]
    np.testing.assert_allclose(batch.damping_ratio[0], alpha / (2 * omega) + beta * omega / 2,
                               rtol=1e-12)
    values = {"stiffness_scale": 1.2, "rayleigh_alpha": alpha, "rayleigh_beta": beta}
    written = structure_at(config, values)["model"]["damping_ratios"]
    assert len(written) == 12  # every retained mode's ratio, not the config's rule
    again = replace(config, **structure_at(config, values)).modal_model()  # MODEL.toml's string
    np.testing.assert_allclose(again.damping_ratio, batch.damping_ratio[0], rtol=1e-12)
    np.testing.assert_allclose(again.omega, omega, rtol=1e-10)
    bit = {k: getattr(config.bit, k) for k in ("a0", "a2", "a3", "g1", "g2")}
    w1 = float(config.modal_model().omega[0])
    prior = default_prior("hysteretic", bit, structure=("rayleigh",), omega_1=w1)
    i, j = prior.names.index("rayleigh_alpha"), prior.names.index("rayleigh_beta")
    # each part gives the first mode 1e-4 to 0.05 of critical damping at its bounds
    assert prior.lower[i] / (2 * w1) == pytest.approx(1e-4) and prior.upper[j] * w1 / 2 == pytest.approx(0.05)
    with pytest.raises(StickslipError, match="structure must name one of them"):
        Calibration(config, structure=("damping", "rayleigh"))._check()


def test_a_calibrated_strings_campaign_draws_each_realizations_structure(tmp_path):
    """MODEL.toml holds the posterior medians of the string; each realization scales it by its
    own draw over those medians (the posterior predictive), not the medians for all."""
    import pandas as pd
    import xarray as xr

    from stickslip.campaign.runner import Campaign

    law = {"a0": 4705.8, "a1": 8105.7, "a2": 4.02, "a3": 4.0, "g1": 1.95, "g2": 3e-3,
           "torque_std": 1e-4, "torque_correlation_time": 0.5}
    table = pd.DataFrame([{**law, "stiffness_scale": s, "rayleigh_alpha": 0.02, "rayleigh_beta": b}
                          for s, b in ((1.0, 2e-3), (2.0, 2e-3), (2.0, 2e-3))])
    table.to_csv(tmp_path / "m.posterior.csv", index=False)
    text = ("[simulation]\nduration = 40.0\n[uncertainty.posterior]\nsamples = \"m.posterior.csv\"\n")
    (tmp_path / "m.toml").write_text(text)
    config = load_config(tmp_path / "m.toml")
    Campaign(config, tmp_path / "p.zarr", samples=12, seed=3, n_jobs=1, progress=False).run()
    with xr.open_zarr(tmp_path / "p.zarr") as ds:
        period, drawn = ds.period.values, ds.stiffness_scale.values
        assert ds.rayleigh_beta.attrs["units"] == "s" and set(ds.rayleigh_beta.values) == {2e-3}
        assert set(ds.torque_std.values) == {1e-4} and ds.torque_correlation_time.attrs["units"] == "s"
    # the median row (2.0) runs the config's string; the row at 1.0 one half as stiff: its
    # stick-slip period is longer (sqrt(2) on the string's first mode, more with the law)
    groups = np.unique(np.round(period, 1))
    assert groups.size == 2 and groups[1] / groups[0] > 1.2, period
    # the store keeps each realization's draw: the softer string's are the longer periods
    assert set(drawn) == {1.0, 2.0} and period[drawn == 1.0].min() > period[drawn == 2.0].max()
    # a changed chunk of a draw is recomputed on the rerun (its checksum is in the marker)
    import zarr

    zarr.open_group(str(tmp_path / "p.zarr"), mode="r+")["stiffness_scale"][0] = 7.0
    again = Campaign(config, tmp_path / "p.zarr", samples=12, seed=3, n_jobs=1, progress=False).run()
    assert any("stiffness_scale" in line for line in again["repaired"]), again["repaired"]
    with xr.open_zarr(tmp_path / "p.zarr") as ds:
        np.testing.assert_array_equal(ds.stiffness_scale.values, drawn)
    # under a PI drive every realization runs MODEL.toml's string: no string draws are kept
    (tmp_path / "pi.toml").write_text(text.replace("40.0", "10.0") + '[top_drive]\nmodel = "pi"\n'
                                      "inertia = 2900.0\nkp = 38000.0\nki = 100000.0\n")
    with pytest.warns(UserWarning, match=r"with a PI top drive every realization runs the config's "
                                         r"string; the posterior table's stiffness_scale, rayleigh_alpha"):
        Campaign(load_config(tmp_path / "pi.toml"), tmp_path / "pi.zarr", samples=2, seed=3, n_jobs=1,
                 progress=False).run()
    with xr.open_zarr(tmp_path / "pi.zarr") as ds:
        assert "torque_std" in ds and not {"stiffness_scale", "rayleigh_alpha"} & set(ds.variables)
    with pytest.raises(StickslipError, match=r"columns rayleigh_alpha and rayleigh_beta come together"):
        PosteriorBitModel("hysteretic", table.drop(columns="rayleigh_beta"), "s.csv")
    bad = table.copy()
    bad.loc[1, "stiffness_scale"] = -1.0
    with pytest.raises(StickslipError, match=r"s.csv: column stiffness_scale, data row 2: -1 must be > 0"):
        PosteriorBitModel("hysteretic", bad, "s.csv")
    (tmp_path / "mud.toml").write_text(text + "[operation]\nmud_damping = 0.2\n")  # refused at once
    with pytest.raises(StickslipError, match=r"samples draw the string \(stiffness_scale, rayleigh_alpha, "
                                             r"rayleigh_beta\), which cannot run with \[operation\] mud_damping"):
        Campaign(load_config(tmp_path / "mud.toml"), tmp_path / "mud.zarr", samples=2, seed=3,
                 n_jobs=1, progress=False).run()
    from stickslip.campaign.batches import posterior_structure

    for mud, refused in ((0.0, False), (0.3, True)):  # a column of zeros draws no mud damping
        drawn = PosteriorBitModel("hysteretic", table.assign(mud_damping=mud), "s.csv")
        if refused:
            with pytest.raises(StickslipError, match="which cannot run with its mud_damping column"):
                posterior_structure(config, drawn)
        else:
            assert posterior_structure(config, drawn) == ("stiffness_scale", "rayleigh_alpha", "rayleigh_beta")
    from stickslip.identify.calibration import Calibration

    with pytest.raises(StickslipError, match=r"structure must not be calibrated with \[operation\] mud_damping"):
        Calibration(load_config(tmp_path / "mud.toml"), structure=("stiffness",))._check()
    with pytest.raises(StickslipError, match=r"mud_damping > 0 cannot run with \[uncertainty.shear_modulus\]"):
        parse_config("[operation]\nmud_damping = 0.2\n[uncertainty.shear_modulus]\nfield = \"lognormal\"\n"
                     "dispersion = 0.05\ncorrelation_length = 500.0\n", "f.toml")
    (tmp_path / "both.toml").write_text(text + "[uncertainty.shear_modulus]\nfield = \"lognormal\"\ndispersion = 0.05\n"
                                        "correlation_length = 500.0\n")
    with pytest.raises(StickslipError, match=r"samples draw the string \(stiffness_scale, "
                                             r"rayleigh_alpha, rayleigh_beta\); remove"):
        Campaign(load_config(tmp_path / "both.toml"), tmp_path / "q.zarr", samples=2, seed=3,
                 n_jobs=1, progress=False).run()


def test_the_posterior_structure_columns_are_the_calibrations_structural_parameters():
    from stickslip.identify.calibration import STRUCTURE, structure_names
    from stickslip.model.random_structure import POSTERIOR_STRUCTURE_COLUMNS

    assert set(structure_names(STRUCTURE)) - {"drive_kp"} == set(POSTERIOR_STRUCTURE_COLUMNS)


def test_calibrate_tries_rayleigh_damping_keeps_the_better_on_a_miss_and_pools_where_both_hold(
        monkeypatch, tmp_path):
    from pathlib import Path

    from stickslip.identify import damping_retry

    fits, notes = [], []

    class FakeCalibration:  # holds `outcome[structure]` of its record's 10 indicators
        names_ = ("a0", "a2", "a3", "g1g2", "torque_std", "torque_correlation_time")

        def __init__(self, config, *, structure=(), checkpoint=None, **options):
            from types import SimpleNamespace

            self.structure, self.checkpoint = tuple(structure), checkpoint
            self.result_ = SimpleNamespace(settled=True, pooled_rounds=1)

        def fit(self, record):
            fits.append((self.structure, Path(self.checkpoint).name))
            consistent = outcome[self.structure]
            self.rows = [{"indicator": f"i{k}", "verdict": "consistent" if k < consistent else
                          "below", "percentile": 50.0 if k < consistent else 0.0} for k in range(10)]
            return self

        def summary(self):
            return {"predictive_check": self.rows}

    monkeypatch.setattr("stickslip.identify.calibration.Calibration", FakeCalibration)
    first = FakeCalibration(None, checkpoint="x")
    outcome = {(): 9}
    first.fit(None)
    assert damping_retry.misses_own_record(first.summary())  # one miss at percentile 0: beyond chance
    first.rows[9]["percentile"] = 98.0
    assert not damping_retry.misses_own_record(first.summary())
    first.rows[9]["percentile"] = None  # "not available": beyond chance, not a TypeError
    assert damping_retry.misses_own_record(first.summary())
    fits.clear()
    for rayleigh, kept in ((9, "rayleigh"), (6, "config")):
        outcome = {(): 6, ("rayleigh",): rayleigh}
        keep = damping_retry.calibrate(None, None, note=notes.append,
                                       checkpoint=tmp_path / "m.rounds.npz")
        assert keep.damping_retry_ == {"structure": ["rayleigh"], "consistent_config_damping": "6 of 10",
                                       "consistent_rayleigh": f"{rayleigh} of 10", "kept": kept}
        assert (keep.structure == ("rayleigh",)) == (kept == "rayleigh")
        assert [fit.structure for fit in keep.fits_] == [(), ("rayleigh",)]
    assert fits == [((), "m.rounds.npz"), (("rayleigh",), "m.rounds.rayleigh.npz")] * 2  # own files
    assert "holds 6 of 10 of its own record's indicators: calibrating again" in notes[0]
    assert notes[1].endswith("it holds 9 of 10: kept the Rayleigh damping")
    assert notes[3].endswith("it holds 6 of 10: kept the config's damping")
    # a model that holds its record: Rayleigh tried too; pooled where it holds the record as well
    from types import SimpleNamespace

    monkeypatch.setattr(damping_retry, "pooled", lambda a, b: SimpleNamespace(parts=(a, b)))
    record = SimpleNamespace(bit_acceleration=SimpleNamespace(values=np.zeros(3)))
    for rayleigh, kept in ((10, "pooled"), (8, "config")):
        outcome = {(): 10, ("rayleigh",): rayleigh}
        keep = damping_retry.calibrate(None, record, note=notes.append, checkpoint="x")
        assert keep.damping_retry_["kept"] == kept and len(keep.fits_) == 2
        assert (getattr(keep, "parts", None) is not None) == (kept == "pooled")
    assert "to learn whether the record tells the two dampings apart" in notes[-4]
    assert "holds 10 of 10 too: the record does not tell the dampings apart" in notes[-3]
    assert notes[-1].endswith("it holds 8 of 10 (it misses the record): kept the config's damping")
    fits.clear()  # not with a PI drive (its campaign keeps the string at its medians)
    pi = SimpleNamespace(top_drive=SimpleNamespace(model="pi"))
    keep = damping_retry.calibrate(pi, record, note=notes.append, checkpoint="x")
    assert keep.damping_retry_["skipped"] == "PI top drive" and fits == [((), "x")]
    assert keep.damping_retry_["kept"] == "config" and "with a PI top drive the Rayleigh" in notes[-1]
    fits.clear()  # nor with mud damping (its modal matrix is the nominal string's)
    mud = SimpleNamespace(top_drive=SimpleNamespace(model="stiff"), effects={"mud_damping": 0.2})
    keep = damping_retry.calibrate(mud, record, note=notes.append, checkpoint="x")
    assert keep.damping_retry_["skipped"] == "mud damping" and fits == [((), "x")]
    assert "with mud damping the Rayleigh calibration is not tried" in notes[-1]
    outcome = {(): 6}  # not tried where its rounds would be too small for its 8 unknowns
    keep = damping_retry.calibrate(None, None, note=notes.append, simulations_per_round=134,
                                   checkpoint="x")
    assert keep.damping_retry_["kept"] == "config" and len(keep.fits_) == 1
    assert "needs --simulations-per-round >= 135 (got 134), so it is not tried" in notes[-1]
    assert notes[-1].endswith("although it misses the record")
    # no retry without it or with a structure of one's own
    assert damping_retry.calibrate(None, None, retry=False, checkpoint="x").fits_[0].structure == ()
    outcome = {("damping",): 6}
    assert damping_retry.calibrate(None, None, structure=("damping",), checkpoint="x").damping_retry_ is None


def _fake_fit(config, names, samples, simulated, measured, rounds):
    from types import SimpleNamespace

    from stickslip.identify.calibration import predictive_check_rows
    from stickslip.identify.calibration_result import CalibrationResult

    check = predictive_check_rows(simulated, measured)
    bit = {k: getattr(config.bit, k) for k in ("a0", "a2", "a3", "g1", "g2")}
    prior = default_prior("hysteretic", bit, structure=("rayleigh",) if len(names) > 6 else (),
                          omega_1=1.0)
    ident = {"parameters": {n: f"identified: {n}" for n in names}}
    result = CalibrationResult(
        config=config, names=names, samples=samples, posterior={}, identifiability=ident,
        prior=prior, start={}, rounds=rounds, simulations=100, wall_time_s=1.0, record_length=30.0,
        record_step=1, rate=100.0, sensor_noise={}, predictive_check=check, seed=1,
        held={"a1": 8105.7, "g1": 1.95})
    level = float(len(names) > 6)  # the series tell the two fits apart
    return SimpleNamespace(names_=names, samples_=samples, predictive_indicators_=simulated,
                           measured_indicators_=measured, predictive_check_=check, result_=result,
                           prior_=prior, identifiability_=ident, simulations_=90,
                           correlation_=np.corrcoef(prior.to_z(samples).T),
                           bit_acceleration_=np.zeros(10),
                           predictive_series_=(np.full((20, 5), level), np.full((20, 5), level)))


def test_pooled_damping_models_pool_draws_and_predictive_runs_and_keep_the_configs_damping(tmp_path):
    """Both dampings hold the record: half the draws each, the config's with empty Rayleigh
    cells; MODEL.toml's point string keeps the config's ratios, which those draws run with."""
    from stickslip.comparison.report import percentile_rank
    from stickslip.cycles.indicators import INDICATORS
    from stickslip.identify.damping_retry import pooled
    from stickslip.model.random_structure import rayleigh_ratios, scaled_batch

    config = parse_config("")
    rng = np.random.default_rng(4)
    law = ("a0", "a2", "a3", "g1g2", "torque_std", "torque_correlation_time")
    centre = np.array([4705.8, 4.02, 4.0, 0.006, 0.05, 0.5])
    first_x = centre * (1 + 0.01 * rng.standard_normal((400, 6)))
    second_x = np.column_stack([centre * (1.05 + 0.01 * rng.standard_normal((400, 6))),
                                rng.uniform(0.01, 0.02, 400), rng.uniform(1e-3, 2e-3, 400)])
    sim = [{k: rng.normal(m, 1.0, 50) for k in INDICATORS} for m in (0.0, 2.0)]
    measured = {k: 1.5 for k in INDICATORS}
    first = _fake_fit(config, law, first_x, sim[0], measured, [{"round": 0}])
    second = _fake_fit(config, law + ("rayleigh_alpha", "rayleigh_beta"), second_x, sim[1],
                       measured, [{"round": 0}, {"round": 1}])
    both = pooled(first, second)
    assert both.samples_.shape == (800, 8) and np.isnan(both.samples_[:400, 6:]).all()
    a0 = np.concatenate([first_x[:, 0], second_x[:, 0]])
    assert both.posterior_["a0"]["q025"] == pytest.approx(np.quantile(a0, 0.025), rel=1e-12)
    assert both.posterior_["rayleigh_beta"]["q975"] == pytest.approx(np.quantile(second_x[:, 7], 0.975))
    row = both.predictive_check_[0]
    runs = np.concatenate([sim[0][row["indicator"]], sim[1][row["indicator"]]])
    assert row["percentile"] == pytest.approx(percentile_rank(runs, 1.5))
    assert [r["damping"] for r in both.result_.rounds] == ["config", "rayleigh", "rayleigh"]
    assert both.result_.simulations == 200 and both.simulations_ == 180
    np.testing.assert_array_equal(both.predictive_series_[0][:4, 0], [0, 1, 0, 1])  # alternate
    # identifiability of the pooled draws (the law's), Rayleigh's of its half
    z = np.vstack([first.prior_.to_z(first_x), second.prior_.to_z(second_x)[:, :6]])
    stated = both.result_.identifiability["posterior_correlation"]["a0"]["a2"]
    assert stated == pytest.approx(np.corrcoef(z[:, 0], z[:, 1])[0, 1], rel=1e-9)
    assert stated > 0.5  # the halves' offset: far from either half's own (about 0)
    rayleigh = both.result_.identifiability["posterior_correlation"]["rayleigh_alpha"]
    assert list(rayleigh) == list(second.names_) and rayleigh["a0"] == second.correlation_[6, 0]
    assert both.correlation_.shape == (8, 8) and both.correlation_[0, 1] == pytest.approx(stated)
    assert both.result_.identifiability["parameters"]["rayleigh_alpha"].endswith(
        "(the Rayleigh half of the draws)")
    both.result_.posterior = both.posterior_
    model, samples = both.result_.write_model(tmp_path / "m.toml")
    table = __import__("pandas").read_csv(samples)
    assert table.rayleigh_alpha.isna().sum() == 400 and table.rayleigh_beta.notna().sum() == 400
    assert load_config(model).model.damping_ratios == config.model.damping_ratios
    drawn = PosteriorBitModel("hysteretic", table, "m.posterior.csv")
    assert np.isnan(drawn.values[:400, drawn.columns.index("rayleigh_alpha")]).all()
    modal = config.modal_model()
    alpha, beta = np.array([np.nan, 0.015]), np.array([np.nan, 1.5e-3])
    batch = scaled_batch(modal, np.ones(2), np.ones(2), rayleigh=(alpha, beta))
    np.testing.assert_array_equal(batch.damping_ratio[0], modal.damping_ratio)
    np.testing.assert_allclose(batch.damping_ratio[1], rayleigh_ratios(modal.omega, 0.015, 1.5e-3))
    table.loc[3, "rayleigh_beta"] = 1e-3
    with pytest.raises(StickslipError, match=r"data row 4: rayleigh_alpha and rayleigh_beta are "
                                             r"empty together"):
        PosteriorBitModel("hysteretic", table, "m.posterior.csv")
    table.loc[3, "rayleigh_alpha"] = 0.01
    empty = table.copy()
    empty.loc[5, "a0"] = np.nan
    with pytest.raises(StickslipError, match=r"column a0, data row 6: the cell is empty"):
        PosteriorBitModel("hysteretic", empty, "m.posterior.csv")
    with pytest.raises(StickslipError, match=r"column torque_std holds booleans"):
        PosteriorBitModel("hysteretic", table.assign(torque_std=True), "m.posterior.csv")
    table = table.astype({"rayleigh_alpha": object})  # as read from a file with a text cell
    table.loc[3, "rayleigh_alpha"] = "x"
    with pytest.raises(StickslipError, match=r"column rayleigh_alpha, data row 4: 'x' is not a finite"):
        PosteriorBitModel("hysteretic", table, "m.posterior.csv")


def test_a_posterior_table_reads_spaced_headers_and_trailing_commas_and_refuses_a_repeated_name(tmp_path):
    from stickslip.stochastic.posterior import read_posterior_table

    law = "a0,a1,a2,a3,g1,g2,torque_std,torque_correlation_time,rayleigh_alpha,rayleigh_beta"
    rows = ["4705.8,8105.7,4.02,4.0,1.95,0.003,0.05,0.5,,", "4705.8,8105.7,4.02,4.0,1.95,0.003,0.05,0.5,0,0.002"]
    (tmp_path / "a.csv").write_text(law.replace(",", ", ") + "\n" + "\n".join(r + "," for r in rows) + "\n")
    table = read_posterior_table(tmp_path / "a.csv")
    assert list(table.columns) == law.split(",") and table.a0.tolist() == [4705.8, 4705.8]
    drawn = PosteriorBitModel("hysteretic", table, "a.csv")  # alpha 0: beta's part alone
    assert drawn.values[1, drawn.columns.index("rayleigh_beta")] == 0.002
    (tmp_path / "b.csv").write_text(law.replace("rayleigh_beta", "rayleigh_alpha") + "\n" + rows[1] + "\n")
    with pytest.raises(StickslipError, match=r"b.csv: column 'rayleigh_alpha' appears 2 times in the header"):
        read_posterior_table(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text(law + ",,\n" + rows[1] + ",,\n" + rows[1] + ",99\n")
    with pytest.raises(StickslipError, match=r"c.csv: data row 2 has more values than the header's 10"):
        read_posterior_table(tmp_path / "c.csv")  # pandas would drop the 99
    (tmp_path / "d.csv").write_text(law + ",,\n" + rows[1] + ",,\n")
    assert read_posterior_table(tmp_path / "d.csv").shape == (1, 10)  # trailing commas: empty
    (tmp_path / "e.csv").write_text(law.replace(",g1,", ",,") + "\n" + rows[1] + "\n")
    with pytest.raises(StickslipError, match=r"e.csv: header column 5 has no name"):
        read_posterior_table(tmp_path / "e.csv")
    with pytest.raises(StickslipError, match=r"column rayleigh_beta holds booleans"):
        PosteriorBitModel("hysteretic", table.assign(rayleigh_beta=True), "a.csv")
    with pytest.raises(StickslipError, match=r"data row 2: rayleigh_alpha and rayleigh_beta are both 0"):
        PosteriorBitModel("hysteretic", table.assign(rayleigh_beta=[np.nan, 0.0]), "a.csv")
    with pytest.raises(StickslipError, match=r"a.csv: column viscous, data row 2: -100 must be a "
                                             r"number >= 0 N m s/rad"):  # (each run failed on it)
        PosteriorBitModel("hysteretic", table.assign(viscous=[0.0, -100.0]), "a.csv")
    with pytest.raises(StickslipError, match=r"columns damping_ratio_1 and rayleigh_alpha, "
                                             r"rayleigh_beta both set the first mode's damping"):
        PosteriorBitModel("hysteretic", table.assign(damping_ratio_1=0.01), "a.csv")
    with pytest.warns(UserWarning, match=r"a.csv: column\(s\) stiffnes_scale are not read"):
        PosteriorBitModel("hysteretic", table.assign(stiffnes_scale=3.0), "a.csv")
