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
import json
import os
import time as _time
from pathlib import Path

import numpy as np

from stickslip import __version__
from stickslip.config.parse import Config
from stickslip.errors import StickslipError, check
from stickslip.schema import Status
from stickslip.solver.kernel import resolve as resolve_kernel
from stickslip.campaign.scheduler import SharedBatches
from stickslip.campaign.progress import progress_bar
from stickslip.campaign.workers import BACKENDS, forked_workers, local_workers, resolve_backend
from stickslip.campaign import structure as structural
from stickslip.campaign.batches import (config_fingerprint, merge_results, posterior_fingerprint, stored_draws,
                                        prepared_config, run_batch)
from stickslip.campaign.store import (BOOKKEEPING, create_store, matching_manifest, write_envelopes, MANIFEST, atomic_write, check_room, config_fingerprint_of_text, consolidate, lock_store, read_manifest, refuse_foreign, store_arrays, verify_chunks, verify_envelopes, write_result)



class Campaign:
    """A Monte Carlo campaign of ``samples`` realizations of ``config`` into the zarr ``store``.

    Parameters
    ----------
    config : Config
    store : path
    samples : int
    seed : int
    batch_size : int, optional
        Realizations per task (and per zarr chunk); default 64 with the C kernel or a dask
        cluster, locally with the NumPy kernel the workers' shares up to 1024 (its cost a step
        is mostly fixed: :func:`stickslip.solver.kernel.rows_per_call`). A resumed store keeps
        its own.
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

    def __init__(self, config: Config, store, *, samples: int, seed: int, batch_size: int | None = None,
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
        found = matching_manifest(self.store, self._manifest())
        if found is None:
            return True
        self.batch_size = found["batch_size"]  # the store's chunking holds
        return False

    def _lock(self) -> None:
        """Take the store's exclusive lock (made if missing), or refuse at once: a second
        command on the same store would corrupt it. Released when this process (and its
        forked workers) end, SIGKILL included."""
        refuse_foreign(self.store)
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
        config, _, stochastic, n_time, _ = prepared_config(self.config.text, self.config.source)
        structure = structural.structure_for(self.config.text, self.config.source)
        return create_store(self.store, manifest, samples=self.samples, batch_size=self.batch_size,
                            n_time=n_time, output_rate=self.config.simulation.output_rate,
                            random_names=stochastic.random_names, structure=structure,
                            attrs={"seed_entropy": str(self.seed), "config": self.config.text},
                            drawn=stored_draws(config, stochastic))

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
        check(self.batch_size is None or (isinstance(self.batch_size, int) and self.batch_size >= 1),
              "batch_size", self.batch_size, "be an integer >= 1")
        check(self.backend in BACKENDS, "backend", self.backend, f"be one of {', '.join(BACKENDS)}")
        check(isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool)
              and self.seed >= 0, "seed", self.seed, "be an integer >= 0 (a SeedSequence entropy)")
        backend = resolve_backend(self.backend)
        started = _time.perf_counter()
        _, model, stochastic, n_time, _ = prepared_config(self.config.text, self.config.source)  # config errors first
        if self.batch_size is None:  # (a cluster's size is not known here: 64 a task there)
            from stickslip.solver.kernel import rows_per_call

            self.batch_size = 64 if backend == "dask" else rows_per_call(self.samples, self.n_jobs,
                                                                         samples=n_time)
        string_columns = getattr(stochastic, "structure_columns", ())
        if string_columns and self.config.top_drive.model == "pi":
            import warnings

            warnings.warn(f"{self.config.source}: with a PI top drive every realization runs the "
                          f"config's string; the posterior table's {', '.join(string_columns)} "
                          "are not drawn (MODEL.toml holds their medians)", UserWarning, stacklevel=2)
        from stickslip.solver.scheme import check_time_step, step_counts

        sim = self.config.simulation  # a dt no realization could run with: refused, not "failed"
        try:
            step_counts(sim.duration, sim.dt, sim.output_rate, min(self.batch_size, self.samples))
            check_time_step(model, sim.dt)
        except StickslipError as err:
            from stickslip.config.parse import in_config

            raise in_config(self.config, err) from None
        self.config.drive_covering(sim.duration, sim.output_rate)  # refused, not "failed"
        if not (self.store / MANIFEST).exists():
            check_room(self.store, self.samples, n_time)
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
            self.local_jobs = min(self.n_jobs, len(pending)) or 1  # no idle workers started
            if self.local_jobs > 1 and backend == "multiprocessing":
                pool = forked_workers(self.local_jobs - 1)
            elif self.local_jobs > 1 and backend == "loky":
                pool = local_workers(self.local_jobs - 1)
            root = background.submit(self._open_or_create, create)
            bar = progress_bar(self.samples, done_before, self.progress, "campaign")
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

        from stickslip.solver.kernel import smallest_split

        yield from SharedBatches(pending, pool=pool, root=root, n_jobs=self.local_jobs, run=run,
                                 submit=submit, merge=merge_results, store=str(self.store),
                                 smallest_split=smallest_split()).results()

    def _write(self, result):
        a, b = result["start"], result["stop"]
        if result["series"] is not None:  # not yet written by the worker
            sums = write_result(store_arrays(str(self.store)), result)
        else:
            sums = result["checksums"]
        atomic_write(self._marker(a), json.dumps({"start": a, "stop": b,
                                                   "errors": result["errors"],
                                                   "checksums": sums}))

    def _finish(self, root, executor=None):
        write_envelopes(self.store, root, self.samples, executor)
