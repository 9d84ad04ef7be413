import numpy as np
import pytest

from stickslip.model.bitrock import ReversibleLaw, hysteretic_law
from stickslip.model.drillstring import field_case
from stickslip.errors import StickslipError
from stickslip.model.modal import modal_model
from stickslip.solver import kernel
from stickslip.solver.scheme import integrate, simulate, stability_limit

from .helpers import upward_crossing_periods
from .reference.linear_exact import bit_speed as exact_linear_bit_speed
from .reference.stiff_reference import radau_bit_speed

mode_check_runs = pytest.mark.skipif(kernel.resolve() != "c", reason="the mode check runs with the "
                                     "C kernel only (none here, or STICKSLIP_KERNEL=numpy)")

OMEGA = 12.57


@pytest.fixture(scope="module")
def field_model():
    return modal_model(field_case())


def test_order_two_on_a_linear_damped_problem():
    model = modal_model(field_case(), elements=40, modes=3)
    viscous = ReversibleLaw(a0=1000.0, a1=0.0, a2=1.0, a3=0.0)  # T = 1000 w, N m s/rad
    times = np.arange(0, 5.0001, 0.1)
    exact = exact_linear_bit_speed(model, 1000.0, OMEGA, times)
    errors = []
    for dt in (4e-3, 2e-3, 1e-3, 5e-4):
        ds = simulate(model, viscous, top_speed=OMEGA, duration=5.0, dt=dt, output_rate=10.0)
        errors.append(np.max(np.abs(ds.bit_speed.values - exact)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 1.9) & (orders < 2.1)), (errors, orders)


def test_reversible_stick_slip_matches_an_independent_stiff_integrator(field_model):
    law = ReversibleLaw()
    times = np.arange(0, 10.0001, 0.02)  # the first stick and slip
    reference = radau_bit_speed(field_model, law, OMEGA, times)
    ds = simulate(field_model, law, top_speed=OMEGA, duration=10.0, output_rate=50.0)
    error = np.max(np.abs(ds.bit_speed.values - reference))
    assert error < 1e-3 * OMEGA, error
    assert reference.min() < 0.01 and reference.max() > 2 * OMEGA  # the window holds stick and slip


def _indicators(ds):
    t, w = ds.time.values, ds.bit_speed.values
    periods = upward_crossing_periods(t, w, OMEGA)[1:]  # the first cycle is the start-up transient
    return float(np.median(periods)), float(w[t > 10].max())


@pytest.mark.slow
def test_field_case_hysteretic_stick_slip_and_its_convergence_in_dt(field_model):
    law = hysteretic_law()
    runs = {f: simulate(field_model, law, top_speed=OMEGA, duration=60.0, dt=0.512e-3 / f,
                        output_rate=250.0) for f in (1, 2, 8)}
    period, peak = _indicators(runs[1])
    w = runs[1].bit_speed.values
    assert 7.0 < period < 9.5  # cycles of about 8 s
    assert 2.0 < peak / OMEGA < 3.0
    assert np.mean(w < 0.05 * OMEGA) > 0.1  # a real stick phase, every cycle
    assert w.min() > -1e-3 * OMEGA  # no chatter through zero speed
    fine = _indicators(runs[8])
    half = _indicators(runs[2])
    for coarse_value, half_value, fine_value in zip((period, peak), half, fine):
        assert abs(coarse_value - fine_value) / fine_value < 0.01
        assert abs(half_value - fine_value) <= abs(coarse_value - fine_value) + 1e-9


def test_batched_realizations_equal_single_runs(field_model):
    a0 = np.array([4300.0, 4705.8, 5100.0])
    law = hysteretic_law(a0=a0)
    batch = simulate(field_model, law, top_speed=OMEGA, duration=12.0)
    for r, value in enumerate(a0):
        single = simulate(field_model, hysteretic_law(a0=value), top_speed=OMEGA, duration=12.0)
        np.testing.assert_array_equal(batch.bit_speed.values[r], single.bit_speed.values)
    assert batch.a0.values.tolist() == a0.tolist()


def test_dataset_schema_units_and_provenance(field_model):
    ds = simulate(field_model, hysteretic_law(a0=np.array([4000.0, 4700.0])), top_speed=OMEGA,
                  duration=2.0, config_text="[bit]\nlaw = 'hysteretic'\n")
    assert ds.bit_speed.dims == ("realization", "time")
    assert ds.sizes["time"] == 101 and ds.time.values[-1] == pytest.approx(2.0)
    for name in ("bit_speed", "bit_torque", "bit_acceleration", "top_torque", "a0", "g2"):
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"]
    assert ds.time.attrs["units"] == "s"
    for key in ("stickslip_version", "created_at", "seed_entropy", "config"):
        assert key in ds.attrs
    assert "hysteretic" in ds.attrs["config"]
    # initial state: rigid rotation at the top speed, reversible torque at that speed
    assert np.allclose(ds.bit_speed.values[:, 0], OMEGA)
    assert np.allclose(ds.bit_torque.values[:, 0], ReversibleLaw(a0=np.array([4000.0, 4700.0]))
                       .torque(OMEGA))


def test_top_torque_balances_bit_torque_over_whole_cycles(field_model):
    ds = simulate(field_model, hysteretic_law(), top_speed=OMEGA, duration=120.0)
    t, w = ds.time.values, ds.bit_speed.values
    x = w - OMEGA
    ups = t[1:][(x[:-1] < 0) & (x[1:] >= 0)]
    window = (t >= ups[ups > 20][0]) & (t < ups[-1])  # whole cycles after the transient
    # over whole cycles the string's angular momentum does not grow: mean top = mean bit torque
    top, bit = ds.top_torque.values[window].mean(), ds.bit_torque.values[window].mean()
    assert top == pytest.approx(bit, rel=0.01)


def test_dt_beyond_the_stability_limit_is_refused():
    model = modal_model(field_case(), elements=200, modes=200)
    limit, mode = stability_limit(model)
    assert 0 < limit < 0.512e-3
    with pytest.raises(StickslipError, match=r"dt must be <= .* stability limit of the 200 retained"):
        simulate(model, hysteretic_law(), top_speed=OMEGA, duration=1.0)
    # just inside the limit it runs and stays bounded
    ds = simulate(model, hysteretic_law(), top_speed=OMEGA, duration=1.0, dt=0.9 * limit)
    assert np.all(np.isfinite(ds.bit_speed.values))


def test_stability_limit_matches_the_heun_polynomial_on_one_mode():
    model = modal_model(field_case(), elements=20, modes=1)
    limit, _ = stability_limit(model)
    om, xi = model.omega[0], model.damping_ratio[0]
    for factor, stable in ((0.999, True), (1.001, False)):
        z = factor * limit * om * complex(-xi, np.sqrt(1 - xi**2))
        assert (abs(1 + z + z * z / 2) <= 1) == stable


def test_a_diverging_realization_is_recorded_not_fatal(field_model):
    law = hysteretic_law(a0=np.array([4705.8, 4705.8]), g1=np.array([1.95, 1.95]))
    out = integrate(field_model, law, top_speed=OMEGA, duration=20.0, speed_limit=30.0)
    # realization speeds peak near 32.8 rad/s > 30: both flagged, the run still returns
    assert out["status"].tolist() == [1, 1]
    assert np.isnan(out["bit_speed"][:, -1]).all() and np.isfinite(out["bit_speed"][:, 0]).all()
    mixed = integrate(field_model, hysteretic_law(a0=np.array([4705.8, 2500.0])),
                      top_speed=OMEGA, duration=20.0, speed_limit=30.0)
    assert mixed["status"].tolist() == [1, 0]
    assert np.isfinite(mixed["bit_speed"][1]).all()


def test_torque_factor_scales_the_law(field_model):
    constant = simulate(field_model, hysteretic_law(a0=0.8 * 4705.8), top_speed=OMEGA, duration=15.0)
    factored = simulate(field_model, hysteretic_law(), top_speed=OMEGA, duration=15.0,
                        torque_factor=np.full(751, 0.8))
    np.testing.assert_allclose(factored.bit_speed.values, constant.bit_speed.values, atol=1e-8)
    # a factor that changes in time changes the run after, not before, the change
    step = np.where(np.arange(751) / 50.0 < 10.0, 1.0, 1.3)
    stepped = simulate(field_model, hysteretic_law(), top_speed=OMEGA, duration=15.0,
                       torque_factor=step)
    plain = simulate(field_model, hysteretic_law(), top_speed=OMEGA, duration=15.0)
    before = plain.time.values < 9.97
    np.testing.assert_array_equal(stepped.bit_speed.values[before], plain.bit_speed.values[before])
    assert np.abs(stepped.bit_torque.values[~before] - plain.bit_torque.values[~before]).max() > 100


def test_the_relaxed_lag_is_stable_beyond_the_plain_lags_loop_gain_and_converges_in_dt():
    """B g1 g2 T_peak: the field case's 40 modes (1.49) made the plain lag's period-2 oscillation
    saturate tanh (|a| about 300 against 29-36 rad/s^2, the peak torque doubled). Relaxed
    (beta = 2 / (1 + 2 G)), 40 and 60 modes run with the accelerations of 10 and 30 modes, and
    the torque converges as dt shrinks."""
    from stickslip.solver.scheme import FREE_LAG_GAIN, lag_gain, lag_relaxation

    law = hysteretic_law()
    gains = {m: float(lag_gain(modal_model(field_case(), modes=m).bit_compliance, law.parameters))
             for m in (10, 40, 60)}
    assert gains[10] < FREE_LAG_GAIN < 1.0 < gains[40] < gains[60]
    for m in (40, 60):
        model = modal_model(field_case(), modes=m)
        runs = [simulate(model, law, top_speed=OMEGA, duration=40.0, dt=dt, output_rate=200.0)
                for dt in (0.512e-3, 0.128e-3)]
        late = runs[0].time.values > 20
        acc = [np.abs(r.bit_acceleration.values[late]).max() for r in runs]
        peak = [r.bit_torque.values[late].max() for r in runs]
        assert max(acc) < 60.0, (m, acc)
        assert abs(peak[0] - peak[1]) < 0.005 * peak[1], (m, peak)
    # a perturbation of the relaxed acceleration is multiplied by 1 - beta (1 + G) a step
    g = np.linspace(0.0, 50.0, 2001)
    beta = lag_relaxation(g, {"a0": 1.0, "a2": 0.0, "a3": 1.0, "g1": 1.0, "g2": 1.0})
    assert np.all(np.abs(1.0 - beta * (1.0 + g)) < 1.0)
    assert np.all(beta[g < FREE_LAG_GAIN] == 1.0) and np.all(np.diff(beta) <= 0)


@mode_check_runs
def test_the_mode_check_finds_the_examples_ten_modes_too_few_and_forty_enough():
    """The stick phase's torque range needs more modes than the example's 10 (its nominal run
    gains about 13 % at 40 modes, experiments/external/mode_convergence.py shows the same
    against an unreduced chain); at 40 modes, 80 move no indicator by 5 %."""
    from stickslip.config.parse import example_config_path, parse_config
    from stickslip.solver.modes_check import mode_convergence, mode_note

    text = example_config_path().read_text()
    coarse = mode_convergence(parse_config(text))
    assert coarse["finer"] == 40 and coarse["changes"]["torque_range"] > 0.08
    assert abs(coarse["changes"]["period"]) < 0.01
    assert "[model] modes = 10 is too few" in mode_note(parse_config(text))
    fine = parse_config(text.replace("modes = 10", "modes = 40", 1))
    check = mode_convergence(fine)
    assert check["finer"] == 80 and max(abs(v) for v in check["changes"].values()) < 0.05
    assert mode_note(fine) is None


@mode_check_runs
def test_the_mode_check_halves_the_dt_where_the_finer_model_refuses_the_configs():
    """A 500 m aluminium string at 5 modes: 40 modes refuse dt = 0.512 ms (the friction slope's
    limit), so both runs are made at 0.256 ms; 5 modes miss 7.5 % of the peak speed."""
    from stickslip.config.parse import parse_config
    from stickslip.solver.modes_check import mode_convergence, mode_note

    config = parse_config(ALUMINIUM_500M)
    check = mode_convergence(config)
    assert check["finer"] == 40 and check["dt"] == pytest.approx(0.256e-3)
    assert check["changes"]["speed_max"] < -0.05
    assert "dt = 0.000256 s, which 40 modes need" in mode_note(config)


ALUMINIUM_500M = """
[drillstring]
density = 2700.0
shear_modulus = 26e9
[[drillstring.sections]]
name = "pipe"
length = 500.0
outer_diameter = 0.089
inner_diameter = 0.07
[model]
modes = 5
damping_ratios = [0.01]
[operation]
top_speed = 3.0
[bit]
law = "reversible"
a0 = 1000.0
a2 = 4.02
a3 = 4.0
"""
