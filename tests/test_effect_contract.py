"""The effect contract: a new effect is one class (here a constant offset torque at the bit,
defined in this file only) and the config reads and writes its key, the solver takes its terms
and the diagnosis searches it, with no other file changed."""

from dataclasses import dataclass

import numpy as np
import pytest

from stickslip.config.parse import parse_config
from stickslip.config.write import write_config
from stickslip.diagnose.diagnosis import Diagnosis
from stickslip.model.bitrock import ReversibleLaw
from stickslip.model.bitrock.effects import EFFECTS, Effect, SolverEffects, register, unregister
from stickslip.records.read import record_from_arrays
from stickslip.solver.scheme import integrate

OMEGA = 12.57


@dataclass(frozen=True)
class OffsetTorque(Effect):
    """A constant resisting torque at the bit, ``[bit] offset_torque`` (N m): a modal force
    ``phi_bit T`` (the kernel subtracts ``extra_force`` like the bit torque's ``phi T``)."""

    name: str = "offset_torque"
    parameter: str = "offset_torque"
    unit: str = "N m"
    level: str = "dynamics"
    description: str = "a constant torque on the bit"
    rule: str = "be a number >= 0 N m"
    grid: tuple = (0.0, 500.0, 1000.0, 2000.0)
    needs_model: bool = True

    def solver_terms(self, value, *, model=None, top_speed=0.0) -> SolverEffects:
        if np.ndim(value) == 0:
            return SolverEffects(extra_force=model.phi_bit * float(value))
        return SolverEffects(extra_force=np.array(model.phi_bit, float),
                             extra_scale=np.asarray(value, float))


@pytest.fixture
def offset():
    effect = register(OffsetTorque())
    yield effect
    unregister(effect.name)


def test_the_config_reads_checks_and_writes_a_new_effects_key(offset):
    config = parse_config("[bit]\nlaw = 'reversible'\noffset_torque = 800.0\n", "c.toml")
    assert config.effects["offset_torque"] == 800.0
    again = parse_config(write_config(config), "written")
    assert again.effects == config.effects and again.bit == config.bit
    with pytest.raises(ValueError, match=r"c.toml: \[bit\] offset_torque must be a number >= 0 N m, got -1"):
        parse_config("[bit]\noffset_torque = -1\n", "c.toml")
    unregister(offset.name)
    with pytest.raises(ValueError, match="unknown key 'offset_torque'"):
        parse_config("[bit]\noffset_torque = 800.0\n", "c.toml")


def test_the_solver_takes_its_terms_and_the_physics_follows(offset):
    config = parse_config("[bit]\nlaw = 'reversible'\noffset_torque = 1500.0\n")
    model = config.modal_model()
    dt = 0.512e-3
    speeds = [integrate(model, ReversibleLaw(), top_speed=OMEGA, duration=0.01, dt=dt,
                        output_rate=1 / dt, effects=effects)["bit_speed"][0]
              for effects in (None, config.solver_effects())]
    # from rest in the rotating frame (q = q' = 0) the bit decelerates by B (T_law + T_offset),
    # B = sum phi_i^2: the offset alone adds -B T_offset dt a step
    expected = -model.bit_compliance * 1500.0 * dt * np.arange(6)
    np.testing.assert_allclose((speeds[1] - speeds[0])[:6], expected, rtol=1e-3, atol=1e-9)
    # per-realization values through extra_scale give the same bits as scalars one at a time
    scaled = config.solver_effects({"offset_torque": np.array([0.0, 1500.0])})
    both = integrate(model, ReversibleLaw(), top_speed=OMEGA, duration=20.0, effects=scaled,
                     n_realizations=2)
    alone = integrate(model, ReversibleLaw(), top_speed=OMEGA, duration=20.0,
                      effects=SolverEffects(extra_force=np.array(model.phi_bit), extra_scale=1500.0))
    np.testing.assert_array_equal(both["bit_speed"][1], alone["bit_speed"][0])


@pytest.mark.slow
def test_the_diagnosis_searches_the_new_effect(offset):
    config = parse_config("[bit]\nlaw = 'reversible'\n[operation]\ntop_speed = 12.57\n")
    model = config.modal_model()
    out = integrate(model, ReversibleLaw(), top_speed=OMEGA, duration=140.0,
                    effects=SolverEffects(extra_force=model.phi_bit * 1000.0))
    keep = out["time"] >= 20
    rng = np.random.default_rng(5)
    record = record_from_arrays(out["time"][keep] - 20, out["bit_speed"][0, keep]
                                + 0.05 * rng.standard_normal(int(keep.sum())),
                                out["bit_torque"][0, keep], OMEGA)
    diagnosis = Diagnosis(config, baseline="reversible").fit(record)
    tried = {c["effect"] for c in diagnosis.summary()["candidates"]}
    assert tried == set(EFFECTS)
    assert "offset_torque" in tried
