import numpy as np
import pytest

from stickslip.model.bitrock import ReversibleLaw, hysteretic_law
from stickslip.model.drillstring import field_case
from stickslip.errors import StickslipError
from stickslip.model.modal import modal_model
from stickslip.solver.scheme import integrate, simulate, stability_limit

from .helpers import upward_crossing_periods
from .reference.linear_exact import bit_speed as exact_linear_bit_speed
from .reference.stiff_reference import radau_bit_speed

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


def test_the_lagged_acceleration_warns_where_its_loop_gain_reaches_one(tmp_path, capsys):
    """B g1 g2 T_peak: the field case's 30 modes (0.96) run with accelerations of the 10 modes'
    size; at 40 modes (1.49) the lag's period-2 oscillation saturates tanh (|a| about 300
    against 29-36 rad/s^2) and simulate warns of it."""
    from stickslip.cli import main
    from stickslip.config.parse import example_config_path
    from stickslip.solver.scheme import lag_gain, lag_warning

    law = hysteretic_law()
    m30, m40 = modal_model(field_case(), modes=30), modal_model(field_case(), modes=40)
    assert 0.9 < lag_gain(m30.bit_compliance, law.parameters) < 1.0 < lag_gain(m40.bit_compliance, law.parameters)
    assert lag_warning(m30, law.parameters) is None
    acc = {}
    for name, model in (("30", m30), ("40", m40)):
        ds = simulate(model, law, top_speed=OMEGA, duration=40.0)
        acc[name] = np.abs(ds.bit_acceleration.values[..., ds.time.values > 20]).max()
    assert acc["30"] < 100.0 < acc["40"]
    config = tmp_path / "c.toml"
    config.write_text(example_config_path().read_text().replace("modes = 10", "modes = 40", 1)
                      .replace("duration = 60.0", "duration = 1.0", 1))
    assert main(["simulate", str(config), "--out", str(tmp_path / "r.nc")]) == 0
    err = capsys.readouterr().err
    assert "loop gain B g1 g2 T_peak = 1.49 >= 1 with 40 modes" in err and "retain fewer modes" in err
