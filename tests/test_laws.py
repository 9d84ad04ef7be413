import numpy as np
import pytest

from stickslip.model.bitrock import Hysteresis, ReversibleLaw, hysteretic_law


def seed_eq11(w, a0=4705.80, a1=8105.70, a2=4.02, a3=4.00):
    # written out by hand from the seed's Eq. 11, element by element
    return [a0 * (np.tanh(a1 * x) + a2 * x / (1 + a3 * x * x)) for x in w]


def test_reversible_law_is_seed_eq_11_and_odd():
    w = np.array([-20.0, -1.0, -1e-4, 0.0, 1e-4, 0.5, 12.57, 30.0])
    law = ReversibleLaw()
    assert np.allclose(law.torque(w), seed_eq11(w), rtol=1e-14)
    assert np.allclose(law.torque(-w), -law.torque(w))


def test_hysteresis_factor_follows_eq_13_with_floor():
    law = hysteretic_law()
    w, a = 5.0, 40.0
    expected = law.base.torque(w) * (1 + 1.95 * np.tanh(3e-3 * a))
    assert law.torque(w, a) == pytest.approx(expected, rel=1e-14)
    # decelerating at positive speed lowers the torque; mirrored at negative speed
    assert law.torque(w, -a) < law.base.torque(w) < law.torque(w, a)
    assert law.torque(-w, a) == pytest.approx(-law.torque(w, -a))
    # beyond atanh(1/g1)/g2 the published factor turns negative: floored at zero
    assert law.torque(w, -1000.0) == 0.0


def test_parameters_may_be_arrays_over_realizations():
    a0 = np.array([4000.0, 4705.8, 5000.0])
    law = Hysteresis(base=ReversibleLaw(a0=a0), g1=1.95, g2=3e-3)
    torque = law.torque(10.0, 0.0)
    assert torque.shape == (3,)
    assert np.allclose(torque / a0, torque[1] / 4705.8)
    kp = law.kernel_parameters(3)
    assert kp["a0"].tolist() == a0.tolist() and kp["g1"].tolist() == [1.95] * 3


def test_hysteresis_needs_the_acceleration():
    with pytest.raises(TypeError, match="acceleration"):
        hysteretic_law().torque(1.0)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="a0 must be > 0 N m, got -1"):
        ReversibleLaw(a0=-1.0)
    with pytest.raises(ValueError, match="g2 must be >= 0"):
        hysteretic_law(g2=-1.0)


def test_a_weakening_law_is_accepted_inside_its_edge_and_refused_beyond():
    from stickslip.config.parse import parse_config

    law = ReversibleLaw(a0=3.0, a1=8000.0, a2=-0.06, a3=0.001)  # edge -2 sqrt(a3) = -0.0632
    w = np.linspace(1e-3, 200.0, 20001)
    assert np.all(law.torque(w) > 0)  # resists at every positive speed
    assert law.torque(1 / np.sqrt(0.001)) == pytest.approx(3.0 * (1 - 0.06 / (2 * np.sqrt(0.001))), rel=1e-9)
    with pytest.raises(ValueError, match=r"a2 must be >= 0, or > -2 sqrt\(a3\) = -0.06325 with a3 = 0.001"):
        ReversibleLaw(a0=3.0, a2=-0.1, a3=0.001)
    with pytest.raises(ValueError, match=r"realization 1"):
        ReversibleLaw(a0=3.0, a2=np.array([-0.01, -0.1]), a3=0.001)
    with pytest.raises(ValueError, match="a2"):  # no a3: the fall would never end
        ReversibleLaw(a0=3.0, a2=-0.01, a3=0.0)
    parse_config("[bit]\na2 = -0.05\na3 = 0.001\n").bit.build()
    with pytest.raises(ValueError, match="a2"):
        parse_config("[bit]\na2 = -0.5\na3 = 0.001\n").bit.build()


@pytest.mark.parametrize("a2", [4.02, -0.3])
def test_the_steepest_fall_and_the_peak_match_a_fine_grid(a2):
    from stickslip.model.bitrock.laws import falling_slope, peak_excess, reversible_torque

    a0, a3, g1 = 10.0, 4.0 if a2 > 0 else 0.04, 0.5
    w = np.linspace(0.01, 100.0, 2_000_001)  # tanh saturated (a1 w > 80): the Stribeck term alone
    torque = reversible_torque(w, a0, 8105.7, a2, a3)
    slope = np.diff(torque) / np.diff(w)
    assert falling_slope(a0, a2, g1) == pytest.approx(-slope.min() * (1 + g1), rel=1e-3)
    assert a0 * (1 + peak_excess(a2, a3)) == pytest.approx(max(torque.max(), a0), rel=1e-6)
