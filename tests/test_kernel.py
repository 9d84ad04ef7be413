"""The kernels: a realization's bits do not depend on the lane width, on its place in a block
or on the other realizations of the block (C kernel), nor on its batch (NumPy kernel); the
NumPy kernel agrees with the C kernel; the kernel is chosen as documented."""

import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from stickslip.solver import kernel
from stickslip.model.bitrock import hysteretic_law
from stickslip.model.bitrock.effects import mud_damping_terms
from stickslip.model.drillstring import field_case
from stickslip.errors import StickslipError
from stickslip.model.modal import modal_model
from stickslip.solver.scheme import integrate

ROOT = Path(__file__).resolve().parents[1]
c_only = pytest.mark.skipif(kernel.resolve() != "c", reason="block widths of the C kernel "
                            "(this run uses the NumPy kernel, which has none)")
both = pytest.mark.skipif("c" not in kernel.available(), reason="needs the C kernel built")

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


@c_only
def test_one_lane_and_eight_lanes_give_the_same_bits(model):
    law, effects, factor = _random_batch(11)  # one full block of eight and a padded one
    _assert_same(_run(model, law, effects, factor, lanes=1), _run(model, law, effects, factor, lanes=8))


@c_only
@pytest.mark.parametrize("lanes", [16, 24, 32])
def test_wide_blocks_give_the_bits_of_one_lane(model, lanes):
    # 45 = a wide block (or several) + blocks of eight, the last one padded
    law, effects, factor = _random_batch(45, seed=lanes)
    _assert_same(_run(model, law, effects, factor, lanes=1), _run(model, law, effects, factor, lanes=lanes))


@c_only
@pytest.mark.parametrize("modes", [1, 3, 4, 6, 9])
def test_one_lane_holding_its_modes_in_vectors_matches_eight_lanes(modes):
    # one lane holds its modes four to a vector, zero-padded: every padding must agree
    few = modal_model(field_case(), elements=40, modes=modes)
    law, effects, factor = _random_batch(3, seed=modes)
    _assert_same(_run(few, law, effects, factor, lanes=1), _run(few, law, effects, factor, lanes=8))


@c_only
def test_mud_damping_path_gives_the_same_bits_in_lanes(model):
    law, effects, factor = _random_batch(5, seed=4)
    damping, force = mud_damping_terms(model, 0.02, OMEGA)
    effects = {**effects, "extra_damping": damping, "extra_force": force,
               "extra_scale": np.linspace(0.5, 1.5, 5)}
    _assert_same(_run(model, law, effects, factor, lanes=1), _run(model, law, effects, factor, lanes=32))


def test_a_realization_is_independent_of_its_block(model):
    law, effects, factor = _random_batch(11)
    batch = _run(model, law, effects, factor, lanes=8)
    r = 9  # in the second, padded block
    alone_law = hysteretic_law(**{k: v[r:r + 1] for k, v in law.kernel_parameters(11).items()})
    alone = _run(model, alone_law, {k: v[r:r + 1] for k, v in effects.items()}, factor[r:r + 1],
                 lanes=8)
    _assert_same(batch, alone, rows_a=slice(r, r + 1))


def _subset(law, effects, factor, rows):
    n = factor.shape[0]
    sub_law = hysteretic_law(**{k: v[rows] for k, v in law.kernel_parameters(n).items()})
    per = ("viscous", "static_ratio", "memory_time", "extra_scale")  # per realization
    return sub_law, {k: (v[rows] if k in per else v) for k, v in effects.items()}, factor[rows]


@pytest.mark.parametrize("mud", [False, True])
def test_numpy_kernel_results_do_not_depend_on_the_batch(model, mud):
    law, effects, factor = _random_batch(7, seed=8)
    if mud:
        damping, force = mud_damping_terms(model, 0.02, OMEGA)
        effects = {**effects, "extra_damping": damping, "extra_force": force,
                   "extra_scale": np.linspace(0.5, 1.5, 7)}
    kw = dict(top_speed=OMEGA, duration=3.0, factor_rate=50.0, kernel_name="numpy")
    batch = integrate(model, law, torque_factor=factor, effects=effects, **kw)
    for rows in ([4], [6, 1, 3]):  # alone, and in another batch in another order
        sub_law, sub_effects, sub_factor = _subset(law, effects, factor, rows)
        part = integrate(model, sub_law, torque_factor=sub_factor, effects=sub_effects, **kw)
        _assert_same(batch, part, rows_a=rows)
    assert batch["kernel"] == "numpy"


@pytest.mark.parametrize("case", ["effects", "diverging", "constant factor"])
def test_numpy_kernel_decoupled_loop_gives_the_bits_of_the_plain_loop(model, monkeypatch, case):
    # _integrate_decoupled (the path without mud damping or a top drive, in place) and _Solver
    # against _integrate's plain loop and _solve, the same operations
    from stickslip.solver import kernel_numpy

    law, effects, factor = _random_batch(8, seed=5)
    kw = dict(top_speed=OMEGA, duration=3.0, kernel_name="numpy", effects=effects,
              torque_factor=factor, factor_rate=50.0)
    if case == "diverging":
        a0 = np.linspace(2400.0, 2700.0, 8)
        a0[3] = 4705.8  # beyond the speed limit of 30 (test_a_diverging_lane_...)
        law, kw["speed_limit"], kw["duration"] = hysteretic_law(a0=a0), 30.0, 8.0
    elif case == "constant factor":  # bench_solver's batch: one factor, H > 0; one lane without H
        rng = np.random.default_rng(7)
        law = hysteretic_law(a0=rng.uniform(4300.0, 5100.0, 8), g1=np.r_[0.0, rng.uniform(1.6, 2.2, 7)])
        del kw["effects"], kw["torque_factor"], kw["factor_rate"]
    fast = integrate(model, law, **kw)
    monkeypatch.setattr(kernel_numpy, "_integrate_decoupled", kernel_numpy._integrate)
    monkeypatch.setattr(kernel_numpy._Solver, "solve", lambda self, wbe, c, guess, *flags:
                        kernel_numpy._solve(wbe, c, guess, self.a1, self.a2, self.a3))
    plain = integrate(model, law, **kw)
    _assert_same(fast, plain)
    if case == "diverging":
        assert fast["status"].tolist() == [0, 0, 0, 1, 0, 0, 0, 0]


def test_numpy_kernel_mode_sums_without_einsum_give_the_same_bits(model, monkeypatch):
    # the sums over the modes by einsum (NumPy's plain loops, checked at import) and the same
    # products and sums one mode at a time, with shared and per-realization coefficients
    from stickslip.solver import kernel_numpy

    assert kernel_numpy.SEQUENTIAL  # (NumPy's wheels: einsum's loops are the plain ones)
    rng = np.random.default_rng(4)
    coef, x = rng.standard_normal((10, 7)), rng.standard_normal((10, 7))
    for c in (coef, coef[:, :1], coef[:, 0]):
        einsum = kernel_numpy._dot(c, x, np.empty(7))
        monkeypatch.setattr(kernel_numpy, "SEQUENTIAL", False)
        plain = kernel_numpy._dot(c, x, np.empty(7))
        monkeypatch.setattr(kernel_numpy, "SEQUENTIAL", True)
        np.testing.assert_array_equal(einsum, plain)
    law, effects, factor = _random_batch(3, seed=6)
    kw = dict(top_speed=OMEGA, duration=1.0, kernel_name="numpy", effects=effects,
              torque_factor=factor, factor_rate=50.0)
    fast = integrate(model, law, **kw)
    monkeypatch.setattr(kernel_numpy, "SEQUENTIAL", False)
    _assert_same(fast, integrate(model, law, **kw))


def _agreement(model, duration, mud):
    law, effects, factor = _random_batch(4, seed=12)  # hysteresis, viscous, static, memory
    factor = np.repeat(factor, 1 + int(duration / 8), axis=1)  # the torque factor over the run
    if mud:
        damping, force = mud_damping_terms(model, 0.02, OMEGA)
        effects = {**effects, "extra_damping": damping, "extra_force": force,
                   "extra_scale": np.linspace(0.5, 1.5, 4)}
    kw = dict(top_speed=OMEGA, duration=duration, torque_factor=factor, factor_rate=50.0,
              effects=effects)
    c, py = integrate(model, law, kernel_name="c", **kw), integrate(model, law, kernel_name="numpy", **kw)
    assert c["status"].tolist() == py["status"].tolist() == [0] * 4
    assert np.mean(c["bit_speed"] < 0.05 * OMEGA) > 0.05  # stick phases: tanh's steep part
    scale = np.max(np.abs(c["bit_speed"]))
    return np.max(np.abs(c["bit_speed"] - py["bit_speed"])) / scale


@both
@pytest.mark.parametrize("mud", [False, True])
def test_numpy_kernel_agrees_with_the_c_kernel(model, mud):
    assert _agreement(model, 12.0, mud) < 1e-9  # same equations, other rounding


@both
@pytest.mark.slow
@pytest.mark.parametrize("mud", [False, True])
def test_numpy_kernel_agrees_with_the_c_kernel_over_60_s(model, mud):
    assert _agreement(model, 60.0, mud) < 1e-9


def test_step_counts_beyond_32_bits_do_not_wrap(model, monkeypatch):
    # 60 s at dt 2.5e-8 is 2.4e9 steps: a 32-bit count wrapped negative and ran no step
    assert kernel.KernelArgs(n_steps=2_400_000_000).n_steps == 2_400_000_000
    import stickslip.solver.scheme

    monkeypatch.setattr(stickslip.solver.scheme, "MAX_STEPS", 1e10)  # past the boundary's refusal
    out = integrate(model, hysteretic_law(), top_speed=OMEGA, duration=60.0, dt=2.5e-8,
                    speed_limit=12.0)  # beyond it at once: every lane stops after one step
    assert out["status"].tolist() == [1]
    assert out["bit_speed"][0, 0] == OMEGA and np.isnan(out["bit_speed"][0, 1])


def test_kernel_choice_and_the_notice_without_a_compiled_kernel(monkeypatch, capsys):
    monkeypatch.setenv("STICKSLIP_KERNEL", "fortran")
    with pytest.raises(StickslipError, match="STICKSLIP_KERNEL must be one of c, numpy, got 'fortran'"):
        kernel.resolve()
    monkeypatch.setenv("STICKSLIP_KERNEL", "numpy")
    assert kernel.resolve() == "numpy" and kernel.resolve("c" if kernel._LIB else "numpy")
    monkeypatch.delenv("STICKSLIP_KERNEL")
    assert kernel.resolve() == ("c" if kernel._LIB is not None else "numpy")
    # as an install without a compiler: the NumPy kernel, one notice a process
    monkeypatch.setattr(kernel, "_LIB", None)
    monkeypatch.setattr(kernel, "_MISSING", "no compiled kernel in this install (no C compiler at `pip install`?)")
    monkeypatch.setattr(kernel, "_noticed", False)
    assert kernel.resolve() == "numpy"
    with pytest.raises(StickslipError, match="kernel 'c' is not available"):
        kernel.resolve("c")
    model = modal_model(field_case(), elements=20, modes=2)
    for _ in range(2):
        assert integrate(model, hysteretic_law(), top_speed=OMEGA, duration=0.05)["kernel"] == "numpy"
    err = capsys.readouterr().err
    assert err.count("stickslip: no compiled kernel") == 1 and "NumPy kernel" in err


def test_a_library_without_the_kernel_s_entry_points_leaves_the_numpy_kernel():
    # (a build whose symbols are not exported, as an MSVC DLL's without dllexport were): the
    # import goes on with the NumPy kernel and says why
    import numpy._core._multiarray_umath as umath  # (a shared library without them)

    env = {**os.environ, "STICKSLIP_KERNEL_LIB": umath.__file__}
    env.pop("STICKSLIP_KERNEL", None)
    out = subprocess.run([sys.executable, "-c", "from stickslip.solver import kernel; "
                          "print(kernel.available()); print(kernel._MISSING)"],
                         env=env, capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == "('numpy',)" and "cannot be used" in out[1] and "stickslip_integrate" in out[1], out


BUILDS = {"clang": ("clang", []), "plain-c": ("cc", ["-DSTICKSLIP_PLAIN_C"])}
SAMPLE = """
import sys, numpy as np
sys.path.insert(0, {tests!r})
from test_kernel import _random_batch, _run
from stickslip.model.drillstring import field_case
from stickslip.model.modal import modal_model
from test_top_drive import _batch_and_drives, run
law, effects, factor = _random_batch(37, seed=2)
model = modal_model(field_case())
out = _run(model, law, effects, factor, lanes=None)
rows = [out[k] for k in ("bit_speed", "bit_torque", "bit_acceleration")]
from stickslip.model.bitrock.effects import mud_damping_terms  # the coupled path (mud damping)
damping, force = mud_damping_terms(model, 0.02, 12.57)
mud = {{**effects, "extra_damping": damping, "extra_force": force, "extra_scale": np.linspace(0.5, 1.5, 37)}}
out = _run(model, law, mud, factor, lanes=None)
rows += [out[k] for k in ("bit_speed", "bit_torque", "top_torque")]
_, law, drives = _batch_and_drives()
for drive in drives:  # the drives' folded steps (C against NumPy: the installed build's tests)
    out = run(model, law, drive, duration=5.0, kernel_name="c")
    rows += [out[k] for k in ("bit_speed", "top_speed")]
np.save(sys.argv[1], np.concatenate([r.ravel() for r in rows]))
"""


@both
@pytest.mark.slow
@pytest.mark.parametrize("build", sorted(BUILDS))
def test_other_builds_pass_the_kernel_tests_with_the_same_bits(tmp_path, build):
    # the kernel built by clang, or as plain C (no vector extensions: one lane a block), with
    # setup.py's flags, runs this file's C tests and gives the installed build's bits
    import sysconfig

    compiler, defines = BUILDS[build]
    if shutil.which(compiler) is None:
        pytest.skip(f"{compiler} is not installed")
    lib = tmp_path / f"_kernel_{build}.so"
    flags = ["-O3", "-ffp-contract=off", "-fno-math-errno", "-march=native", *defines, "-fPIC",
             f"-I{sysconfig.get_paths()['include']}"]
    sources = sorted((ROOT / "src" / "stickslip" / "solver" / "csrc").glob("*.c"))
    assert len(sources) >= 5, sources  # kernel.c and the wide blocks' units (setup.py's KERNEL_SOURCES)

    def compile_one(source):  # (the units side by side, as setup.py builds them)
        subprocess.run([compiler, *flags, "-c", str(source), "-o", str(tmp_path / f"{source.stem}.o")],
                       check=True, capture_output=True)

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(compile_one, sources))
    subprocess.run([compiler, "-shared", *(str(tmp_path / f"{s.stem}.o") for s in sources), "-o", str(lib)],
                   check=True, capture_output=True)
    env = {k: v for k, v in os.environ.items() if k != "STICKSLIP_KERNEL"}
    env["STICKSLIP_KERNEL_LIB"] = str(lib)
    built = subprocess.run([sys.executable, "-c", "from stickslip.solver import kernel; print(kernel.BUILD)"],
                           env=env, capture_output=True, text=True, check=True).stdout
    assert ("plain C" in built) == (build == "plain-c"), built
    # the C kernel's tests, not those of the NumPy kernel alone (no C build in them); the
    # drives' C-against-NumPy tests are left out too, and, where this build fuses as the
    # installed one does, the kernels' agreement: SAMPLE's runs (the effects, mud damping, the
    # drives) then check that it has the installed build's bits
    same_fusing = ("FMA" in built) == ("FMA" in kernel.BUILD)
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          str(ROOT / "tests" / "test_kernel.py"), str(ROOT / "tests" / "test_top_drive.py"),
                          "-m", "not slow", "-k", "(not test_top_drive.py or bits_do_not_depend "
                          "or constant_measured or per_realization_modes) and not (numpy_kernel_results "
                          "or decoupled_loop or mode_sums or numpy]"
                          + (" or numpy_kernel_agrees)" if same_fusing else ")")],
                         env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-2000:]
    script = tmp_path / "sample.py"
    script.write_text(SAMPLE.format(tests=str(ROOT / "tests")))
    mine = []
    for environment in (env, {k: v for k, v in env.items() if k != "STICKSLIP_KERNEL_LIB"}):
        path = tmp_path / f"out{len(mine)}.npy"
        subprocess.run([sys.executable, str(script), str(path)], env=environment, check=True)
        mine.append(np.load(path))
    if same_fusing:  # fused or not alike: the same bits
        np.testing.assert_array_equal(mine[0], mine[1])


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


@both
def test_a_weakening_law_runs_alike_on_both_kernels_and_static_friction_holds_to_ratio_a0(model):
    # a2 < 0: the torque falls from a0 at rest (its peak) to a0 (1 + a2 / (2 sqrt(a3))) at
    # 1 / sqrt(a3) = 18 rad/s, past the top speed: stick-slip without the seed's hump
    law = hysteretic_law(a0=np.full(3, 4705.8), a2=np.array([-0.05, -0.08, -0.1]),
                         a3=np.full(3, 0.003), g1=np.zeros(3), g2=np.zeros(3))
    ratio = np.array([1.0, 1.2, 1.3])
    kw = dict(top_speed=OMEGA, duration=30.0, effects={"static_ratio": ratio})
    c, py = integrate(model, law, kernel_name="c", **kw), integrate(model, law, kernel_name="numpy", **kw)
    assert c["status"].tolist() == [0, 0, 0]
    w, torque = c["bit_speed"], c["bit_torque"]
    assert np.max(np.abs(w - py["bit_speed"])) / np.max(np.abs(w)) < 1e-9
    for i in (1, 2):  # held at rest (w = 0) until the holding torque reaches ratio x a0
        held = torque[i][w[i] == 0.0]
        assert held.size > 0.1 * w.shape[1]
        assert ratio[i] * 4705.8 * 0.98 < held.max() <= ratio[i] * 4705.8 * (1 + 1e-12)


@both
def test_the_relaxed_lag_gives_the_same_bits_in_every_layout_and_agrees_with_numpy():
    """40 modes of the field case (loop gain 1.49 for the seed's law, so beta < 1): the C kernel's
    blocks of 1 and 8 lanes give the same bits, the NumPy kernel the same equations."""
    from stickslip.solver.scheme import lag_relaxation

    m40 = modal_model(field_case(), modes=40)
    law = hysteretic_law(g1=np.array([1.95, 1.2, 0.0]), a0=np.array([4705.8, 5200.0, 4705.8]))
    beta = lag_relaxation(m40.bit_compliance, law.kernel_parameters(3))
    assert beta[0] < 0.6 and beta[1] < 1.0 and beta[2] == 1.0
    kw = dict(top_speed=OMEGA, duration=6.0)
    one, eight, sixteen = (integrate(m40, law, kernel_name="c", lanes=w, **kw) for w in (1, 8, 16))
    _assert_same(one, eight)
    _assert_same(one, sixteen)
    py = integrate(m40, law, kernel_name="numpy", **kw)
    scale = np.max(np.abs(one["bit_speed"]))
    assert np.max(np.abs(one["bit_speed"] - py["bit_speed"])) / scale < 1e-9
    # the coupled path (mud damping) relaxes the same way
    damping, force = mud_damping_terms(m40, 0.02, OMEGA)
    mud = dict(kw, effects={"extra_damping": damping, "extra_force": force})
    one, eight = (integrate(m40, law, kernel_name="c", lanes=w, **mud) for w in (1, 8))
    _assert_same(one, eight)
    py = integrate(m40, law, kernel_name="numpy", **mud)
    assert np.max(np.abs(one["bit_speed"] - py["bit_speed"])) / scale < 1e-9
