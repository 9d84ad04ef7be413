"""Global sensitivity: first-order and total Sobol indices of the indicators to the uncertain
inputs of a config, with bootstrap intervals.

The design (Saltelli's scheme on a scrambled Sobol' sequence, ``N (D + 2)`` rows for D
inputs) and the estimators (Saltelli 2010 for first order, Jansen for total, bootstrap
intervals) are SALib's; the runs are ours (the batched solver on joblib). The inputs are the
config's ``[uncertainty.<param>]`` laws, each uniform of the design mapped through the law's
inverse CDF, and the torque fluctuation (``[uncertainty.torque_factor]``) as one group: its
design value picks the seed of the whole random path, so a row that takes the fluctuation
from the other base matrix takes its whole path.

References
----------
Saltelli, A. et al. (2010). Variance based sensitivity analysis of model output. Design and
estimator for the total sensitivity index. Computer Physics Communications 181, 259-270.
Herman, J. and Usher, W. (2017). SALib: an open-source Python library for sensitivity
analysis. Journal of Open Source Software 2(9), 97.
"""

from __future__ import annotations

import time as _time

import numpy as np

from stickslip.checkpoint import RoundCache, fingerprint
from stickslip.config.parse import RANDOM_PARAMETERS, Config
from stickslip.config.write import write_config
from stickslip.cycles.indicators import INDICATORS, indicators
from stickslip.errors import StickslipError, check
from stickslip.maps.tasks import run_tasks
from stickslip.stochastic import from_spec

FLUCTUATION = "torque_fluctuation"
FLUCTUATION_SEED_KEY = 0x5EED  # the spawn key of the fluctuation paths' SeedSequence
EPS = 1e-12  # uniforms are kept inside (0, 1): a law's ppf is infinite at the ends


def saltelli_design(names, n_base: int, seed: int) -> np.ndarray:
    """The SALib Sobol' design on [0, 1]^D, shape (n_base (D + 2), D)."""
    from SALib.sample import sobol as sobol_sample

    problem = {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}
    return sobol_sample.sample(problem, n_base, calc_second_order=False, scramble=True, seed=seed)


def sobol_indices(names, outputs: dict, *, resamples: int = 200, seed: int = 0) -> dict:
    """SALib's first-order and total indices of each output (values over the design's rows)
    with the half-widths of their 95 % bootstrap intervals. A base sample whose block of
    D + 2 rows holds a non-finite value (a failed run or an undefined indicator) is left out
    of that output's estimate (``missing`` counts the rows, ``blocks_used`` the base samples
    kept), so the indices are those of the runs where the indicator exists; NaN where fewer
    than ``MIN_BLOCKS`` base samples are left or the output does not vary."""
    from SALib.analyze import sobol

    problem = {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}
    block = len(names) + 2
    out = {}
    for key, y in outputs.items():
        y = np.asarray(y, float)
        check(y.ndim == 1 and y.size % block == 0, f"outputs[{key!r}]", f"{y.size} values",
              f"be one value a design row, a multiple of D + 2 = {block}")
        complete = np.all(np.isfinite(y.reshape(-1, block)), axis=1)
        kept = y.reshape(-1, block)[complete].ravel()
        missing = int(np.sum(~np.isfinite(y)))
        if complete.sum() < MIN_BLOCKS or np.ptp(kept) == 0:
            nan = np.full(len(names), np.nan)
            out[key] = {"S1": nan, "S1_conf": nan, "ST": nan, "ST_conf": nan,
                        "missing": missing, "blocks_used": int(complete.sum())}
            continue
        si = sobol.analyze(problem, kept, calc_second_order=False, num_resamples=resamples,
                           conf_level=0.95, seed=seed)
        out[key] = {k: np.asarray(si[k], float) for k in ("S1", "S1_conf", "ST", "ST_conf")}
        out[key].update(missing=missing, blocks_used=int(complete.sum()))
    return out


MIN_BLOCKS = 2  # base samples an index needs (SALib's estimators and bootstrap)


def uncertain_inputs(config: Config) -> dict:
    """``{name: Distribution or None}`` of the config's uncertain inputs (None: the torque
    fluctuation group)."""
    if "posterior" in config.uncertainty:
        raise StickslipError(f"{config.source}: [uncertainty.posterior] draws are joint (correlated "
                             "rows): Sobol indices need independent inputs; use [uncertainty.<param>] "
                             "tables")
    inputs = {}
    for name in RANDOM_PARAMETERS:
        if name in config.uncertainty:
            inputs[name] = from_spec(config.uncertainty[name], f"{config.source}: [uncertainty.{name}]")
    if "torque_factor" in config.uncertainty:
        inputs[FLUCTUATION] = None
    structural = sorted(set(config.uncertainty) - set(RANDOM_PARAMETERS) - {"torque_factor"})
    if structural:  # fields and random matrices are groups of many germs: not ranked yet
        raise StickslipError(f"{config.source}: [uncertainty.{structural[0]}]: sensitivity ranks "
                             "the bit-law parameters and the torque fluctuation only; remove the "
                             "structural tables (" + ", ".join(structural) + ") for this study")
    if not inputs:
        raise StickslipError(f"{config.source}: no [uncertainty] table: the config has no uncertain "
                             "input to rank")
    return inputs


def _prepared(text: str, source: str):
    """The parsed config, its model, stochastic model, output length and fluctuation basis."""
    from stickslip.campaign.batches import prepared_config

    return prepared_config(text, source)


def fluctuation_rng(seed: int, u: float) -> np.random.Generator:
    """The generator of the fluctuation path whose design value is ``u`` in (0, 1)."""
    return np.random.default_rng(np.random.SeedSequence(
        seed, spawn_key=(FLUCTUATION_SEED_KEY, int(u * 2**53))))


def run_rows(text: str, source: str, seed: int, names: tuple, rows: np.ndarray,
             transient: float, start: int = 0) -> dict:
    """A joblib task: the indicators of the design ``rows`` (uniforms, one column a name)."""
    from stickslip.model.bitrock import law_from_parameters
    from stickslip.solver.scheme import integrate

    config, model, stochastic, n_time, expansion = _prepared(text, source)
    sim = config.simulation
    n = rows.shape[0]
    rows = np.clip(rows, EPS, 1 - EPS)
    params = {k: np.full(n, float(getattr(config.bit, k))) for k in RANDOM_PARAMETERS}
    for j, name in enumerate(names):
        if name in RANDOM_PARAMETERS:
            params[name] = np.asarray(from_spec(config.uncertainty[name]).ppf(rows[:, j]), float)
    factors = None
    if FLUCTUATION in names:
        j = names.index(FLUCTUATION)
        factors = np.vstack([stochastic.sample_fluctuation(1, n_time, sim.output_rate,
                                                           fluctuation_rng(seed, u), expansion)[0]
                             for u in rows[:, j]])
    keys = RANDOM_PARAMETERS if config.bit.law == "hysteretic" else RANDOM_PARAMETERS[:4]
    law = law_from_parameters(config.bit.law, **{k: params[k] for k in keys})
    res = integrate(model, law, top_speed=config.operation.top_speed, duration=sim.duration,
                    dt=sim.dt, output_rate=sim.output_rate, n_realizations=n,
                    torque_factor=factors, effects=config.solver_effects())
    ind = indicators(res["time"], res["bit_speed"], res["bit_torque"],
                     config.operation.top_speed, transient)
    bad = res["status"] != 0
    for values in ind.values():
        values[bad] = np.nan
    return {"indicators": ind, "status": res["status"], "start": start}


def _packed(result: dict) -> np.ndarray:
    """A batch's indicators and status as one array (rows x (indicators + 1)), to be kept."""
    return np.column_stack([result["indicators"][k] for k in INDICATORS] + [result["status"]])


def _unpacked(kept: np.ndarray, start: int) -> dict:
    return {"start": start, "indicators": {k: kept[:, i] for i, k in enumerate(INDICATORS)},
            "status": kept[:, -1].astype(np.int8)}


def sensitivity(config: Config, *, samples: int, seed: int = 0, n_jobs: int = 1,
                batch_size: int = 256, resamples: int = 200, transient: float | None = None,
                progress: bool = False, backend: str = "auto", checkpoint=None):
    """First-order and total Sobol indices of every indicator to every uncertain input.

    Parameters
    ----------
    config : Config
        With ``[uncertainty.<param>]`` tables (and optionally ``[uncertainty.torque_factor]``).
    samples : int
        SALib's base sample size N (a power of 2, >= 4): ``N (D + 2)`` runs.
    seed : int
        Seeds the design's scrambling, the fluctuation paths and the bootstrap.
    checkpoint : path, optional
        A file keeping the finished batches (written after each): a rerun with the same
        config, samples and seed takes them from it (an interrupted run resumes).

    Returns
    -------
    xarray.Dataset
        ``first_order``, ``total_order`` and their ``*_low``/``*_high`` 95 % bootstrap bounds
        over (indicator, parameter); ``first_order_sum`` over indicator; the design
        (``design`` over (row, parameter), uniforms) and each indicator over row.
    """
    import xarray as xr

    from stickslip.campaign.workers import BACKENDS

    check(isinstance(samples, int) and not isinstance(samples, bool) and samples >= 4
          and samples & (samples - 1) == 0, "samples", samples,
          "be a power of 2 >= 4 (the base sample of the Sobol' sequence)")
    check(isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0, "seed", seed,
          "be an integer >= 0")
    check(isinstance(n_jobs, int) and 1 <= n_jobs <= 1024, "jobs", n_jobs, "be an integer in [1, 1024]")
    check(backend in BACKENDS, "backend", backend, f"be one of {', '.join(BACKENDS)}")
    sim = config.simulation
    transient = sim.start_up if transient is None else transient
    started = _time.perf_counter()
    names = tuple(uncertain_inputs(config))
    design = saltelli_design(names, samples, seed)
    edges = list(range(0, design.shape[0], batch_size)) + [design.shape[0]]
    text = write_config(config)  # its values: a Config changed in memory keeps its old text
    tasks = [(text, config.source, seed, names, design[a:b], transient, a)
             for a, b in zip(edges[:-1], edges[1:])]
    bar = None
    cache = RoundCache(checkpoint, fingerprint(text, seed, names, float(transient), samples,
                                               batch_size), chained=False)
    kept = {t[-1]: cache.get(t[-1], t[4]) for t in tasks}  # batch start -> its kept result
    results = [_unpacked(v, a) for a, v in kept.items() if v is not None]
    tasks = [t for t in tasks if kept[t[-1]] is None]
    _prepared(text, config.source)  # the model and the fluctuation's expansion, inherited by forked workers
    running = run_tasks(run_rows, tasks, backend=backend, n_jobs=n_jobs)
    try:
        for res in running:
            results.append(res)
            cache.put(res["start"], design[res["start"]:res["start"] + res["status"].size], _packed(res))
            if progress:  # the bar's thread starts after the workers are forked
                from tqdm import tqdm

                done = sum(r["status"].size for r in results)
                bar = bar or tqdm(total=design.shape[0], unit="run", desc="sensitivity",
                                  initial=done - res["status"].size)
                bar.update(res["status"].size)
    finally:
        running.close()  # on Ctrl-C too: the workers are stopped now
        if bar is not None:
            bar.close()
    results.sort(key=lambda r: r["start"])
    outputs = {k: np.concatenate([r["indicators"][k] for r in results]) for k in INDICATORS}
    status = np.concatenate([r["status"] for r in results])
    indices = sobol_indices(names, outputs, resamples=resamples, seed=seed)
    shape = (len(INDICATORS), len(names))
    arrays = {k: np.empty(shape) for k in ("S1", "S1_conf", "ST", "ST_conf")}
    for i, name in enumerate(INDICATORS):
        for k in arrays:
            arrays[k][i] = indices[name][k]
    dims = ("indicator", "parameter")
    data = {}
    for key, short, label in (("S1", "first_order", "first-order Sobol index"),
                              ("ST", "total_order", "total Sobol index")):
        data[short] = (dims, arrays[key], {"units": "1", "long_name": label})
        data[f"{short}_low"] = (dims, arrays[key] - arrays[f"{key}_conf"],
                                {"units": "1", "long_name": f"{label}: lower end of the 95 % bootstrap interval"})
        data[f"{short}_high"] = (dims, arrays[key] + arrays[f"{key}_conf"],
                                 {"units": "1", "long_name": f"{label}: upper end of the 95 % bootstrap interval"})
    s1 = arrays["S1"]
    half = np.sqrt(np.sum(arrays["S1_conf"] ** 2, axis=1))  # independent bootstrap errors, summed
    data["first_order_sum"] = (("indicator",), s1.sum(axis=1), {"units": "1", "long_name":
                                                                "sum of the first-order indices"})
    data["first_order_sum_half_width"] = (("indicator",), half, {
        "units": "1", "long_name": "root-sum-square of the first-order half-widths"})
    data["missing_runs"] = (("indicator",), np.array([indices[k]["missing"] for k in INDICATORS]),
                            {"units": "1", "long_name": "design rows whose indicator is undefined"})
    data["base_samples_used"] = (("indicator",), np.array([indices[k]["blocks_used"] for k in INDICATORS]), {
        "units": "1", "long_name": "base samples whose rows all have the indicator (the estimate's)"})
    data["design"] = (("row", "parameter"), design, {"units": "1", "long_name":
                                                     "the Sobol' design (uniforms; inverse CDF of each law)"})
    for name, (unit, label) in INDICATORS.items():
        data[f"run_{name}"] = (("row",), outputs[name], {"units": unit, "long_name": label})
    data["status"] = (("row",), status, {"long_name": "run status", "flag_values": [0, 1],
                                         "flag_meanings": "ok diverged"})
    from stickslip.solver.scheme import provenance

    attrs = {**provenance(text, str(seed)), "base_samples": samples,
             "runs": int(design.shape[0]), "estimator": "SALib sobol.analyze (Saltelli 2010 first "
             "order, Jansen total), 95 % bootstrap intervals", "bootstrap_resamples": resamples,
             "fluctuation_group": FLUCTUATION if FLUCTUATION in names else "",
             "transient_s": float(transient), "wall_time_s": _time.perf_counter() - started}
    coords = {"indicator": ("indicator", list(INDICATORS)), "parameter": ("parameter", list(names)),
              "row": ("row", np.arange(design.shape[0]))}
    return xr.Dataset(data, coords=coords, attrs=attrs)
