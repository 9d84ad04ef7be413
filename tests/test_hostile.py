"""Hostile and careless inputs (issue 16): every one refused at the boundary with one line, no
silent NaN, no output that replaces an input."""

import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from stickslip.cli import main
from stickslip.config.parse import example_config_path

ROOT = Path(__file__).parents[1]
RECORD = ROOT / "data" / "field_reference_120rpm.csv"
EXAMPLE = example_config_path().read_text()


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err


def refused(capsys, fragment, *argv):
    code, err = run(capsys, *argv)
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert fragment in err, err
    return err


# 1. no silent NaN ------------------------------------------------------------------------
@pytest.mark.parametrize("extra, fragment", [
    (["--duration", "60", "--dt", "2.5e-8"], "duration / dt must be <= 1e+09 time steps, got 2.4e+09 "
                                             "(duration 60 s, dt 2.5e-08 s)"),
    (["--duration", "5", "--dt", "1e-9"], "got 5e+09 (duration 5 s, dt 1e-09 s)"),
    (["--dt", "1e-300"], "dt 1e-300 s"),
    (["--duration", "1e9"], "duration 1e+09 s"),
    (["--dt", "0"], "--dt must be a finite number > 0 s, got 0"),
    (["--dt", "nan"], "--dt must be a finite number > 0 s, got nan"),
    (["--dt", "0.019"], "got 0.019 s; reduce dt or the number of modes (dt from --dt, duration from "),
])
def test_absurd_step_counts_and_time_steps_are_refused(capsys, tmp_path, extra, fragment):
    refused(capsys, fragment, "simulate", example_config_path(), "--out", tmp_path / "r.nc", *extra)
    assert not (tmp_path / "r.nc").exists()


def test_a_realization_with_a_non_finite_output_is_diverged_not_ok(monkeypatch):
    from stickslip.solver import kernel, scheme as solver
    from stickslip.config.parse import parse_config

    real = kernel.run

    def leaky(**kw):  # a kernel that returns a NaN inside realization 1 and says "ok"
        real(**kw)
        kw["out_speed"][1, 5] = np.nan

    monkeypatch.setattr(solver.kernel, "run", leaky)
    config = parse_config("")
    law = config.bit.build(a0=np.array([4705.8, 4705.8, 4705.8]))
    res = solver.integrate(config.modal_model(), law, top_speed=12.57, duration=2.0)
    assert res["status"].tolist() == [0, 1, 0]


def test_json_never_holds_nan():
    from stickslip.schema import finite_json

    text = finite_json({"a": float("nan"), "b": [np.float64("inf"), 1.5], "c": np.int64(3)})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {"a": None, "b": [None, 1.5],
                                                                        "c": 3}


# 7. config values out of range: one line each ----------------------------------------------
SECTION = "[[drillstring.sections]]\nlength = {length}\nouter_diameter = {od}\ninner_diameter = 0.05\n"


@pytest.mark.parametrize("text, fragment", [
    ("drillstring = 5\n", "[drillstring] must be a table, got int 5"),
    ("uncertainty = 3\n", "[uncertainty] must be a table, got int 3"),
    (SECTION.format(length="1e308", od="0.1"), "length must lie in [0.001, 100000] m, got 1e+308"),
    (SECTION.format(length="1e-300", od="0.1"), "length must lie in [0.001, 100000] m, got 1e-300"),
    (SECTION.format(length="100.0", od="1e200"), "outer_diameter must lie in [0.0001, 10] m"),
    ("[model]\nelements = 1000000\n", "elements must be <= 200000"),
    ("[uncertainty.a0]\ndistribution = \"uniform\"\nlower = -10.0\nupper = 5000.0\n",
     "[uncertainty.a0] lower must be > 0 N m (the support of the law of a0), got -10"),
    ("[uncertainty.a2]\ndistribution = \"uniform\"\nlower = -100.0\nupper = 10.0\n",
     "[uncertainty.a2] lower must be > -2 sqrt(a3) = -4 with [bit] a3 = 4"),
    ("[drillstring]\ndensity = 1e300\n", "density must lie in [1, 1e+06] kg/m^3"),
    ("[bit]\na0 = 1e300\n", "[bit] a0 must be a number of magnitude <= 1e+08, got 1e+300"),
    ("[operation]\ntop_speed = 1e300\n", "top_speed must be a number in (0, 1000] rad/s"),
])
def test_config_values_out_of_range_get_one_line(capsys, tmp_path, text, fragment):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    refused(capsys, fragment, "modes", cfg, "--json", tmp_path / "m.json")


# FEM: banded and cheap -------------------------------------------------------------------
def test_the_default_model_is_bit_identical_to_the_dense_solve():
    from stickslip.model.drillstring import field_case
    from stickslip.model.fem import assemble, build_mesh
    from stickslip.model.modal import _generalized_eigh, modal_model

    well = field_case()
    mass, stiff = assemble(well, build_mesh(well, 100))
    lam, phi = _generalized_eigh(stiff, mass, 10)
    model = modal_model(well, 100, 10)
    np.testing.assert_array_equal(model.omega, np.sqrt(lam))
    np.testing.assert_array_equal(model.shapes, phi * np.where(phi[-1] < 0, -1.0, 1.0))


def test_the_banded_solve_agrees_with_the_dense_one(monkeypatch):
    import stickslip.model.modal as modal
    from stickslip.model.drillstring import field_case

    dense = modal.modal_model(field_case(), 500, 10)
    monkeypatch.setattr(modal, "DENSE_LIMIT", 10)
    banded = modal.modal_model(field_case(), 500, 10)
    np.testing.assert_allclose(banded.omega, dense.omega, rtol=1e-9)
    np.testing.assert_allclose(banded.shapes, dense.shapes, atol=1e-9 * np.abs(dense.shapes).max())
    np.testing.assert_allclose(banded.top_torque_row, dense.top_torque_row, rtol=1e-7)


def test_many_elements_are_cheap_and_converge():
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model

    started = time.perf_counter()
    fine = modal_model(field_case(), 50_000, 10)
    assert time.perf_counter() - started < 20
    coarse = modal_model(field_case(), 100, 10)
    np.testing.assert_allclose(fine.frequencies_hz[:3], coarse.frequencies_hz[:3], rtol=1e-3)


# 3. outputs never replace inputs ---------------------------------------------------------
@pytest.mark.parametrize("verb", ["segment-json", "identify-json", "segment-out", "simulate-out"])
def test_an_output_equal_to_an_input_is_refused_and_the_input_kept(capsys, tmp_path, verb):
    record = tmp_path / "R.csv"
    record.write_bytes(RECORD.read_bytes())
    config = tmp_path / "C.toml"
    config.write_text(EXAMPLE)
    argv = {"segment-json": ["segment", record, "--json", record],
            "identify-json": ["identify", record, "--json", tmp_path / "." / "R.csv"],
            "segment-out": ["segment", record, "--json", tmp_path / "s.json", "--out", record],
            "simulate-out": ["simulate", config, "--out", config]}[verb]
    before = (record.read_bytes(), config.read_bytes())
    refused(capsys, "an output never replaces an input", *argv)
    assert (record.read_bytes(), config.read_bytes()) == before


@pytest.mark.parametrize("verb", ["identify", "simulate", "report"])
def test_an_output_under_a_file_is_refused_before_any_work(capsys, tmp_path, monkeypatch, verb):
    from stickslip.identify import least_squares

    def no_fit(*args, **kwargs):  # the refusal must come before the work
        raise AssertionError("the fit ran before the output was checked")

    monkeypatch.setattr(least_squares.LawIdentification, "fit", no_fit)
    (tmp_path / "f").write_text("a file")
    out = tmp_path / "f" / "sub" / "o.json"
    argv = {"identify": ["identify", RECORD, "--law", "hysteretic", "--json", out],
            "simulate": ["simulate", example_config_path(), "--out", out],
            "report": ["report", "--campaign", tmp_path / "none", "--record", RECORD, "--out",
                       tmp_path / "f" / "dir"]}[verb]
    refused(capsys, f"{tmp_path / 'f'} is a file, not a folder", *argv)


@pytest.mark.parametrize("verb, bom", [("simulate", ""), ("modes", ""), ("modes", "\ufeff")])
def test_an_output_never_replaces_the_record_the_config_names(capsys, tmp_path, verb, bom):
    record = tmp_path / "top.csv"
    record.write_text("time,bit_speed,bit_torque,top_speed\n0,1,1,12.57\n100,1,1,12.57\n")
    config = tmp_path / "sub" / "c.toml"
    config.parent.mkdir()
    config.write_text(bom + EXAMPLE + '\n[top_drive]\nmodel = "measured"\nrecord = "../top.csv"\n',
                      encoding="utf-8")
    before = record.read_bytes()
    refused(capsys, "the input config's [top_drive] record", verb, config,
            "--out" if verb == "simulate" else "--json", record)
    assert record.read_bytes() == before


def test_a_measured_drives_record_is_checked_and_its_cleaning_said(capsys, tmp_path):
    t = np.arange(0, 30, 0.02)
    for name, speed in (("neg", np.full(t.size, -12.57)), ("nan", np.full(t.size, 12.57))):
        frame = {"time": t, "bit_speed": np.ones(t.size), "bit_torque": np.ones(t.size), "top_speed": speed}
        if name == "nan":
            frame["top_speed"][100] = np.nan
        pd.DataFrame(frame).to_csv(tmp_path / f"{name}.csv", index=False)
        (tmp_path / f"{name}.toml").write_text(EXAMPLE + f'\n[top_drive]\nmodel = "measured"\n'
                                               f'record = "{name}.csv"\n')
    refused(capsys, "from [top_drive] start must be > 0 rad/s: the drive turns the string forward",
            "simulate", tmp_path / "neg.toml", "--out", tmp_path / "r.nc", "--duration", "5")
    from stickslip.model.top_drive import measured_drive

    ramp = np.where(t < 20.0, 0.0, 12.57)  # at rest for two thirds: fine from where it turns
    assert measured_drive(t, ramp, start=20.0, cutoff_hz=None).speed[0] == 12.57
    assert main(["simulate", str(tmp_path / "nan.toml"), "--out", str(tmp_path / "r.nc"),
                 "--duration", "5"]) == 0
    err = capsys.readouterr().err
    assert "nan.csv: top_speed: 1 non-finite values interpolated" in err
    assert "top_torque is NaN: the mode-acceleration formula" in err  # a measured drive has none


@pytest.mark.parametrize("argv, fragment", [
    (["segment", RECORD, "--map", "time=Time", "--map", "time=Speed", "--json", "x.json"],
     "--map time=Speed: time is already mapped to 'Time'; map each name once"),
    (["segment", RECORD, "--json", ""], "--json: an empty path"),
    (["map", "CONFIG", "--vary", "operation.top_speed=10:12:2", "--samples", "2", "--seed", "1",
      "--out", "m.zarr", "--transient", "59.99"], "leave 10 output samples of the 60 s runs"),
])
def test_careless_options_are_refused_naming_the_verb_and_the_option(capsys, argv, fragment):
    refused(capsys, fragment, *[example_config_path() if a == "CONFIG" else a for a in argv])


def test_a_float_mode_count_is_refused_as_the_float_it_is(capsys, tmp_path):
    from stickslip.errors import argument_error

    for value, shown in (("10.0", "got 10.0 (a float: write 10)"), ("0.0", "got 0.0 (a float)")):
        (tmp_path / "c.toml").write_text(EXAMPLE.replace("modes = 10", f"modes = {value}"))
        refused(capsys, f"[model] modes must be an integer >= 1, {shown}",
                "modes", tmp_path / "c.toml", "--json", tmp_path / "m.json")
    assert str(argument_error("x", np.str_("abc"), "be a number")) == "x must be a number, got 'abc'"


def test_calibrate_refuses_an_empty_structure_name(capsys):
    refused(capsys, "--structure must be a comma-separated list of names, none empty, got ','",
            "calibrate", RECORD, "--config", example_config_path(), "--out", "m.toml", "--json",
            "m.json", "--structure", ",")


def test_a_campaign_starts_no_more_workers_than_batches(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    config = tmp_path / "c.toml"
    config.write_text(EXAMPLE.replace("duration = 60.0", "duration = 5.0"))
    assert main(["campaign", str(config), "--samples", "3", "--jobs", "1000", "--seed", "1",
                 "--out", str(tmp_path / "s.zarr"), "--no-progress"]) == 0
    assert "more than this machine's" not in capsys.readouterr().err  # one batch: one job


def test_an_existing_store_resumes_whatever_its_name(capsys, tmp_path):
    config = tmp_path / "c.toml"
    config.write_text(EXAMPLE.replace("duration = 60.0", "duration = 5.0"))
    argv = ["campaign", str(config), "--samples", "2", "--seed", "1", "--no-progress"]
    from stickslip.campaign.runner import Campaign
    from stickslip.config.parse import load_config

    Campaign(load_config(config), tmp_path / "old.nc", samples=2, seed=1, progress=False).run()
    assert main(argv + ["--out", str(tmp_path / "old.nc")]) == 0  # made before the rule: resumed


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "CONFIG", "--out", "r.mat"], "--out OUT/r.mat: a .mat name, but --out is written as netCDF"),
    (["segment", RECORD, "--json", "s.json", "--out", "c.csv"], "a .csv name, but --out is written as netCDF"),
    (["campaign", "CONFIG", "--samples", "2", "--seed", "1", "--out", "s.csv"],
     "a .csv name, but --out is a zarr store (a folder); name it .zarr"),
    (["map", "CONFIG", "--vary", "bit.a0=4000:5000:2", "--samples", "2", "--seed", "1", "--out", "m.nc"],
     "a .nc name, but --out is a zarr store"),
])
def test_an_output_named_for_another_format_is_refused(capsys, tmp_path, argv, fragment):
    argv = [str(example_config_path()) if a == "CONFIG" else a for a in argv]
    argv = [str(tmp_path / a) if a.split(".")[-1] in ("mat", "csv", "nc", "json") and a != str(RECORD)
            else a for a in map(str, argv)]
    refused(capsys, fragment.replace("OUT", str(tmp_path)), *argv)
    assert not any(tmp_path.iterdir())


def test_simulate_to_a_csv_name_writes_a_record_that_reads_back(capsys, tmp_path):
    from stickslip.records.read import load_record

    config = tmp_path / "c.toml"
    config.write_text(EXAMPLE)
    assert main(["simulate", str(config), "--out", str(tmp_path / "r.csv"), "--duration", "4"]) == 0
    assert main(["simulate", str(config), "--out", str(tmp_path / "r.nc"), "--duration", "4"]) == 0
    assert "(a record CSV)" in capsys.readouterr().out
    record = load_record(tmp_path / "r.csv")
    ds = xr.load_dataset(tmp_path / "r.nc")
    for name in ("time", "bit_speed", "bit_torque", "top_speed"):
        np.testing.assert_array_equal(record[name].values, ds[name].values)


def test_a_one_sample_simulation_is_warned(capsys, tmp_path):
    assert main(["simulate", str(example_config_path()), "--out", str(tmp_path / "r.nc"),
                 "--duration", "0.01"]) == 0
    assert "gives 1 output sample; lengthen the duration" in capsys.readouterr().err


def test_report_folder_holding_the_record_under_an_output_name_is_refused(capsys, tmp_path):
    record = tmp_path / "comparison.json"  # a record named like an output of report
    record.write_bytes(RECORD.read_bytes())
    refused(capsys, "an output never replaces an input", "report", "--campaign", tmp_path / "none",
            "--record", record, "--out", tmp_path)


# 7-9. command-line numbers and options ------------------------------------------------------
@pytest.mark.parametrize("extra, fragment", [
    (["--cycle-duration", "0"], "--cycle-duration must be a finite number > 0 s, got 0"),
    (["--cycle-duration", "-3"], "got -3"),
    (["--cycle-duration", "nan"], "got nan"),
    (["--cycle-duration", "1e7"], "cycle_duration must be a finite number in [0.02, 600] s"),
    (["--top-speed", "0"], "--top-speed must be a finite number > 0 rad/s, got 0"),
    (["--stick-level", "nan"], "--stick-level must be a fraction in [0, 1)"),
    (["--map", "bit_torque=bit_speed"], "column 'bit_speed' would be read as both bit_torque and "
                                        "bit_speed"),
    (["--start", "100", "--end", "50"], "--end must be > --start"),
])
def test_segment_options_out_of_range_get_one_line(capsys, tmp_path, extra, fragment):
    refused(capsys, fragment, "segment", RECORD, "--json", tmp_path / "s.json", *extra)


@pytest.mark.parametrize("a1", ["0", "nan", "-1", "1e+20"])
def test_identify_a1_is_checked(capsys, tmp_path, a1):
    refused(capsys, f"--a1 must be a finite number in (0, 1e+08] s/rad, got {a1}", "identify", RECORD,
            "--json", tmp_path / "i.json", "--a1", a1)
    assert not (tmp_path / "i.json").exists()


def test_a_zero_top_speed_column_is_named(capsys, tmp_path):
    text = RECORD.read_text().splitlines()
    header = text[0].split(",")
    if "top_speed" not in header:
        lines = [text[0] + ",top_speed"] + [row + ",0.0" for row in text[1:]]
    else:
        i = header.index("top_speed")
        lines = [text[0]] + [",".join("0.0" if j == i else v for j, v in enumerate(row.split(",")))
                             for row in text[1:]]
    record = tmp_path / "zero.csv"
    record.write_text("\n".join(lines) + "\n")
    refused(capsys, "the top speed, the median of its top_speed column, must be > 0 rad/s, got 0",
            "segment", record, "--json", tmp_path / "s.json")


@pytest.mark.parametrize("extra, fragment", [
    (["--seed", "-1"], "--seed must be an integer >= 0"),
    (["--samples", "0"], "--samples must be an integer >= 1"),
    (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: needs --backend dask"),
    (["--samples", "10000000000"], "use fewer --samples"),
])
def test_campaign_options_are_checked_before_any_store_is_made(capsys, tmp_path, extra, fragment):
    argv = ["campaign", example_config_path(), "--samples", "4", "--seed", "1", "--out",
            tmp_path / "s.zarr", "--no-progress"]
    refused(capsys, fragment, *argv, *extra)
    assert not (tmp_path / "s.zarr").exists()


def test_demo_checks_its_samples_at_once(capsys, tmp_path):
    started = time.perf_counter()
    refused(capsys, "--samples must be an integer >= 1, got 0", "demo", "--samples", "0",
            "--out", tmp_path / "d")
    assert time.perf_counter() - started < 1.0


# records: unequal columns, absurd steps and values, holes, links ---------------------------
def test_mat_columns_of_unequal_length_get_one_line(capsys, tmp_path):
    import scipy.io

    path = tmp_path / "r.mat"
    scipy.io.savemat(path, {"time": np.arange(100) * 0.02, "bit_speed": np.ones(100),
                            "bit_torque": np.ones(90)})
    refused(capsys, "columns of unequal length: 'time' 100, 'bit_speed' 100, 'bit_torque' 90",
            "segment", path, "--json", tmp_path / "s.json")


def test_a_complex_mat_column_gets_one_line(capsys, tmp_path):
    import scipy.io

    path = tmp_path / "r.mat"  # its imaginary part was dropped with a numpy warning
    scipy.io.savemat(path, {"time": np.arange(100) * 0.02, "bit_speed": np.ones(100) + 1j,
                            "bit_torque": np.ones(100)})
    refused(capsys, "column 'bit_speed' holds complex numbers; a record's columns must be real",
            "segment", path, "--json", tmp_path / "s.json")


def test_nan_drop_on_a_column_without_a_finite_value_names_it(capsys, tmp_path):
    path = tmp_path / "r.csv"
    t = np.arange(200) * 0.02
    path.write_text("time,bit_speed,bit_torque,wob\n"
                    + "".join(f"{a:.6f},{10 + np.sin(a):.6f},{1000.0 + a:.6f},nan\n" for a in t))
    refused(capsys, "r.csv: column 'wob' has no finite value; --nan drop would drop every row",
            "segment", path, "--nan", "drop", "--json", tmp_path / "s.json")


def _csv(tmp_path, time, speed, torque, name="r.csv"):
    path = tmp_path / name
    rows = "\n".join(f"{float(t)!r},{float(w)!r},{float(q)!r}" for t, w, q in zip(time, speed, torque))
    path.write_text("time,bit_speed,bit_torque\n" + rows + "\n")
    return path


def test_a_time_step_of_1e_300_and_a_torque_of_1e303_get_one_line(capsys, tmp_path):
    n = 200
    tiny = _csv(tmp_path, np.arange(n) * 1e-300, np.ones(n), np.ones(n), "tiny.csv")
    refused(capsys, "sampling interval 1e-300 s must lie in [1e-06, 3600] s", "segment", tiny,
            "--json", tmp_path / "s.json")
    huge = _csv(tmp_path, np.arange(n) * 0.02, np.ones(n), np.full(n, 1e303), "huge.csv")
    refused(capsys, "row 1: value 1e+303 is beyond any physical range", "identify", huge,
            "--json", tmp_path / "i.json")


def test_resample_refuses_to_fill_a_long_hole(capsys, tmp_path):
    t = np.concatenate([np.arange(0, 50, 0.02), np.arange(150, 200, 0.02)])
    path = _csv(tmp_path, t, np.ones(t.size), np.ones(t.size))
    refused(capsys, "row 2501: a hole of 100.02 s (49.98 to 150 s) is too long to resample", "segment", path,
            "--json", tmp_path / "s.json", "--resample")


def test_a_symlink_loop_is_not_reported_as_not_found(capsys, tmp_path):
    loop = tmp_path / "loop.csv"
    os.symlink(loop, loop)
    err = refused(capsys, "cannot read the record", "segment", loop, "--json", tmp_path / "s.json")
    assert "not found" not in err


# 11. report takes --record --------------------------------------------------------------
def test_report_accepts_record_as_an_option(capsys, tmp_path):
    from stickslip.cli import build_parser

    args = build_parser().parse_args(["report", "--campaign", "S", "--record", "R.csv",
                                      "--out", "D"])
    assert args.record_option == "R.csv" and args.record is None
    refused(capsys, "not a campaign store", "report", "--campaign", tmp_path / "none", "--record",
            RECORD, "--out", tmp_path / "rep")


def test_a_campaign_whose_dt_no_realization_could_run_is_refused_before_any_store(capsys, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[simulation]\nduration = 60.0\ndt = 2.5e-8\n")
    refused(capsys, "got 2.4e+09 (duration 60 s, dt 2.5e-08 s)", "campaign", cfg, "--samples", "16",
            "--seed", "1", "--out", tmp_path / "s.zarr", "--no-progress")
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_disk_names_the_output(capsys):
    refused(capsys, "/dev/full: cannot write (No space left on device)", "modes",
            example_config_path(), "--json", "/dev/full")


@pytest.mark.slow
def test_identify_on_a_long_fast_record_scales_like_segment():
    from stickslip.config.parse import parse_config
    from stickslip.cycles.segmentation import segment
    from stickslip.identify.least_squares import MAX_CYCLE_SAMPLES, MAX_FIT_SAMPLES, LawIdentification
    from stickslip.records.read import record_from_arrays
    from stickslip.solver.scheme import simulate

    config = parse_config("")
    ds = simulate(config.modal_model(), config.bit.build(), top_speed=12.57, duration=160.0,
                  output_rate=1000.0)
    rng = np.random.default_rng(0)
    n = ds.sizes["time"]
    record = record_from_arrays(ds.time.values, ds.bit_speed.values + 0.01 * rng.standard_normal(n),
                                ds.bit_torque.values + 20 * rng.standard_normal(n), top_speed=12.57)
    seg = segment(record)
    started = time.perf_counter()
    ident = LawIdentification().fit(record, seg)
    elapsed = time.perf_counter() - started
    assert ident.slip_samples_ > MAX_FIT_SAMPLES and ident.fit_samples_ == MAX_FIT_SAMPLES
    assert seg.n_cycles >= 15 and np.isfinite(ident.per_cycle_["a0"]).sum() >= 15
    assert ident.parameters_["a0"] == pytest.approx(4705.8, rel=0.01)
    assert elapsed < 60, elapsed  # 3.6 M rows: 236 s before the thinning, 6.9 s after
    assert MAX_CYCLE_SAMPLES < 160 * 1000 / seg.n_cycles  # the per-cycle fits were thinned too


# 6. found by the fuzz run after the layout change ----------------------------------------
@pytest.mark.parametrize("toml, fragment", [
    ("[[drillstring.sections]]\nname = nan\nlength = 100.0\nouter_diameter = 0.1\n"
     "inner_diameter = 0.05\n", "name must be a string, got nan"),
    ("[uncertainty.a0]\ndistribution = 'gamma'\nmean = 4705.8\ndispersion = 1e300\n",
     "dispersion must be a number of magnitude <= 10 (a coefficient of variation), got 1e+300"),
    ("[uncertainty.a0]\ndistribution = 'gamma'\nmean = 1e300\ndispersion = 0.1\n",
     "mean must be a number of magnitude <= 1e+08 (the limit of a0), got 1e+300"),
    ("[uncertainty.torque_factor]\ndispersion = 0.1\ncorrelation_length = 1e-300\n",
     "correlation_length must be a number in (0.0001, 1e+06] s, got 1e-300"),
    ("[bit]\nviscous = 1e300\n", "viscous must be <= 1e+06 N m s rad-1, got 1e+300"),
    ("[operation]\nmud_damping = 1e3\n", "mud_damping must be <= 10 N m s rad-1 m-1, got 1000"),
])
def test_values_beyond_any_physical_range_are_refused_in_the_config(capsys, tmp_path, toml, fragment):
    path = tmp_path / "c.toml"
    path.write_text(toml)
    refused(capsys, fragment, "modes", path, "--json", tmp_path / "m.json")


def test_a_config_with_a_byte_order_mark_is_read(capsys, tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + b"[operation]\ntop_speed = 10.0\n")
    assert main(["modes", str(path), "--json", str(tmp_path / "m.json")]) == 0


def test_a_duplicated_column_and_a_sign_flipped_torque_are_refused(capsys, tmp_path):
    lines = RECORD.read_text().splitlines()
    twice = tmp_path / "twice.csv"
    twice.write_text("\n".join([lines[0] + ",bit_speed"] + [l + ",0" for l in lines[1:]]) + "\n")
    refused(capsys, "column 'bit_speed' appears 2 times in the header",
            "segment", twice, "--json", tmp_path / "s.json")
    import pandas as pd

    frame = pd.read_csv(RECORD)
    frame["bit_torque"] = -frame["bit_torque"]
    flipped = tmp_path / "flipped.csv"
    frame.to_csv(flipped, index=False)
    refused(capsys, "is its sign flipped?", "identify", flipped, "--json", tmp_path / "i.json")


@pytest.mark.parametrize("verb", ["simulate", "campaign", "calibrate", "diagnose"])
def test_a_time_step_beyond_the_stability_limit_names_the_config(capsys, tmp_path, verb):
    path = tmp_path / "c.toml"
    path.write_text("[simulation]\ndt = 0.05\nduration = 5.0\noutput_rate = 10.0\n")
    argv = {"simulate": ["--out", tmp_path / "r.nc"],
            "campaign": ["--samples", "2", "--seed", "1", "--out", tmp_path / "p.zarr"],
            "calibrate": [RECORD, "--config", "--out", tmp_path / "m.toml", "--json", tmp_path / "s.json"],
            "diagnose": [RECORD, "--config", "--json", tmp_path / "d.json"]}[verb]
    if "--config" in argv:  # RECORD --config CONFIG ...
        argv = [argv[0], "--config", path, *argv[2:]]
    else:
        argv = [path, *argv]
    err = refused(capsys, "dt must be <=", verb, *argv)
    assert f"{path}: [simulation] dt must be <=" in err, err
    assert not (tmp_path / "p.zarr").exists() and not (tmp_path / "s.json").exists()


def test_outputs_on_one_path_or_of_the_wrong_kind_are_refused_before_any_work(capsys, tmp_path):
    a_file = tmp_path / "afile"
    a_file.write_text("kept")
    a_folder = tmp_path / "adir"
    a_folder.mkdir()
    model = tmp_path / "m.toml"
    budget = ["--simulations-per-round", "96", "--max-rounds", "1", "--jobs", "1", "--quiet"]
    refused(capsys, f"--json {model}: is also --out; give two paths", "calibrate", RECORD,
            "--config", example_config_path(), "--out", model, "--json", model, *budget)
    refused(capsys, f"--posterior {model}: is also --out", "calibrate", RECORD, "--config",
            example_config_path(), "--out", model, "--json", tmp_path / "s.json",
            "--posterior", model, *budget)
    refused(capsys, f"--report {a_file}: exists and is not a folder", "calibrate", RECORD,
            "--config", example_config_path(), "--out", model, "--json", tmp_path / "s.json",
            "--report", a_file, *budget)
    refused(capsys, f"--report {a_file}: exists and is not a folder", "diagnose", RECORD,
            "--config", example_config_path(), "--json", tmp_path / "d.json", "--report", a_file)
    refused(capsys, f"--json {a_folder}: is a folder; give a file path", "diagnose", RECORD,
            "--config", example_config_path(), "--json", a_folder)
    refused(capsys, f"--out {a_file}: exists and is not a folder", "demo", "--out", a_file)
    assert not model.exists() and a_file.read_text() == "kept"
    assert not (tmp_path / "s.json").exists() and not (tmp_path / "d.json").exists()


def test_a_top_speed_option_far_from_the_records_mean_bit_speed_is_refused(capsys, tmp_path):
    # the reference record's bit turns at 12.6 rad/s on average; 1e-9 (or rpm given as rad/s)
    # would cut its noise into cycles
    for value in ("1e-9", "120"):
        refused(capsys, f"--top-speed {float(value):g}: must lie within a factor 2 of the record's "
                "mean bit speed (12.", "segment", RECORD, "--json", tmp_path / "s.json",
                "--top-speed", value)
    code, err = run(capsys, "segment", RECORD, "--json", tmp_path / "s.json", "--top-speed", "13")
    assert code == 0, err


def test_calibrate_refuses_a_structural_unknown_named_twice(capsys, tmp_path):
    refused(capsys, "--structure stiffness,stiffness: names stiffness more than once", "calibrate",
            RECORD, "--config", example_config_path(), "--out", tmp_path / "m.toml", "--json",
            tmp_path / "s.json", "--structure", "stiffness,stiffness")
    for flag, value, rule in (("--seed", "-1", "--seed must be an integer >= 0"),
                              ("--jobs", "0", "--jobs must be an integer in [1, 1024]")):
        refused(capsys, f"{rule}, got {value}", "calibrate", RECORD, "--config",
                example_config_path(), "--out", tmp_path / "m.toml", "--json", tmp_path / "s.json",
                flag, value)


def test_calibrate_names_one_floor_of_simulations_a_round_before_any_work(capsys, tmp_path):
    # the floor is the calibrated parameters' (six for the example, eight with two effects),
    # said before the record (here missing) is read or --out's folder made
    for config, value, floor in ((example_config_path(), "10", "96 (the fewest a round takes)"),
                                 (example_config_path(), "-5", "96 (the fewest a round takes)")):
        refused(capsys, f"--simulations-per-round must be an integer >= {floor}, got {value}",
                "calibrate", tmp_path / "missing.csv", "--config", config, "--out",
                tmp_path / "sub" / "m.toml", "--json", tmp_path / "s.json",
                "--simulations-per-round", value)
        assert not (tmp_path / "sub").exists()
    two = tmp_path / "two.toml"
    two.write_text("[bit]\nviscous = 20.0\n[operation]\nmud_damping = 0.01\n")
    refused(capsys, "--simulations-per-round must be an integer >= 135 for 8 parameters (three "
            "simulations per coefficient of the quadratic emulator), got 96", "calibrate",
            tmp_path / "missing.csv", "--config", two, "--out", tmp_path / "sub" / "m.toml",
            "--json", tmp_path / "s.json", "--simulations-per-round", "96")
    assert not (tmp_path / "sub").exists()


def test_a_campaign_prints_why_its_realizations_failed(capsys, tmp_path, monkeypatch):
    from stickslip.campaign import batches
    from stickslip.errors import StickslipError

    def refusing(*args, **kwargs):
        raise StickslipError("a refusal made by this test")

    monkeypatch.setattr(batches, "integrate", refusing)
    config = tmp_path / "c.toml"
    config.write_text(EXAMPLE.replace("duration = 60.0", "duration = 2.0", 1))
    code, err = run(capsys, "campaign", config, "--samples", "5", "--seed", "1", "--jobs", "1",
                    "--out", tmp_path / "s.zarr", "--no-progress")
    assert code == 2, err  # none ran: an error, the store kept
    failed = [line for line in err.splitlines() if line.startswith("stickslip campaign: failed:")]
    assert failed[0] == "stickslip campaign: failed: realization 0: a refusal made by this test"
    assert len(failed) == 4 and failed[-1].endswith("... and 2 more"), err
    assert err.splitlines()[-1] == (f"stickslip campaign: error: --out {tmp_path / 's.zarr'}: no "
                                    "realization ran (5 failed, first: realization 0: a refusal "
                                    "made by this test); the store keeps what each one did")


def test_report_warns_when_the_runs_hold_fewer_than_three_of_the_records_cycles(capsys, tmp_path):
    config = tmp_path / "c.toml"
    config.write_text(EXAMPLE.replace("duration = 60.0", "duration = 3.0", 1))
    code, err = run(capsys, "campaign", config, "--samples", "2", "--seed", "1", "--jobs", "1",
                    "--out", tmp_path / "s.zarr", "--no-progress")
    assert code == 0, err
    code, err = run(capsys, "report", "--campaign", tmp_path / "s.zarr", "--record", RECORD,
                    "--out", tmp_path / "rep")
    assert code == 0, err
    assert "fewer than 3 of the cycles of" in err and "run longer ([simulation] duration)" in err


def test_sensitivity_says_n_a_where_no_indicator_varied(capsys, tmp_path):
    config = tmp_path / "a1.toml"  # a1 does not reach a 3 s run's indicators (all not available)
    config.write_text('[simulation]\nduration = 3.0\n[uncertainty.a1]\ndistribution = "gamma"\n'
                      'mean = 8000.0\ndispersion = 0.1\n')
    code = main(["sensitivity", str(config), "--samples", "4", "--out", str(tmp_path / "a1.nc"),
                 "--jobs", "1", "--no-progress", "--resamples", "10"])
    out = capsys.readouterr().out
    assert code == 0
    assert "a1 n/a (no indicator varied" in out and "nan" not in out


def test_sensitivity_runs_on_the_dask_backend(capsys, tmp_path):
    pytest.importorskip("dask.distributed", reason="dask.distributed is not installed")
    config = tmp_path / "s.toml"  # --backend dask had raised joblib's "first create a Dask Client"
    config.write_text('[simulation]\nduration = 3.0\n[uncertainty.a0]\ndistribution = "gamma"\n'
                      'mean = 4705.8\ndispersion = 0.1\n')
    code = main(["sensitivity", str(config), "--samples", "4", "--out", str(tmp_path / "s.nc"),
                 "--jobs", "2", "--backend", "dask", "--no-progress", "--resamples", "10"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "largest total index per input: a0" in captured.out


def test_report_warns_of_a_record_much_shorter_than_the_runs_or_of_another_top_speed(capsys, tmp_path):
    code, err = run(capsys, "campaign", example_config_path(), "--samples", "2", "--seed", "1",
                    "--jobs", "1", "--out", tmp_path / "s.zarr", "--no-progress")
    assert code == 0, err
    args = ("report", "--campaign", tmp_path / "s.zarr", "--record", RECORD)
    code, err = run(capsys, *args, "--out", tmp_path / "whole")
    assert code == 0 and "the campaign's runs" not in err and "another operation" not in err, err
    code, err = run(capsys, *args, "--start", "0", "--end", "25", "--out", tmp_path / "short")
    assert code == 0, err
    assert "spans 25 s, the campaign's runs" in err and "run the campaign at the record's length" in err
    code, err = run(capsys, *args, "--top-speed", "15.1", "--out", tmp_path / "fast")
    assert code == 0, err
    assert "differs from the campaign's [operation] top_speed 12.57 rad/s" in err


def test_a_record_whose_top_speed_is_not_positive_is_named_with_its_column():
    from stickslip.cycles.segmentation import segment
    from stickslip.errors import StickslipError
    from stickslip.records.read import record_from_arrays

    t = np.arange(500) * 0.02
    record = record_from_arrays(t, np.abs(np.sin(t)), np.ones_like(t), -12.57 * np.ones_like(t),
                                source="negtop.csv")
    with pytest.raises(StickslipError, match=r"^negtop.csv: the top speed, the median of its "
                                             r"top_speed column, must be > 0 rad/s, got -12.57"):
        segment(record)


def test_a_candidate_law_too_steep_for_dt_is_refused_alone():
    from stickslip.diagnose.diagnosis import _within_time_step
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model
    from stickslip.solver.scheme import GAMMA

    model = modal_model(field_case())
    dt = 0.5e-3
    steep = 8.0 / (GAMMA * dt * model.bit_compliance * 4700.0 * 1.3) * 1.01  # just past the limit
    law = {"a0": np.full(3, 4700.0), "a2": np.array([4.0, steep, 5.0]), "a3": np.array([4.0, 9.0, 5.0]),
           "g1": np.full(3, 0.3)}
    safe, refused = _within_time_step(model, dt, law)
    assert refused.tolist() == [False, True, False]
    assert safe["a2"].tolist() == [4.0, 4.0, 5.0] and safe["a3"].tolist() == [4.0, 4.0, 5.0]
    alone, none = _within_time_step(model, dt, {k: v[1:2] for k, v in law.items()})
    assert not none.any() and alone["a2"][0] == steep  # left for the solver's own error


def test_a_campaign_without_cycles_or_randomness_says_so(capsys, tmp_path):
    path = tmp_path / "short.toml"
    path.write_text("[simulation]\nduration = 10.0\n")  # no [uncertainty]: every run the same
    code, err = run(capsys, "campaign", path, "--samples", "3", "--jobs", "1", "--seed", "1",
                    "--out", tmp_path / "s.zarr", "--no-progress")
    assert code == 0, err
    assert "3 of 3 ok runs have no two breakaways after the start-up (10 s runs, the first 2.5 s " \
           "left out)" in err, err
    assert f"every ok run is the same: {path} has nothing random" in err, err
    path.write_text("[simulation]\nduration = 30.0\n[uncertainty.a0]\ndistribution = \"gamma\"\n"
                    "mean = 4705.8\ndispersion = 0.1\n")
    code, err = run(capsys, "campaign", path, "--samples", "3", "--jobs", "1", "--seed", "1",
                    "--out", tmp_path / "t.zarr", "--no-progress")
    assert code == 0 and "breakaways" not in err and "is the same" not in err, err


@pytest.mark.parametrize("argv", [["campaign", "c.toml", "--seed", "1.5", "--samples", "2", "--out", "x"],
                                  ["simulate"], ["bogus"], ["report", "--campaign", "s"]])
def test_usage_errors_are_one_line(capsys, argv):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("stickslip") and "error: " in err and "--help)" in err, err


def test_an_unknown_option_is_named_by_its_verb(capsys):
    with pytest.raises(SystemExit):
        main(["segment", str(RECORD), "--json", "x.json", "--bogus"])
    assert capsys.readouterr().err == ("stickslip segment: error: unrecognized arguments: --bogus "
                                       "(see stickslip segment --help)\n")


def test_diagnose_says_the_records_top_speed_is_used_where_the_configs_differs(capsys, tmp_path):
    config = tmp_path / "fast.toml"
    config.write_text("[operation]\ntop_speed = 20.0\n")
    short = tmp_path / "short.csv"
    with open(RECORD) as f:
        short.write_text("".join(f.readlines()[:2501]))  # 50 s: too few cycles, refused after
    code, err = run(capsys, "diagnose", short, "--config", config, "--json", tmp_path / "d.json")
    assert code == 2, err
    assert "warning: the record's top speed 12.57 rad/s differs from the config's 20 rad/s by " \
           "more than 5 %; the simulations use the record's" in err, err
    assert "complete stick-slip cycles; diagnose needs at least 6" in err, err


def test_a_record_not_separated_by_commas_says_so(capsys, tmp_path):
    path = tmp_path / "semicolon.csv"
    with open(RECORD) as f:
        path.write_text("".join(line.replace(",", ";") for line in f.readlines()[:200]))
    err = refused(capsys, "missing column 'time' (the header is one column: a record's columns "
                  "are separated by commas); columns: time;bit_speed", "identify", path,
                  "--json", tmp_path / "i.json")
    assert str(path) in err
