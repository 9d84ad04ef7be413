"""One batch of realizations: the stochastic model of a config, each realization's seed, the
run of the batch on the kernel (per-realization failures recorded) and the config's
fingerprints."""

from __future__ import annotations

import hashlib
import math
from functools import lru_cache

import numpy as np

from stickslip.config.parse import MUD_WITH_OWN_MODES, Config, parse_config
from stickslip.errors import StickslipError
from stickslip.schema import PARAMETER_NAMES, Status, law_parameter_names
from stickslip.solver.scheme import integrate
from stickslip.cycles.indicators import indicators
from stickslip.stochastic import StochasticBitModel, from_spec
from stickslip.stochastic.processes import TorqueFluctuation
from stickslip.arrays import in_halves
from stickslip.campaign import structure as structural

from stickslip.campaign.store import SERIES, config_fingerprint_of_text, store_arrays, write_result


def config_fingerprint(config: Config) -> str:
    """SHA-256 of the parsed config (comments and layout do not count)."""
    return config_fingerprint_of_text(config.text)


def posterior_fingerprint(config: Config) -> str | None:
    """SHA-256 of the posterior samples file an ``[uncertainty.posterior]`` table names (the
    draws are part of the model), or None."""
    posterior = config.uncertainty.get("posterior")
    if posterior is None:
        return None
    from stickslip.config.parse import posterior_path

    path = posterior_path(posterior, config.source)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as err:
        raise StickslipError(f"{config.source}: [uncertainty.posterior] samples file "
                             f"{str(path)!r}: cannot read ({err.strerror or err})") from None


def model_fingerprint(config: Config) -> str:
    """SHA-256 of the config and of its posterior samples, if any: what names a model."""
    both = f"{config_fingerprint(config)}:{posterior_fingerprint(config)}"
    return hashlib.sha256(both.encode()).hexdigest()


def stochastic_model(config: Config) -> StochasticBitModel:
    """The config's stochastic bit model: ``[bit]`` values, ``[uncertainty.<param>]`` laws, and an
    optional ``[uncertainty.torque_factor]`` process (dispersion, correlation_length)."""
    if "posterior" in config.uncertainty:
        from stickslip.config.parse import posterior_path
        from stickslip.stochastic import PosteriorBitModel
        from stickslip.stochastic.posterior import read_posterior_table

        path = posterior_path(config.uncertainty["posterior"], config.source)
        if not path.is_file():
            state = "is a folder, not a file" if path.is_dir() else "not found"
            raise StickslipError(f"{config.source}: [uncertainty.posterior] samples file "
                                 f"{str(path)!r} {state}")
        return PosteriorBitModel(config.bit.law, read_posterior_table(path), str(path))
    parameters = {k: float(getattr(config.bit, k)) for k in PARAMETER_NAMES}
    fluctuation = None
    for name, spec in config.uncertainty.items():
        where = f"{config.source}: [uncertainty.{name}]"
        if name in structural.STRUCTURE_TABLES:  # the structure: drawn by campaign/structure.py
            continue
        if name == "torque_factor":
            for key in ("dispersion", "correlation_length"):
                if key not in spec:
                    raise StickslipError(f"{where} missing key {key!r}")
            fluctuation = TorqueFluctuation(dispersion=float(spec["dispersion"]),
                                            correlation_length=float(spec["correlation_length"]))
        else:
            parameters[name] = from_spec(spec, where)
    return StochasticBitModel(law=config.bit.law, parameters=parameters, fluctuation=fluctuation)


def _draws_mud_damping(stochastic) -> bool:
    """Whether a posterior table's mud_damping column draws any mud damping (not all 0)."""
    if "mud_damping" not in getattr(stochastic, "effect_columns", ()):
        return False
    return bool(np.any(stochastic.values[:, list(stochastic.columns).index("mud_damping")] != 0))


def posterior_structure(config: Config, stochastic) -> tuple:
    """The structural columns of a posterior table that each realization draws (a PI drive's
    string keeps the medians its MODEL.toml holds: its free top's modes are not rescaled per
    realization); refused beside a structural [uncertainty] table, which draws the string too."""
    columns = getattr(stochastic, "structure_columns", ())
    if not columns or config.top_drive.model == "pi":
        return ()
    if config.has_mud_damping or _draws_mud_damping(stochastic):
        where = "[operation] mud_damping > 0" if config.has_mud_damping else "its mud_damping column"
        raise StickslipError(f"{config.source}: [uncertainty.posterior]'s samples draw the string "
                             f"({', '.join(columns)}), which cannot run with {where} "
                             f"({MUD_WITH_OWN_MODES})")
    if structural.structure_for(config.text, config.source) is not None:
        raise StickslipError(f"{config.source}: [uncertainty.posterior]'s samples draw the "
                             f"string ({', '.join(columns)}); remove the structural [uncertainty] "
                             "tables, or those columns")
    return columns


def stored_draws(config: Config, stochastic) -> tuple:
    """The posterior table's columns beyond the law's that the realizations run with, which the
    store keeps: the fluctuation's, the effects' and the string's (not under a PI drive, whose
    campaign runs MODEL.toml's medians: posterior_structure)."""
    structure = set(getattr(stochastic, "structure_columns", ()))
    drawn = posterior_structure(config, stochastic)
    return tuple(c for c in getattr(stochastic, "drawn_columns", ())
                 if c not in structure or c in drawn)


def realization_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


@lru_cache(maxsize=4)
def prepared_config(config_text: str, source: str):
    config = parse_config(config_text, source)
    model = config.modal_model()
    stochastic = stochastic_model(config)
    posterior_structure(config, stochastic)  # its refusal before any realization
    if _draws_mud_damping(stochastic) and structural.structure_for(config_text, source) is not None:
        raise StickslipError(f"{source}: [uncertainty.posterior]'s mud_damping column cannot run "
                             f"with a structural [uncertainty] table (per-realization modes; "
                             f"{MUD_WITH_OWN_MODES})")
    sim = config.simulation
    n_time = int(math.floor(sim.duration * sim.output_rate + 1e-9)) + 1
    expansion = (stochastic.fluctuation.expansion(n_time, sim.output_rate)
                 if stochastic.fluctuation is not None else None)
    return config, model, stochastic, n_time, expansion


def run_batch(config_text: str, source: str, seed: int, start: int, stop: int,
              speed_limit: float | None = None, transient: float | None = None,
              store: str | None = None) -> dict:
    """Simulate realizations ``start..stop-1``; a task for joblib or dask. With ``store``
    (a path the worker can reach) the worker writes its own chunks there and returns only
    the small parts; the caller writes the batch's done-marker after that."""
    config, model, stochastic, n_time, expansion = prepared_config(config_text, source)
    sim = config.simulation
    effect_columns = getattr(stochastic, "effect_columns", ())
    n = stop - start
    params = {k: np.empty(n) for k in PARAMETER_NAMES}
    structure_columns, stored = posterior_structure(config, stochastic), stored_draws(config, stochastic)
    columns = {k: np.empty(n) for k in dict.fromkeys((*effect_columns, *structure_columns, *stored))}
    factors = np.ones((n, n_time)) if stochastic.fluctuation is not None else None
    for j in range(n):
        rng = realization_rng(seed, start + j)
        drawn = stochastic.sample_parameters(1, rng)
        for k in PARAMETER_NAMES:
            params[k][j] = drawn[k][0]
        for k in columns:
            columns[k][j] = drawn[k][0]
        if factors is not None:
            factors[j] = stochastic.sample_fluctuation(1, n_time, sim.output_rate, rng, expansion,
                                                       parameters=drawn)[0]
    drawn_effects = {k: columns[k] for k in effect_columns}
    drawn_structure = {k: columns[k] for k in structure_columns}
    drawn_columns = {k: columns[k] for k in stored}  # the store's
    law_keys = law_parameter_names(config.bit.law)
    from stickslip.model.bitrock import law_from_parameters

    effects = config.solver_effects(drawn_effects)
    structure = structural.draw(structural.structure_for(config_text, source), seed, start, stop)
    modal_batch = None if structure is None else structure["batch"]
    if drawn_structure:  # a calibrated string: each realization its posterior draw's
        from stickslip.model.random_structure import calibrated_batch

        modal_batch = calibrated_batch(model, drawn_structure, n, stochastic.structure_reference)

    out = {name: np.full((n, n_time), np.nan) for name in SERIES}
    status = np.full(n, Status.FAILED, dtype=np.int8)
    errors = []

    def run_rows(group):  # the batch at once; on an error, its halves (arrays.in_halves)
        law = law_from_parameters(config.bit.law, **{k: params[k][group] for k in law_keys})
        res = integrate(model, law, top_speed=config.operation.top_speed,
                        duration=sim.duration, dt=sim.dt, output_rate=sim.output_rate,
                        n_realizations=group.size, speed_limit=speed_limit,
                        torque_factor=None if factors is None else factors[group],
                        effects=effects.rows(group),
                        modal_batch=None if modal_batch is None else modal_batch.rows(group))
        for name in SERIES:
            out[name][group] = res[name]
        status[group] = res["status"]

    for j, err in in_halves(n, run_rows, (StickslipError, FloatingPointError, ValueError)):
        errors.append(f"realization {start + j}: {err}")
    if structure is not None and not structure["valid"].all():  # e.g. an outer diameter worn through
        for j in np.flatnonzero(~structure["valid"]):
            status[j] = Status.FAILED
            errors.append(f"realization {start + int(j)}: a sampled outer diameter is not above "
                          "the inner one (or a damping ratio not below 1)")
            for name in SERIES:
                out[name][j] = np.nan
    time = np.arange(n_time) / sim.output_rate
    omega = config.operation.top_speed
    if transient is None:
        transient = sim.start_up
    ind = indicators(time, out["bit_speed"], out["bit_torque"], omega, transient)
    import resource

    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = {"start": start, "stop": stop, "series": out, "status": status, "params": params,
              "indicators": ind, "errors": errors, "worker_peak_mb": peak_mb}
    if structure is not None:
        result["structure"] = structure["values"]
    if drawn_columns:
        result["drawn"] = drawn_columns
    if store is not None:
        result["checksums"] = write_result(store_arrays(store), result)
        result["series"] = None  # on disk already: do not send 6 MB a batch back
    return result


def merge_results(parts: list) -> dict:
    """One batch's result from the results of its consecutive parts."""
    return {"start": parts[0]["start"], "stop": parts[-1]["stop"],
            "series": {n: np.concatenate([p["series"][n] for p in parts]) for n in SERIES},
            "status": np.concatenate([p["status"] for p in parts]),
            "params": {k: np.concatenate([p["params"][k] for p in parts]) for k in parts[0]["params"]},
            "indicators": {k: np.concatenate([p["indicators"][k] for p in parts])
                           for k in parts[0]["indicators"]},
            "errors": [e for p in parts for e in p["errors"]],
            "worker_peak_mb": max(p["worker_peak_mb"] for p in parts),
            **{part: {k: np.concatenate([p[part][k] for p in parts]) for k in parts[0][part]}
               for part in ("structure", "drawn") if part in parts[0]}}
