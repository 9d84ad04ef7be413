"""Stability maps and global sensitivity (stickslip.maps)."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from stickslip.cli import main
from stickslip.config.parse import load_config, example_config_path, parse_config
from stickslip.config.write import replace
from stickslip.errors import StickslipError
from stickslip.maps.grid import Grid, override, parse_vary
from stickslip.maps.map import StabilityMap, classify, open_map, wilson_interval
from stickslip.maps.sensitivity import saltelli_design, sensitivity, sobol_indices
from stickslip.maps.stability import linear_stability, linearised_matrix, mean_config
from tests.reference.direct_growth import growth_rate, onset

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
SHORT = "[simulation]\nduration = {duration}\n"
A0_GAMMA = '[uncertainty.a0]\ndistribution = "gamma"\nmean = 4705.8\ndispersion = {cv}\n'


def field():
    return load_config(example_config_path())


def small_config(duration=12.0, cv=None, law="hysteretic", modes=4):
    text = SHORT.format(duration=duration) + f'[model]\nmodes = {modes}\n[bit]\nlaw = "{law}"\n'
    if cv is not None:
        text += A0_GAMMA.format(cv=cv)
    return parse_config(text, "<test>")


# -- grid -----------------------------------------------------------------------------------
def test_vary_errors_name_the_argument_value_and_rule(tmp_path):
    config = field()
    cases = {"operation.top_speed": "KEY=START:STOP:N",
             "operation.top_speed=1:2": "three numbers",
             "operation.top_speed=a:2:3": "must be numbers, got 'a:2:3'",
             "operation.top_speed=1:2:1": "N must be an integer in [2, 1000], got 1",
             "operation.top_speed=1:2:x": "N must be an integer >= 2, got 'x'",
             "operation.top_speed=3:3:4": "must be finite and differ"}
    for text, message in cases.items():
        with pytest.raises(StickslipError, match=message.replace("[", r"\[").replace("]", r"\]")):
            parse_vary(text)
    with pytest.raises(StickslipError, match="unknown config key 'operation.speed'; allowed here: "
                                             "mud_damping, top_speed"):
        Grid(config, ["operation.speed=1:2:3"])
    with pytest.raises(StickslipError, match=r"a0 is drawn from \[uncertainty.a0\]"):
        Grid(config, ["bit.a0=1000:2000:3"])
    with pytest.raises(StickslipError, match="must name a numeric config value"):
        Grid(config, ["bit.law=1:2:3"])
    with pytest.raises(StickslipError, match="index 0..4, got '7'"):
        Grid(config, ["drillstring.sections.7.length=1:2:3"])
    with pytest.raises(StickslipError, match="integer values"):
        Grid(config, ["model.modes=2:5:3"]).point_config(1)
    with pytest.raises(StickslipError, match="top_speed must be a number in"):
        Grid(config, ["operation.top_speed=-5:5:3"]).point_config(0)
    with pytest.raises(StickslipError, match="dt must be <= .* the stability limit"):
        StabilityMap(small_config(), ["simulation.dt=0.0005:2.0:2"], tmp_path / "u.zarr", samples=2,
                     seed=0).run()
    with pytest.raises(StickslipError, match="dt must be <= 1 / output_rate = 0.02 s, got 0.05"):
        StabilityMap(small_config(), ["simulation.dt=0.0005:0.05:2"], tmp_path / "u.zarr", samples=2,
                     seed=0).run()


def test_overrides_reach_the_model():
    config = field()
    shorter = override(config, {"drillstring.sections.0.length": 2000.0, "uncertainty.a0.mean": 3000.0})
    assert shorter.drillstring.sections[0].length == 2000.0
    assert shorter.uncertainty["a0"]["mean"] == 3000.0
    # a shorter string is stiffer: its first torsional frequency rises
    assert shorter.modal_model().frequencies_hz[0] > 1.5 * config.modal_model().frequencies_hz[0]
    grid = Grid(config, ["operation.top_speed=5:15:3", "uncertainty.a0.mean=3000:5000:2"])
    assert grid.shape == (3, 2) and grid.point_values(3) == {"operation.top_speed": 10.0,
                                                             "uncertainty.a0.mean": 5000.0}
    assert grid.point_config(5).operation.top_speed == 15.0


# -- linear stability -----------------------------------------------------------------------
def test_linearised_matrix_is_the_jacobian_of_the_nonlinear_model():
    """Against central differences of the modal equations with the reversible law."""
    from tests.reference.direct_growth import reversible_torque

    config = override(small_config(law="reversible", modes=5), {"operation.top_speed": 9.0})
    model = config.modal_model()
    a = linearised_matrix(config, model)
    m, phi, om = model.modes, model.phi_bit, model.omega
    p = {k: config.bit.parameters[k] for k in ("a0", "a1", "a2", "a3")}

    def rhs(y):
        q, v = y[:m], y[m:]
        t = reversible_torque(9.0 + phi @ v, **p)
        return np.concatenate([v, -2 * model.damping_ratio * om * v - om**2 * q - phi * t])

    y0 = np.concatenate([-phi * reversible_torque(9.0, **p) / om**2, np.zeros(m)])
    jac = np.column_stack([(rhs(y0 + h) - rhs(y0 - h)) / 2e-6 for h in 1e-6 * np.eye(2 * m)])
    np.testing.assert_allclose(a, jac, rtol=1e-5, atol=1e-6 * np.abs(jac).max())


@pytest.mark.parametrize("law", ["reversible", "hysteretic"])
def test_stability_boundary_matches_the_growth_in_a_direct_simulation(law):
    """The eigenvalue boundary over the top speed and the onset of growth of a small
    perturbation in scipy's DOP853 run of the nonlinear model fall in the same grid step
    (hysteretic: the inertia T(Omega) g1 g2 the factor adds, against the exact acceleration)."""
    base = small_config(law=law, modes=4)
    model = base.modal_model()
    speeds = np.arange(26.0, 42.0, 2.0) if law == "reversible" else np.arange(30.0, 38.0, 2.0)
    linear, direct = [], []
    for speed in speeds:
        config = override(base, {"operation.top_speed": float(speed)})
        linear.append(linear_stability(config, model)["growth_rate"])
        direct.append(growth_rate(model, config.bit.parameters, float(speed), duration=200.0,
                                  hysteretic=law == "hysteretic"))
    assert onset(speeds, linear) == onset(speeds, direct) and len(onset(speeds, linear)) == 1
    np.testing.assert_allclose(direct, linear, atol=2e-5)  # and the rates themselves


def test_mean_config_takes_the_means_of_the_laws():
    config = parse_config('[uncertainty.a2]\ndistribution = "uniform"\nlower = 3.0\nupper = 5.0\n',
                          "<t>")
    assert mean_config(config).bit.a2 == pytest.approx(4.0) and mean_config(config).uncertainty == {}


# -- probabilities ----------------------------------------------------------------------------
def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    for k, n in ((0, 16), (3, 16), (8, 16), (16, 16), (37, 64), (1, 256)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        low, high = wilson_interval(k, n)
        assert (float(low), float(high)) == pytest.approx((ci.low, ci.high), abs=1e-6)
    # the interval of a proportion inside (0, 1) shrinks as 1/sqrt(n)
    widths = [np.subtract(*wilson_interval(0.3 * n, n)[::-1]) for n in (100, 400, 1600)]
    assert widths[0] / widths[1] == pytest.approx(2.0, rel=0.02)
    assert widths[1] / widths[2] == pytest.approx(2.0, rel=0.01)


def test_classify_regimes():
    t = np.arange(0, 40, 0.02)
    omega = 10.0
    steady = omega + 0.01 * np.sin(t)
    oscillating = omega + 4 * np.sin(t)
    sticking = np.maximum(omega + 12 * np.sin(t), 0.0)
    regime, severity = classify(t, np.vstack([steady, oscillating, sticking, np.full_like(t, np.nan)]),
                                omega, transient=5.0)
    assert regime.tolist() == [0, 1, 2, -1]
    assert severity[0] == pytest.approx(0.001, rel=0.01) and np.isnan(severity[3])


def test_map_of_a_deterministic_config_gives_0_or_1_and_resumes(tmp_path):
    """No uncertainty: every realization is the same run, so probabilities are 0 or 1; the
    store is the same for any number of jobs and after a resume."""
    config = small_config(duration=8.0)
    vary = ["operation.top_speed=4:40:3"]
    ds = StabilityMap(config, vary, tmp_path / "a.zarr", samples=4, seed=3, n_jobs=1).run()
    p = ds.probability.values
    assert set(np.unique(p)) == {0.0, 1.0}  # both regimes on this axis
    total = ds.probability + ds.oscillation_probability + ds.steady_probability
    np.testing.assert_array_equal(total.values, 1.0)
    np.testing.assert_array_equal(ds.probability.values,
                                  (ds.deterministic_regime.values == 2).astype(float))
    z2 = 1.959963984540054 ** 2  # Wilson at k = 0: [0, z^2 / (n + z^2)]
    zero = p == 0
    np.testing.assert_allclose(ds.probability_high.values[zero], z2 / (4 + z2))
    assert ds.top_speed.attrs["units"] == "rad s-1"
    # clearly unstable points (e-fold within 8 s) stick and slip
    clearly = ds.linear_growth_rate.values > 1 / 8
    assert clearly.any() and np.all(ds.deterministic_regime.values[clearly] == 2)
    # resume with another number of jobs: only the missing and the damaged points are
    # computed, with the same values
    points = tmp_path / "a.zarr" / "campaign" / "map-points"
    (points / "000001.npz").unlink()
    (points / "000002.npz").write_bytes((points / "000002.npz").read_bytes()[:100])
    again = StabilityMap(config, vary, tmp_path / "a.zarr", samples=4, seed=3, n_jobs=2).run()
    assert again.attrs["computed_points"] == 2
    for name in ("speed_max", "severity", "speed_swing", "regime", "a0"):
        np.testing.assert_array_equal(again[name].values, ds[name].values)
    reopened = open_map(tmp_path / "a.zarr")
    np.testing.assert_array_equal(reopened.probability.values, p)
    with pytest.raises(StickslipError, match="another samples"):
        StabilityMap(config, vary, tmp_path / "a.zarr", samples=5, seed=3).run()
    # a config changed in memory is another config (its text is not what counts)
    import dataclasses

    changed = dataclasses.replace(config, effects={**config.effects, "mud_damping": 0.5})
    assert changed.text == config.text
    with pytest.raises(StickslipError, match="another config_fingerprint"):
        StabilityMap(changed, vary, tmp_path / "a.zarr", samples=4, seed=3).run()


def test_map_with_uncertainty_uses_the_same_draws_at_every_point(tmp_path):
    config = small_config(duration=4.0, cv=0.3)
    ds = StabilityMap(config, ["operation.top_speed=8:12:2", "uncertainty.a0.mean=4000:5000:2"],
                      tmp_path / "m.zarr", samples=8, seed=1, n_jobs=2).run()
    assert ds.probability.dims == ("top_speed", "mean")
    a0 = ds.a0.values  # common random numbers: the mean scales the same gamma draws
    np.testing.assert_allclose(a0[:, 1] / a0[:, 0], 5000 / 4000, rtol=1e-9)
    np.testing.assert_array_equal(a0[0], a0[1])
    assert np.std(a0[0, 0]) > 0.1 * np.mean(a0[0, 0])
    # another backend gives the same store; a folder holding other files is refused
    other = StabilityMap(config, ["operation.top_speed=8:12:2", "uncertainty.a0.mean=4000:5000:2"],
                         tmp_path / "t.zarr", samples=8, seed=1, n_jobs=2, backend="threading").run()
    for name in ("speed_max", "regime", "speed_swing", "probability"):
        np.testing.assert_array_equal(other[name].values, ds[name].values)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "notes.txt").write_text("mine")
    with pytest.raises(StickslipError, match="exists and is not a map store"):
        StabilityMap(config, ["operation.top_speed=8:12:2"], tmp_path / "data", samples=2, seed=1).run()
    assert [p.name for p in (tmp_path / "data").iterdir()] == ["notes.txt"]


# -- Sobol indices ---------------------------------------------------------------------------
def ishigami_analytic(a=7.0, b=0.1):
    """First-order and total indices of f = sin x1 + a sin^2 x2 + b x3^4 sin x1 on [-pi, pi]^3
    (Ishigami and Homma 1990; Sobol' and Levitan 1999)."""
    pi4, pi8 = math.pi ** 4, math.pi ** 8
    v1 = 0.5 * (1 + b * pi4 / 5) ** 2
    v2 = a * a / 8
    v13 = b * b * pi8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def test_sobol_indices_of_the_ishigami_function():
    names = ("x1", "x2", "x3")
    u = saltelli_design(names, 4096, seed=2)
    x = -math.pi + 2 * math.pi * u
    y = np.sin(x[:, 0]) + 7 * np.sin(x[:, 1]) ** 2 + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0])
    got = sobol_indices(names, {"f": y}, seed=2)["f"]
    first, total = ishigami_analytic()
    np.testing.assert_allclose(got["S1"], first, atol=0.03)
    np.testing.assert_allclose(got["ST"], total, atol=0.03)
    assert np.all(np.abs(got["ST"] - total) <= 2 * got["ST_conf"] + 0.005)


def test_sobol_indices_leave_out_the_base_samples_of_failed_runs():
    names = ("x1", "x2", "x3")
    u = saltelli_design(names, 4096, seed=2)
    x = -math.pi + 2 * math.pi * u
    y = np.sin(x[:, 0]) + 7 * np.sin(x[:, 1]) ** 2 + 0.1 * x[:, 2] ** 4 * np.sin(x[:, 0])
    failed = np.random.default_rng(1).choice(y.size, 40, replace=False)  # about 1 % of the runs
    y_failed = y.copy()
    y_failed[failed] = np.nan
    got = sobol_indices(names, {"f": y_failed}, seed=2)["f"]
    first, total = ishigami_analytic()
    np.testing.assert_allclose(got["S1"], first, atol=0.03)
    np.testing.assert_allclose(got["ST"], total, atol=0.03)
    blocks = np.unique(failed // (len(names) + 2))
    assert got["missing"] == 40 and got["blocks_used"] == 4096 - blocks.size
    kept = np.delete(y.reshape(4096, -1), blocks, axis=0).ravel()  # the same by hand
    np.testing.assert_array_equal(got["ST"], sobol_indices(names, {"f": kept}, seed=2)["f"]["ST"])


SIX = "".join(f'[uncertainty.{k}]\ndistribution = "gamma"\nmean = {m}\ndispersion = 0.1\n'
              for k, m in (("a0", 4705.8), ("a2", 4.02), ("a3", 4.0), ("g1", 1.95), ("g2", 3e-3)))
A1_UNIFORM = '[uncertainty.a1]\ndistribution = "uniform"\nlower = 4000.0\nupper = 12000.0\n'
FLUCT = "[uncertainty.torque_factor]\ndispersion = 0.1\ncorrelation_length = 0.5\n"


@pytest.mark.slow
def test_sobol_indices_on_the_solver():
    """The first-order indices sum to at most 1 (within their interval), and a1, whose tanh
    is saturated over the slip phase, has total indices within their interval of 0 for the
    slip-phase indicators."""
    config = parse_config(SHORT.format(duration=30.0) + "[model]\nmodes = 4\n" + SIX + A1_UNIFORM
                          + FLUCT, "<t>")
    ds = sensitivity(config, samples=128, seed=4, n_jobs=2)
    assert list(ds.parameter.values) == ["a0", "a1", "a2", "a3", "g1", "g2", "torque_fluctuation"]
    ok = np.isfinite(ds.first_order_sum.values)
    assert ok.sum() >= 8
    assert np.all(ds.first_order_sum.values[ok] <= 1 + 2 * ds.first_order_sum_half_width.values[ok])
    for name in ("speed_max", "torque_mean"):
        st = ds.total_order.sel(indicator=name, parameter="a1")
        assert float(ds.total_order_low.sel(indicator=name, parameter="a1")) <= 1e-3
        assert abs(float(st)) < 0.02
    # a0 drives the torque, as it scales the whole law
    assert float(ds.total_order.sel(indicator="torque_mean", parameter="a0")) > 0.5


def test_sensitivity_small_and_its_errors(tmp_path):
    config = parse_config(SHORT.format(duration=4.0) + "[model]\nmodes = 3\n" + A0_GAMMA.format(cv=0.2)
                          + FLUCT, "<t>")
    ds = sensitivity(config, samples=8, seed=1)
    assert ds.sizes["row"] == 8 * 4 and list(ds.parameter.values) == ["a0", "torque_fluctuation"]
    again = sensitivity(config, samples=8, seed=1, n_jobs=2)
    np.testing.assert_array_equal(again.run_torque_mean.values, ds.run_torque_mean.values)
    # the fluctuation is one input: rows A, AB_a0, AB_fluct, B of each base sample; AB_a0
    # keeps A's fluctuation seed (its whole path), AB_fluct takes B's
    design = ds.design.values
    np.testing.assert_array_equal(design[1::4, 1], design[0::4, 1])
    np.testing.assert_array_equal(design[2::4, 1], design[3::4, 1])
    np.testing.assert_array_equal(design[2::4, 0], design[0::4, 0])
    with pytest.raises(StickslipError, match=r"samples must be a power of 2 >= 4 \(the base sample.*got 6"):
        sensitivity(config, samples=6)
    with pytest.raises(StickslipError, match="no uncertain input"):
        sensitivity(small_config(), samples=8)


def test_sensitivity_takes_its_finished_batches_from_its_checkpoint(tmp_path, monkeypatch):
    sensitivity_module = importlib.import_module("stickslip.maps.sensitivity")

    config = parse_config(SHORT.format(duration=4.0) + "[model]\nmodes = 3\n" + A0_GAMMA.format(cv=0.2)
                          + FLUCT, "<t>")
    kept = tmp_path / "s.runs.npz"
    whole = sensitivity(config, samples=8, seed=1, batch_size=8, checkpoint=kept)
    real = sensitivity_module.run_tasks
    ran = []

    def counting(function, tasks, **kw):
        ran.extend(t[-1] for t in tasks)
        return real(function, tasks, **kw)

    monkeypatch.setattr(sensitivity_module, "run_tasks", counting)
    again = sensitivity(config, samples=8, seed=1, batch_size=8, checkpoint=kept)
    assert ran == []  # every batch read back
    for name in ("run_torque_mean", "run_period", "status", "total_order"):
        np.testing.assert_array_equal(again[name].values, whole[name].values)
    other = sensitivity(config, samples=8, seed=2, batch_size=8, checkpoint=kept)  # another seed
    assert ran == [0, 8, 16, 24] and not np.array_equal(other.design.values, whole.design.values)


# -- command line ----------------------------------------------------------------------------
def test_cli_map_and_sensitivity(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SHORT.format(duration=4.0) + "[model]\nmodes = 3\n" + A0_GAMMA.format(cv=0.2))
    out = tmp_path / "map.zarr"
    assert main(["map", str(cfg), "--vary", "operation.top_speed=6:30:2", "--samples", "4",
                 "--seed", "1", "--jobs", "1", "--out", str(out), "--json", str(tmp_path / "m.json"),
                 "--report", str(tmp_path / "rep"), "--no-progress"]) == 0
    assert (tmp_path / "rep" / "index.html").exists() and (tmp_path / "rep" / "probability.png").exists()
    assert "P(stick-slip)" in capsys.readouterr().out
    import xarray as xr

    ds = xr.open_zarr(str(out))
    assert "probability" in ds and ds.probability.dims == ("top_speed",)
    common = ["--seed", "1", "--no-progress"]
    for extra, message in (
            (["--vary", "bit.nope=1:2:3", "--samples", "4", "--out", str(tmp_path / "x.zarr")],
             "unknown config key 'bit.nope'"),
            (["--vary", "operation.top_speed=1:two:3", "--samples", "4", "--out", str(tmp_path / "x.zarr")],
             "START and STOP must be numbers"),
            (["--vary", "operation.top_speed=1:2:3", "--samples", "1", "--out", str(tmp_path / "x.zarr")],
             "--samples must be an integer >= 2"),
            (["--vary", "operation.top_speed=1:2:3", "--samples", "4", "--out", str(cfg)],
             "an output never replaces")):
        assert main(["map", str(cfg), *extra, *common]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert message in err[-1] and sum("error" in e for e in err) == 1
    assert main(["sensitivity", str(cfg), "--samples", "4", "--out", str(tmp_path / "s.nc"),
                 "--report", str(tmp_path / "srep"), "--jobs", "1", "--no-progress"]) == 0
    sobol = xr.open_dataset(tmp_path / "s.nc")
    assert set(sobol.parameter.values) == {"a0"} and "total_order_high" in sobol
    assert main(["sensitivity", str(cfg), "--samples", "1", "--out", str(tmp_path / "s.nc")]) == 2
    assert "--samples must be a power of 2" in capsys.readouterr().err


def test_bench_map_main_tiny(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_map", EXPERIMENTS / "bench_map.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(tiny=True, out=str(tmp_path))
    assert result["deterministic_probabilities"] <= {0.0, 1.0}
    assert result["stability"]["same_step"]
    assert result["ishigami"]["max_error"] < 0.05


def test_a_point_in_batches_gives_the_bits_of_one_batch(monkeypatch, tmp_path):
    from stickslip.config.write import write_config
    from stickslip.maps import map as map_module

    config = small_config(duration=4.0, cv=0.2, modes=3)
    args = (0, write_config(config), write_config(mean_config(config)), "<t>", 1, 20, 1.0, 0.05, None)
    one = map_module.run_point(*args)
    monkeypatch.setattr(map_module, "POINT_BATCH", 8)
    split = map_module.run_point(*args)
    for name in one["indicators"]:
        np.testing.assert_array_equal(split["indicators"][name], one["indicators"][name])
    np.testing.assert_array_equal(split["regime"], one["regime"])
    np.testing.assert_array_equal(split["params"]["a0"], one["params"]["a0"])
    with pytest.raises(StickslipError, match=r"points x samples <= 1e\+08"):
        StabilityMap(config, ["operation.top_speed=5:10:1000"], tmp_path / "unused.zarr", samples=10**6,
                     seed=0).run()


def test_a_map_point_is_the_campaign_of_its_config(tmp_path):
    """Point k of a map holds what `stickslip campaign` gives for the point's config and seed."""
    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.store import open_store

    config = parse_config(SHORT.format(duration=4.0) + "[model]\nmodes = 3\n"
                          + A0_GAMMA.format(cv=0.3) + FLUCT, "<t>")
    vary = ["operation.top_speed=6:9:2"]
    ds = StabilityMap(config, vary, tmp_path / "m.zarr", samples=6, seed=7, n_jobs=2).run()
    point = Grid(config, vary).point_config(1)
    Campaign(point, tmp_path / "c.zarr", samples=6, seed=7, progress=False).run()
    campaign = open_store(tmp_path / "c.zarr")
    for name in ("a0", "speed_max", "torque_mean", "period", "period_spectrum"):
        np.testing.assert_array_equal(ds[name].isel(top_speed=1).values, campaign[name].values)
    # the mean-parameter run has no fluctuation: it differs from every realization
    assert np.all(ds.speed_swing.isel(top_speed=1).values != ds.deterministic_severity.values[1])
