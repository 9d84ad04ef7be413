"""Monte Carlo campaigns over the solver: joblib (or dask) in batches, streamed to a zarr store.

Reproducibility: realization ``i`` draws from its own generator,
``default_rng(SeedSequence(seed, spawn_key=(i,)))`` (the ``i``-th child of
``SeedSequence(seed).spawn(N)``), and the compiled kernel gives each realization the same
bits whatever batch it is in; so a store does not depend on ``n_jobs``, the batch size,
the backend or on being resumed.

The store (zarr, chosen because xarray opens it as one Dataset and it takes independent
region writes of whole chunks, so the campaign streams to disk with flat memory):

- ``bit_speed``, ``bit_torque``, ``bit_acceleration``, ``top_torque`` over (realization, time),
  chunked by batch; each sampled parameter (``a0``...) and ``status`` over realization
  (``-1`` not yet run, 0 ok, 1 diverged, 2 failed); indicators (``period``, ``speed_max``...)
  over realization; after completion, ``<variable>_envelope`` over (quantile, time);
- ``campaign/manifest.json`` (a zarr subgroup, ignored by xarray): what made it (config fingerprint, seed, samples, batch size, kernel); a store
  made with another config, seed or kernel (``c`` or ``numpy``: their bits differ) is refused, not mixed;
- ``campaign/done-<start>``: one marker per finished batch, written atomically after its data, so a campaign
  killed at any moment (SIGKILL included) resumes by recomputing only unmarked batches. Each
  marker holds the SHA-256 of every chunk of its batch; a resume recomputes the batches whose
  chunks no longer match, and ``report`` refuses such a store (:func:`check_store`);
- ``campaign/stickslip.lock``: ``flock``-ed, exclusively by the command running the campaign,
  shared by a report: a second command is refused at once (:func:`lock_store`);
- the manifest is written last, once every array exists: a store without one is an
  interrupted creation, wiped and made again by the rerun (only the store's own entries: a
  folder holding anything else is refused, never touched). The zarr metadata is consolidated,
  so ``xarray.open_zarr(STORE)`` reads one file and does not warn.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import os
import time as _time
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import numpy as np

from stickslip import __version__
from stickslip.config.parse import Config, parse_config
from stickslip.errors import StickslipError, check
from stickslip.schema import PARAMETER_NAMES, Status, law_parameter_names
from stickslip.solver.kernel import resolve as resolve_kernel
from stickslip.solver.scheme import PARAMETER_ATTRS, VARIABLE_ATTRS, integrate
from stickslip.cycles.indicators import INDICATORS, envelope, indicators
from stickslip.stochastic import StochasticBitModel, from_spec
from stickslip.stochastic.processes import TorqueFluctuation
from stickslip.campaign.scheduler import SharedBatches
from stickslip.campaign.workers import BACKENDS, forked_workers, local_workers, resolve_backend
from stickslip.campaign import structure as structural

SERIES = ("bit_speed", "bit_torque", "bit_acceleration", "top_torque")
QUANTILES = (0.025, 0.5, 0.975)
BOOKKEEPING = "campaign"  # a zarr subgroup (xarray ignores it) holding the files below
MANIFEST = f"{BOOKKEEPING}/manifest.json"
LOCK = f"{BOOKKEEPING}/stickslip.lock"  # flock'ed by the command that runs the campaign
CHECKED = (*SERIES, *PARAMETER_NAMES, *INDICATORS, "status")  # a checksum per chunk of each
ENVELOPES = ("bit_speed_envelope", "bit_torque_envelope")
# what a store's creation makes at its top level: only these may be wiped by a rerun
STORE_ENTRIES = {"zarr.json", BOOKKEEPING, "realization", "time", "quantile", *CHECKED, *ENVELOPES,
                 *structural.STRUCTURE_ENTRIES}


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
        import pandas as pd

        from stickslip.config.parse import posterior_path
        from stickslip.stochastic import PosteriorBitModel

        path = posterior_path(config.uncertainty["posterior"], config.source)
        if not path.is_file():
            raise StickslipError(f"{config.source}: [uncertainty.posterior] samples file "
                                 f"{str(path)!r} not found")
        try:
            table = pd.read_csv(path)
        except (OSError, ValueError) as err:
            raise StickslipError(f"{path}: cannot read posterior samples ({err})") from None
        return PosteriorBitModel(config.bit.law, table, str(path))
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


def realization_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


@lru_cache(maxsize=4)
def _prepared(config_text: str, source: str):
    config = parse_config(config_text, source)
    model = config.modal_model()
    stochastic = stochastic_model(config)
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
    config, model, stochastic, n_time, expansion = _prepared(config_text, source)
    sim = config.simulation
    effect_columns = getattr(stochastic, "effect_columns", ())
    n = stop - start
    params = {k: np.empty(n) for k in PARAMETER_NAMES}
    drawn_effects = {k: np.empty(n) for k in effect_columns}
    factors = np.ones((n, n_time)) if stochastic.fluctuation is not None else None
    for j in range(n):
        rng = realization_rng(seed, start + j)
        drawn = stochastic.sample_parameters(1, rng)
        for k in PARAMETER_NAMES:
            params[k][j] = drawn[k][0]
        for k in effect_columns:
            drawn_effects[k][j] = drawn[k][0]
        if factors is not None:
            factors[j] = stochastic.sample_fluctuation(1, n_time, sim.output_rate, rng, expansion,
                                                       parameters=drawn)[0]
    law_keys = law_parameter_names(config.bit.law)
    from stickslip.model.bitrock import law_from_parameters

    effects = config.solver_effects(drawn_effects)
    structure = structural.draw(structural.structure_for(config_text, source), seed, start, stop)
    modal_batch = None if structure is None else structure["batch"]

    out = {name: np.full((n, n_time), np.nan) for name in SERIES}
    status = np.full(n, Status.FAILED, dtype=np.int8)
    errors = []
    groups = [np.arange(n)]
    for attempt in range(2):  # the batch at once; on an error, each realization alone
        next_groups = []
        for group in groups:
            try:
                law = law_from_parameters(config.bit.law, **{k: params[k][group] for k in law_keys})
                res = integrate(model, law, top_speed=config.operation.top_speed,
                                duration=sim.duration, dt=sim.dt, output_rate=sim.output_rate,
                                n_realizations=group.size, speed_limit=speed_limit,
                                torque_factor=None if factors is None else factors[group],
                                effects=effects.rows(group),
                                modal_batch=None if modal_batch is None else modal_batch.rows(group))
            except (StickslipError, FloatingPointError, ValueError) as err:
                if attempt == 0:
                    next_groups += [np.array([g]) for g in group]
                else:
                    errors.append(f"realization {start + int(group[0])}: {err}")
                continue
            for name in SERIES:
                out[name][group] = res[name]
            status[group] = res["status"]
        groups = next_groups
        if not groups:
            break
    if structure is not None and not structure["valid"].all():  # e.g. an outer diameter worn through
        for j in np.flatnonzero(~structure["valid"]):
            status[j] = STATUS_FAILED
            errors.append(f"realization {start + int(j)}: a sampled outer diameter is not above "
                          "the inner one (or a damping ratio not below 1)")
            for name in SERIES:
                out[name][j] = np.nan
    time = np.arange(n_time) / sim.output_rate
    omega = config.operation.top_speed
    if transient is None:
        transient = min(10.0, sim.duration / 4)
    ind = indicators(time, out["bit_speed"], out["bit_torque"], omega, transient)
    import resource

    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = {"start": start, "stop": stop, "series": out, "status": status, "params": params,
              "indicators": ind, "errors": errors, "worker_peak_mb": peak_mb}
    if structure is not None:
        result["structure"] = structure["values"]
    if store is not None:
        result["checksums"] = write_result(store_arrays(store), result)
        result["series"] = None  # on disk already: do not send 6 MB a batch back
    return result


_STORE_ARRAYS: dict = {}


def store_arrays(store: str) -> dict:
    """The arrays a batch writes, opened once per process and store (opening them costs
    about 20 ms a batch). Keyed by the manifest too: a store made anew at the same path
    with other shapes gets its own."""
    import zarr

    key = (store, (Path(store) / MANIFEST).read_text())
    if key not in _STORE_ARRAYS:
        root = zarr.open_group(store, mode="r+")
        _STORE_ARRAYS.clear()
        _STORE_ARRAYS[key] = {name: root[name] for name in
                              (*SERIES, *PARAMETER_NAMES, *INDICATORS, "status")}
        _STORE_ARRAYS[key].update({name: root[name] for name in structural.STRUCTURE_ENTRIES
                                   if name in root and name not in ("x", "mode")})
    return _STORE_ARRAYS[key]


def _merge(parts: list) -> dict:
    """One batch's result from the results of its consecutive parts."""
    return {"start": parts[0]["start"], "stop": parts[-1]["stop"],
            "series": {n: np.concatenate([p["series"][n] for p in parts]) for n in SERIES},
            "status": np.concatenate([p["status"] for p in parts]),
            "params": {k: np.concatenate([p["params"][k] for p in parts]) for k in parts[0]["params"]},
            "indicators": {k: np.concatenate([p["indicators"][k] for p in parts])
                           for k in parts[0]["indicators"]},
            "errors": [e for p in parts for e in p["errors"]],
            "worker_peak_mb": max(p["worker_peak_mb"] for p in parts),
            **({"structure": {k: np.concatenate([p["structure"][k] for p in parts])
                              for k in parts[0]["structure"]}} if "structure" in parts[0] else {})}


def envelope_of_store(store, name: str, block: int) -> np.ndarray:
    """Quantile envelope (QUANTILES x time) over realizations of the series ``name`` of a store
    (a path or an open zarr group), read in blocks of ``block`` time columns."""
    if isinstance(store, str):
        import zarr

        store = zarr.open_group(store, mode="r")
    series = store[name]
    q = np.asarray(QUANTILES)
    n_time = series.shape[1]
    out = np.empty((q.size, n_time))
    for c in range(0, n_time, block):
        values = np.asarray(series[:, c:c + block])
        with np.errstate(all="ignore"):
            out[:, c:c + block] = envelope(values, q) if np.isfinite(values).any() else np.nan
    return out


def checksum(values, dtype) -> str:
    """SHA-256 (32 hex digits) of ``values`` as the store holds them (``dtype``, C order)."""
    return hashlib.sha256(np.ascontiguousarray(values, dtype=dtype).tobytes()).hexdigest()[:32]


def write_result(root, result) -> dict:
    """A batch's series, parameters, indicators and statuses into their (own) chunks; returns
    the checksum of each chunk written (for the batch's done-marker)."""
    a, b = result["start"], result["stop"]
    values = {**{name: result["series"][name] for name in SERIES},
              **{name: result["params"][name] for name in PARAMETER_NAMES},
              **{name: result["indicators"][name] for name in INDICATORS},
              "status": result["status"]}
    sums = {}
    for name in CHECKED:
        array = root[name]
        array[a:b] = values[name]
        sums[name] = checksum(values[name], array.dtype)
    for name, value in result.get("structure", {}).items():  # fields, natural frequencies
        array = root[name]
        array[a:b] = value
        sums[name] = checksum(value, array.dtype)
    return sums


class Campaign:
    """A Monte Carlo campaign of ``samples`` realizations of ``config`` into the zarr ``store``.

    Parameters
    ----------
    config : Config
    store : path
    samples : int
    seed : int
    batch_size : int
        Realizations per task (and per zarr chunk); default 64.
    n_jobs : int
    backend : {"auto", "multiprocessing", "loky", "dask", "threading", "sequential"}
        joblib backend ("dask" needs a running ``dask.distributed.Client``). "multiprocessing"
        forks the workers from this process (a multiprocessing pool): ready in milliseconds;
        "loky" starts fresh interpreters (half a second each). "auto": multiprocessing where
        fork is safe (Linux, no other Python thread running), else loky.
    progress : bool
        A tqdm progress bar on stderr.
    speed_limit : float, optional
        Bit speed (rad/s) beyond which a realization is marked diverged (default 100 Omega).
    """

    def __init__(self, config: Config, store, *, samples: int, seed: int, batch_size: int = 64,
                 n_jobs: int = 1, backend: str = "auto", progress: bool = True,
                 speed_limit: float | None = None):
        self.config = config
        self.store = Path(store)
        self.samples = samples
        self.seed = seed
        self.batch_size = batch_size
        self.n_jobs = n_jobs
        self.backend = backend
        self.progress = progress
        self.speed_limit = speed_limit

    # -- store -----------------------------------------------------------------------------
    def _manifest(self) -> dict:
        return {"config_fingerprint": config_fingerprint(self.config),
                "posterior_samples_sha256": posterior_fingerprint(self.config), "seed": int(self.seed),
                "samples": int(self.samples), "batch_size": int(self.batch_size),
                "speed_limit": self.speed_limit, "stickslip_version": __version__,
                "kernel": resolve_kernel()}

    def _check_store(self) -> bool:
        """Refuse a store made otherwise (the store's batch size then holds); True if the
        store is still to be made. Only files are read: zarr is not needed yet."""
        manifest_path = self.store / MANIFEST
        wanted = self._manifest()
        if manifest_path.exists():
            found = read_manifest(self.store)
            for key, label in (("config_fingerprint", "another config"),
                               ("posterior_samples_sha256", "other posterior samples"),
                               ("seed", "another seed"),
                               ("samples", "another number of samples"),
                               ("speed_limit", "another speed limit")):
                if found.get(key) != wanted[key]:
                    raise StickslipError(
                        f"{self.store}: store was made with {label} ({key} {found.get(key)!r}, "
                        f"this run {wanted[key]!r}); use a new --out or delete the store")
            made_by = found.get("kernel", "c")  # stores from before the NumPy kernel: C
            if made_by != wanted["kernel"]:  # their bits differ: a resume would mix them
                raise StickslipError(
                    f"{self.store}: store was made with the {made_by} kernel, this run uses the "
                    f"{wanted['kernel']} kernel; resume with STICKSLIP_KERNEL={made_by} or use a new --out")
            self.batch_size = found["batch_size"]  # the store's chunking holds
            return False
        _refuse_foreign(self.store)
        return True

    def _lock(self) -> None:
        """Take the store's exclusive lock (made if missing), or refuse at once: a second
        command on the same store would corrupt it. Released when this process (and its
        forked workers) end, SIGKILL included."""
        _refuse_foreign(self.store)
        (self.store / BOOKKEEPING).mkdir(parents=True, exist_ok=True)
        self._lock_fd = lock_store(self.store, exclusive=True)

    def _unlock(self) -> None:
        fd = getattr(self, "_lock_fd", None)
        if fd is not None:
            os.close(fd)
            self._lock_fd = None

    def _open_or_create(self, create: bool):
        import zarr

        if create:
            return self._create(self._manifest())
        try:
            root = zarr.open_group(str(self.store), mode="r+")
        except Exception as err:  # noqa: BLE001 - zarr raises many kinds for a damaged store
            raise StickslipError(f"{self.store}: cannot open the zarr store ({type(err).__name__}: "
                                 f"{str(err).splitlines()[0] if str(err) else ''}); delete the "
                                 "store and rerun") from None
        if config_fingerprint_of_text(root.attrs.get("config", "")) != \
                read_manifest(self.store)["config_fingerprint"]:
            root.attrs["config"] = self.config.text  # an edited attribute: the manifest holds
            consolidate(self.store)
        return root

    def _create(self, manifest):
        import zarr

        _, _, stochastic, n_time, _ = _prepared(self.config.text, self.config.source)
        sim = self.config.simulation
        _wipe_partial(self.store)  # an earlier creation killed part-way (the lock is held)
        root = zarr.open_group(str(self.store), mode="a", zarr_format=3)
        n = self.samples

        def array(name, shape, dims, dtype, attrs, fill, chunks=None):
            # no compression: simulated noisy floats shrink by ~10 %, not worth the time
            arr = root.create_array(name, shape=shape, dtype=dtype, chunks=chunks or shape,
                                    fill_value=fill, dimension_names=dims, compressors=None,
                                    overwrite=True)
            arr.attrs.update(attrs)
            return arr

        array("realization", (n,), ("realization",), "int32", {"long_name": "realization index"},
              0)[:] = np.arange(n, dtype=np.int32)
        array("time", (n_time,), ("time",), "float64", {"units": "s", "long_name": "time"},
              0.0)[:] = np.arange(n_time) / sim.output_rate
        for name in SERIES:
            array(name, (n, n_time), ("realization", "time"), "float64", VARIABLE_ATTRS[name],
                  np.nan, chunks=(min(self.batch_size, n), n_time))
        chunk = (min(self.batch_size, n),)
        for name in PARAMETER_NAMES:
            array(name, (n,), ("realization",), "float64", PARAMETER_ATTRS[name], np.nan, chunk)
        array("status", (n,), ("realization",), "int8",
              {**Status.attrs(), "flag_values": [int(s) for s in Status]}, Status.NOT_RUN, chunk)
        for name, (unit, label) in INDICATORS.items():
            array(name, (n,), ("realization",), "float64", {"units": unit, "long_name": label},
                  np.nan, chunk)
        structural.create_arrays(array, structural.structure_for(self.config.text, self.config.source),
                                 n, self.batch_size)
        root.attrs.update({"stickslip_version": __version__,
                           "created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                           "seed_entropy": str(self.seed), "config": self.config.text,
                           "samples": n, "random_parameters": stochastic.random_names,
                           "Conventions": "CF-1.8"})
        root.create_group(BOOKKEEPING)  # its directory holds the lock already: not overwritten
        consolidate(self.store)  # xarray.open_zarr then reads one file, without a warning
        _atomic_write(self.store / MANIFEST, json.dumps(manifest, indent=2))  # made: last
        return root

    def _batches(self):
        edges = list(range(0, self.samples, self.batch_size)) + [self.samples]
        return list(zip(edges[:-1], edges[1:]))

    def _marker(self, start: int) -> Path:
        return self.store / BOOKKEEPING / f"done-{start:09d}"

    # -- run -------------------------------------------------------------------------------
    def run(self) -> dict:
        """Run (or resume) the campaign; returns a summary."""
        check(isinstance(self.samples, int) and self.samples >= 1, "samples", self.samples,
              "be an integer >= 1")
        check(isinstance(self.n_jobs, int) and self.n_jobs >= 1, "jobs", self.n_jobs,
              "be an integer >= 1")
        check(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
              self.batch_size, "be an integer >= 1")
        check(self.backend in BACKENDS, "backend", self.backend, f"be one of {', '.join(BACKENDS)}")
        check(isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool)
              and self.seed >= 0, "seed", self.seed, "be an integer >= 0 (a SeedSequence entropy)")
        backend = resolve_backend(self.backend)
        started = _time.perf_counter()
        _, model, _, n_time, _ = _prepared(self.config.text, self.config.source)  # config errors first
        from stickslip.solver.scheme import check_time_step, step_counts

        sim = self.config.simulation  # a dt no realization could run with: refused, not "failed"
        step_counts(sim.duration, sim.dt, sim.output_rate, min(self.batch_size, self.samples))
        check_time_step(model, sim.dt)
        if not (self.store / MANIFEST).exists():
            _check_room(self.store, self.samples, n_time)
        self._lock()
        try:
            return self._run(backend, started)
        finally:
            self._unlock()

    def _run(self, backend, started) -> dict:
        create = self._check_store()
        self.repaired = []
        if not create:  # chunks that do not match their marker's checksum are recomputed
            for a, b, name in verify_chunks(self.store, self._batches()):
                self._marker(a).unlink(missing_ok=True)
                self.repaired.append(f"realizations {a}-{b - 1}: chunk of {name} did not match "
                                     "its checksum; recomputed")
            if verify_envelopes(self.store):
                (self.store / BOOKKEEPING / "done-envelopes").unlink(missing_ok=True)
        # what is done is decided from the markers before anything is computed; meanwhile the
        # workers start (see stickslip.campaign.workers) and a thread opens or makes the store (zarr's
        # import alone is 0.3 s)
        pending = [(a, b) for a, b in self._batches() if not self._marker(a).exists()]
        if pending:
            (self.store / BOOKKEEPING / "done-envelopes").unlink(missing_ok=True)
        done_before = self.samples - sum(b - a for a, b in pending)
        background = concurrent.futures.ThreadPoolExecutor(1)
        try:
            pool = None  # forked before any thread of this run starts
            if self.n_jobs > 1 and backend == "multiprocessing":
                pool = forked_workers(self.n_jobs - 1)
            elif self.n_jobs > 1 and backend == "loky":
                pool = local_workers(self.n_jobs - 1)
            root = background.submit(self._open_or_create, create)
            bar = _progress(self.samples, done_before, self.progress)
            errors = []
            worker_peak = 0.0
            for result in self._results(pending, pool, root, backend):
                root.result()  # the store exists before anything is written
                self._write(result)
                errors += result["errors"]
                worker_peak = max(worker_peak, result["worker_peak_mb"])
                bar.update(result["stop"] - result["start"])
            bar.close()
            root = root.result()
            executor = None
            if pool is not None and pool.exception() is None:
                executor = pool.result()
            elif pool is not None:  # this process has done all the work alone
                errors.append(f"local workers did not start ({pool.exception()}); "
                              "ran on one core")
            self._finish(root, executor)
        finally:
            background.shutdown(wait=True)
            if backend == "multiprocessing" and pool is not None:
                pool.result().shutdown(kill_workers=True)  # idle, or an error is on its way
        status = np.asarray(root["status"][:])
        return {"store": str(self.store), "samples": self.samples,
                "ok": int(np.sum(status == Status.OK)),
                "diverged": int(np.sum(status == Status.DIVERGED)),
                "failed": int(np.sum(status == Status.FAILED)),
                "resumed_with": done_before, "computed": self.samples - done_before,
                "errors": errors, "repaired": self.repaired, "worker_peak_mb": worker_peak,
                "wall_time_s": _time.perf_counter() - started}

    def _results(self, pending, pool, root, backend):
        """Results of the pending batches, in the order they finish; ``pool`` and ``root`` are
        futures of the local workers (more than one job) and of the opened store."""
        if not pending:
            return
        if backend in ("multiprocessing", "loky"):
            yield from self._shared_pool(pending, pool, root)
            return
        root.result()
        import joblib

        # local workers write their chunks themselves; a cluster's may not see this disk
        local = backend in ("threading", "sequential")
        tasks = (joblib.delayed(run_batch)(self.config.text, self.config.source, self.seed, a, b,
                                           self.speed_limit, store=str(self.store) if local else None)
                 for a, b in pending)
        n_jobs = 1 if backend == "sequential" else self.n_jobs
        with joblib.parallel_config(backend=backend, n_jobs=n_jobs):
            yield from joblib.Parallel(return_as="generator_unordered" if local
                                       else "generator")(tasks)

    def _shared_pool(self, pending, pool, root):
        """Results of the pending batches shared by the local workers and this process
        (:class:`stickslip.campaign.scheduler.SharedBatches`)."""
        args = (self.config.text, self.config.source, self.seed)

        def run(a, b, store):
            return run_batch(*args, a, b, self.speed_limit, store=store)

        def submit(executor, a, b, store):
            return executor.submit(run_batch, *args, a, b, self.speed_limit, store=store)

        yield from SharedBatches(pending, pool=pool, root=root, n_jobs=self.n_jobs, run=run,
                                 submit=submit, merge=_merge, store=str(self.store)).results()

    def _write(self, result):
        a, b = result["start"], result["stop"]
        if result["series"] is not None:  # not yet written by the worker
            sums = write_result(store_arrays(str(self.store)), result)
        else:
            sums = result["checksums"]
        _atomic_write(self._marker(a), json.dumps({"start": a, "stop": b,
                                                   "errors": result["errors"],
                                                   "checksums": sums}))

    def _finish(self, root, executor=None, block_bytes: float = 64e6):
        """Envelopes over realizations, in blocks of time columns of at most ``block_bytes``
        (flat memory; each pass reads every chunk, so the blocks are as wide as allowed). With
        a local ``executor``, a worker computes the torque envelope while this process does
        the speed's."""
        n_time = root["time"].shape[0]
        block = max(64, int(block_bytes / (8 * max(self.samples, 1))))
        if (self.store / BOOKKEEPING / "done-envelopes").exists():
            return
        q = np.asarray(QUANTILES)
        arr = root.create_array("quantile", shape=(q.size,), dtype="float64", chunks=(q.size,),
                                fill_value=0.0, dimension_names=("quantile",), overwrite=True)
        arr[:] = q
        names = ("bit_speed", "bit_torque")
        sums = {}
        elsewhere = (executor.submit(envelope_of_store, str(self.store), names[1], block)
                     if executor is not None else None)
        for name in names:
            key = f"{name}_envelope"
            env = root.create_array(key, shape=(q.size, n_time), dtype="float64",
                                    chunks=(q.size, n_time), fill_value=np.nan,
                                    dimension_names=("quantile", "time"), overwrite=True)
            env.attrs.update({**VARIABLE_ATTRS[name],
                              "long_name": f"quantiles over realizations of {name}"})
            values = (elsewhere.result() if name == names[1] and elsewhere is not None
                      else envelope_of_store(root, name, block))
            env[:] = values
            sums[key] = checksum(values, "float64")
        consolidate(self.store)
        _atomic_write(self.store / BOOKKEEPING / "done-envelopes", json.dumps({"checksums": sums}))


def consolidate(store) -> None:
    """Consolidate the store's metadata (zarr warns about the bookkeeping files it walks past,
    which are meant to be outside the zarr hierarchy: that one warning is silenced)."""
    import warnings

    import zarr

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not recognized as a component of a Zarr")
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        zarr.consolidate_metadata(str(store))


def config_fingerprint_of_text(text: str) -> str | None:
    """:func:`config_fingerprint` of a config's TOML text (None if it is not TOML)."""
    import tomllib

    try:
        canonical = json.dumps(tomllib.loads(text), sort_keys=True, default=str)
    except (tomllib.TOMLDecodeError, TypeError):
        return None
    return hashlib.sha256(canonical.encode()).hexdigest()


def read_manifest(store) -> dict:
    """The store's manifest, or a one-line error naming the store and the file."""
    path = Path(store) / MANIFEST
    try:
        found = json.loads(path.read_text())
        if not isinstance(found, dict) or "batch_size" not in found:
            raise ValueError("not a manifest")
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise StickslipError(f"{store}: {MANIFEST} is unreadable or damaged ({type(err).__name__}"
                             f": {str(err)[:80]}); the store cannot be trusted: delete it and "
                             "rerun the campaign") from None
    return found


def _check_room(store: Path, samples: int, n_time: int) -> None:
    """Refuse a campaign whose store would not fit on its disk (four series of float64)."""
    import shutil

    need = 4 * 8 * samples * n_time + 100 * 8 * samples
    parent = next((p for p in [store, *store.parents] if p.exists()), Path("."))
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        return
    if need > free:
        raise StickslipError(f"{store}: the store of {samples} realizations x {n_time} samples "
                             f"would need {need / 1e9:.3g} GB, the disk has {free / 1e9:.3g} GB "
                             "free; use fewer --samples or a shorter duration")


def _refuse_foreign(store: Path) -> None:
    """Refuse a path that is not a directory, or a non-empty directory holding anything a
    campaign store does not (it is someone's data, never to be touched)."""
    if store.exists() and not store.is_dir():
        raise StickslipError(f"{store}: exists and is not a campaign store (not a directory); "
                             "use a new --out")
    if not store.exists() or (store / MANIFEST).exists():
        return
    foreign = sorted(p.name for p in store.iterdir() if p.name not in STORE_ENTRIES)
    if foreign:
        raise StickslipError(f"{store}: exists and is not a campaign store (it holds "
                             f"{', '.join(foreign[:3])}); use a new --out")


def _wipe_partial(store: Path) -> None:
    """Remove what a killed creation left (store entries only, never the lock)."""
    import shutil

    def remove(path):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()

    for entry in store.iterdir():
        if entry.name == BOOKKEEPING:
            for inner in entry.iterdir():
                if inner.name != Path(LOCK).name:
                    remove(inner)
        elif entry.name in STORE_ENTRIES:
            remove(entry)


def lock_store(store: Path, exclusive: bool) -> int | None:
    """Take the store's lock (``flock``; exclusive for a campaign, shared for a reader) and
    return its file descriptor, or refuse at once with a one-line error naming the store. A
    reader of a store without a lock file (made by an older version) gets None."""
    import fcntl

    path = Path(store) / LOCK
    if not exclusive and not path.exists():
        return None
    # a reader needs no write permission (a store on read-only media can still be reported)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644) if exclusive else os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise StickslipError(f"{store}: in use by another stickslip command (campaign pid "
                             f"{holder}); wait for it to end, or use another --out") from None
    if exclusive:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _marker_checksums(store: Path, start: int) -> dict | None:
    try:
        return json.loads((store / BOOKKEEPING / f"done-{start:09d}").read_text()).get("checksums")
    except (OSError, ValueError, AttributeError):
        return {}  # a damaged marker: its batch is recomputed


def verify_chunks(store, batches, root=None) -> list[tuple[int, int, str]]:
    """``(start, stop, array)`` of every chunk of a finished batch (one with a done-marker)
    whose values do not match the checksum in its marker (deleted, truncated or changed
    chunks, damaged markers). Markers of older versions, without checksums, are trusted."""
    import zarr

    store = Path(store)
    done = [(a, b) for a, b in batches if (store / BOOKKEEPING / f"done-{a:09d}").exists()]
    if not done:
        return []
    if root is None:
        try:
            root = zarr.open_group(str(store), mode="r")
        except Exception:  # noqa: BLE001 - the whole store is unreadable
            return [(a, b, "zarr.json") for a, b in done]
    bad = []
    for a, b in done:
        sums = _marker_checksums(store, a)
        if sums is None:
            continue
        for name in (*CHECKED, *(k for k in structural.STRUCTURE_ENTRIES if k in sums)):
            try:
                array = root[name]
                ok = sums.get(name) == checksum(array[a:b], array.dtype)
            except Exception:  # noqa: BLE001 - an unreadable chunk or array
                ok = False
            if not ok:
                bad.append((a, b, name))
                break
    return bad


def verify_envelopes(store, root=None) -> list[str]:
    """Envelope arrays that do not match the checksums of ``done-envelopes``."""
    import zarr

    path = Path(store) / BOOKKEEPING / "done-envelopes"
    if not path.exists():
        return []
    try:
        sums = json.loads(path.read_text() or "{}").get("checksums")
    except (OSError, ValueError, AttributeError):
        return list(ENVELOPES)
    if not sums:
        return []  # an older version's marker
    bad = []
    try:
        root = root or zarr.open_group(str(store), mode="r")
    except Exception:  # noqa: BLE001
        return list(ENVELOPES)
    for name in ENVELOPES:
        try:
            ok = sums.get(name) == checksum(root[name][:], "float64")
        except Exception:  # noqa: BLE001
            ok = False
        if not ok:
            bad.append(name)
    return bad


def check_store(store) -> dict:
    """Check a store before reading it (``report``): its manifest, its config attribute and
    the checksum of every finished chunk; refuse with one line naming the store and the first
    damaged chunk. Returns ``{"samples", "done", "not_done"}`` (realizations)."""
    import zarr

    store = Path(store)
    if not (store / MANIFEST).exists():
        raise StickslipError(f"{store}: not a campaign store (no {MANIFEST})")
    manifest = read_manifest(store)
    try:
        root = zarr.open_group(str(store), mode="r")
        attrs_config = root.attrs.get("config", "")
    except Exception as err:  # noqa: BLE001
        raise StickslipError(f"{store}: cannot open the zarr store ({type(err).__name__}: "
                             f"{str(err).splitlines()[0] if str(err) else ''}); rerun the "
                             "campaign or delete the store") from None
    if config_fingerprint_of_text(attrs_config) != manifest["config_fingerprint"]:
        raise StickslipError(f"{store}: the store's config attribute does not match its manifest "
                             "(edited after the campaign); rerun the campaign to restore it")
    n, size = int(manifest["samples"]), int(manifest["batch_size"])
    batches = [(a, min(a + size, n)) for a in range(0, n, size)]
    bad = verify_chunks(store, batches, root)
    if bad:
        a, b, name = bad[0]
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise StickslipError(f"{store}: chunk {name}[{a}:{b}] does not match its checksum in "
                             f"{BOOKKEEPING}/done-{a:09d}{more}; rerun the campaign to recompute it")
    bad_env = verify_envelopes(store, root)
    if bad_env:
        raise StickslipError(f"{store}: {bad_env[0]} does not match its checksum in "
                             f"{BOOKKEEPING}/done-envelopes; rerun the campaign to recompute it")
    done = sum(b - a for a, b in batches if (store / BOOKKEEPING / f"done-{a:09d}").exists())
    return {"samples": n, "done": done, "not_done": n - done}


def open_store(store):
    """The campaign store as an ``xarray.Dataset`` (lazy)."""
    import xarray as xr

    path = Path(store)
    if not (path / MANIFEST).exists():
        raise StickslipError(f"{path}: not a campaign store (no {MANIFEST})")
    try:
        return xr.open_zarr(str(path), consolidated=None)
    except Exception as err:  # noqa: BLE001 - zarr raises many kinds for a damaged store
        raise StickslipError(f"{path}: cannot open the zarr store ({type(err).__name__}: "
                             f"{str(err).splitlines()[0] if str(err) else ''})") from None


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(total, initial, enabled):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="real", desc="campaign", smoothing=0.1)
