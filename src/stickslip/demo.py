"""``stickslip demo``: the main job on the embedded defaults.

1. the reference record (``data/field_reference_120rpm.csv``; rebuilt from its recipe when the
   source tree is not at hand), segmented into cycles;
2. the hysteretic law identified on its slip phase, globally and per cycle;
3. the stochastic bit model: a0 Gamma-distributed, fitted by maximum likelihood to the
   per-cycle estimates (with a goodness-of-fit figure), and the torque-on-bit fluctuation
   estimated from the cycles; the other parameters at their global estimates;
4. a Monte Carlo campaign of the field-case well with that model on 2 jobs (rerun = resume);
5. the comparison report of the campaign against the record.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np


def _toml_value(v):
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def drillstring_toml(drillstring, model=None) -> str:
    """The ``[drillstring]`` (and ``[model]``) tables of a :class:`Drillstring`."""
    lines = ["[drillstring]", f"density = {drillstring.density!r}",
             f"shear_modulus = {drillstring.shear_modulus!r}"]
    for sec in drillstring.sections:
        lines += ["", "[[drillstring.sections]]", f"name = {json.dumps(sec.name)}",
                  f"length = {sec.length!r}", f"outer_diameter = {sec.outer_diameter!r}",
                  f"inner_diameter = {sec.inner_diameter!r}"]
    if model is not None:
        lines += ["", "[model]", f"elements = {model.elements}", f"modes = {model.modes}",
                  f"damping_ratios = {_toml_value(list(model.damping_ratios))}"]
    return "\n".join(lines)


def config_text(law_parameters: dict, uncertainty: dict, duration: float, law: str = "hysteretic",
                top_speed: float = 12.57, header: str = "", config=None) -> str:
    """A TOML config of ``config``'s well and model (default: the field case) with the given law
    and uncertainty tables."""
    from .config import parse_config

    config = config or parse_config("")
    lines = [header, drillstring_toml(config.drillstring, config.model), "", "[operation]",
             f"top_speed = {top_speed!r}", "", "[bit]", f'law = "{law}"']
    lines += [f"{k} = {float(v)!r}" for k, v in law_parameters.items()]
    lines += ["", "[simulation]", f"duration = {float(duration)!r}", "dt = 0.512e-3",
              "output_rate = 50.0"]
    for name, spec in uncertainty.items():
        lines += ["", f"[uncertainty.{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in spec.items()]
    return "\n".join(lines) + "\n"


def run(out_dir="stickslip-demo", samples: int = 200, jobs: int = 2, duration: float = 60.0,
        progress: bool = True, record_path=None) -> dict:
    from .campaign import Campaign, config_fingerprint
    from .config import parse_config
    from .cycles import cycle_grids, cycle_statistics, segment
    from .identify import LawIdentification
    from .records import load_record
    from .reference import FILENAME, shipped_record, write_record
    from .report import build_report
    from .stochastic import estimate_torque_fluctuation, fit_distribution, goodness_of_fit, plot_fit

    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = print if progress else (lambda *a, **k: None)
    path = Path(record_path) if record_path else shipped_record()
    if path is None:
        path = out / FILENAME
        if not path.exists():
            say(f"[1/5] rebuilding the reference record into {path} (no source tree here)")
            write_record(path)
    record = load_record(path)
    seg = segment(record)
    say(f"[1/5] record {path}: {seg.n_cycles} cycles, median period {np.median(seg.periods):.3g} s")
    ident = LawIdentification(law="hysteretic").fit(record, seg)
    summary = ident.summary()
    (out / "identification.json").write_text(json.dumps(summary, indent=2))
    shown = ", ".join(f"{k} = {v:.4g}" for k, v in ident.parameters_.items())
    say(f"[2/5] identified ({ident.kind_}): {shown}")
    a0_cycles = ident.per_cycle_["a0"][np.isfinite(ident.per_cycle_["a0"])]
    gamma = fit_distribution(a0_cycles, "gamma", "mle")
    fits = {"gamma (ML)": gamma, "lognormal (ML)": fit_distribution(a0_cycles, "lognormal", "mle"),
            "gamma (moments)": fit_distribution(a0_cycles, "gamma", "moments")}
    import matplotlib

    matplotlib.use("Agg")
    fig = plot_fit(a0_cycles, fits, label="a0 per cycle (N m)")
    report_dir = out / "report"
    report_dir.mkdir(exist_ok=True)
    fig.savefig(report_dir / "a0_fit.png", dpi=110)
    fluct = estimate_torque_fluctuation(cycle_statistics(cycle_grids(record, seg)))
    uncertainty = {"a0": {"distribution": "gamma", "mean": gamma.mean_value,
                          "dispersion": gamma.dispersion},
                   "torque_factor": {"dispersion": fluct.dispersion,
                                     "correlation_length": fluct.correlation_length}}
    law = {k: float(v) for k, v in ident.law_.parameters.items()}
    text = config_text(law, uncertainty, duration,
                       header="# made by `stickslip demo` from the reference record")
    (out / "demo_config.toml").write_text(text)
    gof = goodness_of_fit(a0_cycles, gamma)
    say(f"[3/5] stochastic model: a0 ~ Gamma(mean {gamma.mean_value:.4g} N m, dispersion "
        f"{gamma.dispersion:.3g}; KS {gof['ks_statistic']:.3f}), torque factor dispersion "
        f"{fluct.dispersion:.3g}, correlation time {fluct.correlation_length:.3g} s")
    config = parse_config(text, str(out / "demo_config.toml"))
    # one store per config: a rerun with the same model resumes, a changed model starts anew
    store = out / f"campaign-{config_fingerprint(config)[:10]}-{samples}.zarr"
    say(f"[4/5] campaign: {samples} realizations x {duration:g} s on {jobs} jobs -> {store}")
    camp = Campaign(config, store, samples=samples, seed=2026, n_jobs=jobs,
                    progress=progress).run()
    index = build_report(store, record, report_dir,
                         title="stickslip demo: campaign of the identified model against the reference record")
    say(f"[5/5] report: {index.resolve()}")
    result = {"report": str(index.resolve()), "campaign": camp, "identification": summary,
              "wall_time_s": time.perf_counter() - started}
    say(f"done in {result['wall_time_s']:.0f} s; open {index.resolve()}")
    return result
