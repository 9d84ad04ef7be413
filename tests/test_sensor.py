"""The record's measurement model (``[sensor]``): a zero-phase Butterworth low-pass."""

import numpy as np
import pytest

from stickslip.config.parse import parse_config
from stickslip.errors import StickslipError
from stickslip.records.sensor import low_pass


@pytest.mark.parametrize("order", [2, 4])
def test_the_gain_is_butterworths_squared(order):
    # zero-phase: |H|^2 of the digital Butterworth (bilinear, prewarped at fc), analytic:
    # 1 / (1 + (tan(pi f / rate) / tan(pi fc / rate))^(2 order)); 1/2 at the cutoff
    rate, fc, t = 1000.0, 20.0, np.arange(20000) / 1000.0
    for f in (5.0, 20.0, 30.0):
        x = np.sin(2 * np.pi * f * t)
        y = low_pass(x, rate, fc, order)[5000:-5000]
        gain = np.sqrt(2.0) * np.std(y)
        warped = np.tan(np.pi * f / rate) / np.tan(np.pi * fc / rate)
        assert gain == pytest.approx(1.0 / (1.0 + warped ** (2 * order)), rel=1e-3)


def test_no_cutoff_no_change_and_failed_rows_stay_nan():
    x = np.vstack([np.linspace(0, 1, 500), np.full(500, np.nan)])
    assert np.array_equal(low_pass(x, 100.0, None), x, equal_nan=True)
    y = low_pass(x, 100.0, 10.0)
    assert np.all(np.isfinite(y[0])) and np.all(np.isnan(y[1]))


def test_bad_cutoffs_are_one_line_errors():
    with pytest.raises(StickslipError, match=r"\[sensor\] cutoff must be below half the sampling rate \(25 Hz\), got 30"):
        low_pass(np.zeros(100), 50.0, 30.0)
    with pytest.raises(StickslipError, match=r"\[sensor\] cutoff must be a number > 0 Hz, got -1"):
        parse_config("[sensor]\ncutoff = -1\n")
    with pytest.raises(StickslipError, match=r"^cfg: \[sensor\] cutoff must be below 0.4 x \[simulation\] output_rate \(20 Hz\), got 40 Hz$"):
        parse_config("[sensor]\ncutoff = 40.0\n", "cfg")
    with pytest.raises(StickslipError, match=r"\[sensor\] order must be an integer in 1..8, got 9"):
        parse_config("[sensor]\ncutoff = 4.0\norder = 9\n")


def test_the_sensor_table_round_trips_and_is_absent_by_default():
    from stickslip.config.write import replace, write_config

    assert "[sensor]" not in write_config(parse_config(""))
    config = replace(parse_config(""), sensor={"cutoff": 7.5})
    again = parse_config(config.text)
    assert again.sensor.cutoff == 7.5 and again.sensor.order == 4
    order_alone = parse_config(write_config(parse_config("[sensor]\norder = 2\n")))
    assert order_alone.sensor.cutoff is None and order_alone.sensor.order == 2


def test_a_bad_sensor_through_replace_names_the_config_and_the_table():
    from stickslip.config.write import replace

    with pytest.raises(StickslipError, match=r"^cfg: \[sensor\] order must be an integer in 1..8, got 0$"):
        replace(parse_config("", "cfg"), sensor={"cutoff": 5.0, "order": 0})


def test_replace_checks_the_whole_config_and_names_unknown_keys():
    from stickslip.config.write import replace

    with pytest.raises(StickslipError, match=r"^cfg: \[sensor\] cutoff must be below 0.4 x \[simulation\] output_rate \(20 Hz\), got 30 Hz$"):
        replace(parse_config("", "cfg"), sensor={"cutoff": 30.0})
    with pytest.raises(StickslipError, match=r"^cfg: \[sensor\] cutoff must be below 0.4 x \[simulation\] output_rate \(4 Hz\), got 15 Hz$"):
        replace(parse_config("[sensor]\ncutoff = 15.0\n", "cfg"), simulation={"output_rate": 10.0})
    with pytest.raises(StickslipError, match=r"^cfg: \[sensor\] has no key 'bogus'$"):
        replace(parse_config("", "cfg"), sensor={"cutoff": 5.0, "bogus": 1})


def test_the_filters_arguments_are_checked_in_one_line():
    x = np.sin(np.arange(2000) / 10.0)
    bad = [((x, 100.0, 0.0), r"cutoff must be a finite number > 0 Hz, got 0.0"),
           ((x, 100.0, "10"), r"cutoff must be a finite number > 0 Hz, got '10'"),
           ((x, np.inf, 10.0), r"sampling rate must be a finite number > 0 Hz, got inf"),
           ((x, 100.0, 10.0, 2.5), r"order must be an integer in 1..8, got 2.5"),
           ((x, 100.0, 10.0, True), r"order must be an integer in 1..8, got True"),
           ((x, 100.0, 1e-9), r"cutoff must be at least 1e-05 x the sampling rate \(0.001 Hz"),
           ((3.0, 100.0, 10.0), r"cutoff 10 Hz: a series must be an array over time, got a single value"),
           ((np.array([]), 100.0, 10.0), r"cutoff 10 Hz: a series of 0 samples is too short")]
    for args, message in bad:
        with pytest.raises(StickslipError, match=r"^\[sensor\] " + message):
            low_pass(*args)
    assert low_pass(np.empty((0, 100)), 100.0, 10.0).shape == (0, 100)
    with pytest.raises(StickslipError, match=r"order must be an integer in 1..8, got 4.0 \(a float\)"):
        parse_config("[sensor]\ncutoff = 10.0\norder = 4.0\n")


def test_a_cutoff_below_the_records_cycle_is_refused():
    """Below 2 x the stick-slip frequency the filter erases the cycle the comparison reads;
    below 1e-5 x the rate where the filter runs, the digital filter is not trusted (see
    test_the_filter_is_accurate_down_to_its_floor)."""
    from stickslip.diagnose.diagnosis import Diagnosis
    from stickslip.reference import make_record
    from stickslip.records.read import record_from_arrays
    from stickslip.records.sensor import check_rate

    frame = make_record(duration=60.0, seed=3)  # 50 Hz, a median period of 8.27 s
    record = record_from_arrays(frame.time.values, frame.bit_speed.values, frame.bit_torque.values,
                                source="rec.csv")
    config = parse_config("[sensor]\ncutoff = 0.2\n", "my.toml")
    with pytest.raises(StickslipError, match=r"^my.toml: \[sensor\] cutoff must be above 2 x the stick-slip frequency of rec.csv \(0\.24\d\d Hz: its median period is 8\.2\d+ s"):
        Diagnosis(config).fit(record)
    with pytest.raises(StickslipError, match=r"^my.toml: \[sensor\] cutoff must be above 2 x"):
        check_rate(config.sensor, 50.0, "my.toml", "the rate", period=5.0)
    check_rate(config.sensor, 50.0, "my.toml", "the rate", period=20.0)  # 0.1 Hz: passes
    with pytest.raises(StickslipError, match=r"^c: \[sensor\] cutoff must be at least 1e-05 x \[simulation\] output_rate \(0.0005 Hz"):
        parse_config("[sensor]\ncutoff = 0.0001\n", "c")
    slow = parse_config("[sensor]\ncutoff = 0.005\n")  # at output_rate 50 Hz
    with pytest.raises(StickslipError, match=r"at least 1e-05 x the rate \(0.01 Hz"):
        check_rate(slow.sensor, 1000.0, "my.toml", "the rate")
    # the report filters at output_rate, not at the record's rate: no floor against the record's
    check_rate(slow.sensor, 1000.0, "my.toml", "the rate", filtered_at_rate=False)
    check_rate(config.sensor, 50.0, "my.toml", "the rate", period=0.0)  # no period: no rule


def test_the_filter_is_accurate_down_to_its_floor():
    """A tone at a fifth of the cutoff over 40 cutoff periods comes out scaled by the analogue
    Butterworth's |H|^2 = 1 / (1 + 0.2^(2 order)) at MIN_CUTOFF_SHARE x the rate (1e-7 measured
    for order 8; the tan warping is 1e-10 there)."""
    from stickslip.records.sensor import MIN_CUTOFF_SHARE

    rate = 1000.0
    cutoff = MIN_CUTOFF_SHARE * rate
    t = np.arange(int(40 * rate / cutoff)) / rate
    x = np.sin(2 * np.pi * cutoff / 5 * t)
    mid = slice(t.size // 4, 3 * t.size // 4)
    for order in (4, 8):
        gain = 1.0 / (1.0 + 0.2 ** (2 * order))
        assert np.max(np.abs(low_pass(x, rate, cutoff, order)[mid] - gain * x[mid])) < 1e-6


def test_a_series_that_ends_is_filtered_as_if_its_stream_went_on():
    """The record was cut from a longer filtered stream; a simulation of the record's length
    ends. Filtering the 50 Hz reference record's first 60 s against filtering 120 s and cutting:
    its last 2 s move 0.44 rad/s at a 0.5 Hz cutoff (scipy's default padding: 4.7)."""
    from scipy.signal import butter, sosfiltfilt

    from stickslip.reference import make_record

    w = make_record(duration=120.0, seed=3).bit_speed.values
    n = 3000  # 60 s
    sos = butter(4, 0.5, fs=50.0, output="sos")
    stream = sosfiltfilt(sos, w)[:n]
    end = slice(n - 100, n)
    assert np.max(np.abs(low_pass(w[:n], 50.0, 0.5)[end] - stream[end])) < 0.6
    assert np.max(np.abs(sosfiltfilt(sos, w[:n])[end] - stream[end])) > 3.0  # why the padding


def test_a_cutoff_beyond_the_records_rate_is_refused_naming_the_config_and_the_record():
    from stickslip.diagnose.diagnosis import Diagnosis
    from stickslip.identify.calibration import Calibration
    from stickslip.reference import make_record
    from stickslip.records.read import record_from_arrays

    frame = make_record(duration=60.0, seed=3)  # 50 Hz
    record = record_from_arrays(frame.time.values, frame.bit_speed.values, frame.bit_torque.values,
                                source="well7.csv")
    config = parse_config("[simulation]\noutput_rate = 100.0\n[sensor]\ncutoff = 30.0\n", "my.toml")
    rule = r"^my.toml: \[sensor\] cutoff must be below 0.4 x the sampling rate of well7.csv"
    with pytest.raises(StickslipError, match=rule + r" as the calibration reads it \(every 1 sample\) \(20 Hz\), got 30 Hz$"):
        Calibration(config, progress=False).fit(record)
    with pytest.raises(StickslipError, match=rule + r" \(20 Hz\), got 30 Hz$"):
        Diagnosis(config).fit(record)


def test_a_calibration_reads_a_filtered_record_at_20_times_its_cutoff_at_least():
    from stickslip.identify.calibration import calibration_step

    assert calibration_step(1000.0, 0.512e-3, 8.0) == 10  # 100 Hz without a filter
    assert calibration_step(1000.0, 0.512e-3, 8.0, cutoff=10.0) == 5  # 200 Hz = 20 x 10 Hz
    assert calibration_step(1000.0, 0.512e-3, 8.0, cutoff=60.0) == 1


def test_the_order_reaches_the_filter_and_short_series_are_refused():
    x = np.sin(2 * np.pi * 30.0 * np.arange(4000) / 1000.0)
    # order 2 and 4 attenuate a tone 1.5 x the cutoff differently (0.165 and 0.0376 in |H|^2)
    assert np.std(low_pass(x, 1000.0, 20.0, 2)) > 3 * np.std(low_pass(x, 1000.0, 20.0, 4))
    with pytest.raises(StickslipError, match=r"a series of 10 samples is too short to filter \(at least 16\)"):
        low_pass(np.zeros(10), 100.0, 10.0)
