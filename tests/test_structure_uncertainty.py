"""Structural uncertainty (issue 17): random fields along the string, random reduced matrices,
per-realization modes in the kernel's lanes, and what a campaign store keeps of them.

References are independent of the code under test: a transfer-matrix root finder over the
element-wise properties (tests/reference/transfer_matrix_elements.py), a dense generalized
eigen-solve, first-order perturbation theory, and the SG+ ensemble's own moments."""

import math

import numpy as np
import pytest

from .reference.transfer_matrix_elements import exact_frequencies_hz
from stickslip.campaign.runner import Campaign
from stickslip.campaign.store import open_store
from stickslip.config.parse import parse_config
from stickslip.config.write import write_config
from stickslip.errors import StickslipError
from stickslip.model.random_structure import (ModalBatch, lanczos_modes, rediagonalise,
                                              stability_limits, structure_of)
from stickslip.solver import kernel
from stickslip.solver.scheme import integrate, stability_limit
from stickslip.stochastic.matrices import dispersion_of, germ_matrices, max_dispersion, random_matrix

FIELDS = """
[uncertainty.shear_modulus]
field = "lognormal"
dispersion = 0.1
correlation_length = 500.0
[uncertainty.density]
field = "lognormal"
dispersion = 0.05
correlation_length = 300.0
[uncertainty.outer_diameter]
field = "lognormal"
dispersion = 0.02
correlation_length = 1000.0
"""
ALL = FIELDS + """
[uncertainty.matrices]
mass_dispersion = 0.1
stiffness_dispersion = 0.15
[uncertainty.damping_ratios]
distribution = "gamma"
dispersion = 0.2
"""
KERNELS = kernel.available()
NUMPY = kernel.resolve() == "numpy"  # the default kernel is the NumPy one: shorter campaigns


# -- config -------------------------------------------------------------------------------------

def test_tables_round_trip_through_the_writer():
    config = parse_config(ALL + '[uncertainty.a0]\ndistribution = "gamma"\nmean = 4705.8\n'
                          "dispersion = 0.1\n", "a.toml")
    again = parse_config(write_config(config), "b.toml")
    assert again.uncertainty == config.uncertainty
    assert set(config.uncertainty) == {"shear_modulus", "density", "outer_diameter", "matrices",
                                       "damping_ratios", "a0"}


@pytest.mark.parametrize("table, message", [
    ('[uncertainty.shear_modulus]\nfield = "gaussian"\ndispersion = 0.1\ncorrelation_length = 5.0',
     "[uncertainty.shear_modulus] field must be 'lognormal', got 'gaussian'"),
    ('[uncertainty.density]\nfield = "lognormal"\ndispersion = -0.1\ncorrelation_length = 5.0',
     "[uncertainty.density] dispersion must be a number in [0, 1], got -0.1"),
    ('[uncertainty.density]\nfield = "lognormal"\ndispersion = 0.1\ncorrelation_length = 0.0',
     "[uncertainty.density] correlation_length must be a number > 0 m, got 0"),
    ('[uncertainty.outer_diameter]\nfield = "lognormal"\ndispersion = 0.1',
     "[uncertainty.outer_diameter] missing key 'correlation_length'"),
    ('[uncertainty.matrices]\nmass_dispersion = 0.95',
     "[uncertainty.matrices] mass_dispersion must be < 0.8563 (sqrt((m+1)/(m+5)) for m = 10 "
     "modes, the positive-definite ensemble's limit), got 0.95"),
    ('[uncertainty.matrices]\nmass = 0.1', "[uncertainty.matrices] unknown key 'mass'"),
    ('[uncertainty.damping_ratios]\ndistribution = "beta"\ndispersion = 0.1',
     "[uncertainty.damping_ratios] distribution must be 'gamma', got 'beta'"),
])
def test_bad_tables_get_one_line_errors_naming_key_value_and_rule(table, message):
    with pytest.raises(StickslipError) as err:
        parse_config(table + "\n", "bad.toml")
    text = str(err.value)
    assert "\n" not in text and text.startswith("bad.toml: ") and message in text


# -- the reduction --------------------------------------------------------------------------------

def sampled(text=FIELDS, n=4, seed=3):
    config = parse_config(text)
    structure = structure_of(config)
    return config, structure, structure.sample(seed, 0, n)


def test_natural_frequencies_match_a_transfer_matrix_solution_of_the_sampled_string():
    _, structure, drawn = sampled()
    assert structure.active and drawn["valid"].all()
    for j in range(drawn["valid"].size):
        fields = drawn["fields"]
        assert np.std(fields["shear_modulus"][j]) > 0.02 * structure.nominal["shear_modulus"][0]
        ip = np.pi / 32 * (fields["outer_diameter"][j]**4 - structure.inner_diameter**4)
        exact = exact_frequencies_hz(structure.h, fields["shear_modulus"][j], fields["density"][j],
                                     ip, 10, 1.3 * drawn["natural_frequency"][j, -1])
        assert exact.size == 10
        # the FEM's discretisation error with 100 elements: 0.001 % (mode 1) to 0.41 % (mode 10)
        np.testing.assert_allclose(drawn["natural_frequency"][j], exact, rtol=5e-3)


def dense_modes(h, rho, g, ip, modes):
    """An independent generalized solve of the element-wise string (dense, Cholesky)."""
    me, ke = rho * ip * h / 6, g * ip / h
    n = h.size
    mass, stiff = np.zeros((n + 1, n + 1)), np.zeros((n + 1, n + 1))
    for e in range(n):
        mass[e:e + 2, e:e + 2] += me[e] * np.array([[2, 1], [1, 2]])
        stiff[e:e + 2, e:e + 2] += ke[e] * np.array([[1, -1], [-1, 1]])
    mass, stiff = mass[1:, 1:], stiff[1:, 1:]
    inv_l = np.linalg.inv(np.linalg.cholesky(mass))
    lam, y = np.linalg.eigh(inv_l @ stiff @ inv_l.T)
    shapes = inv_l.T @ y[:, :modes]
    return lam[:modes], shapes * np.sign(shapes[-1])


def test_lanczos_modes_equal_a_dense_solve_and_do_not_depend_on_the_batch():
    _, structure, drawn = sampled(n=6)
    f = drawn["fields"]
    ip = np.pi / 32 * (f["outer_diameter"]**4 - structure.inner_diameter**4)
    lam, shapes, _, refined = lanczos_modes(structure.h, f["density"], f["shear_modulus"], ip, 10)
    assert not refined.any()
    for j in range(6):
        ref_lam, ref_shapes = dense_modes(structure.h, f["density"][j], f["shear_modulus"][j], ip[j], 10)
        np.testing.assert_allclose(lam[j], ref_lam, rtol=1e-9)
        np.testing.assert_allclose(shapes[j], ref_shapes, atol=1e-6 * np.abs(ref_shapes).max())
    alone = lanczos_modes(structure.h, f["density"][4:5], f["shear_modulus"][4:5], ip[4:5], 10)
    assert np.array_equal(alone[0][0], lam[4]) and np.array_equal(alone[1][0], shapes[4])


def test_too_few_lanczos_steps_fall_back_to_the_dense_solve():
    _, structure, drawn = sampled(n=3)
    f = drawn["fields"]
    ip = np.pi / 32 * (f["outer_diameter"]**4 - structure.inner_diameter**4)
    lam, shapes, _, refined = lanczos_modes(structure.h, f["density"], f["shear_modulus"], ip, 10,
                                            steps=12)
    assert refined.all()  # 12 steps leave the 10th pair's residual far above the tolerance
    for j in range(3):
        ref_lam, ref_shapes = dense_modes(structure.h, f["density"][j], f["shear_modulus"][j], ip[j], 10)
        np.testing.assert_allclose(lam[j], ref_lam, rtol=1e-9)
        np.testing.assert_allclose(shapes[j], ref_shapes, atol=1e-6 * np.abs(ref_shapes).max())


def test_zero_dispersion_samples_the_nominal_model():
    config, structure, drawn = sampled(FIELDS.replace("0.1\n", "0.0\n").replace("0.05\n", "0.0\n")
                                       .replace("0.02\n", "0.0\n"))
    assert not structure.active
    nominal = config.modal_model()
    np.testing.assert_allclose(drawn["natural_frequency"], np.tile(nominal.frequencies_hz, (4, 1)),
                               rtol=1e-11)


def test_field_frequency_variance_follows_first_order_perturbation_theory():
    """delta lambda_i = sum_e eps_e phi_i^T K_e phi_i for a relative change eps_e of G in
    element e: Var(omega_i) / omega_i^2 = s^T C s / (4 lambda_i^2), C the field's covariance."""
    dispersion, length = 0.01, 500.0
    config, structure, drawn = sampled(f'[uncertainty.shear_modulus]\nfield = "lognormal"\n'
                                       f'dispersion = {dispersion}\ncorrelation_length = {length}\n',
                                       n=1500, seed=11)
    nominal = config.modal_model()
    g = structure.nominal["shear_modulus"]
    ip = np.pi / 32 * (structure.nominal["outer_diameter"]**4 - structure.inner_diameter**4)
    ke = g * ip / structure.h
    phi = np.vstack([np.zeros(10), nominal.shapes])  # with the clamped top node
    s = ke[:, None] * np.diff(phi, axis=0)**2  # element strain energies x 2: phi^T K_e phi
    lag = np.abs(structure.x[:, None] - structure.x[None, :])
    cov = np.log1p(dispersion**2) * np.exp(-lag / length)  # of log G ~ relative change
    predicted = np.sqrt(np.einsum("ei,ef,fi->i", s, cov, s)) / (2 * nominal.omega**2)
    measured = np.std(drawn["natural_frequency"], axis=0) / nominal.frequencies_hz
    # 1500 draws: the sample std's relative error is about 1/sqrt(2 x 1500) = 1.8 %
    np.testing.assert_allclose(measured, predicted, rtol=0.08)


# -- random matrices ------------------------------------------------------------------------------

def test_germ_matrices_are_positive_definite_with_mean_identity_and_the_asked_dispersion():
    n = 10
    for dispersion in (0.1, 0.5, 0.75):
        g = germ_matrices(n, dispersion, 4000, rng=5)
        assert np.all(np.linalg.eigvalsh(g)[:, 0] > 0)
        np.testing.assert_allclose(g, np.swapaxes(g, 1, 2))
        # E G = I: each entry's sample mean within 5 standard errors (Var G_jk <= 2 delta^2/(n+1))
        se = math.sqrt(2 * dispersion**2 / (n + 1) / 4000)
        assert np.max(np.abs(g.mean(axis=0) - np.eye(n))) < 5 * se
        assert dispersion_of(g, np.eye(n)) == pytest.approx(dispersion, rel=0.03)
    with pytest.raises(StickslipError, match=r"dispersion must lie in \[0, 0.8563\)"):
        germ_matrices(n, max_dispersion(n), 1)


def test_random_matrix_mean_tends_to_the_nominal_as_the_sample_grows():
    a = np.diag(np.arange(1.0, 6.0)**2) + 0.3
    errors = [np.abs(random_matrix(a, 0.3, count, rng=7).mean(axis=0) - a).max()
              for count in (100, 10000)]
    assert errors[1] < errors[0] / 4  # the sample error falls like 1 / sqrt(count): 10x here
    # the germ back from the samples, L^-T A_k L^-1 (A = L^T L), has the asked dispersion
    inv = np.linalg.inv(np.linalg.cholesky(a).T)
    germs = inv.T @ random_matrix(a, 0.3, 10000, rng=8) @ inv
    assert dispersion_of(germs, np.eye(5)) == pytest.approx(0.3, rel=0.03)


def test_small_stiffness_dispersion_reproduces_perturbation_theory_for_the_frequencies():
    """omega_i' = omega_i sqrt(G_ii) to first order, Var G_ii = 2 delta^2 / (n + 1) (SG+), so
    the coefficient of variation of omega_i is delta / sqrt(2 (n + 1))."""
    config = parse_config("")
    model = config.modal_model()
    n, dispersion, count = model.modes, 0.02, 4000
    rng = np.random.default_rng(2)
    eye = np.broadcast_to(np.eye(n), (count, n, n))
    omega, _, _ = rediagonalise(np.tile(model.omega, (count, 1)), np.tile(model.phi_bit, (count, 1)),
                                np.tile(model.participation, (count, 1)), eye.copy(),
                                germ_matrices(n, dispersion, count, rng))
    cv = np.std(omega, axis=0) / model.omega
    np.testing.assert_allclose(cv, dispersion / math.sqrt(2 * (n + 1)), rtol=0.08)
    np.testing.assert_allclose(omega.mean(axis=0), model.omega, rtol=1e-3)


def test_matrices_and_damping_sampled_per_realization():
    _, structure, drawn = sampled(ALL, n=50)
    nominal = structure.nominal_model
    ratios = drawn["damping_ratio"]
    assert ratios.shape == (50, 10) and np.all(ratios > 0) and np.all(ratios < 1)
    assert np.std(ratios[:, 0]) / nominal.damping_ratio[0] == pytest.approx(0.2, rel=0.35)
    batch = drawn["batch"]
    assert np.all(batch.phi_bit > 0) and np.all(np.diff(batch.omega, axis=1) > 0)


# -- the kernel -----------------------------------------------------------------------------------

def run(model, batch, n, kernel_name, lanes=None, duration=20.0):
    config = parse_config("")
    law = config.bit.build(a0=np.linspace(0.9, 1.1, n) * config.bit.a0)
    return integrate(model, law, top_speed=config.operation.top_speed, duration=duration,
                     dt=config.simulation.dt, modal_batch=batch, kernel_name=kernel_name, lanes=lanes)


@pytest.mark.parametrize("name", KERNELS)
def test_per_realization_modes_equal_to_the_nominal_give_the_shared_bits(name):
    model = parse_config("").modal_model()
    duration = 20.0 if name == "c" else 4.0
    shared = run(model, None, 11, name, duration=duration)
    own = run(model, ModalBatch.repeat(model, 11), 11, name, duration=duration)
    for key in ("bit_speed", "bit_torque", "top_torque"):
        assert np.array_equal(shared[key], own[key], equal_nan=True), key


@pytest.mark.parametrize("name", KERNELS)
def test_a_realizations_bits_do_not_depend_on_its_batch_or_lanes(name):
    config, structure, drawn = sampled(ALL, n=19)
    model, batch = config.modal_model(), drawn["batch"]
    duration = 20.0 if name == "c" else 4.0  # the NumPy kernel: about 40x slower on 19
    full = run(model, batch, 19, name, duration=duration)
    assert np.all(full["status"] == 0)
    widths = (None, 8, 1) if name == "c" else (None,)
    for lanes in widths:
        for rows in (slice(0, 1), slice(3, 12), slice(2, 19)):
            config_law = config.bit.build(a0=np.linspace(0.9, 1.1, 19)[rows] * config.bit.a0)
            part = integrate(model, config_law, top_speed=config.operation.top_speed, duration=duration,
                             dt=config.simulation.dt, modal_batch=batch.rows(rows),
                             kernel_name=name, lanes=lanes)
            assert np.array_equal(part["bit_speed"], full["bit_speed"][rows]), (lanes, rows)
    # the realizations differ: each lane runs its own modes
    assert np.ptp(full["bit_speed"][:, -1]) > 0


@pytest.mark.skipif("c" not in KERNELS, reason="no C kernel")
def test_the_numpy_kernel_agrees_with_the_c_kernel_on_per_realization_modes():
    config, _, drawn = sampled(ALL, n=5)
    model = config.modal_model()
    c = run(model, drawn["batch"], 5, "c", duration=8.0)
    numpy = run(model, drawn["batch"], 5, "numpy", duration=8.0)
    np.testing.assert_allclose(numpy["bit_speed"], c["bit_speed"], rtol=0, atol=1e-9 * 12.57 * 100)


def test_stability_limits_vectorised_equal_the_scalar_bisection():
    model = parse_config("").modal_model()
    limits = stability_limits(model.omega[None, :], model.damping_ratio[None, :])
    assert limits.min() == pytest.approx(stability_limit(model)[0], rel=1e-13)


# -- campaigns ------------------------------------------------------------------------------------

BASE = f"""
[simulation]
duration = {6.0 if NUMPY else 12.0}
[uncertainty.a0]
distribution = "gamma"
mean = 4705.80
dispersion = 0.1
"""
SERIES = ("bit_speed", "bit_torque", "top_torque", "a0", "status", "period", "speed_max")


def campaign(text, store, **kw):
    options = {"samples": 12, "seed": 4, "batch_size": 8, "n_jobs": 1, "backend": "sequential",
               "progress": False, **kw}
    Campaign(parse_config(text, "t.toml"), store, **options).run()
    with open_store(store) as ds:
        return {name: ds[name].values for name in ds.data_vars if "envelope" not in name}


def test_zero_dispersion_gives_todays_campaign_bit_for_bit(tmp_path):
    today = campaign(BASE, tmp_path / "a.zarr")
    zero = campaign(BASE + FIELDS.replace("0.1\n", "0.0\n").replace("0.05\n", "0.0\n")
                    .replace("0.02\n", "0.0\n") + "[uncertainty.matrices]\nmass_dispersion = 0.0\n",
                    tmp_path / "b.zarr")
    for name in SERIES:
        assert np.array_equal(today[name], zero[name], equal_nan=True), name
    assert zero["natural_frequency"].shape == (12, 10)
    assert zero["shear_modulus"].shape == (12, 100) and np.ptp(zero["shear_modulus"]) == 0


def test_structural_campaign_keeps_its_draws_and_does_not_depend_on_batching(tmp_path):
    text = BASE + ALL
    one = campaign(text, tmp_path / "a.zarr")
    other = campaign(text, tmp_path / "b.zarr", batch_size=5, n_jobs=2, backend="loky")
    for name in (*SERIES, "natural_frequency", "shear_modulus", "damping_ratio"):
        assert np.array_equal(one[name], other[name], equal_nan=True), name
    assert np.all(one["status"] == 0)
    # the bit-law draws are those of the campaign without structural uncertainty
    assert np.array_equal(one["a0"], campaign(BASE, tmp_path / "c.zarr")["a0"])
    assert np.ptp(one["natural_frequency"][:, 0]) > 0
    with open_store(tmp_path / "a.zarr") as ds:
        assert ds["shear_modulus"].dims == ("realization", "x")
        assert ds["natural_frequency"].dims == ("realization", "mode")
        assert ds["x"].attrs["units"] == "m" and ds["natural_frequency"].attrs["units"] == "Hz"


@pytest.mark.slow  # 6 s with the C kernel, 35 s with the NumPy one
def test_report_shows_the_frequency_spread_and_the_indicators_against_it(tmp_path):
    import json

    from stickslip.comparison.report import build_report
    from stickslip.records.read import load_record

    store = tmp_path / "s.zarr"
    text = BASE.replace("duration = 6.0", "duration = 40.0").replace("duration = 12.0", "duration = 40.0")
    values = campaign(text + FIELDS, store, samples=16)
    record = load_record(__import__("pathlib").Path(__file__).resolve().parents[1] / "data"
                         / "field_reference_120rpm.csv")
    build_report(store, record, tmp_path / "report")
    section = json.loads((tmp_path / "report" / "comparison.json").read_text())["structure"]
    ok = values["status"] == 0
    f1 = values["natural_frequency"][ok, 0]
    assert section["natural_frequency_hz"]["1"]["median"] == pytest.approx(np.median(f1))
    assert section["natural_frequency_hz"]["1"]["q975"] == pytest.approx(np.quantile(f1, 0.975))
    # a stiffer string (higher first frequency) sticks and slips faster
    assert section["spearman_with_first_frequency"]["period"] < -0.5
    assert (tmp_path / "report" / "structure.png").stat().st_size > 0


def load_experiment(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_structure_main_tiny():
    out = load_experiment("bench_structure").main(duration=1.0, batch=8, repeat=1)
    assert out["ok"] == 8 and out["reduction_ms"] > 0 and out["ratio"] > 0


def test_structure_bands_main_tiny(tmp_path):
    out = load_experiment("structure_bands").main(samples=8, duration=6.0 if NUMPY else 15.0,
                                                  out=str(tmp_path), jobs=1)
    assert set(out["cases"]) == {"bit law", "+ fields", "+ matrices", "+ both"}
    assert out["cases"]["+ both"]["f1_hz"]["cv"] > 0
    assert (tmp_path / "structure_bands.png").exists()


def test_lumped_parts_enter_the_sampled_structures():
    """A disc at the bit and a section of another material: the realizations of a vanishing
    field are the nominal modal model (which the FEM tests check against transfer matrices)."""
    text = ("[drillstring]\nbit_inertia = 3.0e4\n[[drillstring.sections]]\nlength = 3000.0\n"
            "outer_diameter = 0.127\ninner_diameter = 0.108\n[[drillstring.sections]]\n"
            "length = 300.0\nouter_diameter = 0.171\ninner_diameter = 0.071\n"
            "shear_modulus = 70e9\ndensity = 8200.0\n[uncertainty.shear_modulus]\n"
            "field = \"lognormal\"\ndispersion = 1e-9\ncorrelation_length = 500.0\n")
    config, structure, drawn = sampled(text, n=2)
    nominal = config.modal_model()
    np.testing.assert_allclose(drawn["natural_frequency"], np.tile(nominal.frequencies_hz, (2, 1)),
                               rtol=1e-6)
    assert structure.nominal["density"][-1] == 8200.0 and structure.nominal["density"][0] == 7800.0
    # without the disc the first mode is higher: the disc is in the model
    free = parse_config(text.replace("bit_inertia = 3.0e4", "bit_inertia = 0.0")).modal_model()
    assert free.frequencies_hz[0] > 1.05 * nominal.frequencies_hz[0]


def test_a_worn_through_draw_is_a_failed_realization_not_a_crash(tmp_path):
    text = ("[[drillstring.sections]]\nlength = 3000.0\nouter_diameter = 0.130\n"
            "inner_diameter = 0.128\n[simulation]\nduration = 5.0\n[uncertainty.outer_diameter]\n"
            "field = \"lognormal\"\ndispersion = 0.5\ncorrelation_length = 200.0\n")
    config = parse_config(text)
    drawn = structure_of(config).sample(1, 0, 8)
    assert not drawn["valid"].all()  # the sampled wall thickness goes below zero somewhere
    Campaign(config, tmp_path / "worn.zarr", samples=8, seed=1, backend="sequential",
             progress=False).run()
    with open_store(tmp_path / "worn.zarr") as ds:
        status = ds.status.values
        failed = status == 2
        assert failed.any() and np.array_equal(failed, ~structure_of(config).sample(1, 0, 8)["valid"])
        assert np.isnan(ds.bit_speed.values[failed]).all()
