"""The compiled kernel: a realization's bits do not depend on the lane width, on its place in
a block of eight lanes or on the other realizations of the block."""

import numpy as np
import pytest

from stickslip.bitrock import hysteretic_law
from stickslip.bitrock.effects import mud_damping_terms
from stickslip.drillstring import field_case
from stickslip.modal import modal_model
from stickslip.solver import integrate

OMEGA = 12.57
SERIES = ("bit_speed", "bit_torque", "bit_acceleration", "top_torque", "status")


@pytest.fixture(scope="module")
def model():
    return modal_model(field_case())


def _random_batch(n, seed=3):
    rng = np.random.default_rng(seed)
    law = hysteretic_law(a0=rng.uniform(4300.0, 5100.0, n), g1=rng.uniform(1.5, 2.2, n),
                         a2=rng.uniform(3.0, 5.0, n))
    effects = {"viscous": rng.uniform(0.0, 20.0, n), "static_ratio": rng.uniform(1.0, 1.3, n),
               "memory_time": rng.uniform(0.0, 0.05, n)}
    factor = rng.uniform(0.9, 1.1, (n, 401))
    return law, effects, factor


def _run(model, law, effects, factor, lanes, **kw):
    return integrate(model, law, top_speed=OMEGA, duration=8.0, torque_factor=factor,
                     factor_rate=50.0, effects=effects, lanes=lanes, **kw)


def _assert_same(a, b, rows_a=slice(None), rows_b=slice(None)):
    for name in SERIES:
        np.testing.assert_array_equal(a[name][rows_a], b[name][rows_b], err_msg=name)


def test_one_lane_and_eight_lanes_give_the_same_bits(model):
    law, effects, factor = _random_batch(11)  # one full block of eight and a padded one
    _assert_same(_run(model, law, effects, factor, lanes=1), _run(model, law, effects, factor, lanes=8))


@pytest.mark.parametrize("modes", [1, 3, 4, 6, 9])
def test_one_lane_holding_its_modes_in_vectors_matches_eight_lanes(modes):
    # one lane holds its modes four to a vector, zero-padded: every padding must agree
    few = modal_model(field_case(), elements=40, modes=modes)
    law, effects, factor = _random_batch(3, seed=modes)
    _assert_same(_run(few, law, effects, factor, lanes=1), _run(few, law, effects, factor, lanes=8))


def test_mud_damping_path_gives_the_same_bits_in_lanes(model):
    law, effects, factor = _random_batch(5, seed=4)
    damping, force = mud_damping_terms(model, 0.02, OMEGA)
    effects = {**effects, "extra_damping": damping, "extra_force": force,
               "extra_scale": np.linspace(0.5, 1.5, 5)}
    _assert_same(_run(model, law, effects, factor, lanes=1), _run(model, law, effects, factor, lanes=8))


def test_a_realization_is_independent_of_its_block(model):
    law, effects, factor = _random_batch(11)
    batch = _run(model, law, effects, factor, lanes=8)
    r = 9  # in the second, padded block
    alone_law = hysteretic_law(**{k: v[r:r + 1] for k, v in law.kernel_parameters(11).items()})
    alone = _run(model, alone_law, {k: v[r:r + 1] for k, v in effects.items()}, factor[r:r + 1],
                 lanes=8)
    _assert_same(batch, alone, rows_a=slice(r, r + 1))


def test_a_diverging_lane_leaves_its_neighbours_alone(model):
    _, effects, factor = _random_batch(8, seed=5)
    a0 = np.linspace(2400.0, 2700.0, 8)
    calm = hysteretic_law(a0=a0.copy())
    a0[3] = 4705.8  # its bit speed peaks near 32.8 rad/s, beyond the limit of 30
    hot = hysteretic_law(a0=a0)
    out = _run(model, hot, effects, factor, lanes=8, speed_limit=30.0)
    ref = _run(model, calm, effects, factor, lanes=8, speed_limit=30.0)
    assert out["status"].tolist() == [0, 0, 0, 1, 0, 0, 0, 0]
    assert ref["status"].tolist() == [0] * 8
    keep = np.arange(8) != 3
    _assert_same(out, ref, rows_a=keep, rows_b=keep)


def test_kernel_tanh_against_numpy_over_the_unsaturated_range(model):
    # the initial bit torque is a0 (tanh(a1 Omega) + a2 Omega / (1 + a3 Omega^2)): it exercises
    # the kernel's own exp polynomial over a1 Omega in (0, 19)
    a1 = np.linspace(1e-3, 18.9 / OMEGA, 64)
    law = hysteretic_law(a0=np.full(64, 4705.8), a1=a1)
    out = integrate(model, law, top_speed=OMEGA, duration=0.1, lanes=8)
    p = law.kernel_parameters(64)
    expected = p["a0"] * (np.tanh(a1 * OMEGA) + p["a2"] * OMEGA / (1 + p["a3"] * OMEGA**2))
    np.testing.assert_allclose(out["bit_torque"][:, 0], expected, rtol=4e-16 * 8, atol=0)
