import numpy as np
import pytest

from stickslip.cycles.segmentation import (cycle_grids, cycle_statistics, segment, segment_summary,
                              sliding_window_average, stick_mask)
from stickslip.records.read import record_from_arrays


def synthetic_record(periods, rate=50.0, omega=10.0, noise=0.0, seed=0):
    """Cycles of known periods, each from a breakaway: a half-sine slip for 70 %, then a
    stick (speed 0) for 30 %."""
    rng = np.random.default_rng(seed)
    pieces = [np.zeros(int(rate * 2.0))]  # a leading stick, an incomplete cycle
    for p in periods:
        n = int(round(p * rate))
        k = np.arange(n)
        n_slip = n - int(0.3 * n)
        slip = np.sin(np.pi * k[:n_slip] / n_slip)
        pieces.append(np.concatenate([2.5 * omega * slip, np.zeros(n - n_slip)]))
    pieces.append(np.zeros(int(rate * 1.0)))
    speed = np.concatenate(pieces) + noise * rng.standard_normal(sum(len(p) for p in pieces))
    t = np.arange(speed.size) / rate
    return record_from_arrays(t, speed, 3000 + 50 * speed, top_speed=omega)


def test_segmentation_finds_the_known_cycles_and_periods():
    periods = [8.0, 7.5, 8.4, 7.9, 8.2, 8.1]
    rec = synthetic_record(periods)
    seg = segment(rec)
    # the last cycle has no breakaway after it: incomplete, dropped
    assert seg.n_cycles == len(periods) - 1
    np.testing.assert_allclose(seg.periods, periods[:-1], atol=1.5 / 50)
    # stick by the thresholds: from the fall below 0.05 Omega to the rise above 0.25 Omega
    slips = 0.7 * np.array(periods)
    expected = (slips[:-1] * np.arcsin(0.05 / 2.5) / np.pi + 0.3 * np.array(periods[:-1])
                + slips[1:] * np.arcsin(0.25 / 2.5) / np.pi)
    np.testing.assert_allclose(seg.stick_durations, expected, atol=2.5 / 50)


def test_noise_near_zero_speed_does_not_split_cycles():
    periods = [4.0] * 10
    clean = segment(synthetic_record(periods))
    noisy = segment(synthetic_record(periods, noise=0.3))  # noise 3 % of the top speed
    assert noisy.n_cycles == clean.n_cycles == 9
    np.testing.assert_allclose(noisy.periods, 4.0, atol=0.1)
    # a single threshold at the stick level would split the stick phases
    w = synthetic_record(periods, noise=0.3).bit_speed.values
    naive_breakaways = np.sum(np.diff((w < 0.5).astype(int)) == -1)
    assert naive_breakaways > 3 * 10


def test_stick_mask_hysteresis():
    w = np.array([10, 1, 0.2, 1.0, 0.1, 1.5, 3.0, 1.0, 0.3, 10.0])
    assert stick_mask(w, 10.0).tolist() == [False, False, True, True, True, True, False, False,
                                            True, False]


def test_cycle_grids_regular_and_phase():
    periods = [8.0, 7.9, 8.2, 8.0]
    rec = synthetic_record(periods)
    seg = segment(rec)
    cycles = cycle_grids(rec, seg, duration=7.9)
    assert cycles.sizes["cycle_time"] == 395  # the seed's grid: 395 records over [0, 7.9] s
    assert cycles.cycle_time.values[1] == pytest.approx(0.02)
    assert np.isnan(cycles.bit_speed.values[1, -1]) == (seg.periods[1] < 7.9)
    phase = cycles.bit_speed_phase.values
    assert phase.shape == (seg.n_cycles, 200) and np.all(np.isfinite(phase))
    summary = segment_summary(seg, cycles)
    assert summary["cycles"] == 3 and summary["period_median"] == pytest.approx(8.0, abs=0.05)
    # 30 % at rest plus the slip's time below the two thresholds
    threshold_time = 0.7 * (np.arcsin(0.02) + np.arcsin(0.1)) / np.pi
    assert summary["stick_fraction"] == pytest.approx(0.3 + threshold_time, abs=0.01)


def test_swa_matches_a_brute_force_window_average():
    rng = np.random.default_rng(3)
    speed = rng.uniform(0, 5, 3000)
    torque = 1000 + 200 * np.sin(speed) + rng.standard_normal(3000)
    grid, mean, count = sliding_window_average(speed, torque, width=0.05)
    for g, m, c in list(zip(grid, mean, count))[::7]:
        inside = np.abs(speed - g) <= 0.025
        assert c == inside.sum()
        if c:
            assert m == pytest.approx(torque[inside].mean(), rel=1e-12)


def test_cycle_statistics_mean_std_and_fluctuation_covariance():
    rng = np.random.default_rng(4)
    rec = synthetic_record([6.0] * 12)
    seg = segment(rec)
    cycles = cycle_grids(rec, seg)
    # replace the torque by a known cycle-correlated fluctuation: each cycle gets c_k * shape
    shape = np.sin(np.linspace(0, np.pi, cycles.sizes["cycle_time"]))
    amplitude = rng.standard_normal(seg.n_cycles) * 100
    cycles["bit_torque"] = cycles.bit_torque + amplitude[:, None] * shape[None, :]
    stats = cycle_statistics(cycles, swa_width=0.01)
    np.testing.assert_allclose(stats.bit_speed_mean.values,
                               np.nanmean(cycles.bit_speed.values, axis=0))
    corr = stats.torque_fluctuation_correlation.values
    i, j = np.argmax(shape) // 2, np.argmax(shape)
    # a rank-one fluctuation is perfectly correlated across cycle times where it is not zero
    assert corr[i, j] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("torque_noise", [10.0, 30.0, 100.0])
def test_sensor_noise_recovers_the_white_noise_added_to_a_model_record(torque_noise):
    # reference: the std of the noise synthetic_record adds; the bit breaking away shakes its
    # torque at the sampling scale while its speed is far below the stick level, which raised
    # the estimate taken over the whole stick by ~40 % at 30 N m (44.7, 42.7, 41.7 here)
    from stickslip.cycles.noise import sensor_noise
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model
    from stickslip.reference import SETTINGS, synthetic_record

    model = modal_model(field_case())
    for seed in (1, 2, 3):
        df = synthetic_record(model, hysteretic_law(), duration=120.0, seed=seed,
                              torque_noise=torque_noise)
        record = record_from_arrays(df.time.values, df.bit_speed.values, df.bit_torque.values,
                                    df.top_speed.values)
        speed, torque = sensor_noise(record, SETTINGS["top_speed"])
        assert abs(speed / SETTINGS["speed_noise"] - 1) < 0.1
        assert abs(torque / torque_noise - 1) < 0.15, (seed, torque)


def test_sensor_noise_of_a_record_too_short_for_a_fourth_difference_is_zero():
    from stickslip.cycles.noise import sensor_noise

    record = record_from_arrays(np.arange(4) * 0.02, np.zeros(4), np.ones(4))
    assert sensor_noise(record, 12.57) == (0.0, 0.0)


def _model_record(seed, **recipe):
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model
    from stickslip.reference import synthetic_record

    df = synthetic_record(modal_model(field_case()), hysteretic_law(), duration=60.0, seed=seed,
                          **recipe)
    return df, record_from_arrays(df.time.values, df.bit_speed.values, df.bit_torque.values,
                                  source=f"seed{seed}.csv")


def test_sensor_noise_of_a_noisy_speed_and_of_an_offset_speed():
    # references: the added noise stds. Choosing the stick samples on their own noisy speed
    # cut the noise's tails (0.59-0.73 x a 0.5 rad/s noise); a speed reading 0.1 rad/s at
    # rest was taken for motion (the torque's estimate 1.4-2.1 x)
    from stickslip.cycles.noise import sensor_noise

    for seed in (1, 3):
        _, record = _model_record(seed, speed_noise=0.5)
        assert abs(sensor_noise(record, 12.57)[0] / 0.5 - 1) < 0.1
        _, record = _model_record(seed)
        offset = record.assign(bit_speed=record.bit_speed - 0.1)
        assert abs(sensor_noise(offset, 12.57)[1] / 30.0 - 1) < 0.15


def test_sensor_noise_says_so_where_the_record_is_too_slow_for_it():
    from stickslip.cycles.noise import sensor_noise

    _, record = _model_record(1, rate=10.0)
    with pytest.warns(UserWarning, match="seed1.csv at 10 Hz"):
        sensor_noise(record, 12.57)
    _, record = _model_record(1)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        sensor_noise(record, 12.57)


def test_sensor_noise_leaves_out_the_spikes_the_loader_flags():
    # +5000 N m on every 25th stick sample spoiled five differences each: +30-40 % before
    from stickslip.cycles.noise import sensor_noise
    from stickslip.cycles.phases import stick_mask

    for seed in (1, 3):
        df, record = _model_record(seed)
        clean = sensor_noise(record, 12.57)[1]
        torque = df.bit_torque.values.copy()
        torque[np.flatnonzero(stick_mask(df.bit_speed.values, 12.57))[::25]] += 5000.0
        spiked = record_from_arrays(df.time.values, df.bit_speed.values, torque)
        assert abs(sensor_noise(spiked, 12.57)[1] / clean - 1) < 0.1
