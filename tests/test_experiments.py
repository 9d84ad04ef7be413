"""Every experiment script's main() runs at a tiny size (DESIGN.md convention 8)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_solver_main_tiny():
    result = load("bench_solver").main(duration=0.5, numpy_duration=0.2, batches=(2,),
                                       memory_duration=1.0, widths=(8, 16), width_batch=16,
                                       numpy_batch=8, numpy_batch_duration=0.2)
    assert result["agreement"] < 1e-6  # the NumPy loop integrates the same equations
    if result["kernel"] == "c":  # the NumPy kernel is not faster than the loop on one realization
        assert result["ratio"] > 1.0
        assert set(result["by_width_s"]) == {8, 16}
        assert result["numpy_kernel"]["ratio_batch"] > 1.0
    assert result["numpy_kernel"]["batch_s"] > 0
    assert result["memory_mb"] > 0


def test_bench_top_drive_main_tiny():
    result = load("bench_top_drive").main(repeats=1, duration=0.5, batch=16)
    from stickslip.solver import kernel

    if "c" in kernel.available():
        assert len(result) == 4 and all(a > 0 and b > 0 for a, b in result.values())


def test_bench_top_drive_against_this_build_tiny():
    from stickslip.solver import kernel

    if "c" not in kernel.available():
        pytest.skip("the compiled kernel is not built")
    import os
    from stickslip.solver import _kernel

    lib = os.environ.get("STICKSLIP_KERNEL_LIB") or _kernel.__file__
    best = load("bench_top_drive").against(lib, rounds=1, duration=0.5, batch=16)
    assert len(best) == 4 * 2 * 2 and all(t > 0 for t in best.values())


def test_kernel_counts_main_tiny():
    import shutil

    from stickslip.solver import kernel

    if "c" not in kernel.available() or shutil.which("gcc") is None:
        pytest.skip("needs the C kernel and gcc")
    result = load("kernel_counts").main(duration=0.3, structure_batch=16, optimization="-O0")
    for case in ("random_law", "own modes", "shared model"):
        assert result[case]["iterations"] >= result[case]["pooled"] >= 1.0
        assert result[case]["iterations"] >= result[case]["lane_iterations"] >= 1.0


def test_bench_records_main_tiny():
    result = load("bench_records").main(duration=60.0, rate=100.0)
    assert result["samples"] == 6001 and result["cycles"] >= 5


def test_reference_record_is_made_by_its_script(tmp_path):
    import numpy as np
    import pandas as pd

    shipped = pd.read_csv(EXPERIMENTS.parent / "data" / "field_reference_120rpm.csv")
    made = pd.read_csv(load("make_reference_record").main(out=tmp_path / "ref.csv"))
    assert list(made.columns) == ["time", "bit_speed", "bit_torque", "top_speed"]
    assert len(made) == len(shipped) == 15001
    for column in made.columns:  # 6 significant digits in the file
        np.testing.assert_allclose(made[column], shipped[column], rtol=2e-5, atol=2e-5)


@pytest.mark.parametrize("name", ["fig2_field_record", "fig3_cycles_grid", "fig4_identified_model",
                                  "fig5_hysteresis_loops", "fig6_mean_cycle",
                                  "fig7_simulated_vs_record", "fig8_simulated_interaction"])
def test_seed_figure_scripts_tiny(tmp_path, name):
    import sys

    sys.path.insert(0, str(EXPERIMENTS))
    try:
        module = load(name)
        kwargs = {"sim_duration": 40.0} if name.startswith(("fig7", "fig8")) else {}
        path = module.main(out_dir=tmp_path, duration=120.0, **kwargs)
    finally:
        sys.path.remove(str(EXPERIMENTS))
    assert path.exists() and path.stat().st_size > 10_000


def test_bench_campaign_main_tiny():
    result = load("bench_campaign").main(samples=8, big=16, duration=5.0, repeats=1)
    assert result["t1"] > 0 and result["t2"] > 0 and result["peak_mb"] > 0


def test_demo_runs_end_to_end_tiny(tmp_path):
    from stickslip.demo import run

    result = run(tmp_path / "demo", samples=6, jobs=1, duration=40.0, progress=False,
                 simulations_per_round=128)
    report = Path(result["report"])
    assert report.exists() and (report.parent / "calibration" / "pairs.png").exists()
    assert "Calibration: posterior" in report.read_text()
    assert result["campaign"]["ok"] == 6
    from stickslip.config.parse import load_config

    config = load_config(result["model"])  # the posterior predictive, a config campaign runs
    assert set(config.uncertainty) == {"posterior"}
    assert config.simulation.duration == pytest.approx(50.0, abs=0.05)


@pytest.mark.slow
def test_discrepancy_confusion_main_tiny():
    import sys

    sys.path.insert(0, str(EXPERIMENTS))
    try:
        result = load("discrepancy_confusion").main(tiny=True, n_jobs=2)
    finally:
        sys.path.remove(str(EXPERIMENTS))
    assert result["single"] == 1 and result["correct"] == 1 and result["false_positives"] == 0
    assert result["unknown"] == 1 and result["unknown_unexplained"] == 1


@pytest.mark.slow
def test_bench_diagnose_main_tiny():
    import sys

    sys.path.insert(0, str(EXPERIMENTS))
    try:
        result = load("bench_diagnose").main(duration=120.0)
    finally:
        sys.path.remove(str(EXPERIMENTS))
    assert result["wall_s"] > 0


@pytest.mark.slow
def test_diagnose_rig_runs_or_skips():
    result = load("rig/diagnose_rig").main(baselines=("reversible",))
    rig = EXPERIMENTS.parents[1] / "shared" / "data" / "rig" / "175_completo_1.mat"
    if not rig.exists():
        pytest.skip(f"test-rig record not found at {rig}")
    summary = result["reversible"]
    assert summary["gap_before"] >= summary["gap_after"] > 0


def test_bench_calibrate_main_tiny():
    result = load("bench_calibrate").main(duration=30.0, jobs=1, simulations_per_round=96,
                                          max_rounds=1)
    assert result["simulations"] == 96 + 200 and result["wall_s"] > 0


@pytest.mark.slow
def test_calibration_sbc_main_tiny(tmp_path):
    result = load("calibration_sbc").main(records=1, duration=40.0, out=str(tmp_path), samples=16,
                                          wells_to_run=("3.3km",), simulations_per_round=96,
                                          max_rounds=1)
    assert result["predictive"]["3.3km"]["records"] == 1
    assert (tmp_path / "sbc_ranks.png").exists()


@pytest.mark.slow
def test_calibration_mismatch_main_tiny(tmp_path):
    result = load("calibration_mismatch").main(records=1, duration=40.0, out=str(tmp_path),
                                               samples=16, simulations_per_round=96, max_rounds=1)
    assert result["records"] == 1 and result["calibrated_total"] == 10


@pytest.mark.slow
def test_calibration_structure_main_tiny():
    result = load("calibration_structure").main(duration=60.0, n_jobs=2, rounds=1, per_round=200)
    assert set(result["rows"]) == {"stiffness_scale", "inertia_scale", "damping_ratio_1"}
    assert all(r["q025"] <= r["median"] <= r["q975"] for r in result["rows"].values())


@pytest.mark.slow
def test_rig_pipeline_with_a_stiff_drive_leaves_the_model_and_the_store_or_skips(tmp_path):
    rig = EXPERIMENTS.parents[1] / "shared" / "data" / "rig" / "175_completo_1.mat"
    if not rig.exists():
        pytest.skip(f"test-rig record not found at {rig}")
    result = load("rig/run_rig").main(out=tmp_path, samples=16, rounds=1, per_round=200, drive="stiff")
    assert (tmp_path / "model.toml").exists() and (tmp_path / "predictive.zarr").is_dir()
    assert result["indicators"] == 10 and 0 <= result["inside"] <= 10


def test_rig_pipeline_with_a_pi_drive_from_the_records_balances_or_skips(tmp_path):
    rig = EXPERIMENTS.parents[1] / "shared" / "data" / "rig" / "175_completo_1.mat"
    if not rig.exists():
        pytest.skip(f"test-rig record not found at {rig}")
    from stickslip.config.parse import load_config

    result = load("rig/run_rig").main(out=tmp_path, samples=16, rounds=1, per_round=200)  # the default
    model = load_config(tmp_path / "model.toml")
    assert model.top_drive.model == "pi" and model.top_drive.kp == pytest.approx(result["drive_line"]["kp"])
    # the law on its weakening branch, g1 the record's (the rig's accelerations saturate tanh)
    assert model.bit.a2 < 0 and model.bit.g1 == pytest.approx(result["hysteresis"]["g1"]) and model.bit.g1 < 1
    assert result["damping_ratio"] <= 0.9 + 1e-12 and result["top_inertia"] > 0
    assert result["indicators"] == 10 and 0 <= result["inside"] <= 10
    # the record's low-pass, estimated from its spectrum, is the model's [sensor]
    assert model.sensor.cutoff == result["sensor_low_pass_hz"] and 5 < model.sensor.cutoff < 60


@pytest.mark.parametrize("cutoff", [12.0, 30.0])
def test_the_rigs_low_pass_estimate_recovers_a_known_filter(cutoff):
    from stickslip.records.read import record_from_arrays
    from stickslip.records.sensor import low_pass

    # a stick-slip-like bit speed with kinks where it stops and breaks free, 0.37 s cycles
    t = np.arange(20000) / 1000.0
    w = np.maximum(0.0, 20.0 * np.sin(2 * np.pi * t / 0.37) - 4.0)
    q = 2.5 - 0.08 * w
    record = record_from_arrays(t, low_pass(w, 1000.0, cutoff), low_pass(q, 1000.0, cutoff))
    rig = load("rig/run_rig")
    found = rig.record_low_pass(record, t, w, q, 8.0)
    assert found["cutoff"] == pytest.approx(cutoff, rel=0.07)  # the grid's step is 5.8 %
    assert found["filtered"]["speed_min"] < 0 <= found["raw"]["speed_min"]
    # a model cycle more violent than the record's (peaks 30 % higher, sharper kinks), as the
    # rig's least-squares cycle is: its raw spectrum falls less steeply, so the estimate comes
    # out low, by about a fifth (measured: 9.9 for 12 Hz, 23.2 for 30 Hz)
    w_model = np.maximum(0.0, 26.0 * np.sin(2 * np.pi * t / 0.39) - 7.0)
    other = rig.record_low_pass(record, t, w_model, 2.5 - 0.08 * w_model, 8.0)
    assert 0.7 * cutoff < other["cutoff"] < cutoff
