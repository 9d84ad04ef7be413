import json

import numpy as np
import pytest

from stickslip.model.bitrock import hysteretic_law
from stickslip.cli import main
from stickslip.model.drillstring import field_case
from stickslip.identify.least_squares import LawIdentification
from stickslip.model.modal import modal_model
from stickslip.records.read import record_from_arrays
from stickslip.solver.scheme import simulate

from .test_records import RIG, RIG_MAP, needs_rig

TRUE = dict(a0=4705.80, a2=4.02, a3=4.00, g1=1.95, g2=3.00e-3)


@pytest.fixture(scope="module")
def simulated_record():
    """The field case with known parameters, recorded at 50 Hz with sensor noise."""
    ds = simulate(modal_model(field_case()), hysteretic_law(**TRUE), top_speed=12.57,
                  duration=200.0)
    rng = np.random.default_rng(7)
    keep = ds.time.values >= 20
    n = int(keep.sum())
    return record_from_arrays(ds.time.values[keep], ds.bit_speed.values[keep]
                              + 0.05 * rng.standard_normal(n),
                              ds.bit_torque.values[keep] + 30 * rng.standard_normal(n), 12.57)


def test_round_trip_hysteretic(simulated_record):
    ident = LawIdentification(law="hysteretic").fit(simulated_record)
    p = ident.parameters_
    for name in ("a0", "a2", "a3"):
        assert p[name] == pytest.approx(TRUE[name], rel=0.05), (name, p[name])
    # g2 a stays in tanh's linear range here: only the product is identified, and says so
    assert ident.kind_ == "hysteretic_linear" and "g1" not in p
    assert "only the product" in ident.identifiability_["g1"]
    assert p["g1g2"] == pytest.approx(TRUE["g1"] * TRUE["g2"], rel=0.2)
    assert p["a0"] == pytest.approx(TRUE["a0"], rel=0.01)
    # the law built for simulation reproduces the identified product
    assert ident.law_.g1 * ident.law_.g2 == pytest.approx(p["g1g2"])
    assert ident.per_cycle_["a0"].size >= 15
    lo, hi = ident.cycle_intervals_["a0"]
    assert lo < TRUE["a0"] * 1.02 and hi > TRUE["a0"] * 0.98


def test_a_negative_hysteresis_product_is_not_called_identified(simulated_record):
    # the seed's hysteresis term a0 g1 g2 a taken off twice: the torque falls as the bit speeds up
    rec = simulated_record
    product = TRUE["g1"] * TRUE["g2"]
    torque = rec.bit_torque.values - 2 * TRUE["a0"] * product * rec.bit_acceleration.values
    flipped = record_from_arrays(rec.time.values, rec.bit_speed.values, torque, 12.57)
    ident = LawIdentification(law="hysteretic").fit(flipped)
    assert ident.parameters_["g1g2"] == pytest.approx(-product, rel=0.3)
    assert ident.identifiability_["g1g2"].startswith("not physical: g1*g2 = -")
    assert ident.law_.g2 == 0.0


def test_saturating_hysteresis_is_identified_with_both_parameters():
    # with g2 large enough that tanh saturates, g1 and g2 are separately determined
    rng = np.random.default_rng(5)
    w = rng.uniform(1.0, 30.0, 4000)
    a = rng.uniform(-60, 60, 4000)
    law = hysteretic_law(g1=0.3, g2=0.08)
    torque = law.torque(w, a) + 20 * rng.standard_normal(4000)
    t = np.arange(4000) * 0.02
    from stickslip.cycles.segmentation import Segmentation

    rec = record_from_arrays(t, w, torque)
    rec["bit_acceleration"] = ("time", a)
    seg = Segmentation(starts=np.array([0, 2000, 4000 - 1]), stick_onsets=np.array([1999, 3998]),
                       stick=np.zeros(4000, bool), omega=12.57, rate=50.0, time=t)
    ident = LawIdentification(law="hysteretic", per_cycle=False).fit(rec, seg)
    assert ident.kind_ == "hysteretic"
    assert ident.parameters_["g1"] == pytest.approx(0.3, rel=0.05)
    assert ident.parameters_["g2"] == pytest.approx(0.08, rel=0.1)


def test_identify_cli_json(tmp_path, simulated_record):
    path = tmp_path / "rec.nc"
    simulated_record.drop_vars("bit_acceleration").to_netcdf(path)
    out = tmp_path / "id.json"
    assert main(["identify", str(path), "--law", "reversible", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["law"] == "reversible" and set(payload["parameters"]) == {"a0", "a1", "a2", "a3"}
    assert "held" in payload["identifiability"]["a1"]


def test_identify_notes_the_bias_of_a_large_torque_scatter_only(tmp_path, simulated_record, capsys):
    path = tmp_path / "rec.nc"
    simulated_record.drop_vars("bit_acceleration").to_netcdf(path)
    assert main(["identify", str(path), "--json", str(tmp_path / "a.json")]) == 0
    out = capsys.readouterr()
    assert "note:" not in out.err  # sensor noise 30 N m: 0.6 % of a0
    assert "cycles (95 % intervals)" in out.out
    factor = np.exp(0.08 * np.random.default_rng(3).standard_normal(simulated_record.time.size))
    scattered = simulated_record.drop_vars("bit_acceleration")
    scattered["bit_torque"] = scattered.bit_torque * factor
    scattered.to_netcdf(tmp_path / "scattered.nc")
    assert main(["identify", str(tmp_path / "scattered.nc"), "--json", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr()
    err = out.err
    assert "note: the torque scatters" in err and "calibrate" in err
    # a white factor: no correlated fluctuation to instrument against, the least squares'
    # intervals stay, and the result's line says they leave the bias out
    assert "instrumental intervals could not be made (the residuals show no correlated" in err
    assert "(least-squares 95 % intervals, which leave out the fluctuation's bias" in out.out
    scatter = float(err.split("scatters ")[1].split(" %")[0])
    assert 5 < scatter < 15  # about 8 % of a torque between a0 and 2 a0
    # the JSON carries the same caveat beside its intervals
    assert json.loads((tmp_path / "b.json").read_text())["intervals_caveat"].startswith("the torque scatters")
    assert json.loads((tmp_path / "a.json").read_text())["intervals_caveat"] == ""


@needs_rig
def test_rig_reversible_fit_is_plausible():
    from stickslip.records.read import load_record

    rec = load_record(RIG, mapping=RIG_MAP, speed_unit="rpm", start=30, end=48)
    ident = LawIdentification(law="reversible").fit(rec)
    p = ident.parameters_
    w = np.linspace(2, 20, 50)
    fitted = ident.law_.torque(w)
    # the rig's torque on bit spans 0.45-4 N m: the fitted curve stays in that range and
    # explains most of the slip-phase torque variance
    assert np.all((fitted > 0.3) & (fitted < 4.5)), fitted
    slip = rec.bit_speed.values > 2
    torque = rec.bit_torque.values[slip]
    residual = torque - ident.law_.torque(rec.bit_speed.values[slip])
    assert np.var(residual) < 0.9 * np.var(torque)
    assert p["a0"] > 0


def test_a_weakening_law_is_identified_on_its_own_branch(simulated_record):
    # the torque falls from rest (a2 < 0): the seed's hump (a2 >= 0) cannot follow it
    from stickslip.model.bitrock import ReversibleLaw

    truth = dict(a0=4705.8, a2=-0.08, a3=0.003)
    ds = simulate(modal_model(field_case()), ReversibleLaw(**truth), top_speed=12.57, duration=120.0)
    rng = np.random.default_rng(3)
    keep = ds.time.values >= 20
    n = int(keep.sum())
    record = record_from_arrays(ds.time.values[keep], ds.bit_speed.values[keep] + 0.05 * rng.standard_normal(n),
                                ds.bit_torque.values[keep] + 30 * rng.standard_normal(n), 12.57)
    ident = LawIdentification(law="reversible", per_cycle=False).fit(record)
    assert ident.branch_ == "weakening" and "weakening branch" in ident.identifiability_["a2"]
    p = ident.parameters_
    assert p["a0"] == pytest.approx(truth["a0"], rel=0.02)
    assert p["a2"] == pytest.approx(truth["a2"], rel=0.05) and p["a3"] == pytest.approx(truth["a3"], rel=0.1)
    sds = ident.branch_residual_std_
    assert sds["weakening"] < 0.9 * sds["hump"]
    # the seed's law keeps its hump
    seed = LawIdentification(law="reversible", per_cycle=False).fit(simulated_record)
    assert seed.branch_ == "hump" and seed.parameters_["a2"] > 0


def test_the_cycle_robust_covariance_matches_the_scatter_of_estimates_under_correlated_noise():
    # independent reference: the spread of ordinary least-squares estimates over many noise
    # draws, the noise an AR(1) (rho 0.95) within each of 40 clusters of 50 samples
    from stickslip.identify.least_squares import cluster_covariance

    rng = np.random.default_rng(11)
    n_clusters, size = 40, 50
    phase = np.repeat(rng.uniform(0, 2 * np.pi, n_clusters), size)  # a smooth regressor, as
    x = np.column_stack([np.ones(n_clusters * size),  # a speed is over a cycle
                         np.sin(phase + np.tile(np.linspace(0, np.pi, size), n_clusters))])
    clusters = np.repeat(np.arange(n_clusters), size)
    estimates, robust, independent = [], [], []
    for _ in range(400):
        e = np.empty(n_clusters * size)
        for c in range(n_clusters):
            z = rng.standard_normal(size)
            for k in range(1, size):
                z[k] = 0.95 * z[k - 1] + np.sqrt(1 - 0.95**2) * z[k]
            e[c * size:(c + 1) * size] = z
        y = x @ np.array([1.0, 2.0]) + e
        b, *_ = np.linalg.lstsq(x, y, rcond=None)
        r = x @ b - y
        iid = np.sum(r**2) / (r.size - 2) * np.linalg.inv(x.T @ x)
        estimates.append(b)
        independent.append(np.diag(iid))
        robust.append(np.diag(cluster_covariance(x, r, clusters, iid)))
    scatter = np.var(np.array(estimates), axis=0)
    assert np.mean(robust, axis=0) == pytest.approx(scatter, rel=0.25)
    assert np.all(np.mean(independent, axis=0) < 0.2 * scatter)  # what the intervals had used
    # too few clusters: the independent covariance is kept
    assert np.array_equal(cluster_covariance(x, r, clusters % 3, iid), iid)


def test_group_sums_are_np_add_at_to_the_bit():
    from stickslip.arrays import group_sums

    rng = np.random.default_rng(5)
    for n, k, groups in ((5000, 4, 120), (9, 2, 12), (1, 1, 1)):  # (a group without a row too)
        index = rng.integers(0, groups, n)  # unsorted: the order of the additions is the rows'
        values = rng.standard_normal((n, k)) * 10.0 ** rng.uniform(-8, 8, (n, 1))
        reference = np.zeros((groups, k))
        np.add.at(reference, index, values)
        assert group_sums(index, values, groups).tobytes() == reference.tobytes()


def test_a_saturating_fit_barely_better_than_the_linear_product_is_called_weak():
    from pathlib import Path

    from stickslip.records.read import load_record

    # the reference record (the seed's law, g2 a within tanh's linear range): a saturating
    # tanh fits 1 % better (g1 0.074 against the truth's 1.95); only the product is reported
    rec = load_record(Path(__file__).parents[1] / "data" / "field_reference_120rpm.csv")
    ident = LawIdentification(law="hysteretic", per_cycle=False).fit(rec)
    assert ident.interval_cycles_ >= 30
    assert ident.kind_ == "hysteretic_linear", ident.identifiability_
    assert "a saturating tanh fits almost as well as the linear product" in ident.identifiability_["g1"]
    lo, hi = ident.intervals_["g1g2"]
    assert lo < 1.95 * 3e-3 * 1.2 and hi > 1.95 * 3e-3 * 0.8
    best = LawIdentification(law="hysteretic", per_cycle=False, saturation_margin=1.0).fit(rec)
    assert best.kind_ == "hysteretic"  # kept where asked (calibrate's start), but called weak
    assert best.identifiability_["g1"].startswith("weakly identified: the linear product g1*g2")


def test_a_record_too_coarse_for_a_fit_is_refused_and_calibrate_starts_from_the_config(
        simulated_record):
    from stickslip.config.parse import parse_config
    from stickslip.cycles.segmentation import segment
    from stickslip.errors import StickslipError
    from stickslip.identify.calibration import Calibration

    r = simulated_record
    coarse = record_from_arrays(r.time.values[::25], r.bit_speed.values[::25],
                                r.bit_torque.values[::25], 12.57, source="coarse.csv")  # 2 Hz
    with pytest.raises(StickslipError, match=r"^coarse.csv: 1\d samples per median stick-slip "
                                             r"cycle \(.* s at 2 Hz\); a law's fit needs at least 30"):
        LawIdentification(law="hysteretic").fit(coarse)
    every_5th = record_from_arrays(r.time.values[::5], r.bit_speed.values[::5],
                                   r.bit_torque.values[::5], 12.57)  # 10 Hz: fitted
    assert LawIdentification(law="hysteretic", instruments=False).fit(every_5th).parameters_["a0"] > 0
    cal = Calibration(parse_config("[bit]\na0 = 4000.0\n", "c.toml"), progress=False)
    with pytest.warns(UserWarning, match=r"no least-squares start \(coarse.csv: .*the config's "
                                         r"\[bit\] values start"):
        start = cal._start(coarse, "hysteretic")
    assert start["a0"] == 4000.0 and start["g1g2"] == pytest.approx(1.95 * 3.0e-3)
    segment(coarse)  # the record itself is cut into cycles: only the fit is refused


def test_identify_says_when_a_record_looks_simulated_without_noise(tmp_path, capsys):
    from stickslip.config.parse import example_config_path

    record = tmp_path / "noiseless.csv"
    assert main(["simulate", str(example_config_path()), "--out", str(record), "--duration", "70"]) == 0
    assert main(["identify", str(record), "--json", str(tmp_path / "i.json")]) == 0
    out = capsys.readouterr()
    err = out.err
    assert "less than a sensor's noise: a record simulated without noise?" in err, err
    assert "(95 % intervals, too narrow on a record without noise: see the note)" in out.out
    summary = json.loads((tmp_path / "i.json").read_text())
    assert "the ratio a2/a3 is what such a record determines" in summary["intervals_caveat"]
