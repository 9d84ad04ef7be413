import numpy as np
import pytest

from stickslip.model.drillstring import Drillstring, Section, field_case
from stickslip.model.fem import assemble, build_mesh, elements_per_section
from stickslip.model.modal import modal_model

from .reference.transfer_matrix import exact_frequencies_hz


def uniform_bar(length=1000.0):
    return Drillstring(sections=(Section(length=length, outer_diameter=0.14, inner_diameter=0.1),),
                       density=7800.0, shear_modulus=80e9)


def test_uniform_bar_frequencies_converge_like_h_squared():
    bar = uniform_bar()
    c = bar.wave_speed
    n = np.arange(1, 4)
    exact = (2 * n - 1) * np.pi * c / (2 * bar.length)  # clamped-free bar, rad/s
    errors = []
    for elements in (20, 40, 80):
        omega = modal_model(bar, elements=elements, modes=3).omega
        errors.append(np.abs(omega - exact) / exact)
    errors = np.array(errors)
    assert np.all(errors[-1] < 2e-3)
    ratios = errors[:-1] / errors[1:]
    assert np.allclose(ratios, 4.0, rtol=0.05), ratios  # halving h divides the error by 4


def test_field_case_first_five_frequencies_match_transfer_matrices():
    well = field_case()
    sections = [(s.length, s.outer_diameter, s.inner_diameter) for s in well.sections]
    exact = exact_frequencies_hz(sections, well.density, well.shear_modulus, count=5)
    fem = modal_model(well, elements=100, modes=5).frequencies_hz
    assert np.all(np.abs(fem - exact) / exact < 0.005), (fem, exact)
    assert 0.12 < fem[0] < 0.14  # DESIGN.md: first torsional mode near 0.13 Hz


def test_mesh_respects_section_boundaries():
    well = field_case()
    mesh = build_mesh(well, 100)
    assert mesh.h.size == 100
    for depth in well.boundaries:
        assert np.min(np.abs(mesh.x - depth)) < 1e-9 * well.length
    assert min(mesh.elements_per_section) >= 1


def test_element_split_minimises_the_longest_element():
    well = field_case()
    counts = np.array(elements_per_section(well, 100))
    lengths = np.array([s.length for s in well.sections])
    longest = np.max(lengths / counts)
    # moving any one element from one section to another cannot make the longest element shorter
    for i in range(len(counts)):
        for j in range(len(counts)):
            if i != j and counts[i] > 1:
                trial = counts.copy()
                trial[i] -= 1
                trial[j] += 1
                assert np.max(lengths / trial) >= longest - 1e-12


def test_matrices_are_symmetric_positive_definite_and_conserve_mass():
    well = field_case()
    mesh = build_mesh(well, 50)
    mass, stiff = assemble(well, mesh, clamp_top=False)
    assert np.allclose(mass, mass.T) and np.allclose(stiff, stiff.T)
    inertia = sum(well.density * s.polar_moment * s.length for s in well.sections)
    assert mass.sum() == pytest.approx(inertia, rel=1e-12)  # rigid rotation: total inertia
    assert np.allclose(stiff @ np.ones(51), 0.0, atol=1e-6 * stiff.max())  # no rigid stiffness
    clamped_m, clamped_k = assemble(well, mesh)
    assert np.all(np.linalg.eigvalsh(clamped_k) > 0) and np.all(np.linalg.eigvalsh(clamped_m) > 0)


def test_modes_are_mass_normalised_with_positive_bit_values():
    well = field_case()
    model = modal_model(well, elements=60, modes=6)
    mass, stiff = assemble(well, build_mesh(well, 60))
    phi = model.shapes
    assert np.allclose(phi.T @ mass @ phi, np.eye(6), atol=1e-9)
    assert np.allclose(phi.T @ stiff @ phi, np.diag(model.omega**2), rtol=1e-9, atol=1e-6)
    assert np.all(model.phi_bit > 0)


def test_damping_ratio_list_last_value_holds():
    model = modal_model(field_case(), modes=7, damping_ratios=(0.005, 0.03, 0.03, 0.005))
    assert model.damping_ratio.tolist() == [0.005, 0.03, 0.03, 0.005, 0.005, 0.005, 0.005]


@pytest.mark.parametrize("kwargs, fragment", [
    (dict(length=-1.0, outer_diameter=0.14, inner_diameter=0.1), "length must be > 0 m, got -1"),
    (dict(length=10.0, outer_diameter=0.14, inner_diameter=0.15),
     "inner_diameter must be < outer_diameter (0.14 m), got 0.15"),
])
def test_bad_sections_name_the_key_value_and_rule(kwargs, fragment):
    with pytest.raises(ValueError, match=None) as err:
        Section(**kwargs)
    assert fragment in str(err.value)


def test_more_modes_than_degrees_of_freedom_is_refused():
    with pytest.raises(ValueError, match=r"modes must be an integer in \[1, 10\]"):
        modal_model(field_case(), elements=10, modes=11)


def test_a_disc_at_the_bit_and_sections_of_other_materials_against_transfer_matrices():
    from stickslip.model.drillstring import Drillstring, Section
    from stickslip.model.modal import modal_model

    from .reference.transfer_matrix import frequencies_with_materials_hz

    # a lab-like shaft of aluminium over a steel collar, with a 2 kg m^2 disc at the bit
    shaft = Section(name="shaft", length=2.0, outer_diameter=0.02, inner_diameter=0.0,
                    shear_modulus=26e9, density=2700.0)
    collar = Section(name="collar", length=0.5, outer_diameter=0.05, inner_diameter=0.02)
    string = Drillstring(sections=(shaft, collar), density=7850.0, shear_modulus=80e9,
                         bit_inertia=2.0)
    model = modal_model(string, elements=400, modes=3)
    reference = [(2.0, 0.02, 0.0, 26e9, 2700.0), (0.5, 0.05, 0.02, 80e9, 7850.0)]
    exact = frequencies_with_materials_hz(reference, 2.0, 3, f_max_hz=4000.0)
    np.testing.assert_allclose(model.frequencies_hz, exact, rtol=2e-3)
    # the disc dominates the first mode: near the one-degree-of-freedom sqrt(k / J) / (2 pi)
    k = 1.0 / (2.0 / (26e9 * shaft.polar_moment) + 0.5 / (80e9 * collar.polar_moment))
    assert model.frequencies_hz[0] == pytest.approx(np.sqrt(k / 2.0) / (2 * np.pi), rel=0.02)


def test_per_section_materials_equal_to_the_strings_change_nothing():
    from stickslip.model.drillstring import Section, field_case
    from stickslip.model.modal import modal_model

    base = field_case()
    same = type(base)(sections=tuple(Section(**{**s.__dict__, "shear_modulus": base.shear_modulus,
                                                 "density": base.density}) for s in base.sections),
                      density=base.density, shear_modulus=base.shear_modulus)
    a, b = modal_model(base), modal_model(same)
    np.testing.assert_array_equal(a.omega, b.omega)
    np.testing.assert_array_equal(a.phi_bit, b.phi_bit)
