"""``stickslip demo``: the main job on the embedded defaults.

1. the reference record (``data/field_reference_120rpm.csv``; rebuilt from its recipe when the
   source tree is not at hand), segmented into cycles;
2. the stochastic bit model calibrated on it (:mod:`stickslip.identify.calibration`: the law's
   parameters with their posterior and the torque fluctuation, jointly, by simulation-based
   inference), written as a posterior-predictive config;
3. a Monte Carlo campaign of that config on 2 jobs (rerun = resume): each realization draws
   its parameters from the joint posterior and its own fluctuation;
4. the comparison report of the campaign against the record, with the posterior (marginals
   and pairs) and the posterior-predictive check.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np


def drillstring_toml(drillstring, model=None) -> str:
    """The ``[drillstring]`` (and ``[model]``) tables of a :class:`Drillstring`."""
    from stickslip.config.parse import Config
    from stickslip.config.write import write_config

    text = write_config(Config(drillstring=drillstring))
    text = text[: text.index("\n[model]")]
    if model is not None:
        from stickslip.config.write import toml_value

        text += (f"\n\n[model]\nelements = {model.elements}\nmodes = {model.modes}\n"
                 f"damping_ratios = {toml_value(list(model.damping_ratios))}")
    return text


def config_text(law_parameters: dict, uncertainty: dict, duration: float, law: str = "hysteretic",
                top_speed: float = 12.57, header: str = "", config=None) -> str:
    """A TOML config of ``config``'s well and model (default: the field case) with the given law,
    uncertainty tables, duration and top speed (written by :func:`stickslip.config.write.write_config`)."""
    from stickslip.config.parse import BitSettings, parse_config
    from stickslip.config.write import replace, write_config

    config = config or parse_config("")
    bit = BitSettings(law=law, **{k: float(v) for k, v in law_parameters.items()})
    config = replace(config, bit=bit, operation={"top_speed": float(top_speed)},
                     simulation={"duration": float(duration)}, uncertainty=dict(uncertainty))
    return write_config(config, header.lstrip("# "))


def run(out_dir="stickslip-demo", samples: int = 200, jobs: int = 2, duration: float | None = None,
        progress: bool = True, record_path=None, simulations_per_round: int = 384) -> dict:
    """Run the main job; ``duration`` (s) keeps only the record's first seconds (default: all)."""
    from stickslip.identify.damping_retry import calibrate
    from stickslip.identify.calibration_report import write_report
    from stickslip.campaign.runner import Campaign
    from stickslip.campaign.batches import model_fingerprint
    from stickslip.config.parse import example_config_path, load_config, parse_config
    from stickslip.config.write import write_config
    from stickslip.cycles.segmentation import segment
    from stickslip.errors import check
    from stickslip.records.read import load_record
    from stickslip.reference import FILENAME, shipped_record, write_record
    from stickslip.comparison.report import build_report

    check(isinstance(samples, int) and samples >= 1, "--samples", samples, "be an integer >= 1")
    check(isinstance(jobs, int) and jobs >= 1, "--jobs", jobs, "be an integer >= 1")
    check(duration is None or duration >= 20.0, "--duration", duration,
          "be >= 20 s (the record's seconds used, several stick-slip cycles)")
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = print if progress else (lambda *a, **k: None)
    path = Path(record_path) if record_path else shipped_record()
    if path is None:
        path = out / FILENAME
        if not path.exists():
            say(f"[1/4] rebuilding the reference record into {path} (no source tree here)")
            write_record(path)
    record = load_record(path, end=duration)
    seg = segment(record)
    say(f"[1/4] record {path}: {seg.n_cycles} cycles, median period {np.median(seg.periods):.3g} s")
    base = load_config(example_config_path())
    from stickslip.config.write import replace

    base = parse_config(write_config(replace(base, uncertainty={})), str(out / "base.toml"))
    say(f"[2/4] calibrating the {base.bit.law} law and the torque fluctuation on the record "
        f"({jobs} jobs)")
    from stickslip.solver.kernel import available, resolve

    if resolve() == "numpy":  # measured: docs/kernel.md, "How many realizations a call"
        why = ("no compiled kernel: a C compiler and `pip install -e .` again give it"
               if "c" not in available() else "STICKSLIP_KERNEL=numpy")
        say(f"      note: on the NumPy kernel ({why}) the demo takes about 40 minutes on 2 jobs "
            "instead of 2, most of it this calibration")
    cal = calibrate(base, record, n_jobs=jobs, seed=2026, progress=progress,
                    simulations_per_round=simulations_per_round,
                    note=lambda text: say(f"      note: {text}"))
    model_path, _ = cal.write_model(out / "model.toml")
    summary = cal.summary()
    (out / "calibration.json").write_text(json.dumps(summary, indent=2))
    report_dir = out / "report"
    truth = None
    if record_path is None:  # the reference record: its recipe's truth is known
        from stickslip.reference import truth as reference_truth

        truth = reference_truth()
    calibration_index = write_report(cal, record, report_dir / "calibration", truth=truth,
                                     title="stickslip demo: calibration on the reference record")
    from stickslip.identify.calibration_result import posterior_line

    say(f"[2/4] posterior (median [95 %]): {posterior_line(summary)}; "
        f"{summary['simulations']} simulations")
    config = load_config(model_path)
    # one store per model: a rerun with the same model resumes, a changed model starts anew
    store = out / f"campaign-{model_fingerprint(config)[:10]}-{samples}.zarr"
    say(f"[3/4] campaign: {samples} realizations x {config.simulation.duration:g} s of the "
        f"posterior predictive on {jobs} jobs -> {store}")
    camp = Campaign(config, store, samples=samples, seed=2026, n_jobs=jobs,
                    progress=progress).run()
    index = build_report(store, record, report_dir,
                         title="stickslip demo: posterior-predictive campaign against the reference record",
                         appendix=[("Calibration: posterior and posterior-predictive check",
                                    calibration_index)])
    say(f"[4/4] report: {index.resolve()}")
    result = {"report": str(index.resolve()), "campaign": camp, "calibration": summary,
              "model": str(model_path), "wall_time_s": time.perf_counter() - started}
    say(f"done in {result['wall_time_s']:.0f} s; open {index.resolve()}")
    return result
