import json
import re
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from stickslip.cli import main
from stickslip.config.parse import example_config_path, load_config, parse_config
from stickslip.errors import StickslipError

EXAMPLE = example_config_path().read_text()


def test_example_config_is_the_field_case_and_defaults_agree():
    config = load_config(example_config_path())
    defaults = parse_config("")
    assert config.drillstring == defaults.drillstring
    assert config.bit == defaults.bit and config.model == defaults.model
    assert config.uncertainty["a0"] == {"distribution": "gamma", "mean": 4705.80, "dispersion": 0.1}


BAD = [
    ("negative length", EXAMPLE.replace("length = 4733.6", "length = -4733.6"),
     "[[drillstring.sections]] #1 length must be > 0 m, got -4733.6"),
    ("inner >= outer", EXAMPLE.replace("inner_diameter = 0.119", "inner_diameter = 0.150"),
     "#1 inner_diameter must be < outer_diameter (0.14 m), got 0.15"),
    ("zero elements", EXAMPLE.replace("elements = 100", "elements = 0"),
     "[model] elements must be an integer >= 1, got 0"),
    ("too many modes", EXAMPLE.replace("modes = 10", "modes = 101"),
     "[model] modes must be <= elements (100"),
    ("unknown key", EXAMPLE.replace("top_speed = 12.57", "top_speed = 12.57\ntop_sped = 1.0"),
     "[operation] unknown key 'top_sped'"),
    ("missing key", EXAMPLE.replace("inner_diameter = 0.119    # m\n", ""),
     "#1 missing key 'inner_diameter'"),
    ("bad law", EXAMPLE.replace('law = "hysteretic"', 'law = "coulomb"'),
     "[bit] law must be 'hysteretic' or 'reversible', got 'coulomb'"),
    ("not a number", EXAMPLE.replace("dt = 0.512e-3", 'dt = "fast"'),
     "[simulation] dt must be a number > 0 s, got 'fast'"),
    ("bad TOML", EXAMPLE.replace("[model]", "[model"), "not valid TOML"),
    ("unknown table", EXAMPLE + "\n[solver]\nx = 1\n", "unknown key 'solver'"),
    ("bad distribution", EXAMPLE.replace('distribution = "gamma"', 'distribution = "cauchy"'),
     "[uncertainty.a0] distribution must be one of"),
]


@pytest.mark.parametrize("label, text, fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_configs_get_one_line_errors_without_traceback(tmp_path, capsys, label, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code = main(["modes", str(path), "--json", str(tmp_path / "m.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(path) in err and fragment in err, err


def test_missing_config_file(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r.nc")]) == 2
    assert "config file not found" in capsys.readouterr().err


def test_modes_json(tmp_path):
    out = tmp_path / "modes.json"
    assert main(["modes", str(example_config_path()), "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert len(payload["frequencies_hz"]) == 10
    assert 0.12 < payload["frequencies_hz"][0] < 0.14
    assert payload["stability_limit_dt"] > 0.512e-3
    # a PI drive runs on a free top's modes with its inertia: the frequencies its runs use
    pi = tmp_path / "pi.toml"
    pi.write_text(example_config_path().read_text()
                  + '\n[top_drive]\nmodel = "pi"\ninertia = 2900.0\nkp = 38e3\nki = 1e5\n')
    assert main(["modes", str(pi), "--json", str(out)]) == 0
    from stickslip.config.parse import load_config

    expected = load_config(pi).modal_model().with_top_inertia(2900.0).frequencies_hz
    assert json.loads(out.read_text())["frequencies_hz"] == pytest.approx(expected.tolist(), rel=1e-12)
    assert json.loads(out.read_text())["frequencies_hz"][0] != pytest.approx(payload["frequencies_hz"][0])


def test_simulate_writes_a_netcdf_that_xarray_opens(tmp_path):
    out = tmp_path / "run.nc"
    code = subprocess.run([sys.executable, "-m", "stickslip.cli", "simulate",
                           str(example_config_path()), "--out", str(out), "--duration", "3"],
                          capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    with xr.open_dataset(out) as ds:
        assert ds.bit_speed.attrs["units"] == "rad s-1"
        assert ds.sizes["time"] == 151
        assert np.isfinite(ds.bit_torque.values).all()
        assert "[drillstring]" in ds.attrs["config"]


def test_simulate_refuses_an_unstable_dt_in_one_line(tmp_path, capsys):
    code = main(["simulate", str(example_config_path()), "--out", str(tmp_path / "r.nc"),
                 "--dt", "0.0195"])
    err = capsys.readouterr().err
    assert code == 2 and "stability limit" in err and err.count("\n") == 1


def test_lumped_parts_are_read_checked_and_written():
    from stickslip.config.parse import parse_config
    from stickslip.config.write import write_config

    text = ("[drillstring]\nbit_inertia = 2.5\n[[drillstring.sections]]\nlength = 2.0\n"
            "outer_diameter = 0.02\ninner_diameter = 0.0\nshear_modulus = 26e9\ndensity = 2700.0\n")
    config = parse_config(text, "rig.toml")
    assert config.drillstring.bit_inertia == 2.5
    assert config.drillstring.sections[0].shear_modulus == 26e9
    again = parse_config(write_config(config), "written")
    assert again.drillstring == config.drillstring
    with pytest.raises(ValueError, match=r"rig.toml: \[drillstring\] bit_inertia must be a number in \[0, 1e9\] kg m\^2, got -1"):
        parse_config("[drillstring]\nbit_inertia = -1\n", "rig.toml")
    with pytest.raises(ValueError, match=r"density must be a number in \[1, 1e\+06\] kg/m\^3, got 0"):
        parse_config(text.replace("density = 2700.0", "density = 0"), "rig.toml")


def test_a_replaced_config_carries_its_own_text():
    """Workers and calibrations parse ``config.text``: a copy's text must be the copy (it was the
    original's, so `calibrate --top-speed` simulated at the file's speed)."""
    from stickslip.config.parse import parse_config
    from stickslip.config.write import replace

    copy = replace(parse_config(""), operation={"top_speed": 5.0}, top_drive={"model": "pi", "inertia": 3.0})
    again = parse_config(copy.text)
    assert again.operation.top_speed == 5.0 and again.top_drive.inertia == 3.0


def test_simulation_transient_is_read_written_and_checked():
    """[simulation] transient: the start-up a calibrated model's campaign and report leave out
    (the calibration's own), default min(10 s, duration / 4)."""
    from stickslip.config.parse import parse_config
    from stickslip.config.write import write_config
    from stickslip.errors import StickslipError

    assert parse_config("[simulation]\nduration = 19.0\n").simulation.start_up == 19.0 / 4
    config = parse_config("[simulation]\nduration = 19.0\ntransient = 10.0\n")
    assert config.simulation.start_up == 10.0
    assert parse_config(write_config(config)).simulation.transient == 10.0
    assert "transient" not in write_config(parse_config(""))
    with pytest.raises(StickslipError, match=r"transient must be a number in \[0, duration = 19\)"):
        parse_config("[simulation]\nduration = 19.0\ntransient = 19.0\n", "c.toml")


def test_replace_takes_effect_keys_in_their_table_and_names_unknown_ones():
    from stickslip.config.write import replace
    from stickslip.errors import StickslipError

    config = parse_config("", "cfg")
    changed = replace(config, bit={"viscous": 1.5, "a0": 9000.0})
    assert changed.effects["viscous"] == 1.5 and changed.bit.a0 == 9000.0
    assert parse_config(changed.text).effects["viscous"] == 1.5  # written back where it was given
    with pytest.raises(StickslipError, match=r"^cfg: effects has no key 'visocus'; allowed: "):
        replace(config, effects={"visocus": 1.0})
    with pytest.raises(StickslipError, match=r"^cfg: \[bit\] viscous"):
        replace(config, bit={"viscous": -1.0})
    with pytest.raises(StickslipError, match=r"^cfg: \[operation\] mud_damping"):
        replace(config, effects={"mud_damping": "x"})


def test_discrepancy_table_round_trips_and_is_checked():
    from stickslip.config.write import replace, write_config

    base = parse_config("")
    text = write_config(replace(base, discrepancy={"records": 2, "torque_range": 2100.5,
                                                  "period": -0.25, "record_file": "a.csv",
                                                  "record_span": [20.0, 140.0]}))
    assert parse_config(text).discrepancy == {"records": 2, "torque_range": 2100.5, "period": -0.25,
                                              "record_file": "a.csv", "record_span": [20.0, 140.0]}
    assert parse_config("[discrepancy]\nperiod = 0.1\n").discrepancy == {"period": 0.1, "records": 1}
    # a changed model drops the discrepancy measured on the old one, unless it brings its own
    measured = parse_config(text)
    assert replace(measured, simulation={"duration": 30.0}).discrepancy == measured.discrepancy
    for change in ({"effects": {"viscous": 10.0}}, {"model": {"modes": 12}},
                   {"operation": {"mud_damping": 0.02}},
                   {"uncertainty": {"a0": {"distribution": "gamma", "mean": 4705.8, "dispersion": 0.1}}}):
        assert replace(measured, **change).discrepancy == {}, change
    assert replace(measured, model={"modes": measured.model.modes}).discrepancy == measured.discrepancy
    assert replace(measured, model={"modes": 12}, discrepancy={"period": 1.0}).discrepancy == {
        "period": 1.0, "records": 1}
    with pytest.raises(StickslipError, match=re.escape("[discrepancy] records must be a whole number")):
        replace(measured, discrepancy={"records": 0})
    for bad, words in (("torque = 1.0", "unknown key 'torque'"),
                       ("records = 0", "records must be a whole number from 1 to 1000000, got 0"),
                       ("records = 2.5", "records must be a whole number"),
                       ("period = nan", "period must be a finite number, |gap| <= 1e+09, got nan"),
                       ("period = 1e300", "period must be a finite number, |gap| <= 1e+09"),
                       ("record = 3", "record must be a 'sha256:' and 64 hex digits fingerprint, got 3"),
                       ('record = "sha256:"', "record must be a 'sha256:' and 64 hex digits"),
                       ("top_speed = -1.0", "top_speed must be > 0"),
                       ("record_span = [5.0, 1.0]", "record_span must be [first, last] times in s"),
                       ("record_file = 3", "record_file must be a file name")):
        with pytest.raises(StickslipError, match=re.escape(f"[discrepancy] {words}")):
            parse_config(f"[discrepancy]\n{bad}\n")


def test_a_failing_modes_check_is_said_and_does_not_end_the_verb(monkeypatch, capsys):
    import stickslip.solver.modes_check as modes_check
    from stickslip.cli import _note_modes

    def broken(config):
        raise ValueError("injected")

    monkeypatch.setattr(modes_check, "mode_convergence", broken)
    _note_modes(parse_config("", "cfg.toml"), "campaign")
    err = capsys.readouterr().err
    assert "stickslip campaign: note: cfg.toml: the modes check could not run (ValueError: injected)" in err


def test_a_config_that_sets_nothing_or_ratios_beyond_its_modes_is_warned_of(tmp_path):
    (tmp_path / "empty.toml").write_text("# nothing yet\n")
    with pytest.warns(UserWarning, match=r"empty.toml: the config sets nothing: every setting is"):
        assert load_config(tmp_path / "empty.toml").model.modes == parse_config("").model.modes
    (tmp_path / "long.toml").write_text("[model]\nmodes = 3\ndamping_ratios = [0.01, 0.02, 0.03, 0.04, 0.05]\n")
    with pytest.warns(UserWarning, match=r"damping_ratios has 5 values for modes = 3: the last 2 are not used"):
        ratios = load_config(tmp_path / "long.toml").modal_model().damping_ratio
    np.testing.assert_allclose(ratios, [0.01, 0.02, 0.03])
    (tmp_path / "tables.toml").write_text("[model]\n[bit]\n")
    with pytest.warns(UserWarning, match=r"tables.toml: the config sets nothing"):
        load_config(tmp_path / "tables.toml")
    (tmp_path / "five.toml").write_text("[model]\nmodes = 4\ndamping_ratios = [0.01, 0.02, 0.03, 0.04, 0.05]\n")
    with pytest.warns(UserWarning, match=r"has 5 values for modes = 4: the last is not used"):
        load_config(tmp_path / "five.toml")
    (tmp_path / "two.toml").write_text("[model]\nmodes = 2\ndamping_ratios = [0.01, 0.02, 0.03, 0.04]\n")
    with pytest.warns(UserWarning, match=r"has 4 values for modes = 2: the last 2 are not used"):
        load_config(tmp_path / "two.toml")  # a list of the user's own, as long as the default
    (tmp_path / "short.toml").write_text("[model]\nmodes = 3\n")  # the default list (4 values) says nothing
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_config(tmp_path / "short.toml")
        from stickslip.config.write import write_config  # which writes the default 4 values
        (tmp_path / "written.toml").write_text(write_config(load_config(tmp_path / "short.toml")))
        assert len(load_config(tmp_path / "written.toml").model.damping_ratios) == 4
