"""Stochastic stability maps: the probability of stick-slip over one or two config keys.

Each grid point is a campaign of ``samples`` realizations of the point's stochastic model,
run by the campaign machinery's task (:func:`stickslip.campaign.runner.run_batch`) on a joblib
backend. Realization ``j`` of every point draws from the same generator
``realization_rng(seed, j)`` (common random numbers: neighbouring points differ by the
varied key, not by the luck of the draw), so a point's result does not depend on ``n_jobs``,
the backend, the order of the points or on being resumed.

Regimes (per realization, over ``time >= transient``, by default the campaign's transient,
min(10 s, duration / 4)):

- ``stick_slip`` (2): at least one stick phase after the start-up (the bit speed below
  ``0.05 Omega``, the Schmitt trigger of :func:`stickslip.cycles.phases.stick_mask`);
- ``oscillation`` (1): no stick, but the bit speed still swings by more than
  ``swing_level Omega`` (default 0.05) peak to peak / 2 over the last quarter of the run;
- ``steady_rotation`` (0): neither.

The probability of stick-slip at a point is the fraction of its (not diverged) realizations
in ``stick_slip``, with the 95 % Wilson score interval. ``speed_swing`` is
``(max - min) / (2 mean)`` of the bit speed over ``time >= transient``, defined for every
regime (0 for steady rotation; the ``severity`` indicator, a median over stick-slip cycles, is
NaN without cycles); ``severity_quantile`` holds its quantiles over realizations. The deterministic answer is one run of the point's config at
the mean parameters (:func:`stickslip.maps.stability.mean_config`); ``stability_class`` sets
it beside the linear stability of steady rotation: 0 stable (linearly stable, no stick-slip),
1 unstable (linearly unstable), 2 bistable (steady rotation linearly stable, yet the run from
the start-up sticks and slips).

The store (zarr): the map's variables (opened by ``xarray.open_zarr``) and, in the
``campaign`` subgroup xarray ignores, ``map.json`` (what made it) and one file per finished
point, written atomically: a killed map resumes by computing only the points without one.
"""

from __future__ import annotations

import json
import math
import os
import time as _time
import warnings
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from stickslip import __version__
from stickslip.campaign.batches import run_batch
from stickslip.campaign.store import (BOOKKEEPING, config_fingerprint_of_text, consolidate,
                                      lock_store)
from stickslip.campaign.progress import progress_bar
from stickslip.campaign.workers import BACKENDS
from stickslip.model.bitrock.effects import configurable
from stickslip.config.parse import Config, RANDOM_PARAMETERS
from stickslip.config.write import write_config
from stickslip.cycles.indicators import INDICATORS
from stickslip.cycles.phases import stick_mask
from stickslip.errors import StickslipError, check
from stickslip.maps.grid import Grid
from stickslip.maps.stability import linear_stability, mean_config
from stickslip.maps.tasks import run_tasks
from stickslip.solver.kernel import resolve as resolve_kernel
from stickslip.solver.scheme import PARAMETER_ATTRS, check_time_step

STEADY, OSCILLATION, STICK_SLIP, NOT_RUN = 0, 1, 2, -1
REGIMES = {"steady": STEADY, "oscillation": OSCILLATION, "stick_slip": STICK_SLIP}
MANIFEST = f"{BOOKKEEPING}/map.json"
POINTS = f"{BOOKKEEPING}/map-points"
SEVERITY_QUANTILES = (0.05, 0.5, 0.95)
POINT_BATCH = 256  # realizations a kernel call (the same bits whatever the batch)
MAX_REALIZATIONS = 10**8  # of a whole map
Z95 = 1.959963984540054
UNITS = {"top_speed": "rad s-1", "length": "m", "outer_diameter": "m", "inner_diameter": "m",
         "density": "kg m-3", "shear_modulus": "Pa", "duration": "s", "dt": "s",
         "correlation_length": "s", "dispersion": "1"}  # the effects' units: their catalogue


def wilson_interval(successes, trials, z: float = Z95):
    """The Wilson score interval (low, high) of a binomial proportion, elementwise; NaN
    where ``trials`` is 0."""
    k = np.asarray(successes, float)
    n = np.asarray(trials, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        low, high = np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)
    return np.where(n > 0, low, np.nan), np.where(n > 0, high, np.nan)


MIN_SAMPLES_CLASSIFIED = 10  # output samples after the transient that a regime is told from


def classify(time, speed, omega: float, transient: float, swing_level: float = 0.05):
    """Regime (int8, see the module) and severity of each row of ``speed`` (n, n_time)."""
    speed = np.atleast_2d(speed)
    keep = np.asarray(time) >= transient
    w = speed[:, keep]
    n = w.shape[0]
    regime = np.full(n, NOT_RUN, dtype=np.int8)
    severity = np.full(n, np.nan)
    tail = max(2, w.shape[1] // 4)
    for r in range(n):
        row = w[r]
        if row.size < 2 or not np.all(np.isfinite(row)):
            continue
        mean = row.mean()
        severity[r] = (row.max() - row.min()) / (2 * mean) if mean > 0 else np.nan
        if stick_mask(row, omega).any():
            regime[r] = STICK_SLIP
        elif np.ptp(row[-tail:]) / 2 > swing_level * abs(omega):
            regime[r] = OSCILLATION
        else:
            regime[r] = STEADY
    return regime, severity


def run_point(index: int, text: str, mean_text: str, source: str, seed: int, samples: int,
              transient: float, swing_level: float, speed_limit: float | None) -> dict:
    """A joblib task: the point's campaign (``samples`` realizations, seeds 0..samples-1 of
    ``seed``), its deterministic run at the mean parameters and its linear stability."""
    from stickslip.config.parse import parse_config

    config = parse_config(text, source)
    omega = config.operation.top_speed
    parts = [run_batch(text, source, seed, a, min(a + POINT_BATCH, samples), speed_limit,
                       transient) for a in range(0, samples, POINT_BATCH)]  # flat memory
    batch = parts[0] if len(parts) == 1 else {
        "series": {"bit_speed": np.concatenate([p["series"]["bit_speed"] for p in parts])},
        "status": np.concatenate([p["status"] for p in parts]),
        "params": {k: np.concatenate([p["params"][k] for p in parts]) for k in parts[0]["params"]},
        "indicators": {k: np.concatenate([p["indicators"][k] for p in parts])
                       for k in parts[0]["indicators"]},
        "errors": [e for p in parts for e in p["errors"]]}
    time = np.arange(batch["series"]["bit_speed"].shape[1]) / config.simulation.output_rate
    regime, severity = classify(time, batch["series"]["bit_speed"], omega, transient, swing_level)
    regime[batch["status"] != 0] = NOT_RUN
    if config.uncertainty:
        mean = run_batch(mean_text, source, seed, 0, 1, speed_limit, transient)
        det_regime, det_severity = classify(time, mean["series"]["bit_speed"], omega, transient,
                                            swing_level)
    else:  # every realization is the run at the mean parameters
        mean = {"errors": []}
        det_regime, det_severity = regime[:1], severity[:1]
    linear = linear_stability(parse_config(mean_text, source))
    return {"index": index, "regime": regime, "severity": severity,
            "status": batch["status"].astype(np.int8),
            "params": batch["params"], "indicators": batch["indicators"],
            "deterministic_regime": int(det_regime[0]), "deterministic_severity": float(det_severity[0]),
            "growth_rate": linear["growth_rate"], "frequency_hz": linear["frequency_hz"],
            "slope": linear["slope"], "errors": batch["errors"] + mean["errors"]}


def _atomic_save(path: Path, arrays: dict) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _readable(path: Path) -> bool:
    """Whether a finished point's file is there and whole (a damaged one is removed: its
    point is computed again)."""
    if not path.exists():
        return False
    try:
        with np.load(path) as f:
            f["regime"], f["errors"]
        return True
    except Exception:  # noqa: BLE001 - a truncated or foreign file: recompute the point
        path.unlink(missing_ok=True)
        return False


def _flatten(result: dict) -> dict:
    out = {k: np.asarray(result[k]) for k in ("regime", "severity", "status")}
    out.update({f"param_{k}": np.asarray(v) for k, v in result["params"].items()})
    out.update({f"ind_{k}": np.asarray(v) for k, v in result["indicators"].items()})
    for k in ("deterministic_regime", "deterministic_severity", "growth_rate", "frequency_hz", "slope"):
        out[k] = np.asarray(result[k])
    out["errors"] = np.asarray(json.dumps(result["errors"]))
    return out


class StabilityMap:
    """The probability of stick-slip of ``config`` over a grid of one or two dotted keys.

    Parameters
    ----------
    config : Config
        The stochastic model (its ``[uncertainty]``); a config without one gives
        probabilities of 0 or 1.
    vary : list of str or Axis
        ``KEY=START:STOP:N``, once or twice (see :mod:`stickslip.maps.grid`).
    store : path
        The map's zarr store (rerun = resume).
    samples : int
        Realizations per point (M >= 2).
    seed : int
    n_jobs : int
    backend : str
        A joblib backend (:data:`stickslip.campaign.workers.BACKENDS`).
    transient, swing_level : float, optional
        See the module (s; fraction of the top speed).
    progress : bool
        A progress bar on stderr.
    """

    def __init__(self, config: Config, vary, store, *, samples: int, seed: int, n_jobs: int = 1,
                 backend: str = "auto", transient: float | None = None, swing_level: float = 0.05,
                 progress: bool = False, speed_limit: float | None = None):
        self.config = config
        self.vary = list(vary)
        self.store = Path(store)
        self.samples = samples
        self.seed = seed
        self.n_jobs = n_jobs
        self.backend = backend
        self.transient = transient
        self.swing_level = swing_level
        self.progress = progress
        self.speed_limit = speed_limit

    def check_settings(self):
        """Refuse bad settings (one line each) before any work; :meth:`run` calls it."""
        check(isinstance(self.samples, int) and not isinstance(self.samples, bool)
              and self.samples >= 2, "samples", self.samples, "be an integer >= 2")
        check(isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool)
              and self.seed >= 0, "seed", self.seed, "be an integer >= 0 (a SeedSequence entropy)")
        check(isinstance(self.n_jobs, int) and 1 <= self.n_jobs <= 1024, "jobs", self.n_jobs,
              "be an integer in [1, 1024]")
        check(self.backend in BACKENDS, "backend", self.backend, f"be one of {', '.join(BACKENDS)}")
        check(isinstance(self.swing_level, (int, float)) and 0 < self.swing_level < 1,
              "swing_level", self.swing_level, "be a number in (0, 1)")
        sim = self.config.simulation
        transient = sim.start_up if self.transient is None else self.transient
        latest = sim.duration - MIN_SAMPLES_CLASSIFIED / sim.output_rate
        check(isinstance(transient, (int, float)) and 0 <= transient <= latest, "transient",
              transient, f"be >= 0 s and leave {MIN_SAMPLES_CLASSIFIED} output samples of the "
              f"{sim.duration:g} s runs to classify (<= {latest:g} s)")
        self.transient_ = float(transient)

    def _manifest(self, grid: Grid) -> dict:
        # the config's values, written out: a Config changed in memory keeps its old text
        return {"kind": "stickslip map",
                "config_fingerprint": config_fingerprint_of_text(write_config(self.config)),
                "axes": {a.key: list(a.values) for a in grid.axes}, "samples": self.samples,
                "seed": int(self.seed), "transient": self.transient_,
                "swing_level": float(self.swing_level), "speed_limit": self.speed_limit,
                "kernel": resolve_kernel(), "stickslip_version": __version__}

    def _prepare_store(self, manifest: dict) -> None:
        path = self.store / MANIFEST
        if path.exists():
            try:
                found = json.loads(path.read_text())
            except (OSError, ValueError) as err:
                raise StickslipError(f"{self.store}: {MANIFEST} is unreadable ({err}); delete "
                                     "the store and rerun") from None
            for key in ("config_fingerprint", "axes", "samples", "seed", "transient",
                        "swing_level", "speed_limit", "kernel"):
                if found.get(key) != manifest[key]:
                    raise StickslipError(f"{self.store}: map store was made with another {key} "
                                         f"({str(found.get(key))[:60]}, this run "
                                         f"{str(manifest[key])[:60]}); use a new --out or delete it")
            return
        self._refuse_foreign()
        (self.store / POINTS).mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(manifest, indent=2))

    def _refuse_foreign(self) -> None:
        """A path that is not a map store and not empty is someone's data: never touched."""
        if (self.store / MANIFEST).exists() or not self.store.exists():
            return
        if not self.store.is_dir() or any(p.name != BOOKKEEPING for p in self.store.iterdir()):
            raise StickslipError(f"{self.store}: exists and is not a map store; use a new --out")

    def run(self):
        """Run (or resume) the map; returns the map Dataset (also written to the store)."""
        self.check_settings()
        started = _time.perf_counter()
        grid = Grid(self.config, self.vary)
        check(grid.size * self.samples <= MAX_REALIZATIONS, "samples", self.samples,
              f"be such that points x samples <= {MAX_REALIZATIONS:.0e} ({grid.size} points)")
        configs = [grid.point_config(i) for i in range(grid.size)]  # every point's errors first
        model_keys = any(a.key.split(".")[0] in ("drillstring", "model", "simulation")
                         for a in grid.axes)
        for c in configs if model_keys else configs[:1]:  # a dt no run could take: refused now
            check_time_step(c.modal_model(), c.simulation.dt)
            check(c.simulation.dt * c.simulation.output_rate <= 1 + 1e-9, "dt", c.simulation.dt,
                  f"be <= 1 / output_rate = {1 / c.simulation.output_rate:.6g} s")
            c.drive_covering(c.simulation.duration, c.simulation.output_rate)  # a measured channel
        _warm_fluctuation(configs[0])
        texts = [write_config(c) for c in configs]
        means = [write_config(mean_config(c)) for c in configs]
        manifest = self._manifest(grid)
        self._refuse_foreign()
        self.store.mkdir(parents=True, exist_ok=True)
        (self.store / BOOKKEEPING).mkdir(exist_ok=True)
        fd = lock_store(self.store, exclusive=True)
        try:
            self._prepare_store(manifest)
            folder = self.store / POINTS
            pending = [i for i in range(grid.size) if not _readable(folder / f"{i:06d}.npz")]
            done_before = (grid.size - len(pending)) * self.samples
            args = (self.config.source, int(self.seed), self.samples, self.transient_,
                    float(self.swing_level), self.speed_limit)
            tasks = [(i, texts[i], means[i], *args) for i in pending]
            results = run_tasks(run_point, tasks, backend=self.backend, n_jobs=self.n_jobs)
            bar = None
            try:
                for result in results:  # the bar's thread starts after the workers are forked
                    bar = bar or progress_bar(grid.size * self.samples, done_before,
                                              self.progress, "map")
                    _atomic_save(folder / f"{result['index']:06d}.npz", _flatten(result))
                    bar.update(self.samples)
            finally:
                results.close()  # on Ctrl-C too: the workers are stopped now
                if bar is not None:
                    bar.close()
            ds = self._assemble(grid)
            ds.attrs["wall_time_s"] = _time.perf_counter() - started
            ds.attrs["computed_points"] = len(pending)
            write_dataset(ds, self.store)
        finally:
            os.close(fd)
        self.computed_ = len(pending)
        return ds

    def _assemble(self, grid: Grid):
        import xarray as xr

        dims = tuple(a.name for a in grid.axes)
        shape, m = grid.shape, self.samples
        loaded = [np.load(self.store / POINTS / f"{i:06d}.npz") for i in range(grid.size)]

        def stack(key, per_realization=True):
            values = np.stack([np.asarray(f[key]) for f in loaded])
            return values.reshape(shape + ((m,) if per_realization else ()))

        full = (*dims, "realization")
        regime = stack("regime")
        data = {}
        for name, (unit, label) in INDICATORS.items():
            data[name] = (full, stack(f"ind_{name}"), {"units": unit, "long_name": label})
        for name in RANDOM_PARAMETERS:
            if f"param_{name}" in loaded[0]:
                data[name] = (full, stack(f"param_{name}"), PARAMETER_ATTRS[name])
        data["regime"] = (full, regime, {
            "long_name": "regime of the realization after the start-up",
            "flag_values": [-1, 0, 1, 2],
            "flag_meanings": "diverged_or_failed steady_rotation oscillation_without_stick stick_slip"})
        data["speed_swing"] = (full, stack("severity"), {
            "units": "1", "long_name": "severity of every run: bit-speed swing (max - min) / "
                                       "(2 mean) after the start-up"})
        data["status"] = (full, stack("status"), {"long_name": "realization status",
                                                  "flag_values": [0, 1, 2],
                                                  "flag_meanings": "ok diverged failed"})
        valid = (regime >= 0).sum(axis=-1)
        data["valid_realizations"] = (dims, valid, {"units": "1", "long_name":
                                                    "realizations that ran to the end"})
        for label, code, long in (("", STICK_SLIP, "stick-slip"),
                                  ("oscillation_", OSCILLATION, "oscillation without stick"),
                                  ("steady_", STEADY, "steady rotation")):
            k = (regime == code).sum(axis=-1)
            low, high = wilson_interval(k, valid)
            with np.errstate(invalid="ignore", divide="ignore"):
                p = np.where(valid > 0, k / np.maximum(valid, 1), np.nan)
            data[f"{label}probability"] = (dims, p, {"units": "1", "long_name":
                                                     f"probability of {long}"})
            data[f"{label}probability_low"] = (dims, low, {"units": "1", "long_name":
                                                           f"lower end of the 95 % Wilson interval of the probability of {long}"})
            data[f"{label}probability_high"] = (dims, high, {"units": "1", "long_name":
                                                             f"upper end of the 95 % Wilson interval of the probability of {long}"})
        sev = data["speed_swing"][1]
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a point with no swing: NaN is the answer
            quant = np.stack([np.nanquantile(sev, q, axis=-1) for q in SEVERITY_QUANTILES], axis=-1) \
                if np.isfinite(sev).any() else np.full(shape + (len(SEVERITY_QUANTILES),), np.nan)
        data["severity_quantile"] = ((*dims, "quantile"), quant, {
            "units": "1", "long_name": "quantiles over realizations of speed_swing"})
        det = stack("deterministic_regime", False).astype(np.int8)
        growth = stack("growth_rate", False)
        data["deterministic_regime"] = (dims, det, {
            "long_name": "regime of the run at the mean parameters", "flag_values": [-1, 0, 1, 2],
            "flag_meanings": data["regime"][2]["flag_meanings"]})
        data["deterministic_severity"] = (dims, stack("deterministic_severity", False), {
            "units": "1", "long_name": "speed_swing of the run at the mean parameters"})
        data["linear_growth_rate"] = (dims, growth, {
            "units": "s-1", "long_name": "largest real part of the eigenvalues of the model "
                                         "linearised about steady rotation (mean parameters)"})
        data["linear_frequency"] = (dims, stack("frequency_hz", False), {
            "units": "Hz", "long_name": "frequency of the least stable eigenvalue"})
        data["law_slope"] = (dims, stack("slope", False), {
            "units": "N m s rad-1", "long_name": "slope dT/dw of the reversible law at the top speed"})
        klass = np.where(growth >= 0, 1, np.where(det == STICK_SLIP, 2, 0)).astype(np.int8)
        data["stability_class"] = (dims, klass, {
            "long_name": "linear stability of steady rotation beside the deterministic run",
            "flag_values": [0, 1, 2], "flag_meanings": "stable unstable bistable"})
        coords = {a.name: (a.name, np.asarray(a.values), {"units": _unit(a.key), "long_name": a.key})
                  for a in grid.axes}
        coords["realization"] = ("realization", np.arange(m, dtype=np.int32),
                                 {"long_name": "realization index (the same draws at every point)"})
        coords["quantile"] = ("quantile", np.asarray(SEVERITY_QUANTILES), {"long_name": "quantile"})
        errors = sorted({e for f in loaded for e in json.loads(str(f["errors"]))})
        attrs = {"stickslip_version": __version__,
                 "created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                 "seed_entropy": str(self.seed), "config": write_config(self.config),
                 "Conventions": "CF-1.8",
                 "kernel": resolve_kernel(), "samples_per_point": m,
                 "varied_keys": json.dumps([a.key for a in grid.axes]),
                 "transient_s": self.transient_, "swing_level": float(self.swing_level),
                 "duration_s": float(self.config.simulation.duration),
                 "probability_definition": "fraction of the realizations that ran to the end with "
                 "at least one stick phase (bit speed < 0.05 top speed) after the transient",
                 "interval": "95 % Wilson score interval", "errors": json.dumps(errors[:20])}
        return xr.Dataset(data, coords=coords, attrs=attrs)


def _warm_fluctuation(config: Config) -> None:
    """Decompose the torque fluctuation's covariance here, once: forked workers inherit it
    (else every point's config would decompose it again, ~7 s for 60 s at 50 Hz)."""
    from stickslip.campaign.batches import stochastic_model

    fluctuation = stochastic_model(config).fluctuation
    if fluctuation is not None:
        sim = config.simulation
        fluctuation.expansion(int(math.floor(sim.duration * sim.output_rate + 1e-9)) + 1,
                              sim.output_rate)


def _unit(key: str) -> str:
    parts = key.split(".")
    for part in reversed(parts):
        if part in PARAMETER_ATTRS:
            if parts[-1] in ("dispersion",):
                return "1"
            return PARAMETER_ATTRS[part]["units"]
        if part in UNITS:
            return UNITS[part]
        if part in configurable():
            return configurable()[part].unit
    return "1"


def write_dataset(ds, store) -> None:
    """Write ``ds`` into the zarr ``store`` beside its bookkeeping (which is kept)."""
    import zarr

    root = zarr.open_group(str(store), mode="a", zarr_format=3)
    for name, var in {**ds.coords, **ds.data_vars}.items():
        values = np.asarray(var.values)
        fill = np.nan if values.dtype.kind == "f" else 0
        arr = root.create_array(name, shape=values.shape, dtype=values.dtype, chunks=values.shape,
                                fill_value=fill, dimension_names=var.dims, overwrite=True)
        arr[...] = values
        arr.attrs.update({k: (v.tolist() if isinstance(v, np.ndarray) else v)
                          for k, v in var.attrs.items()})
    root.attrs.update({k: v for k, v in ds.attrs.items()})
    consolidate(store)


def open_map(store):
    """A map store as an ``xarray.Dataset``."""
    import xarray as xr

    path = Path(store)
    if not (path / MANIFEST).exists():
        raise StickslipError(f"{path}: not a map store (no {MANIFEST})")
    try:
        return xr.open_zarr(str(path), consolidated=None).load()
    except Exception as err:  # noqa: BLE001 - zarr raises many kinds for a damaged store
        raise StickslipError(f"{path}: cannot open the map store ({type(err).__name__}); rerun "
                             "the map to restore it") from None


def stability_map(config: Config, vary, store, *, samples: int, seed: int, n_jobs: int = 1,
                  **options):
    """Run (or resume) a :class:`StabilityMap` and return its Dataset."""
    return StabilityMap(config, vary, store, samples=samples, seed=seed, n_jobs=n_jobs,
                        **options).run()
