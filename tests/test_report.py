import json
import re

import numpy as np

import pytest

from stickslip.campaign.runner import Campaign
from stickslip.campaign.store import open_store
from stickslip.config.parse import parse_config
from stickslip.records.read import record_from_arrays
from stickslip.reference import make_record
from stickslip.comparison.report import CampaignData, build_report, compare
from stickslip.cycles.indicators import indicators
from stickslip.errors import StickslipError

MODEL = """
[simulation]
duration = 60.0
[uncertainty.torque_factor]
dispersion = 0.08
correlation_length = 0.5
"""


@pytest.fixture(scope="module")
def record():
    """A record of the model (the reference recipe: seed's hysteretic law, 8 % torque
    fluctuation, sensor noise), 200 s at 50 Hz."""
    frame = make_record(duration=200.0, seed=99)
    return record_from_arrays(frame.time.values, frame.bit_speed.values, frame.bit_torque.values,
                              frame.top_speed.values, source="model record")


def campaign(tmp_path_factory, text, name, samples=40):
    store = tmp_path_factory.mktemp(name) / "c.zarr"
    Campaign(parse_config(text, name), store, samples=samples, seed=5, batch_size=10, n_jobs=2,
             progress=False).run()
    return store


@pytest.fixture(scope="module")
def right(tmp_path_factory):
    return campaign(tmp_path_factory, MODEL, "right")


@pytest.fixture(scope="module")
def wrong(tmp_path_factory):
    return campaign(tmp_path_factory, MODEL + "[bit]\na0 = 3294.06\n", "wrong")  # 30 % low


def verdicts(store, record):
    with open_store(store) as ds:
        result = compare(CampaignData(ds), record)
    return {r["indicator"]: r["verdict"] for r in result["indicators"]}, result


def test_the_generating_model_covers_its_record(right, record):
    v, result = verdicts(right, record)
    key = ("period", "speed_max", "stick_fraction", "torque_mean", "breakaway_torque", "speed_mean")
    assert all(v[k] == "consistent" for k in key), v
    assert result["coverage"]["speed_mean"] > 0.8 and result["coverage"]["torque_mean"] > 0.8
    assert result["swa_distance_relative"] < 0.05


def test_a_clearly_wrong_a0_is_found_out(wrong, record):
    v, result = verdicts(wrong, record)
    assert v["torque_mean"] == "measured above the simulated 95 % band"
    assert sum(x != "consistent" for x in v.values()) >= 3, v
    assert result["swa_distance_relative"] > 0.2


def test_report_builds_with_figures_and_its_table_matches_the_indicators(right, record, tmp_path):
    index = build_report(right, record, tmp_path / "rep")
    html = index.read_text()
    for name in ("time", "torque_speed", "cycles", "speed_compare", "histograms", "convergence"):
        png = tmp_path / "rep" / f"{name}.png"
        assert png.stat().st_size > 10_000, name  # a real figure, not an empty canvas
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert html.count("data:image/png;base64,") == 6  # self-contained
    # the measured numbers in the table are those of the indicator functions
    t, w, q = record.time.values, record.bit_speed.values, record.bit_torque.values
    ind = indicators(t, w, q, 12.57, transient=t[0])
    payload = json.loads((tmp_path / "rep" / "comparison.json").read_text())
    for row in payload["indicators"]:
        assert row["measured"] == pytest.approx(float(ind[row["indicator"]][0]), rel=1e-12)
        assert f"<td>{row['measured']:.4g}</td>" in html
    assert re.search(r"\d+ of 10</b>\s+indicators are consistent", html)


def test_the_convergence_figure_of_a_campaign_without_cycles(tmp_path):
    """No indicator with two finite values (no realization in stick-slip): a figure that says so,
    written or returned, as with indicators."""
    from stickslip.cycles.indicators import plot_convergence

    fig = plot_convergence({}, None)
    assert "nothing converges" in fig.axes[0].texts[0].get_text()
    assert plot_convergence({}, tmp_path / "c.png") is not None and (tmp_path / "c.png").is_file()


@pytest.fixture(scope="module")
def filtered_record():
    """The model's record seen through a 1 Hz zero-phase low-pass: its stops rounded into
    dips below zero (speed_min -0.28 rad/s against -0.11 raw) and its breakaway peaks cut."""
    from stickslip.records.sensor import low_pass

    frame = make_record(duration=200.0, seed=99)
    w, q = (low_pass(frame[k].values, 50.0, 1.0) for k in ("bit_speed", "bit_torque"))
    return record_from_arrays(frame.time.values, w, q, frame.top_speed.values, source="filtered")


def test_a_filtered_record_is_matched_only_through_its_sensor_model(right, filtered_record,
                                                                     tmp_path_factory):
    raw, _ = verdicts(right, filtered_record)
    assert raw["speed_min"] == "measured below the simulated 95 % band", raw
    seen = campaign(tmp_path_factory, MODEL + "[sensor]\ncutoff = 1.0\n", "sensor")
    v, result = verdicts(seen, filtered_record)
    assert result["sensor_low_pass_hz"] == 1.0
    key = ("period", "speed_max", "speed_min", "stick_fraction", "torque_mean", "breakaway_torque")
    assert all(v[k] == "consistent" for k in key), v


def test_the_time_figure_shows_the_simulations_as_the_sensors_see_them(tmp_path_factory):
    from stickslip.comparison.report import _time_envelopes

    seen = campaign(tmp_path_factory, MODEL + "[sensor]\ncutoff = 1.0\n", "sensor_time", samples=20)
    with open_store(seen) as ds:
        data = CampaignData(ds)
    raw_speed, _, raw_label = _time_envelopes(data)
    assert raw_label == "" and raw_speed is data.speed_envelope  # before the sensors: the store's
    data.add_sensor_noise(0.0, 0.0)
    speed, torque, label = _time_envelopes(data)
    assert "1 Hz sensor, 20 realizations" in label
    # the low-pass rounds each stop into a dip below zero that the raw envelope never has
    assert np.nanmin(speed[0]) < np.nanmin(data.speed_envelope[0]) - 0.1
    assert np.nanmax(torque[-1]) < np.nanmax(data.torque_envelope[-1])  # the breakaway peaks cut
    # a record sampled too slowly for the config's filter is refused, naming both
    frame = make_record(duration=200.0, seed=99)
    slow = record_from_arrays(frame.time.values[::25], frame.bit_speed.values[::25],
                              frame.bit_torque.values[::25], source="slow.csv")  # 2 Hz
    with open_store(seen) as ds:
        with pytest.raises(StickslipError, match=r"^campaign config: \[sensor\] cutoff must be below "
                           r"0.4 x the sampling rate of slow.csv \(0.8 Hz\), got 1 Hz$"):
            compare(CampaignData(ds), slow)


def test_the_verdict_follows_the_printed_band_and_the_percentile_inverts_np_quantile():
    from stickslip.comparison.report import percentile_rank, verdict

    rng = np.random.default_rng(3)
    # the fuzz case: 8 realizations, the measured value above the printed 97.5 % quantile and
    # below the largest realization (a rank percentile of 87.5 had called it consistent)
    sims = np.arange(8.0)
    q975 = np.quantile(sims, 0.975)
    assert verdict(percentile_rank(sims, 0.5 * (q975 + 7.0))) == "measured above the simulated 95 % band"
    for n in (1, 2, 3, 8, 40, 1000):
        for trial in range(300):
            values = rng.normal(size=n)
            if trial % 3 == 0:
                values = np.round(values, 1)  # ties
            lo, hi = np.quantile(values, [0.025, 0.975])
            for x in (rng.normal() * 1.5, lo, hi, values[rng.integers(n)], hi + 1e-6, lo - 1e-6):
                inside = lo <= x <= hi
                p = percentile_rank(values, x)
                assert (verdict(p) == "consistent") == inside, (n, x, lo, hi, p)
                if 0 < p < 100 and not np.any(values == x):
                    assert np.quantile(values, p / 100) == pytest.approx(x, rel=1e-9, abs=1e-12)


def test_with_discrepancy_is_the_median_and_gap_plus_the_differences_of_two_draws():
    from stickslip.comparison.report import with_discrepancy

    sim = np.random.default_rng(0).normal(10.0, 2.0, 401)
    moved = with_discrepancy(sim, 3.0, records=1)
    pairs = [np.median(sim) + 3.0 + a - b for i, a in enumerate(sim) for j, b in enumerate(sim) if i != j]
    assert np.sort(moved) == pytest.approx(np.sort(pairs), rel=1e-12)
    # for a normal indicator: the median moved by the gap, the spread sqrt(2) times the model's
    spread = lambda x: np.subtract(*np.quantile(x, [0.975, 0.025]))
    assert np.median(moved) == pytest.approx(np.median(sim) + 3.0, abs=0.05)
    assert spread(moved) / spread(sim) == pytest.approx(np.sqrt(2.0), rel=0.05)
    # measured on more records, the gap is known better: the spread tends to the model's own
    assert spread(with_discrepancy(sim, 3.0, records=4)) / spread(sim) == pytest.approx(
        np.sqrt(1.25), rel=0.03)
    assert spread(with_discrepancy(sim, 3.0, records=100)) / spread(sim) == pytest.approx(
        np.sqrt(1.01), rel=0.03)
    # held to the indicator's domain
    assert with_discrepancy(sim / 20.0, 0.6, 1, domain=(0.0, 1.0)).max() == 1.0


@pytest.mark.parametrize("records", [1, 3])
@pytest.mark.parametrize("draw", ["normal", "lognormal", "exponential", "bimodal"])
def test_a_band_moved_by_a_measured_gap_holds_95_percent_of_new_records_whatever_its_shape(
        draw, records, monkeypatch):
    """Kennedy and O'Hagan's model with a constant discrepancy: the model's draws X, the truth's
    records delta + X. The band from the gap measured on ``records`` calibration records (the
    mean of their gaps) holds a new record in 95 % of trials for skewed and bimodal indicators
    too (a sqrt(2) stretch about the median held the lognormal's in 76 %, no widening 69-82 %)."""
    import stickslip.comparison.report as report
    from stickslip.comparison.report import percentile_rank, verdict, with_discrepancy

    monkeypatch.setattr(report, "MAX_PAIRS", 20_000)  # drawn pairs for records > 1: fast enough
    rng = np.random.default_rng(7)
    make = {"normal": lambda k: rng.normal(0.0, 1.0, k),
            "lognormal": lambda k: rng.lognormal(0.0, 1.0, k),
            "exponential": lambda k: rng.exponential(1.0, k),
            "bimodal": lambda k: np.where(rng.random(k) < 0.85, rng.normal(0, 1, k), rng.normal(6, 1, k))}[draw]
    trials, held, delta = 1500, 0, 2.5
    for _ in range(trials):
        sim = make(150)
        calibration, new = delta + make(records), delta + make(1)[0]
        gap = float(np.mean(calibration)) - np.median(sim)
        held += verdict(percentile_rank(with_discrepancy(sim, gap, records), new)) == "consistent"
    # 95 % within 3.5 binomial standard deviations of 1500 trials (0.56 %); seeds 0-7 gave
    # 93.6-95.9 % for one record
    assert 0.93 <= held / trials <= 0.97, held / trials


def test_a_gap_measured_on_one_record_makes_bands_that_hold_another(wrong):
    """The wrong model (a0 30 % low) misses a new record's torque_mean; with the gap measured on
    a calibration record of the same truth (another seed) as its [discrepancy], the band holds
    the new record, the row keeps the model's own verdict, and the report names the gap."""
    from stickslip.comparison.report import discrepancy_lines

    def record_of(seed):
        frame = make_record(duration=200.0, seed=seed)
        return record_from_arrays(frame.time.values, frame.bit_speed.values,
                                  frame.bit_torque.values, frame.top_speed.values, source=f"s{seed}")

    with open_store(wrong) as ds:
        data = CampaignData(ds)
    calibration = compare(data, record_of(3), discrepancy=False)["indicators"]
    assert not calibration[0].get("discrepancy") and "model_verdict" not in calibration[0]
    data.discrepancy = {"records": 1, **{r["indicator"]: r["measured"] - r["simulated_median"]
                                         for r in calibration}}
    new = record_of(99)
    own = {r["indicator"]: r for r in compare(data, new, discrepancy=False)["indicators"]}
    moved = compare(data, new)
    rows = {r["indicator"]: r for r in moved["indicators"]}
    assert own["torque_mean"]["verdict"] == "measured above the simulated 95 % band"
    assert rows["torque_mean"]["verdict"] == "consistent"
    assert rows["torque_mean"]["model_verdict"] == own["torque_mean"]["verdict"]
    assert rows["torque_mean"]["model_median"] == own["torque_mean"]["simulated_median"]
    assert moved["discrepancy"]["torque_mean"] == data.discrepancy["torque_mean"]
    assert any(line.startswith("torque_mean: the model's own band") for line in
               discrepancy_lines(moved["indicators"]))
    # the calibration record itself is compared with the model's own bands
    from stickslip.records.read import record_fingerprint

    calibration_record = record_of(3)
    data.discrepancy["record"] = record_fingerprint(calibration_record)
    assert compare(data, new)["discrepancy"] and not compare(data, new)["discrepancy_not_applied"]
    same = compare(data, calibration_record)
    assert not same["discrepancy"] and "the one calibrate measured" in same["discrepancy_not_applied"]
    assert [r["verdict"] for r in same["indicators"]] == [r["verdict"] for r in calibration]
    # a gap measured at another top speed is not applied: the gap there is not known
    data.discrepancy["top_speed"] = 1.5 * data.omega
    other = compare(data, new)
    assert not other["discrepancy"] and "at a top speed of" in other["discrepancy_not_applied"]
    assert [r["verdict"] for r in other["indicators"]] == [own[r["indicator"]]["verdict"]
                                                           for r in other["indicators"]]
    data.discrepancy["top_speed"] = 1.05 * data.omega
    assert compare(data, new)["discrepancy"]
    # a record that shares most of its time with the calibration span of the same file is in-sample
    t0, t1 = float(new.time.values[0]), float(new.time.values[-1])
    data.discrepancy.update(record_file="s99", record_span=[t0 + 0.3 * (t1 - t0), t1 + 50.0])
    overlapping = compare(data, new)
    assert not overlapping["discrepancy"] and "shares 70 % of its time" in overlapping["discrepancy_not_applied"]
    data.discrepancy["record_span"] = [t1 + 1.0, t1 + 100.0]  # a later window of the file
    assert compare(data, new)["discrepancy"]


def test_discrepancy_lines_say_what_each_band_does_and_skip_what_is_not_available():
    from stickslip.comparison.report import discrepancy_lines

    row = {"indicator": "stick_fraction", "unit": "1", "measured": 0.27, "discrepancy": 0.011,
           "model_q025": 0.284, "model_q975": 0.322, "model_verdict": "measured below the simulated 95 % band",
           "simulated_q025": 0.285, "simulated_q975": 0.339,
           "verdict": "measured below the simulated 95 % band"}
    assert discrepancy_lines([row])[0].endswith("[0.285, 0.339] misses it too")
    assert discrepancy_lines([{**row, "verdict": "consistent", "simulated_q025": 0.2}])[0].endswith("holds it")
    # as read back from comparison.json: NaN is null
    gone = {**row, "measured": None, "model_q025": None, "model_q975": None,
            "model_verdict": "not available", "verdict": "not available"}
    assert discrepancy_lines([gone, {**row, "model_verdict": "consistent"}]) == []
    assert "n/a" in discrepancy_lines([{**row, "simulated_q975": None}])[0]
    # a record just outside an edge is printed apart from it
    close = discrepancy_lines([{**row, "measured": 0.28399, "model_q025": 0.284012}])[0]
    assert "misses the record (0.28399)" in close and "[0.28401," in close


def test_a_record_on_the_band_edge_up_to_rounding_is_inside():
    """Periods are multiples of the sampling step; the record's and the simulations' differ by
    rounding (2.88 as 2.8799999999999955 and 2.8799999999999386, found on an aluminium well)."""
    from stickslip.comparison.report import percentile_rank, verdict

    sim = np.round(np.random.default_rng(2).normal(2.84, 0.02, 200) / 0.02) * 0.02
    edge = np.quantile(sim, 0.975)
    sim = np.where(sim == edge, edge - 6e-14, sim)
    assert verdict(percentile_rank(sim, edge)) == "consistent"
    assert verdict(percentile_rank(sim, edge + 1e-6)) != "consistent"  # a real difference is not a tie


def test_bands_of_few_realizations_are_warned_of(wrong):
    frame = make_record(duration=200.0, seed=5)
    record = record_from_arrays(frame.time.values, frame.bit_speed.values, frame.bit_torque.values,
                                frame.top_speed.values, source="s5")
    with open_store(wrong) as ds:
        data = CampaignData(ds)
    data.noise = (0.05, 30.0)  # as if seen through the sensors already: the indicators are kept
    data.indicators["period"] = data.indicators["period"][:5]
    data.indicators["stick_fraction"] = data.indicators["stick_fraction"][:7]
    with pytest.warns(UserWarning, match=r"the bands of period, stick_fraction rest on 5-7 of the campaign's \d+ realizations; the others"):
        compare(data, record)


def test_a_record_with_its_torque_sign_flipped_is_refused_as_identify_refuses_it(right, record):
    flipped = record.copy()
    flipped["bit_torque"] = -record.bit_torque
    with open_store(right) as ds:
        with pytest.raises(StickslipError, match=r"model record: column 'bit_torque' has a "
                                                 r"slip-phase median of -\d+ N m; it must be > 0"):
            compare(CampaignData(ds), flipped)


def test_a_record_put_on_the_campaigns_rate_is_still_named_in_errors(right, record):
    fast = record_from_arrays(record.time.values[:2000] / 1000.0, record.bit_speed.values[:2000],
                              record.bit_torque.values[:2000], record.top_speed.values[:2000],
                              source="fast.csv")  # 50 kHz, 0.04 s
    with open_store(right) as ds:
        with pytest.raises(StickslipError, match=r"^fast.csv \(at the campaign's 50 Hz\): no stick-slip"):
            compare(CampaignData(ds), fast)


STEADY = """
[operation]
top_speed = 25.0
[simulation]
duration = 30.0
"""


def test_a_record_without_stick_slip_is_compared_on_its_occurrence(tmp_path_factory, tmp_path, record):
    """At 25 rad/s the field case rotates steadily: a steady record against a steady campaign is
    consistent on stick-slip's occurrence (the cycle indicators are not defined), and a
    stick-slip record against it is not (its outcome has probability 0 under the model)."""
    from stickslip.solver.scheme import simulate

    store = campaign(tmp_path_factory, STEADY, "steady", samples=8)
    config = parse_config(STEADY, "steady")
    run = simulate(config.modal_model(), config.bit.build(), top_speed=25.0, duration=30.0)
    steady = record_from_arrays(run.time.values, run.bit_speed.values, run.bit_torque.values,
                                np.full(run.time.size, 25.0), source="steady record")
    build_report(store, steady, tmp_path / "steady")  # figures and page without cycles
    result = json.loads((tmp_path / "steady" / "comparison.json").read_text())
    assert result["stick_slip"] == {"record": False, "simulated_share": 0.0, "verdict": "consistent"}
    assert "does not stick-slip" in (tmp_path / "steady" / "index.html").read_text()
    with open_store(store) as ds:
        sticking = compare(CampaignData(ds), record, omega=25.0)["stick_slip"]
    assert sticking["record"] is True and "probability below 2.5 %" in sticking["verdict"]
