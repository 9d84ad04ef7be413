"""Top-drive models (issue 13): stiff, PI-controlled inertia, measured speed.

References: the limits the drives must reach (a constant measured speed is the stiff drive,
very high PI gains and inertia converge to it), the energy balance of the modal equations over
a run, and a two-degree-of-freedom rig integrated independently by scipy's Radau."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import eigh

from stickslip.config.parse import Config, parse_config
from stickslip.config.write import write_config
from stickslip.errors import StickslipError
from stickslip.model.bitrock import law_from_parameters
from stickslip.model.bitrock.effects import SolverEffects
from stickslip.model.drillstring import Drillstring, Section
from stickslip.model.fem import assemble, build_mesh
from stickslip.model.modal import modal_model
from stickslip.model.top_drive import TopDrive, critically_damped
from stickslip.solver import kernel
from stickslip.solver.scheme import integrate

KERNELS = kernel.available()
OMEGA = 12.57
WELL_A = TopDrive("pi", inertia=2900.0, kp=38e3, ki=100e3)  # Aarsnes and Shor's Well A


@pytest.fixture(scope="module")
def field():
    config = Config()
    return config.modal_model(), config.bit.build()


def run(model, law, drive=None, duration=10.0, **kw):
    effects = None if drive is None else SolverEffects(top_drive=drive)
    return integrate(model, law, top_speed=OMEGA, duration=duration, effects=effects, **kw)


@pytest.mark.parametrize("name", KERNELS)
def test_a_constant_measured_speed_is_the_stiff_drive(field, name):
    model, law = field
    stiff = run(model, law, kernel_name=name)
    measured = run(model, law, TopDrive("measured", speed=np.full(11, OMEGA), rate=1.0),
                   kernel_name=name)
    assert np.max(np.abs(measured["bit_speed"] - stiff["bit_speed"])) < 1e-9 * OMEGA
    assert np.all(measured["top_speed"] == OMEGA)
    assert np.all(stiff["top_speed"] == OMEGA)


def test_high_pi_gains_and_inertia_converge_to_the_stiff_drive(field):
    model, law = field
    stiff = run(model, law)["bit_speed"]
    errors = [np.max(np.abs(run(model, law, critically_damped(j, 0.002))["bit_speed"] - stiff))
              for j in (1e4, 1e5, 1e6)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-3  # rad/s, on a bit speed of 0-30 rad/s
    assert errors[0] / errors[2] > 30  # about 1/J


def test_a_compliant_drive_changes_the_dynamics_and_outputs_its_speed_and_torque(field):
    model, law = field
    stiff = run(model, law, duration=30.0)
    pi = run(model, law, WELL_A, duration=30.0)
    late = pi["time"] > 10
    assert np.ptp(pi["top_speed"][0, late]) > 0.1  # the top speed swings
    assert abs(np.mean(pi["top_speed"][0, late]) - OMEGA) < 0.05 * OMEGA  # the PI holds the mean
    assert np.max(np.abs(pi["bit_speed"] - stiff["bit_speed"])) > 1.0
    assert np.ptp(pi["top_torque"][0, late]) > 1e3  # the drive's torque swings with the cycle


def _batch_and_drives():
    # 17 realizations: 16 in a block of two vectors in flight (groups.h), one in a vector
    a0 = 4705.8 * np.linspace(0.9, 1.1, 17)
    law = law_from_parameters("hysteretic", a0=a0, a1=8105.7, a2=4.02, a3=4.0, g1=1.95, g2=3e-3)
    series = np.full(200, OMEGA) + np.sin(np.arange(200) / 10)
    return a0, law, (TopDrive("pi", inertia=2900.0, kp=38e3 * np.linspace(0.5, 1.5, 17), ki=100e3),
                     TopDrive("measured", speed=series, rate=20.0))


@pytest.mark.skipif("c" not in KERNELS, reason="the compiled kernel is not built")
def test_top_drive_bits_do_not_depend_on_the_batch(field):
    model, _ = field
    a0, law, drives = _batch_and_drives()
    for drive in drives:
        c = run(model, law, drive, duration=5.0, kernel_name="c")
        one = run(model, law_from_parameters("hysteretic", a0=a0[3:4], a1=8105.7, a2=4.02, a3=4.0,
                                             g1=1.95, g2=3e-3), drive.rows(slice(3, 4)),
                  duration=5.0, kernel_name="c")
        assert np.array_equal(one["bit_speed"][0], c["bit_speed"][3])
        assert np.array_equal(one["top_speed"][0], c["top_speed"][3])
        vector = run(model, law, drive, duration=5.0, kernel_name="c", lanes=8)
        assert np.array_equal(vector["bit_speed"], c["bit_speed"])


@pytest.mark.skipif("c" not in KERNELS, reason="the compiled kernel is not built")
def test_the_kernels_agree_with_a_top_drive(field):
    model, _ = field
    _, law, drives = _batch_and_drives()
    for drive in drives:
        c = run(model, law, drive, duration=5.0, kernel_name="c")
        py = run(model, law, drive, duration=5.0, kernel_name="numpy")
        for key in ("bit_speed", "top_speed"):
            assert np.max(np.abs(py[key] - c[key])) < 1e-9 * OMEGA


@pytest.mark.parametrize("drive", [WELL_A, critically_damped(1e5, 0.002), _batch_and_drives()[2][1]],
                         ids=["well_a", "high_gain", "measured"])
@pytest.mark.parametrize("batch", [False, True], ids=["one", "batch"])
def test_the_folded_drive_step_agrees_with_the_coupled_step(field, drive, batch, monkeypatch):
    # both kernels fold the drive's terms into their fast path (docs/top_drive.md, "The fold": one
    # realization on floats, a batch on arrays); the NumPy kernel's coupled step (mud damping's)
    # runs the scheme as written, in another order
    from stickslip.solver import kernel_numpy

    model, law = field
    if batch:  # 17 laws, and the PI drive's gains per realization
        _, law, _ = _batch_and_drives()
        if drive.model == "pi":
            drive = TopDrive("pi", inertia=drive.inertia, kp=drive.kp * np.linspace(0.8, 1.2, 17),
                             ki=drive.ki)
    folded = {name: run(model, law, drive, duration=5.0, kernel_name=name) for name in KERNELS}
    called = []
    plain = kernel_numpy._integrate
    monkeypatch.setattr(kernel_numpy, "_coupled", lambda a: bool(a["has_extra"]))  # the old routing
    monkeypatch.setattr(kernel_numpy, "_integrate", lambda a: called.append(1) or plain(a))
    coupled = run(model, law, drive, duration=5.0, kernel_name="numpy")
    assert called  # (the coupled step ran, not the fold again)
    keys = ("bit_speed", "bit_torque", "top_speed") + (("top_torque",) if drive.model == "pi" else ())
    for name, res in folded.items():
        for key in keys:
            scale = np.max(np.abs(coupled[key]))
            assert np.max(np.abs(res[key] - coupled[key])) < 1e-9 * scale, (name, key)
    assert np.ptp(coupled["bit_speed"]) > 5.0  # (stick-slip: the comparison covers both phases)


@pytest.mark.parametrize("n", [1, 2])
def test_a_measured_sample_on_a_stage_time_is_read_as_the_coupled_step_reads_it(field, n, monkeypatch):
    # 1/rate lies between 6 dt + gamma dt and (6 + gamma) dt: the stage-2 time written either way
    # falls on either side of the series' second sample, whose slope jumps from 0 to 5 rate (a
    # fuzz run's case: the fold once read the next interval's slope, 0.2 off in bit speed)
    from stickslip.solver import kernel_numpy

    model, _ = field
    rate = 310.36995736092734
    from stickslip.solver.scheme import GAMMA

    dt, ddt = 0.512e-3, 1.0 / rate  # (the premise: the two forms of the time straddle the sample)
    assert int((6 * dt + GAMMA * dt) / ddt) != int((6 + GAMMA) * dt / ddt)
    speed = np.full(400, OMEGA)
    speed[2:] += 5.0
    drive = TopDrive("measured", speed=speed, rate=rate)
    law = law_from_parameters("hysteretic", a0=np.full(n, 4705.8), a1=8105.7, a2=4.02, a3=4.0,
                              g1=1.95, g2=3e-3)
    kw = dict(duration=1.0, output_rate=1000.0)
    folded = {name: run(model, law, drive, kernel_name=name, **kw) for name in KERNELS}
    monkeypatch.setattr(kernel_numpy, "_coupled", lambda a: bool(a["has_extra"]))
    coupled = run(model, law, drive, kernel_name="numpy", **kw)
    for name, res in folded.items():
        for key in ("bit_speed", "bit_torque"):
            scale = np.max(np.abs(coupled[key]))
            assert np.max(np.abs(res[key] - coupled[key])) < 1e-9 * scale, (name, key)


@pytest.mark.parametrize("name", KERNELS)
def test_top_drive_bits_do_not_depend_on_the_batch_in_either_kernel(field, name):
    model, _ = field
    a0, law, drives = _batch_and_drives()
    for drive in drives:
        batch = run(model, law, drive, duration=3.0, kernel_name=name)
        one = run(model, law_from_parameters("hysteretic", a0=a0[3:4], a1=8105.7, a2=4.02, a3=4.0,
                                             g1=1.95, g2=3e-3), drive.rows(slice(3, 4)),
                  duration=3.0, kernel_name=name)
        for key in ("bit_speed", "top_speed", "top_torque"):
            assert np.array_equal(one[key][0], batch[key][3], equal_nan=True), key


def _energy_terms(res, drive):
    """(change of the energy, the work that changes it) over the run, from the modal state at
    every step: the energy balance of the modal equations (see each case)."""
    model, q, v = res["model"], res["modal_q"][0], res["modal_v"][0]
    dt = res["time"][1] - res["time"][0]
    lam, d = model.omega ** 2, 2 * model.damping_ratio * model.omega
    w, t = res["bit_speed"][0], res["bit_torque"][0]
    top = res["top_speed"][0]
    dissipation = np.sum(d * v * v, axis=1)
    if drive is None or drive.model == "pi":
        # absolute kinetic energy (c = Phi^T M 1, the rigid rotation Omega 1 = Omega Phi c on a
        # free top) and strain: dE/dt = T_top w_top - T_bit w_bit - v^T C v; the stiff top's
        # torque by the mode-acceleration formula leaves out the damping force L^T C v
        c = model.participation
        energy = 0.5 * np.sum((OMEGA * c + v) ** 2 if drive else v * v + 2 * OMEGA * c * v,
                              axis=1) + 0.5 * np.sum(lam * q * q, axis=1)
        top_torque = res["top_torque"][0] - (0.0 if drive else np.sum(c * d * v, axis=1))
        power = top_torque * top - t * w - dissipation
    else:
        # a measured top: in the frame that turns with it the modes feel -Gamma a_top, so
        # d/dt (|v|^2 + q^T L q) / 2 = -(w_bit - w_top) T_bit - a_top Gamma.v - v^T C v
        energy = 0.5 * np.sum(v * v + lam * q * q, axis=1)
        accel = np.gradient(top, dt)
        power = -(w - top) * t - accel * (v @ model.top_drive_participation) - dissipation
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * dt)])
    bit_work = np.concatenate([[0.0], np.cumsum(0.5 * np.abs(t * w)[1:] * dt)])
    return energy - energy[0], work, bit_work


@pytest.mark.parametrize("drive", [None, WELL_A, TopDrive(
    "measured", speed=OMEGA + 2.0 * np.sin(2 * np.pi * 0.3 * np.arange(0, 8.0, 0.01)), rate=100.0)],
    ids=["stiff", "pi", "measured"])
def test_energy_balance_over_a_run(field, drive):
    model, _ = field
    law = law_from_parameters("reversible", a0=4705.8, a1=8105.7, a2=4.02, a3=4.0)
    dt = 0.256e-3
    res = integrate(model, law, top_speed=OMEGA, duration=8.0, dt=dt, output_rate=1.0 / dt,
                    effects=SolverEffects(top_drive=drive), kernel_name="numpy", modal_state=True)
    change, work, bit_work = _energy_terms(res, drive)
    scale = bit_work[-1]
    assert scale > 1e4  # the bit did work: the balance is not trivially small
    assert np.max(np.abs(change - work)) < 2e-3 * scale
    # and the bookkeeping can fail: leaving out the dissipation breaks it
    d = 2 * res["model"].damping_ratio * res["model"].omega
    lost = np.cumsum(np.sum(d * res["modal_v"][0] ** 2, axis=1)) * dt
    assert lost[-1] > 10 * 2e-3 * scale


# ---- a two-degree-of-freedom rig against an independent integration ---------------------------

RIG_LAW = {"a0": 5.0, "a1": 300.0, "a2": 4.0, "a3": 4.0}  # N m, s/rad, s/rad, s2/rad2


def _rig():
    """A 1 m shaft of 10 mm steel with a 0.05 kg m^2 disc at the bit: one element, so the FEM
    model is exactly a two-inertia rig."""
    string = Drillstring(sections=(Section(name="shaft", length=1.0, outer_diameter=0.01,
                                           inner_diameter=0.0),), bit_inertia=0.05)
    return string, modal_model(string, elements=1, modes=1, damping_ratios=(0.02,))


def _rig_matrices(string):
    mass, stiff = assemble(string, build_mesh(string, 1), clamp_top=False)
    return mass, stiff


def _bit_torque(w):
    p = RIG_LAW
    return p["a0"] * (math.tanh(p["a1"] * w) + p["a2"] * w / (1 + p["a3"] * w * w))


# the references' tolerance: their error (2e-8 rad/s against rtol 1e-10's) is 1e-4 of the scheme's
# at the smaller step below (2e-4 to 3e-3 rad/s)
RADAU_TOLERANCE = 1e-8


def _radau_pi(string, inertia, kp, ki, omega, duration, rate):
    mass, stiff = _rig_matrices(string)
    mass = mass + np.diag([inertia, 0.0])
    lam, phi = eigh(stiff, mass)  # rigid and elastic modes of the free rig (scipy's solver)
    el = phi[:, 1]
    damping = 2 * 0.02 * math.sqrt(lam[1]) * np.outer(mass @ el, mass @ el)
    t0 = _bit_torque(omega)
    (m00, m01), (m10, m11) = np.linalg.inv(mass).tolist()  # (Python floats: the rhs is called
    (k00, k01), (k10, k11) = stiff.tolist()                # some 10^5 times)
    (c00, c01), (c10, c11) = damping.tolist()

    def rhs(t, y):
        th0, th1, w0, w1 = y
        motor = t0 + kp * (omega - w0) + ki * (omega * t - th0)
        f0 = motor - k00 * th0 - k01 * th1 - c00 * w0 - c01 * w1
        f1 = -_bit_torque(w1) - k10 * th0 - k11 * th1 - c10 * w0 - c11 * w1
        return [w0, w1, m00 * f0 + m01 * f1, m10 * f0 + m11 * f1]

    times = np.arange(int(duration * rate) + 1) / rate
    sol = solve_ivp(rhs, (0, duration), [0, 0, omega, omega], method="Radau", t_eval=times,
                    rtol=RADAU_TOLERANCE, atol=RADAU_TOLERANCE, max_step=2e-3)
    return sol.y[3], sol.y[2]


def _radau_measured(string, top_speed, top_rate, duration, rate):
    mass, stiff = _rig_matrices(string)
    mbb, mbt, k = mass[1, 1], mass[1, 0], stiff[1, 1]
    c = 2 * 0.02 * math.sqrt(k / mbb) * mbb  # the clamped rig's one mode
    series = top_speed.tolist()

    def rhs(t, y, j):  # y: relative twist u = theta_b - theta_t and its rate; t in sample interval j
        u, du = y
        slope = series[j + 1] - series[j]
        wb = series[j] + (t * top_rate - j) * slope + du
        return [du, (-_bit_torque(wb) - k * u - c * du - (mbb + mbt) * slope * top_rate) / mbb]

    # interval by interval: the top's acceleration jumps at each sample, and one integration
    # across the jumps took 30,000 steps
    assert rate == top_rate  # (the output samples are the series')
    y, bit = [0.0, 0.0], [series[0]]
    for j in range(int(round(duration * top_rate))):
        sol = solve_ivp(rhs, (j / top_rate, (j + 1) / top_rate), y, method="Radau", args=(j,),
                        rtol=RADAU_TOLERANCE, atol=1e-2 * RADAU_TOLERANCE)
        y = sol.y[:, -1]
        bit.append(series[j + 1] + y[1])
    return np.array(bit)


RADAU_RUN = {"omega": 3.0, "duration": 4.0, "rate": 100.0}


@pytest.fixture(scope="module")
def radau_rig():
    """The rig's Radau references (about 8 s), once a process for both kernels."""
    string, _ = _rig()
    omega, duration, rate = RADAU_RUN["omega"], RADAU_RUN["duration"], RADAU_RUN["rate"]
    top = omega + 1.5 * np.sin(2 * np.pi * 0.7 * np.arange(0, duration + 1, 0.01))
    return (*_radau_pi(string, 0.5, 2.0, 5.0, omega, duration, rate), top,
            _radau_measured(string, top, 100.0, duration, rate))


@pytest.mark.slow
@pytest.mark.parametrize("name", KERNELS)
def test_a_two_inertia_rig_matches_radau(name, radau_rig):
    _, model = _rig()
    law = law_from_parameters("reversible", **RIG_LAW)
    omega, duration, rate = RADAU_RUN["omega"], RADAU_RUN["duration"], RADAU_RUN["rate"]
    drive = TopDrive("pi", inertia=0.5, kp=2.0, ki=5.0)
    ref_bit, ref_top, top, ref_measured = radau_rig
    assert np.ptp(ref_bit[100:]) > 2.0 and np.ptp(ref_measured[100:]) > 2.0  # not a steady run
    errors = []
    for dt in (0.2e-3, 0.1e-3):
        pi = integrate(model, law, top_speed=omega, duration=duration, dt=dt, output_rate=rate,
                       effects=SolverEffects(top_drive=drive), kernel_name=name)
        measured = integrate(model, law, top_speed=omega, duration=duration, dt=dt,
                             output_rate=rate, kernel_name=name, effects=SolverEffects(
                                 top_drive=TopDrive("measured", speed=top, rate=100.0)))
        errors.append((np.max(np.abs(pi["bit_speed"][0] - ref_bit)),
                       np.max(np.abs(pi["top_speed"][0] - ref_top)),
                       np.max(np.abs(measured["bit_speed"][0] - ref_measured))))
    for before, after in zip(*errors):
        assert after < before / 3  # second order: on the reference as dt shrinks (measured: 4x)
    assert max(errors[1]) < 1e-3 * omega


# ---- the config ------------------------------------------------------------------------------

def test_top_drive_config_round_trips_and_refuses_bad_keys(tmp_path):
    config = parse_config('[top_drive]\nmodel = "pi"\ninertia = 2900.0\nkp = 38000.0\nki = 100000.0\n')
    again = parse_config(write_config(config))
    assert again.top_drive == config.top_drive
    assert again.solver_effects().top_drive == WELL_A
    assert "[top_drive]" not in write_config(Config())  # the stiff default writes nothing
    for text, words in (('model = "spring"', "model must be one of stiff, pi, measured"),
                        ('model = "pi"', "inertia must be a number > 0"),
                        ('model = "pi"\ninertia = 1.0\nkp = -1.0', "kp must be a number >= 0"),
                        ("gain = 1.0", "unknown key 'gain'")):
        with pytest.raises(StickslipError, match=words):
            parse_config("[top_drive]\n" + text + "\n", "c.toml")


def test_a_measured_drive_reads_its_record_and_cleans_its_dropouts(tmp_path):
    t = np.arange(0, 20, 1e-3)
    top = OMEGA + np.sin(2 * np.pi * t)
    top[5000:5012] = -20.0  # a dropout of the encoder
    with open(tmp_path / "rec.csv", "w") as f:
        f.write("time,bit_speed,bit_torque,top_speed\n")
        for row in zip(t, np.full(t.size, OMEGA), np.full(t.size, 5e3), top):
            f.write(",".join(f"{x:.6f}" for x in row) + "\n")
    (tmp_path / "c.toml").write_text('[top_drive]\nmodel = "measured"\nrecord = "rec.csv"\nstart = 2.0\n')
    from stickslip.config.parse import load_config

    config = load_config(tmp_path / "c.toml")
    drive = config.solver_effects().top_drive
    assert drive.model == "measured" and drive.rate == pytest.approx(1000.0)
    assert drive.speed.min() > OMEGA - 1.2  # the dropout is gone
    assert drive.speed[0] == pytest.approx(OMEGA + np.sin(2 * np.pi * 2.0), abs=0.02)  # from 2 s
    text = write_config(config)
    assert str(tmp_path / "rec.csv") in text  # an absolute path: the text runs from anywhere
    (tmp_path / "bad.toml").write_text('[top_drive]\nmodel = "measured"\n')
    with pytest.raises(StickslipError, match="needs a record"):
        load_config(tmp_path / "bad.toml").solver_effects()


def test_pi_gains_beyond_the_explicit_step_are_refused(field):
    model, law = field
    with pytest.raises(StickslipError, match=r"\[top_drive\] kp .* need dt <="):
        run(model, law, TopDrive("pi", inertia=1.0, kp=1e9, ki=0.0), duration=1.0)


@pytest.mark.parametrize("name", KERNELS)
def test_a_measured_drive_runs_on_per_realization_modes(field, name):
    """Scaled structure (a calibration's unknowns): the top participations scale with sqrt(s_j);
    a batch of unit scales is the shared model's run to rounding, and the kernels agree."""
    from stickslip.model.random_structure import scaled_batch

    model, law = field
    drive = TopDrive("measured", speed=OMEGA + np.sin(np.arange(100) / 5), rate=10.0)
    shared = run(model, law, drive, duration=5.0, kernel_name=name, n_realizations=2)
    unit = run(model, law, drive, duration=5.0, kernel_name=name, n_realizations=2,
               modal_batch=scaled_batch(model, np.ones(2), np.ones(2)))
    assert np.max(np.abs(unit["bit_speed"] - shared["bit_speed"])) < 1e-9 * OMEGA
    scaled = run(model, law, drive, duration=5.0, kernel_name=name, n_realizations=2,
                 modal_batch=scaled_batch(model, np.array([1.0, 1.3]), np.array([1.0, 0.8])))
    assert np.array_equal(scaled["bit_speed"][0], unit["bit_speed"][0])
    assert np.max(np.abs(scaled["bit_speed"][1] - unit["bit_speed"][1])) > 0.1


def test_top_drive_compliance_is_a_catalogued_effect_written_as_a_pi_drive(field):
    from stickslip.config.write import replace
    from stickslip.model.bitrock.effects import EFFECTS, solver_effects
    from stickslip.model.bitrock.effects.top_drive import string_inertia

    model, law = field
    effect = EFFECTS["top_drive_compliance"]
    assert effect.level == "dynamics" and effect.table is None
    terms = solver_effects({"top_drive_compliance": np.array([0.05, 0.2])}, model=model)
    drive = terms.top_drive
    assert drive.inertia == pytest.approx(2 * string_inertia(model))
    np.testing.assert_allclose(drive.kp, drive.inertia / np.array([0.05, 0.2]))
    np.testing.assert_allclose(drive.ki, drive.inertia / (4 * np.array([0.05, 0.2]) ** 2))
    # the string's rotary inertia, against the sections' own (rho Ip L, exactly: linear elements)
    config = Config()
    exact = sum(config.drillstring.density * s.polar_moment * s.length
                for s in config.drillstring.sections) + config.drillstring.bit_inertia
    assert string_inertia(model) == pytest.approx(exact, rel=1e-12)
    written = parse_config(write_config(replace(config, **effect.config_tables(0.05, model))))
    assert written.top_drive.model == "pi" and written.top_drive.kp == pytest.approx(drive.kp[0])
    res = integrate(
        model, law, top_speed=OMEGA, duration=5.0, n_realizations=2, effects=terms)
    assert np.all(res["status"] == 0) and np.ptp(res["top_speed"][1, 100:]) > np.ptp(res["top_speed"][0, 100:])


def test_simulate_and_a_campaign_with_a_pi_drive_write_its_speed_and_torque(tmp_path):
    import subprocess
    import sys

    import xarray as xr

    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.store import open_store
    from stickslip.config.parse import load_config

    text = ('[model]\nmodes = 4\n[simulation]\nduration = 20.0\n[top_drive]\nmodel = "pi"\n'
            'inertia = 2900.0\nkp = 38000.0\nki = 100000.0\n'
            '[uncertainty.a0]\ndistribution = "gamma"\nmean = 4705.8\ndispersion = 0.1\n')
    (tmp_path / "c.toml").write_text(text)
    done = subprocess.run([sys.executable, "-m", "stickslip.cli", "simulate", str(tmp_path / "c.toml"),
                           "--out", str(tmp_path / "run.nc")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    with xr.open_dataset(tmp_path / "run.nc") as ds:
        assert ds.top_speed.attrs["units"] == "rad s-1"
        assert np.ptp(ds.top_speed.values[500:]) > 0.05 and np.isfinite(ds.top_torque.values).all()
    Campaign(load_config(tmp_path / "c.toml"), tmp_path / "s.zarr", samples=4, seed=1, n_jobs=1,
             progress=False).run()
    store = open_store(tmp_path / "s.zarr")
    speeds = store.top_speed.values
    assert speeds.shape == (4, 1001) and np.all(np.ptp(speeds[:, 500:], axis=1) > 0.05)
    assert np.isfinite(store.top_torque.values).all()


def test_a_measured_channel_shorter_than_the_run_is_refused(tmp_path):
    from stickslip.campaign.runner import Campaign
    from stickslip.config.parse import load_config
    from stickslip.model.top_drive import measured_drive

    t = np.arange(3001) / 100.0  # 30 s; the median step makes the rate 100 to rounding
    drive = measured_drive(t, np.full(t.size, OMEGA), cutoff_hz=None)
    drive.check_covers(30.0)
    drive.check_covers(30.0 + 1 / 50, output_rate=50.0)  # a run over the whole record (calibrate)
    with pytest.raises(StickslipError, match=r"\[top_drive\] record: its top-speed channel covers "
                                             r"30 s from the run's start \(3001 samples at 100 Hz\), "
                                             r"the run lasts 31 s"):
        drive.check_covers(31.0, output_rate=50.0)
    # from a config: refused before a campaign starts (the kernel would hold the last sample)
    with open(tmp_path / "rec.csv", "w") as f:
        f.write("time,bit_speed,bit_torque,top_speed\n")
        f.writelines(f"{x:.2f},{OMEGA},5000.0,{OMEGA}\n" for x in t[:1201])  # 12 s
    (tmp_path / "c.toml").write_text('[top_drive]\nmodel = "measured"\nrecord = "rec.csv"\n'
                                     'start = 8.0\n[simulation]\nduration = 5.0\n')
    config = load_config(tmp_path / "c.toml")
    with pytest.raises(StickslipError, match=r"c.toml: \[top_drive\] record .*rec.csv: its "
                                             r"top-speed channel covers 4 s .* the run lasts 5 s"):
        Campaign(config, tmp_path / "s.zarr", samples=2, seed=1, n_jobs=1, progress=False).run()
    assert not (tmp_path / "s.zarr").exists()


def test_a_measured_drive_cutoff_below_the_filters_floor_is_refused():
    from stickslip.model.top_drive import measured_drive

    t = np.arange(1000) / 100.0  # 100 Hz: the floor is 1e-3 Hz (scipy's design was singular)
    with pytest.raises(StickslipError, match=r"\[top_drive\] cutoff must be a number in \[0.001, 50\)"):
        measured_drive(t, OMEGA + np.sin(t), cutoff_hz=1e-9)
    assert np.isfinite(measured_drive(t, OMEGA + np.sin(t), cutoff_hz=1e-2).speed).all()


def test_a_measured_drive_starting_before_its_record_holds_the_first_sample():
    from stickslip.model.top_drive import measured_drive

    t = 30.0 + np.arange(1000) / 100.0
    drive = measured_drive(t, OMEGA + np.sin(t), start=20.0, cutoff_hz=None)
    assert drive.rate == pytest.approx(100.0)
    assert drive.speed.size == 1000 + 1000 and np.all(drive.speed[:1000] == OMEGA + np.sin(30.0))
    later = measured_drive(t, OMEGA + np.sin(t), start=35.0, cutoff_hz=None)
    assert later.speed[0] == pytest.approx(OMEGA + np.sin(35.0))
    with pytest.raises(StickslipError, match=r"\[top_drive\] start must lie before"):
        measured_drive(t, OMEGA + np.sin(t), start=50.0)


def _scaled_string(string, s_k: float, s_j: float):
    """The rig with every shear modulus times s_k and every inertia times s_j."""
    import dataclasses

    return dataclasses.replace(string, shear_modulus=string.shear_modulus * s_k,
                               density=string.density * s_j, bit_inertia=string.bit_inertia * s_j)


@pytest.mark.parametrize("name", KERNELS)
def test_a_pi_drive_runs_on_per_realization_modes(name):
    """Scaled free-top modes (calibrate --structure with a PI drive): unit scales give the shared
    model's bits; scales s_k, s_j equal the rig re-solved with G s_k, densities, bit and drive
    inertia s_j (an independent eigen-solve), to rounding."""
    from stickslip.model.random_structure import scaled_batch

    string, rig = _rig()
    law = law_from_parameters("reversible", **{k: np.full(2, v) for k, v in RIG_LAW.items()})
    drive = TopDrive("pi", inertia=0.02, kp=3.0, ki=6.0)
    free = rig.with_top_inertia(drive.inertia)
    kw = dict(duration=4.0, dt=1e-4, output_rate=200.0, kernel_name=name)
    shared = run(rig, law, drive, **kw)
    unit = run(rig, law, drive, modal_batch=scaled_batch(free, np.ones(2), np.ones(2)), **kw)
    assert np.array_equal(unit["bit_speed"], shared["bit_speed"])
    assert np.array_equal(unit["top_speed"], shared["top_speed"])
    s_k, s_j = 1.3, 0.7
    scaled = run(rig, law, drive, modal_batch=scaled_batch(free, np.array([1.0, s_k]),
                                                           np.array([1.0, s_j])), **kw)
    other = modal_model(_scaled_string(string, s_k, s_j), elements=1, modes=1, damping_ratios=(0.02,))
    direct = run(other, law, TopDrive("pi", inertia=0.02 * s_j, kp=3.0, ki=6.0), **kw)
    assert np.array_equal(scaled["bit_speed"][0], shared["bit_speed"][0])
    assert np.max(np.abs(scaled["bit_speed"][1] - direct["bit_speed"][1])) < 1e-8 * OMEGA
    assert np.max(np.abs(scaled["top_speed"][1] - direct["top_speed"][1])) < 1e-8 * OMEGA
    assert np.max(np.abs(scaled["bit_speed"][1] - shared["bit_speed"][1])) > 0.1


def _pi_limit_reference(model, kp, ki):
    """The explicit step's limit with the PI feedback as first written (one model, a Python
    bisection over the eigenvalues): the reference of the vectorised rows."""
    m = model.modes
    psi = np.asarray(model.phi_top, float)
    a = np.zeros((2 * m, 2 * m))
    a[:m, m:] = np.eye(m)
    a[m:, :m] = -np.diag(model.omega**2) - ki * np.outer(psi, psi)
    a[m:, m:] = -np.diag(2 * model.damping_ratio * model.omega) - kp * np.outer(psi, psi)
    lam = np.linalg.eigvals(a)
    lam = lam[np.abs(lam) > 1e-12]
    lo, hi = 0.0, 4.0 / float(np.max(np.abs(lam)))
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        z = mid * lam
        ok = float(np.max(np.abs(1.0 + z + 0.5 * z * z))) - 1.0 - 1e-12 <= 0.0
        lo, hi = (mid, hi) if ok else (lo, mid)
    return lo


def test_scaled_free_top_modes_keep_the_rigid_rotation():
    """damping_1 is the first elastic mode's; the rigid rotation stays undamped, with no explicit
    limit of its own."""
    from stickslip.model.random_structure import scaled_batch, stability_limits

    _, rig = _rig()
    free = rig.with_top_inertia(0.02)
    batch = scaled_batch(free, np.array([1.0, 2.0]), np.array([1.0, 0.5]), np.array([0.1, 0.3]))
    assert np.all(batch.omega[:, 0] == 0.0) and np.all(batch.damping_ratio[:, 0] == 0.0)
    assert np.array_equal(batch.damping_ratio[:, 1], [0.1, 0.3])
    assert np.all(batch.top_torque_row[:, 0] == 0.0)
    limits = stability_limits(batch.omega, batch.damping_ratio)
    assert np.all(np.isinf(limits[:, 0])) and np.all(np.isfinite(limits[:, 1]))


def test_the_pi_stability_limit_of_each_row_is_the_single_models():
    from stickslip.model.random_structure import scaled_batch
    from stickslip.model.top_drive import pi_stability_limit, pi_stability_limits

    _, rig = _rig()
    free = rig.with_top_inertia(0.02)
    s_k, s_j, kp = np.array([1.0, 2.0, 0.5]), np.array([1.0, 0.5, 3.0]), np.array([3.0, 30.0, 300.0])
    batch = scaled_batch(free, s_k, s_j)
    rows = pi_stability_limits(batch.omega, batch.damping_ratio, batch.phi_top, kp, 6.0)
    for i in range(3):
        other = modal_model(_scaled_string(_rig()[0], s_k[i], s_j[i]), elements=1, modes=1,
                            damping_ratios=(0.02,)).with_top_inertia(0.02 * s_j[i])
        assert rows[i] == pytest.approx(pi_stability_limit(other, kp[i], 6.0), rel=1e-6)
        assert rows[i] == pytest.approx(_pi_limit_reference(other, kp[i], 6.0), rel=1e-6)
    with pytest.raises(StickslipError, match="kp must be finite"):
        pi_stability_limits(batch.omega, batch.damping_ratio, batch.phi_top, np.nan, 6.0)
    with pytest.raises(StickslipError, match="ki must be a number or 3 values"):
        pi_stability_limits(batch.omega, batch.damping_ratio, batch.phi_top, kp, np.ones(2))
    string, rig = _rig()
    law = law_from_parameters("reversible", **{k: np.full(3, v) for k, v in RIG_LAW.items()})
    worst = float(rows.min())
    with pytest.raises(StickslipError, match=r"\[top_drive\] kp .* need dt <="):
        run(rig, law, TopDrive("pi", inertia=0.02, kp=kp, ki=6.0), duration=0.1,
            dt=1.01 * worst, modal_batch=batch)


def test_the_momentum_balances_recover_a_simulated_rigs_structure_and_drive():
    """A PI-driven two-inertia rig in its limit cycle (top set at 1 rad/s, past the law's peak),
    simulated by the project's kernel and read back as a record: the least-squares balances give
    its stiffness, bit inertia, and the drive's gains and inertia (the FEM element's consistent
    mass lumps a third of the shaft's inertia at each end: the references below). The modal
    damping is no dashpot between the two inertias, so c is not compared."""
    from stickslip.identify.momentum import drive_line, shaft_balance
    from stickslip.records.read import record_from_arrays

    string, rig = _rig()
    law = law_from_parameters("reversible", **RIG_LAW)
    res = integrate(rig, law, top_speed=1.0, duration=20.0, dt=1e-4, output_rate=1000.0,
                    effects=SolverEffects(top_drive=TopDrive("pi", inertia=0.02, kp=3.0, ki=6.0)))
    keep = res["time"] >= 5.0
    assert np.ptp(res["bit_speed"][0, keep]) > 1.0  # a limit cycle, not steady sliding
    record = record_from_arrays(res["time"][keep], res["bit_speed"][0, keep],
                                res["bit_torque"][0, keep], top_speed=res["top_speed"][0, keep],
                                source="simulated rig")
    polar = math.pi * 0.01**4 / 32
    k, shaft_inertia = string.shear_modulus * polar / 1.0, string.density * polar * 1.0
    fit = shaft_balance(record)
    assert fit["stiffness"] == pytest.approx(k, rel=0.01)
    assert fit["inertia"] == pytest.approx(0.05 + shaft_inertia / 3, rel=0.01)
    line = drive_line(record, fit["inertia"])
    assert line["kp"] == pytest.approx(3.0, rel=0.01)
    assert line["ki"] == pytest.approx(6.0, rel=0.02)
    assert line["inertia"] == pytest.approx(0.02 + shaft_inertia / 3, rel=0.02)
    assert line["r2"] > 0.99 and fit["r2"] > 0.99


def test_the_momentum_balances_refuse_what_they_cannot_fit():
    from stickslip.identify.momentum import drive_line, shaft_balance
    from stickslip.records.read import record_from_arrays

    t = np.arange(3000) / 1000.0
    w = 5 + np.sin(20 * t)
    no_top = record_from_arrays(t, w, 2 + 0.1 * w, source="no top")
    with pytest.raises(StickslipError, match="record must have a top_speed column"):
        shaft_balance(no_top)
    record = record_from_arrays(t, w, 2 + 0.1 * w, top_speed=5 + np.cos(20 * t), source="r")
    with pytest.raises(StickslipError, match="lag must be a finite number >= 0"):
        shaft_balance(record, lag=-0.01)
    with pytest.raises(StickslipError, match="bit_inertia must be a finite number"):
        drive_line(record, float("nan"))
    short = record_from_arrays(t[:20], w[:20], w[:20], top_speed=w[:20], source="short")
    with pytest.raises(StickslipError, match="record must be longer than"):
        shaft_balance(short)
    holed = record_from_arrays(t, w, w, top_speed=np.where(t > 1, w, np.nan), source="holed")
    with pytest.raises(StickslipError, match="top_speed must be finite"):
        shaft_balance(holed)
