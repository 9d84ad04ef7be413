"""The ``stickslip`` command line: one verb per step, one-line errors (``--debug`` for a traceback)."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import warnings
from pathlib import Path

from stickslip.errors import StickslipError, check
from stickslip.schema import SEED_VALUES, Status
from stickslip.campaign.workers import BACKENDS, WorkerDied

REPLACED = " (replaced if it exists)"
REPORT_FILES = ("index.html", "comparison.json", "*.png")  # what report writes in its folder
DIAGNOSE_FILES = ("*.png", "diagnosis.json", "augmented.toml", "*.html")


def _same_path(a, b) -> bool:
    """Whether paths ``a`` and ``b`` name the same file (links and ``..`` resolved)."""
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, RuntimeError):
        return False


NOT_NETCDF = (".csv", ".json", ".toml", ".zarr", ".mat", ".txt", ".html", ".png", ".parquet",
              ".xlsx", ".npz", ".npy")
# records.units.NETCDF_SUFFIXES, spelled here: importing stickslip.records loads xarray
NOT_STORE = tuple(x for x in NOT_NETCDF if x != ".zarr") + (".nc", ".nc4", ".cdf", ".netcdf",
                                                            ".h5", ".hdf5")


def _check_format(option, out, stores, netcdf) -> None:
    """Refuse an output whose name says another format than the one written."""
    suffix = Path(out).suffix.lower()
    if option in stores and suffix in NOT_STORE and not os.path.isdir(out):  # an old store resumes
        raise StickslipError(f"{option} {out}: a {suffix} name, but {option} is a zarr store (a "
                             "folder); name it .zarr")
    if option in netcdf and suffix in NOT_NETCDF:
        raise StickslipError(f"{option} {out}: a {suffix} name, but {option} is written as "
                             "netCDF; name it .nc")


def _guard_outputs(args, outputs, written=("*",), stores=(), netcdf=()) -> None:
    """Refuse, before any work, an output that is one of the command's inputs (an output never
    replaces an input), two outputs on one path, a folder output that is a file and a file
    output that is a folder. ``outputs``: (option, path) pairs; for a folder (option ending in
    ``/``) an input inside it whose name matches one of the ``written`` patterns is refused
    too; ``stores``: the options that name a store directory (their own checks apply)."""
    inputs = [(name, getattr(args, name, None)) for name in ("config", "record", "campaign")]
    inputs = [(n, p) for n, p in inputs if p] + _files_the_config_names(getattr(args, "config", None))
    given = [(option, out) for option, out in outputs if out]
    for i, (option, out) in enumerate(given):
        name = option.rstrip("/")
        for other, other_out in given[:i]:
            if _same_path(out, other_out):
                raise StickslipError(f"{name} {out}: is also {other.rstrip('/')}; give two paths")
        if option in stores:
            continue
        if option.endswith("/") and os.path.exists(out) and not os.path.isdir(out):
            raise StickslipError(f"{name} {out}: exists and is not a folder; give a folder "
                                 "(made if missing)")
        if not option.endswith("/") and os.path.isdir(out):
            raise StickslipError(f"{name} {out}: is a folder; give a file path")
    for option, out in outputs:
        if out == "":
            raise StickslipError(f"{option.rstrip('/')}: an empty path; give a file or folder name")
    for option, out in outputs:
        if not out:
            continue
        for name, source in inputs:
            folder = option.endswith("/")
            inside = (folder and _same_path(Path(source).parent, out)
                      and any(Path(source).match(pattern) for pattern in written))
            if _same_path(source, out) or inside:
                raise StickslipError(f"{option.rstrip('/')} {out}: is (or would overwrite) the "
                                     f"input {name} {source}; an output never replaces an "
                                     "input: choose another path")
    for option, out in given:  # after the inputs: replacing one is the graver error
        _check_place(option.rstrip("/"), out)
        _check_format(option, out, stores, netcdf)


def _files_the_config_names(config_path) -> list:
    """(name, path) of the files a config reads (a measured drive's record, a posterior's
    samples): inputs that no output may replace. A config that does not parse names none here
    (its own error comes when it is loaded)."""
    import tomllib

    from stickslip.config.parse import posterior_path

    try:
        raw = tomllib.loads(Path(config_path).read_text(encoding="utf-8-sig"))  # as load_config
    except (TypeError, OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return []
    named = []
    for table, key, name in (("top_drive", "record", "config's [top_drive] record"),
                             ("uncertainty", "posterior", "config's [uncertainty.posterior] samples")):
        value = raw.get(table, {}).get(key) if isinstance(raw.get(table), dict) else None
        value = value.get("samples") if isinstance(value, dict) else value
        if isinstance(value, str) and value:
            named.append((name, str(posterior_path({"samples": value}, str(config_path)))))
    return named


def _check_place(name, out) -> None:
    """Refuse, before any work, an output whose folder cannot be made or written to."""
    place = Path(out).absolute()
    place = place if place.is_dir() else place.parent
    while not place.exists() and place != place.parent:
        place = place.parent
    if not place.is_dir():
        raise StickslipError(f"{name} {out}: cannot be made: {place} is a file, not a folder")
    if not os.access(place, os.W_OK | os.X_OK):
        raise StickslipError(f"{name} {out}: cannot write in {place} (no permission)")


def _write_text(path, text: str) -> None:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise StickslipError(f"{path}: cannot write ({err.strerror or err})") from None


def _write_json(path, payload) -> None:
    from stickslip.schema import finite_json

    _write_text(path, finite_json(payload) + "\n")


def _to_netcdf(ds, path) -> None:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        ds.to_netcdf(path)
    except OSError as err:
        raise StickslipError(f"{path}: cannot write ({err.strerror or err})") from None


def _finite(name, value, rule_ok, rule) -> None:
    """A command-line number: finite and within its rule, or a one-line error."""
    if value is not None:
        check(math.isfinite(value) and rule_ok(value), name, value, rule)


def cmd_modes(args) -> None:
    from stickslip.config.parse import load_config
    from stickslip.model.fem import elements_per_section
    from stickslip.solver.scheme import stability_limit

    _guard_outputs(args, [("--json", args.json)])
    config = load_config(args.config)
    model = config.modal_model()
    drive = config.drive() if config.top_drive.model == "pi" else None
    if drive is not None:  # the modes a PI drive's run uses: a free top with the drive's inertia
        model = model.with_top_inertia(drive.inertia)
    limit, mode = stability_limit(model)
    payload = {
        "frequencies_hz": model.frequencies_hz.tolist(),
        "damping_ratios": model.damping_ratio.tolist(),
        "bit_mode_values": model.phi_bit.tolist(),
        "bit_compliance": model.bit_compliance,
        "stability_limit_dt": limit,
        "stability_limiting_mode": mode,
        "elements_per_section": elements_per_section(config.drillstring, config.model.elements),
    }
    _write_json(args.json, payload)
    freqs = ", ".join(f"{f:.4g}" for f in model.frequencies_hz[:5])
    print(f"{model.modes} modes{' (a free top with the PI drive inertia)' if drive else ''}, first "
          f"frequencies {freqs} Hz; wrote {args.json}")


def _note_modes(config, verb: str) -> None:
    """Say where the config's modes are too few for its indicators (solver/modes_check.py)."""
    from stickslip.solver.modes_check import mode_note

    try:
        text = mode_note(config)
    except Exception as err:  # a note must not end the verb it follows; said, not hidden
        text = f"the modes check could not run ({type(err).__name__}: {err})"
    if text:
        print(f"stickslip {verb}: note: {config.source}: {text}", file=sys.stderr)


def _check_time_grid(config, grid: bool = True) -> None:
    """Refuse the config's dt (and, with ``grid``, its duration and output_rate) before a verb's
    long work starts, with the config's name (``simulate``'s own errors, said up front)."""
    from stickslip.config.parse import in_config
    from stickslip.solver.scheme import check_time_step, step_counts

    sim = config.simulation
    try:
        if grid:
            step_counts(sim.duration, sim.dt, sim.output_rate)
        check_time_step(config.modal_model(), sim.dt)
    except StickslipError as err:
        raise in_config(config, err) from None


def cmd_simulate(args) -> None:
    import numpy as np

    from stickslip.config.parse import load_config
    from stickslip.solver.scheme import simulate

    _guard_outputs(args, [("--out", args.out)],
                   netcdf=() if Path(args.out).suffix.lower() == ".csv" else ("--out",))
    _finite("--duration", args.duration, lambda v: v > 0, "be a finite number > 0 s")
    _finite("--dt", args.dt, lambda v: v > 0, "be a finite number > 0 s")
    config = load_config(args.config)
    sim = config.simulation
    duration = sim.duration if args.duration is None else args.duration
    dt = sim.dt if args.dt is None else args.dt
    config.drive_covering(duration, sim.output_rate)
    effects = config.solver_effects()  # its errors name their own table
    try:
        ds = simulate(config.modal_model(), config.bit.build(), top_speed=config.operation.top_speed,
                      duration=duration, dt=dt, output_rate=sim.output_rate,
                      config_text=config.text, effects=effects)
    except StickslipError as err:  # the time grid's and the stability limit's rules
        raise _time_grid_error(config, err, args) from None
    out = Path(args.out)
    if out.suffix.lower() == ".csv":
        _write_record_csv(ds, out)
    else:
        _to_netcdf(ds, out)
    w = ds.bit_speed.values
    status = Status(int(ds.status)).name.lower()
    finite = w[np.isfinite(w)]
    shown = f"{finite.min():.3g} to {finite.max():.3g}" if finite.size else "non-finite"
    form = "a record CSV" if out.suffix.lower() == ".csv" else "netCDF"
    samples = f"{ds.sizes['time']} sample{'s' if ds.sizes['time'] != 1 else ''}"
    print(f"wrote {out} ({form}): {duration:g} s at {sim.output_rate:g} Hz ({samples}), bit speed "
          f"{shown} rad/s, status {status}, {ds.attrs['wall_time_s']:.2f} s wall")
    if status == "ok" and not np.isfinite(ds.top_torque.values).any():
        print("stickslip simulate: note: top_torque is NaN: the mode-acceleration formula of the "
              "drive's torque holds for a stiff or PI drive without distributed drag, not for a "
              "measured top speed or the config's distributed effects", file=sys.stderr)
    if ds.sizes["time"] < 2:
        print(f"stickslip simulate: warning: {duration:g} s at output_rate {sim.output_rate:g} Hz "
              f"gives {ds.sizes['time']} output sample; lengthen the duration", file=sys.stderr)
    if status != "ok":
        bad = ds.time.values[~np.isfinite(w)]
        when = f" from t = {bad[0]:.4g} s" if bad.size else ""
        print(f"stickslip simulate: warning: the run diverged (non-finite values{when}); "
              "try a smaller dt", file=sys.stderr)


def _time_grid_error(config, err, args) -> StickslipError:
    """``simulate``'s time grid or stability error, naming where dt and duration came from."""
    from stickslip.config.parse import in_config

    if args.dt is None and args.duration is None:
        return in_config(config, err)
    origin = ", ".join(f"{key} from {'--' + key if given is not None else config.source}"
                       for key, given in (("dt", args.dt), ("duration", args.duration)))
    return StickslipError(f"{err} ({origin})")


RECORD_CSV_COLUMNS = ("time", "bit_speed", "bit_torque", "top_speed", "top_torque")


def _write_record_csv(ds, path) -> None:
    """One run as a record CSV (records.read's columns; top_torque is kept, read as extra)."""
    import pandas as pd

    table = pd.DataFrame({name: ds[name].values for name in RECORD_CSV_COLUMNS})
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(path, index=False, float_format="%.17g")
    except OSError as err:
        raise StickslipError(f"{path}: cannot write ({err.strerror or err})") from None


def _drive_from_record(config, args, record, transient: float):
    """A config whose ``[top_drive] model = "measured"`` names no record follows the record
    given on the command line (its options), from ``transient`` (the command's simulated
    start-up, s) before the record's first sample."""
    td = config.top_drive
    if td.model != "measured" or td.record:
        return config
    from stickslip.config.write import replace
    from stickslip.records.read import parse_mapping

    start = float(record.time.values[0]) - transient
    return replace(config, top_drive={"record": str(Path(args.record).resolve()),
                                      "map": parse_mapping(args.map) or {},
                                      "speed_unit": args.speed_unit, "start": start})


def _record(args):
    import warnings

    from stickslip.records.read import load_record, parse_mapping

    if getattr(args, "record_option", None):
        if args.record and not _same_path(args.record, args.record_option):
            raise StickslipError(f"record given twice: {args.record} and --record "
                                 f"{args.record_option}")
        args.record = args.record_option
    if not args.record:
        raise StickslipError("record missing: give it as --record RECORD (or as the first "
                             "argument)")
    _finite("--top-speed", args.top_speed, lambda v: v > 0, "be a finite number > 0 rad/s")
    _finite("--start", args.start, lambda v: True, "be a finite number (s)")
    _finite("--end", args.end, lambda v: True, "be a finite number (s)")
    if args.start is not None and args.end is not None:
        check(args.end > args.start, "--end", args.end, f"be > --start ({args.start:g} s)")
    _finite("--stick-level", args.stick_level, lambda v: 0 <= v < 1, "be a fraction in [0, 1)")
    _finite("--slip-level", args.slip_level, lambda v: args.stick_level < v <= 1,
            f"be a fraction in ({args.stick_level:g}, 1] (above --stick-level)")

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        record = load_record(args.record, mapping=parse_mapping(args.map),
                             speed_unit=args.speed_unit, start=args.start, end=args.end,
                             nan=args.nan, resample=args.resample, clean=args.clean)
    for warning in caught:
        print(f"stickslip {args.verb}: warning: {warning.message}", file=sys.stderr)
    _check_top_speed_option(args.top_speed, record)
    return record


TOP_SPEED_FACTOR = 2.0  # how far --top-speed may lie from the record's mean bit speed


def _check_top_speed_option(top_speed, record) -> None:
    """Over whole cycles the bit turns on average at the top's speed (the string does not
    wind up for ever): a --top-speed far from the record's mean bit speed is a wrong unit or
    a typing error, and would cut noise into cycles."""
    if top_speed is None:
        return
    import numpy as np

    mean = float(np.nanmean(record.bit_speed.values))
    if mean > 0 and not 1 / TOP_SPEED_FACTOR <= top_speed / mean <= TOP_SPEED_FACTOR:
        raise StickslipError(
            f"--top-speed {top_speed:g}: must lie within a factor {TOP_SPEED_FACTOR:g} of the "
            f"record's mean bit speed ({mean:.4g} rad/s over {record.attrs.get('source', 'it')}), "
            "which the bit follows on average; give it in rad/s")


def _glitch_report(record) -> dict:
    return {"glitches": json.loads(record.attrs["glitches"]),
            "cleaning": json.loads(record.attrs["cleaning"])}


def _segmentation(args, record):
    from stickslip.cycles.segmentation import segment

    return segment(record, omega=args.top_speed, stick_level=args.stick_level,
                   slip_level=args.slip_level)


def cmd_segment(args) -> None:
    from stickslip.cycles.segmentation import cycle_grids, cycle_statistics, segment_summary

    _guard_outputs(args, [("--json", args.json), ("--out", args.out)], netcdf=("--out",))
    _finite("--cycle-duration", args.cycle_duration, lambda v: v > 0, "be a finite number > 0 s")
    record = _record(args)
    seg = _segmentation(args, record)
    cycles = cycle_grids(record, seg, duration=args.cycle_duration)
    summary = {**segment_summary(seg, cycles), **_glitch_report(record)}
    _write_json(args.json, summary)
    if args.out:
        stats = cycle_statistics(cycles)
        _to_netcdf(cycles.merge(stats, compat="override"), args.out)
    print(f"{summary['cycles']} cycles, median period {summary['period_median']:.4g} s, "
          f"stick fraction {summary['stick_fraction']:.2f}; wrote {args.json}"
          + (f" and {args.out}" if args.out else ""))


def cmd_identify(args) -> None:
    from stickslip.identify.least_squares import LawIdentification

    _guard_outputs(args, [("--json", args.json)])
    from stickslip.schema import BIT_PARAMETERS

    limit = BIT_PARAMETERS["a1"].limit  # the config's
    _finite("--a1", args.a1, lambda v: 0 < v <= limit, f"be a finite number in (0, {limit:g}] s/rad")
    record = _record(args)
    seg = _segmentation(args, record)
    ident = LawIdentification(law=args.law, a1=args.a1).fit(record, seg)
    scatter = ident.residual_std_ / abs(ident.parameters_["a0"])
    scattered = f"the torque scatters {100 * scatter:.1f} % of a0 about the fitted law; where that "
    if scatter < NOISELESS_SCATTER:
        caveat = (f"the torque scatters only {100 * scatter:.2g} % of a0 about the fitted law, less "
                  "than a sensor's noise: a record simulated without noise? Its residual is then "
                  "the fit's own approximation (the acceleration estimated from the samples, the "
                  "simulator's discretization), which the intervals take for noise, so they are "
                  "too narrow (on the project's own noiseless records at 50 Hz a2 and a3 came out "
                  "3.5 % high beside intervals of +-0.5 %, at 500 Hz 1 %); the ratio a2/a3 is what "
                  "such a record determines")
    elif scatter <= SCATTER_NOTED:
        caveat = ""
    elif ident.instruments_["used"]:
        caveat = (scattered + "is a fluctuation of the rock's torque it biases the least-squares "
                  "point (on the reference recipe's records a2 and a3 25 % low on average); the "
                  f"intervals are instrumental (regressors {ident.instruments_['lag_s']:.3g} s old), "
                  "robust to it, so they are wide where the slip phase hardly determines a "
                  "parameter; stickslip calibrate simulates the fluctuation")
    else:
        caveat = (scattered + "is a fluctuation of the rock's torque, not sensor noise, it biases the "
                  "fit beyond the 95 % intervals (8 % on the reference recipe's records: a2 and a3 "
                  "25 % low on average); instrumental intervals could not be made "
                  f"({ident.instruments_.get('reason', '')}); stickslip calibrate simulates it and "
                  "gives intervals that hold it")
    summary = {**ident.summary(), "record": str(args.record), "cycles": seg.n_cycles,
               "intervals_caveat": caveat, **_glitch_report(record)}
    _write_json(args.json, summary)
    shown = ", ".join(f"{k} = {v:.4g}" + (" [{:.4g}, {:.4g}]".format(*ident.intervals_[k])
                                          if k in ident.intervals_ else "")
                      for k, v in ident.parameters_.items())
    ratio = ident.instruments_.get("a2_over_a3")
    if ratio:
        shown += ", a2/a3 = {:.4g} [{:.4g}, {:.4g}]".format(ratio["estimate"], *ratio["interval_95"])
    biased = scatter > SCATTER_NOTED and not ident.instruments_["used"]
    label = ("least-squares 95 % intervals, which leave out the fluctuation's bias: see the note"
             if biased else "95 % intervals, too narrow on a record without noise: see the note"
             if scatter < NOISELESS_SCATTER else "95 % intervals")
    print(f"{args.law} law ({ident.kind_}) on {seg.n_cycles} cycles ({label}): {shown}; "
          f"wrote {args.json}")
    for name, why in ident.identifiability_.items():
        if why.startswith("not physical"):
            print(f"warning: {name} {why}", file=sys.stderr)
    if caveat:
        print(f"note: {caveat}", file=sys.stderr)


SCATTER_NOTED = 0.02  # identify's residual sd / a0 above which the fluctuation's bias is noted
NOISELESS_SCATTER = 0.005  # ... and below which the record is taken for one without noise


FAILURES_SHOWN = 3  # failed realizations' reasons printed by campaign


def _dask_client(backend: str, jobs: int, scheduler=None):
    """A dask client for ``--backend dask`` (the scheduler's, or local workers), else None."""
    if backend != "dask":
        return None
    from dask.distributed import Client

    return Client(scheduler) if scheduler else Client(n_workers=jobs, threads_per_worker=1)


def _store_batch_size(store) -> int | None:
    """The batch size an existing campaign store was made with (None for a new one)."""
    from stickslip.campaign.store import MANIFEST

    try:
        size = json.loads((Path(store) / MANIFEST).read_text(encoding="utf-8")).get("batch_size")
    except (OSError, ValueError, AttributeError):
        return None
    return size if isinstance(size, int) and size >= 1 else None


def cmd_campaign(args) -> None:
    from stickslip.campaign.workers import resolve_backend, start_local_workers

    _guard_outputs(args, [("--out", args.out)], stores=("--out",))
    check(args.samples >= 1, "--samples", args.samples, "be an integer >= 1")
    check(args.seed >= 0, "--seed", args.seed, "be an integer >= 0 (a SeedSequence entropy)")
    check(1 <= args.jobs <= 1024, "--jobs", args.jobs, "be an integer in [1, 1024]")
    check(args.batch_size is None or args.batch_size >= 1, "--batch-size", args.batch_size,
          "be an integer >= 1")
    if args.scheduler and args.backend != "dask":
        raise StickslipError(f"--scheduler {args.scheduler}: needs --backend dask, got --backend "
                             f"{args.backend}")

    if not args.scheduler:  # local workers: no more than batches, and said beyond the cores
        batch = _store_batch_size(args.out) or args.batch_size  # a resumed store keeps its own
        if batch is None:  # (the solver's import only here: 1-2 s)
            from stickslip.solver.kernel import rows_per_call

            batch = rows_per_call(args.samples, args.jobs)
        args.jobs = min(args.jobs, -(-args.samples // batch))
        cores = os.cpu_count() or 1
        if args.jobs > cores:
            print(f"stickslip campaign: note: --jobs {args.jobs} is more than this machine's "
                  f"{cores} cores; workers beyond them share the cores and slow the campaign",
                  file=sys.stderr)
    if args.jobs > 1 and resolve_backend(args.backend) == "loky":
        start_local_workers(args.jobs - 1)  # fresh interpreters: they start while this imports
    from stickslip.campaign.runner import Campaign
    from stickslip.config.parse import load_config

    config = load_config(args.config)
    client = _dask_client(args.backend, args.jobs, args.scheduler)
    try:
        summary = Campaign(config, args.out, samples=args.samples, seed=args.seed,
                           batch_size=args.batch_size, n_jobs=args.jobs, backend=args.backend,
                           progress=not args.no_progress).run()
    finally:
        if client is not None:
            client.close()
        from stickslip.campaign.workers import stop_local_workers

        stop_local_workers()
    for line in summary.get("repaired", []):
        print(f"stickslip campaign: warning: {args.out}: {line}", file=sys.stderr)
    _note_modes(config, "campaign")
    _note_degenerate_campaign(args.out, config)
    errors = summary.get("errors", [])
    for line in errors[:FAILURES_SHOWN]:
        print(f"stickslip campaign: failed: {line}", file=sys.stderr)
    if len(errors) > FAILURES_SHOWN:
        print(f"stickslip campaign: failed: ... and {len(errors) - FAILURES_SHOWN} more",
              file=sys.stderr)
    resumed = f", {summary['resumed_with']} found done" if summary["resumed_with"] else ""
    print(f"campaign {args.out}: {summary['samples']} realizations ({summary['ok']} ok, "
          f"{summary['diverged']} diverged, {summary['failed']} failed{resumed}) in "
          f"{summary['wall_time_s']:.1f} s; open with xarray.open_zarr({str(args.out)!r})")
    if summary["ok"] == 0 and summary["failed"]:
        raise StickslipError(f"--out {args.out}: no realization ran ({summary['failed']} failed"
                             + (f", first: {errors[0]}" if errors else "") + "); the store keeps "
                             "what each one did")


def _note_degenerate_campaign(store, config) -> None:
    """Say where the ok runs have no stick-slip cycles to measure, or are all the same run."""
    import numpy as np

    from stickslip.campaign.store import open_store

    with open_store(store) as ds:
        ok = ds.status.values == int(Status.OK)
        if not ok.any():
            return
        no_cycles = int(np.sum(~np.isfinite(ds.period.values[ok])))
        first_two = ds.bit_speed[np.flatnonzero(ok)[:2]].values  # random inputs: two runs differ
    where = f"stickslip campaign: note: {store}:"
    sim = config.simulation
    if no_cycles:
        print(f"{where} {no_cycles} of {int(ok.sum())} ok runs have no two breakaways after the "
              f"start-up ({sim.duration:g} s runs, the first {sim.start_up:g} s left out), so their "
              "cycle indicators (period, severity, stick_fraction, speed_min, ...) are NaN: the runs "
              "are too short for a cycle, or the string does not stick-slip there", file=sys.stderr)
    if len(first_two) == 2 and np.array_equal(first_two[0], first_two[1], equal_nan=True):
        print(f"{where} every ok run is the same: {config.source} has nothing random (no "
              "[uncertainty] table, no torque fluctuation), so the bands are one run's values",
              file=sys.stderr)


def cmd_report(args) -> None:
    import warnings

    from stickslip.comparison.report import build_report, discrepancy_lines

    if _same_path(args.out, args.campaign):
        raise StickslipError(f"--out {args.out}: is the campaign store; choose another folder")
    record = _record(args)
    _guard_outputs(args, [("--out/", args.out)], REPORT_FILES)
    replaced = _existing(args.out, REPORT_FILES)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        index = build_report(args.campaign, record, args.out, omega=args.top_speed,
                             discrepancy=not args.no_discrepancy)
    for warning in caught:
        print(f"stickslip report: warning: {warning.message}", file=sys.stderr)
    if replaced:
        print(f"stickslip report: replaced {len(replaced)} earlier output files in {args.out}",
              file=sys.stderr)
    payload = json.loads((Path(args.out) / "comparison.json").read_text())
    n_ok = sum(r["verdict"] == "consistent" for r in payload["indicators"])
    occurrence = payload.get("stick_slip") or {}
    steady = "the record does not stick-slip; " if occurrence.get("record") is False else ""
    n_na = sum(r["verdict"] == "not available" for r in payload["indicators"])
    n_all = len(payload["indicators"])
    counted = (f"{n_ok} of {n_all - n_na} available indicators ({n_na} of {n_all} not available)"
               if n_na else f"{n_ok} of {n_all} indicators")
    print(f"report {index}: {steady}{counted} consistent "
          "with the campaign's central 95 %" + (" (with the model discrepancy calibrate measured)"
                                                if payload.get("discrepancy") else ""))
    for line in discrepancy_lines(payload["indicators"]):
        print(f"  {line}")
    if payload.get("discrepancy_not_applied"):
        print(f"  {payload['discrepancy_not_applied']}")
    if occurrence.get("record") is False or occurrence.get("verdict", "consistent") != "consistent":
        share = occurrence.get("simulated_share")
        shown = f"{100 * share:.0f} %" if share is not None else "an unknown share"
        print(f"  stick-slip: the record {'stick-slips' if occurrence.get('record') else 'does not'}"
              f", {shown} of the realizations do: {occurrence.get('verdict')}"
              + ("" if occurrence.get("record") else " (its cycle indicators are not defined)"))


def cmd_diagnose(args) -> None:
    from stickslip.config.parse import load_config
    from stickslip.diagnose.diagnosis import Diagnosis, where_text, write_report

    _guard_outputs(args, [("--json", args.json)])
    config = load_config(args.config)
    _check_time_grid(config, grid=False)  # its runs take the record's length and rate
    record = _record(args)
    from stickslip.diagnose.target import TRANSIENT as DIAGNOSIS_TRANSIENT

    config = _drive_from_record(config, args, record, DIAGNOSIS_TRANSIENT)
    if args.top_speed is None:
        _warn_if_top_speeds_differ(record, config, None, "diagnose")
    _guard_outputs(args, [("--json", args.json), ("--report/", args.report)], DIAGNOSE_FILES)
    diagnosis = Diagnosis(config, baseline=args.baseline, top_speed=args.top_speed).fit(record)
    summary = diagnosis.summary()
    _write_json(args.json, summary)
    if args.report:
        replaced = _existing(args.report, DIAGNOSE_FILES)
        write_report(diagnosis, args.report)
        if replaced:
            print(f"stickslip diagnose: replaced {len(replaced)} earlier output files in "
                  f"{args.report}", file=sys.stderr)
    found = summary["missing_effect"] or "none"
    print(f"missing effect: {found} (effects {summary['effects']}); gap {summary['gap_before']:.3g} -> "
          f"{summary['gap_after']:.3g}; {where_text(summary)}; wrote {args.json}"
          + (f" and {args.report}" if args.report else ""))
    if summary["random_torque"]["null_gaps"]:
        from stickslip.diagnose.diagnosis import random_torque_text

        print(random_torque_text(summary))
    if not summary["explained"]:
        print(f"stickslip diagnose: {summary['unexplained']}")
    _note_modes(config, "diagnose")  # a gap the catalogue cannot close may be the modes'


MAX_SIMULATIONS_PER_ROUND = 10**6
CALIBRATE_FILES = ("index.html", "calibration.json", "*.png")  # what --report writes


def _calibrate_arguments(args) -> tuple:
    """calibrate's flags checked before the record is read: the structural unknowns and the
    file that keeps the finished rounds."""
    from stickslip.identify.damping_retry import rayleigh_checkpoint

    args.record = args.record or getattr(args, "record_option", None)  # either form, checked first
    samples_out = Path(args.out).with_name(Path(args.out).stem + ".posterior.csv")
    rounds_kept = Path(args.out).with_name(Path(args.out).stem + ".rounds.npz")
    _guard_outputs(args, [("--out", args.out), ("--out (its samples)", str(samples_out)),
                          ("--out (its finished rounds)", str(rounds_kept)),
                          ("--out (its finished rounds)", str(rayleigh_checkpoint(rounds_kept))),
                          ("--json", args.json), ("--posterior", args.posterior),
                          ("--report/", args.report)], CALIBRATE_FILES, netcdf=("--posterior",))
    # (--simulations-per-round's floor depends on the parameters: checked below)
    for flag, value, low in (("--max-rounds", args.max_rounds, 1), ("--seed", args.seed, 0)):
        check(value >= low, flag, value, f"be an integer >= {low}")
    check(1 <= args.jobs <= 1024, "--jobs", args.jobs, "be an integer in [1, 1024]")
    check(args.simulations_per_round <= MAX_SIMULATIONS_PER_ROUND, "--simulations-per-round",
          args.simulations_per_round, f"be <= {MAX_SIMULATIONS_PER_ROUND:g}")
    structure = tuple(k.strip() for k in args.structure.split(",") if k.strip())
    names_given = args.structure.split(",")
    check(args.structure.strip() == "" or all(k.strip() for k in names_given), "--structure",
          args.structure, "be a comma-separated list of names, none empty")
    if structure == ("none",):  # the config's structure, and no second calibration either
        structure = ()
    twice = sorted({k for k in structure if structure.count(k) > 1})
    if twice:
        raise StickslipError(f"--structure {args.structure}: names {', '.join(twice)} more than "
                             "once; give each unknown once")
    from stickslip.config.parse import load_config
    from stickslip.identify.calibration import STRUCTURE, check_simulations_per_round, parameter_names

    if all(k in STRUCTURE for k in structure):  # (an unknown name: Calibration names it)
        check_simulations_per_round(args.simulations_per_round,
                                    len(parameter_names(load_config(args.config), structure)),
                                    "--simulations-per-round")
    try:  # the finished rounds are kept beside --out from the first round on
        rounds_kept.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise StickslipError(f"--out {args.out}: cannot make its folder ({err.strerror or err})") from None
    return structure, rounds_kept


def _warn_if_top_speeds_differ(record, config, given, verb: str = "calibrate") -> None:
    """calibrate's simulations run at the config's top speed, diagnose's at the record's: said
    where the two differ."""
    from stickslip.cycles.segmentation import reference_speed

    try:
        measured = reference_speed(record)
    except StickslipError:
        if given is None:
            raise
        measured = given  # the record's own is not > 0; the one given is used
    omega = config.operation.top_speed
    used = "the config's (set --top-speed or [operation] top_speed)" if verb == "calibrate" else \
        "the record's (or --top-speed); [operation] top_speed is not used"
    if abs(measured - omega) > 0.05 * omega:
        print(f"stickslip {verb}: warning: the record's top speed {measured:.4g} rad/s differs "
              f"from the config's {omega:.4g} rad/s by more than 5 %; the simulations use {used}",
              file=sys.stderr)


def cmd_calibrate(args) -> None:
    from stickslip.identify.calibration import Calibration
    from stickslip.config.parse import load_config
    from stickslip.config.write import replace

    structure, rounds_kept = _calibrate_arguments(args)
    record = _record(args)
    from stickslip.identify.calibration_result import TRANSIENT

    config = _drive_from_record(load_config(args.config), args, record, TRANSIENT)
    if args.top_speed is not None:
        config = replace(config, operation={"top_speed": args.top_speed})
    if config.uncertainty:
        print(f"stickslip calibrate: note: the config's [uncertainty] tables "
              f"({', '.join(config.uncertainty)}) are not used: the law's parameters and the "
              "torque fluctuation are calibrated, their [bit] values centre the prior",
              file=sys.stderr)
    _warn_if_top_speeds_differ(record, config, args.top_speed)
    _check_time_grid(config, grid=False)  # its runs take the record's length and rate
    _note_modes(config, "calibrate")
    cal = _fit(config, args, record, structure, rounds_kept)
    model, samples = cal.write_model(args.out)
    summary = {**cal.summary(), "record": str(args.record), "model": str(model),
               "posterior_samples": str(samples)}
    _write_json(args.json, summary)
    if args.posterior:
        _to_netcdf(cal.posterior_dataset(), args.posterior)
    if args.report:
        from stickslip.identify.calibration_report import write_report

        write_report(cal, record, args.report)
    for fit in cal.fits_:  # every output written: the rounds are no longer needed
        fit.forget_checkpoint()
    _calibration_warnings(summary)
    from stickslip.identify.calibration_result import posterior_line

    print(f"posterior (median [95 %]): {posterior_line(summary)}; predictive check {summary['predictive_consistent']} "
          f"consistent; {summary['simulations']} simulations in {summary['wall_time_s']:.0f} s; "
          f"wrote {model}, {samples}, {args.json}" + (f", {args.report}" if args.report else ""))


CALIBRATION_FLAGS = {"structure": "--structure", "simulations_per_round": "--simulations-per-round",
                     "max_rounds": "--max-rounds", "n_jobs": "--jobs", "seed": "--seed"}


def _fit(config, args, record, structure, rounds_kept):
    """The calibration of ``record`` (identify/damping_retry.py: with Rayleigh damping too, the
    better kept or both pooled), its finished rounds kept beside ``rounds_kept``."""
    from stickslip.identify.damping_retry import calibrate, rayleigh_checkpoint

    try:
        return calibrate(config, record, structure=structure,
                         retry=args.structure.strip() != "none",
                         note=lambda text: print(f"stickslip calibrate: note: {text}", file=sys.stderr),
                         n_jobs=args.jobs, seed=args.seed,
                         simulations_per_round=args.simulations_per_round,
                         max_rounds=args.max_rounds, progress=not args.quiet,
                         checkpoint=rounds_kept)
    except StickslipError as err:  # Calibration names its argument; the command line, its flag
        for argument, flag in CALIBRATION_FLAGS.items():
            if str(err).startswith(argument + " "):
                raise StickslipError(flag + str(err)[len(argument):]) from None
        raise
    except KeyboardInterrupt:
        kept = [str(path) for path in (rounds_kept, rayleigh_checkpoint(rounds_kept)) if path.is_file()]
        if kept:
            print(f"stickslip calibrate: the finished rounds are kept in {' and '.join(kept)}; the "
                  "same command resumes from them", file=sys.stderr)
        raise


def _calibration_warnings(summary: dict) -> None:
    """What a calibration's summary says that its one-line result does not: rounds that did not
    settle, and indicators of the record that its own posterior predictive does not hold."""
    from stickslip.identify.calibration import SETTLED_SHIFT_SD
    from stickslip.identify.damping_retry import misses_own_record

    rounds = summary.get("rounds") or [{}]
    retry = summary.get("damping_retry") or {}
    # pooled dampings: each one's last round (the rounds are tagged), the unsettled ones named
    last = {d: [r for r in rounds if r.get("damping") == d][-1]
            for d in dict.fromkeys(r.get("damping") for r in rounds)}
    unsettled = [k for k, v in retry.get("settled", {}).items() if not v] or list(last)
    if not summary.get("settled", True):
        which = "" if None in last else " with " + " and with ".join(
            {"config": "the config's damping", "rayleigh": "Rayleigh damping"}[k] for k in unsettled)
        shift = " and ".join(f"{last[k].get('mean_shift_sd', float('nan')):.2g}" for k in unsettled)
        kept = " and ".join(str(retry.get("pooled_rounds", {}).get(k, summary.get("pooled_rounds")))
                            for k in unsettled)
        print(f"stickslip calibrate: note: the rounds{which} did not settle (the last moved the posterior "
              f"mean by {shift} posterior sd; settled is below {SETTLED_SHIFT_SD:g}): the posterior "
              f"pools the last {kept} rounds' draws, which widens it by where the emulator's "
              "posterior lies", file=sys.stderr)
    for name, bound in _posteriors_at_prior_bounds(summary).items():
        print(f"stickslip calibrate: note: {name}'s posterior reaches its prior's {bound}: the record "
              f"may lie beyond it, and its interval cannot hold a value outside the prior's range",
              file=sys.stderr)
    missed = [row for row in summary.get("predictive_check", []) if row.get("verdict") != "consistent"]
    outside = [f"{row['indicator']} (percentile " + (f"{row['percentile']:.1f})" if isinstance(
        row.get("percentile"), (int, float)) else "not available)") for row in missed]
    if outside:
        adjusted = list(dict.fromkeys(k for r in last.values() for k in r.get("variance_adjusted") or []))
        chance = not misses_own_record(summary)
        print(f"stickslip calibrate: warning: the calibrated model does not hold its own record's "
              f"{', '.join(outside)} in its 95 % predictive band"
              + (f" (summaries it could not reach: {', '.join(adjusted)})" if adjusted else "")
              + (": that may be chance (one of ten indicators outside its band happens on up to "
                 "40 % of a right model's records) or a gap of the model" if chance else
                 ": the model lacks something the record has")
              + ". MODEL.toml carries the gaps as "
              "[discrepancy], so that report's bands for new records hold them; the model's own "
              "bands will not (stickslip diagnose names catalogued effects; --structure "
              "calibrates the string's stiffness, inertia or damping, --structure rayleigh every "
              "mode's damping, which sets the period, the stick fraction and the torque range on "
              "long strings)", file=sys.stderr)


PRIOR_EDGE = 0.02  # a posterior quantile this close to its prior's bound (share of the box) reaches it


def _posteriors_at_prior_bounds(summary: dict) -> dict:
    """``{parameter: "bound 0.01"}`` where a posterior's 2.5 % or 97.5 % quantile lies within
    PRIOR_EDGE of its prior's bound (in the prior's own scale: log for a log-uniform)."""
    out = {}
    for name, post in summary.get("posterior", {}).items():
        box = summary.get("prior", {}).get(name)
        if not box:
            continue
        scale = (lambda v: math.log(abs(v))) if box["law"].startswith("log") else float
        try:
            bounds = (box["lower"], box["upper"])
            a, b = (scale(v) for v in bounds)
            quantiles = [scale(post["q025"]), scale(post["q975"])]
        except (TypeError, ValueError, KeyError):
            continue
        width = abs(b - a)
        if not (math.isfinite(width) and width > 0):
            continue
        for bound, edge in zip(bounds, (a, b)):
            if min(abs(q - edge) for q in quantiles) <= PRIOR_EDGE * width:
                out[name] = f"bound {bound:.4g}"
    return out


def cmd_demo(args) -> None:
    from stickslip.demo import run

    _guard_outputs(args, [("--out/", args.out)])
    check(args.samples >= 1, "--samples", args.samples, "be an integer >= 1")
    check(args.jobs >= 1, "--jobs", args.jobs, "be an integer >= 1")
    _finite("--duration", args.duration, lambda v: v > 0, "be a finite number > 0 s")
    run(args.out, samples=args.samples, jobs=args.jobs, duration=args.duration)


def _existing(folder, patterns) -> list:
    """Files matching ``patterns`` already in ``folder`` (outputs about to be replaced)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted({p for pattern in patterns for p in folder.glob(pattern) if p.is_file()})


def _record_options(p, option: bool = False) -> None:
    """The record argument and options; with ``option`` the record may also be given as
    ``--record RECORD`` (the fixed interface of ``report``)."""
    help_text = "measured record: CSV (time,bit_speed,bit_torque[,top_speed][,wob]), netCDF or MAT"
    if option:
        p.add_argument("record", nargs="?", help=help_text + " (or --record)")
        p.add_argument("--record", dest="record_option", metavar="RECORD", help=help_text)
    else:
        p.add_argument("record", help=help_text)
    p.add_argument("--map", action="append", metavar="NAME=COLUMN",
                   help="read record NAME from file COLUMN (repeatable), e.g. "
                        "--map time=Time_Sample_175_complete")
    p.add_argument("--speed-unit", default="rad/s", choices=["rad/s", "rpm", "hz"], type=str.lower,
                   help="unit of the speed columns in the file (default rad/s)")
    p.add_argument("--start", type=float, help="keep time >= START, s")
    p.add_argument("--end", type=float, help="keep time <= END, s")
    p.add_argument("--nan", default="error", choices=["error", "drop", "interpolate"],
                   help="NaN/inf: an error (default), drop rows, or interpolate gaps <= 5 samples")
    p.add_argument("--resample", action="store_true",
                   help="interpolate a non-uniformly sampled record onto a uniform grid (a "
                        "hole of more than 5 missing samples is refused, never filled)")
    p.add_argument("--clean", action="store_true",
                   help="replace detected glitches by interpolation (recorded in the output)")
    p.add_argument("--top-speed", type=float,
                   help="top speed Omega, rad/s (default: from top_speed or the mean bit speed)")
    p.add_argument("--stick-level", type=float, default=0.05,
                   help="stick below this fraction of Omega (default 0.05)")
    p.add_argument("--slip-level", type=float, default=0.25,
                   help="slip again above this fraction of Omega (default 0.25)")


class _OneLineErrors(argparse.ArgumentParser):
    """Usage errors on one line (the usage block stays behind --help), exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineErrors(prog="stickslip", description=__doc__)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser("modes", help="natural frequencies of the config's drillstring")
    p.add_argument("config", help="TOML config (DESIGN.md section 5)")
    p.add_argument("--json", required=True, help="output JSON: {'frequencies_hz': [...], ...}" + REPLACED)
    p.set_defaults(run=cmd_modes)

    p = sub.add_parser("simulate", help="one deterministic run of the config -> netCDF")
    p.add_argument("config", help="TOML config")
    p.add_argument("--out", required=True, help="output netCDF (bit_speed, bit_torque, ...); a "
                   "name ending in .csv writes a record CSV (time, bit_speed, bit_torque, top_speed, "
                   "top_torque) instead" + REPLACED)
    p.add_argument("--duration", type=float, help="override [simulation] duration, s")
    p.add_argument("--dt", type=float, help="override [simulation] dt, s")
    p.set_defaults(run=cmd_simulate)

    p = sub.add_parser("campaign", help="Monte Carlo campaign -> zarr store (rerun = resume)")
    p.add_argument("config", help="TOML config with [uncertainty.<param>] tables")
    p.add_argument("--samples", type=int, required=True, help="number of realizations")
    p.add_argument("--jobs", type=int, default=2, help="parallel jobs (default 2)")
    p.add_argument("--seed", type=int, required=True, help="seed of the realizations' SeedSequence")
    p.add_argument("--out", required=True, help="store directory (zarr); rerun to resume; locked "
                                                "while a command runs on it (a second is refused)")
    p.add_argument("--batch-size", type=int, help="realizations per task (default 64 with the C "
                   "kernel; with the NumPy kernel the jobs' shares, up to 1024)")
    p.add_argument("--backend", default="auto",
                   choices=BACKENDS,
                   help="joblib backend (default auto: workers forked from this process on Linux, "
                        "else loky); dask starts a local cluster unless --scheduler")
    p.add_argument("--scheduler", help="dask scheduler address (with --backend dask)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_campaign)

    p = sub.add_parser("report", help="comparison report of a campaign against a record (HTML)")
    _record_options(p, option=True)
    p.add_argument("--campaign", required=True, help="campaign store (from stickslip campaign); "
                                                     "refused if damaged or in use")
    p.add_argument("--out", required=True, help="output folder (made if missing): its index.html, "
                                                "PNG figures and comparison.json are replaced if "
                                                "they exist; other files are left alone")
    p.add_argument("--no-discrepancy", action="store_true",
                   help="compare with the model's own bands, without the [discrepancy] that "
                        "calibrate measured on its record (default: a new record's bands)")
    p.set_defaults(run=cmd_report)

    p = sub.add_parser("diagnose", help="find the physical effect the model lacks, add it, "
                                        "show the gap shrink")
    _record_options(p)
    p.add_argument("--config", required=True, help="TOML config: the drillstring (its [bit] law is "
                                                   "identified from the record)")
    p.add_argument("--json", required=True, help="output JSON: {'missing_effect': ..., 'gap_before': ...}" + REPLACED)
    p.add_argument("--report", help="output folder (made if missing): figures, diagnosis.json, "
                                    "augmented.toml; those are replaced if they exist, other "
                                    "files are left alone")
    p.add_argument("--baseline", default="reversible", choices=["reversible", "hysteretic"])
    p.set_defaults(run=cmd_diagnose)

    p = sub.add_parser("calibrate", help="simulation-based calibration of the stochastic bit "
                                         "model on a record -> MODEL.toml (posterior predictive)")
    _record_options(p)
    p.add_argument("--config", required=True, help="TOML config: drillstring, operation and law "
                                                   "family; its [bit] values centre the prior")
    p.add_argument("--out", required=True, help="output MODEL.toml (and MODEL.posterior.csv "
                                                "beside it, replaced if present); run it with "
                                                "`stickslip campaign`")
    p.add_argument("--json", required=True, help="output SUMMARY.json: {'law', 'posterior', "
                                                 "'identifiability', 'simulations', ...}")
    p.add_argument("--posterior", help="output netCDF of the posterior draws")
    p.add_argument("--report", help="output folder: index.html with the posterior and the "
                                    "predictive check (files of the same names are replaced)")
    p.add_argument("--jobs", type=int, default=2, help="parallel jobs (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--simulations-per-round", type=int, default=384,
                   help="simulated records per round (default 384)")
    p.add_argument("--max-rounds", type=int, default=6, help="at most this many rounds (default 6)")
    p.add_argument("--structure", default="",
                   help="structural unknowns calibrated with the law, comma-separated: stiffness "
                        "(a scale on every shear modulus), inertia (on every density and the bit "
                        "inertia), damping (the first elastic mode's ratio), rayleigh (every "
                        "mode's ratio from a mass- and a stiffness-proportional damping, alpha and "
                        "beta), drive_gain (a PI top drive's kp); for a well or rig whose "
                        "geometry is not known exactly (docs/calibration.md). Without it, the model "
                        "is calibrated again with rayleigh: where the first misses its own "
                        "record, the one that holds more of it is kept; where both hold it, "
                        "their draws are pooled (with a PI drive, the first is kept); none: "
                        "the config's structure only")
    p.add_argument("--quiet", action="store_true", help="no line per round")
    p.set_defaults(run=cmd_calibrate)

    p = sub.add_parser("demo", help="the main job on the embedded defaults: calibrate the "
                                    "stochastic model on the reference record, run its "
                                    "posterior-predictive campaign, write the report")
    p.add_argument("--out", default="stickslip-demo", help="output folder (default ./stickslip-demo)")
    p.add_argument("--samples", type=int, default=200, help="realizations (default 200)")
    p.add_argument("--jobs", type=int, default=2, help="parallel jobs (default 2)")
    p.add_argument("--duration", type=float,
                   help="use the record's first DURATION seconds (default: all 300 s); the "
                        "campaign simulates as long")
    p.set_defaults(run=cmd_demo)

    p = sub.add_parser("segment", help="stick-slip cycles of a record -> JSON (and cycles netCDF)")
    _record_options(p)
    p.add_argument("--json", required=True,
                   help="output JSON: {'cycles': n, 'period_median': s, 'periods': [...], ...}"
                        + REPLACED)
    p.add_argument("--out", help="output netCDF: cycles on the cycle-time and phase grids, "
                                 "statistics across cycles" + REPLACED)
    p.add_argument("--cycle-duration", type=float,
                   help="length of the regular cycle grid, s (default: the longest cycle)")
    p.set_defaults(run=cmd_segment)

    p = sub.add_parser("identify", help="least-squares identification of a law on the slip phase")
    _record_options(p)
    p.add_argument("--law", default="hysteretic", choices=["hysteretic", "reversible"])
    p.add_argument("--a1", type=float, default=SEED_VALUES["a1"],
                   help="held Coulomb regularisation a1, s/rad (not identifiable from slip data)")
    p.add_argument("--json", required=True,
                   help="output JSON: {'law': ..., 'parameters': {'a0': ..., ...}, ...}" + REPLACED)
    p.set_defaults(run=cmd_identify)
    _add_map_verbs(sub)
    parser.verb_parsers = sub.choices  # each verb's parser, for its own errors
    return parser


# -- map and sensitivity (issue 14) ---------------------------------------------------------
def cmd_map(args) -> None:
    import numpy as np

    from stickslip.config.parse import load_config
    from stickslip.maps.figures import MAP_FILES, map_summary, write_map_report
    from stickslip.maps.grid import Grid, parse_vary
    from stickslip.maps.map import StabilityMap

    _guard_outputs(args, [("--out", args.out), ("--json", args.json), ("--report/", args.report)],
                   MAP_FILES, stores=("--out",))
    check(args.samples >= 2, "--samples", args.samples, "be an integer >= 2 (realizations a point)")
    check(args.seed >= 0, "--seed", args.seed, "be an integer >= 0 (a SeedSequence entropy)")
    check(1 <= args.jobs <= 1024, "--jobs", args.jobs, "be an integer in [1, 1024]")
    _finite("--transient", args.transient, lambda v: v >= 0, "be a finite number >= 0 s")
    axes = [parse_vary(v) for v in args.vary]
    config = load_config(args.config)
    grid = Grid(config, axes)
    durations = [a.values for a in axes if a.key == "simulation.duration"]
    length = (f"{min(map(min, durations)):g}-{max(map(max, durations)):g} s" if durations
              else f"{config.simulation.duration:g} s")
    smap = StabilityMap(config, axes, args.out, samples=args.samples, seed=args.seed,
                        n_jobs=args.jobs, backend=args.backend, transient=args.transient,
                        progress=not args.no_progress)
    smap.check_settings()
    print(f"map: {' x '.join(str(n) for n in grid.shape)} points x {args.samples} realizations "
          f"of {length} on {args.jobs} job(s)", file=sys.stderr)
    client = _dask_client(args.backend, args.jobs)
    try:
        ds = smap.run()
    finally:
        if client is not None:
            client.close()
    if args.json:
        _write_json(args.json, map_summary(ds))
    if args.report:
        write_map_report(ds, args.report)
    p = ds.probability.values
    found = f", {grid.size - ds.attrs['computed_points']} points found done" \
        if ds.attrs["computed_points"] < grid.size else ""
    undefined = int(np.sum(~np.isfinite(p)))
    shown = ("undefined at every point" if undefined == p.size else
             f"from {np.nanmin(p):.2f} to {np.nanmax(p):.2f}"
             + (f" ({undefined} point(s) undefined: no realization there could be classified)" if undefined else ""))
    print(f"map {args.out}: P(stick-slip) {shown} over "
          f"{grid.size} points ({int((ds.stability_class.values == 1).sum())} linearly unstable, "
          f"{int((ds.stability_class.values == 2).sum())} bistable{found}) in "
          f"{ds.attrs['wall_time_s']:.1f} s; open with xarray.open_zarr({str(args.out)!r})"
          + (f"; report {Path(args.report) / 'index.html'}" if args.report else ""))


def cmd_sensitivity(args) -> None:
    import numpy as np

    from stickslip.config.parse import load_config
    from stickslip.maps.figures import SENSITIVITY_FILES, write_sensitivity_report
    from stickslip.maps.sensitivity import sensitivity

    runs_kept = Path(args.out).with_name(Path(args.out).stem + ".runs.npz")
    _guard_outputs(args, [("--out", args.out), ("--out (its finished runs)", str(runs_kept)),
                          ("--report/", args.report)], SENSITIVITY_FILES, netcdf=("--out",))
    check(4 <= args.samples <= 2**24 and args.samples & (args.samples - 1) == 0, "--samples",
          args.samples, "be a power of 2 in [4, 2^24] (the Sobol' base sample)")
    check(args.seed >= 0, "--seed", args.seed, "be an integer >= 0")
    check(1 <= args.jobs <= 1024, "--jobs", args.jobs, "be an integer in [1, 1024]")
    check(args.resamples >= 10, "--resamples", args.resamples, "be an integer >= 10")
    config = load_config(args.config)
    _check_time_grid(config)
    client = _dask_client(args.backend, args.jobs)
    try:
        ds = sensitivity(config, samples=args.samples, seed=args.seed, n_jobs=args.jobs,
                         resamples=args.resamples, backend=args.backend,
                         progress=not args.no_progress, checkpoint=runs_kept)
    except KeyboardInterrupt:
        if runs_kept.is_file():
            print(f"stickslip sensitivity: the finished runs are kept in {runs_kept}; the same "
                  "command resumes from them", file=sys.stderr)
        raise
    finally:
        if client is not None:
            client.close()
    _to_netcdf(ds, args.out)
    if args.report:
        write_sensitivity_report(ds, args.report)
    runs_kept.unlink(missing_ok=True)  # every output written
    st = ds.total_order.max("indicator").values
    lead = ", ".join(f"{p} {v:.2f}" if np.isfinite(v) else f"{p} n/a"
                     for p, v in zip(ds.parameter.values, st))
    none = "" if np.isfinite(st).any() else (" (no indicator varied across the runs, or none "
                                              "could be computed: check the duration and the "
                                              "inputs' spread)")
    print(f"sensitivity {args.out}: {ds.attrs['runs']} runs in {ds.attrs['wall_time_s']:.1f} s; "
          f"largest total index per input: {lead}{none}")
    lacking = [str(k) for k in ds.indicator.values if int(ds.missing_runs.sel(indicator=k)) > 0]
    if lacking:
        print(f"stickslip sensitivity: note: {int(ds.missing_runs.max())} runs lack some indicators "
              f"({', '.join(lacking)}): a base sample with such a run is left out of those "
              f"indicators' indices ({int(ds.base_samples_used.min())} of {args.samples} kept at "
              "the fewest; base_samples_used)", file=sys.stderr)
    if args.samples < FEW_BASE_SAMPLES:
        print(f"stickslip sensitivity: note: with {args.samples} base samples the indices are "
              "rough (a total index can exceed 1 by its estimator's error): see their 95 % "
              f"bootstrap bounds (*_low, *_high), or use --samples >= {FEW_BASE_SAMPLES}",
              file=sys.stderr)


FEW_BASE_SAMPLES = 64  # sensitivity's base samples below which the indices are said to be rough


def _add_map_verbs(sub) -> None:
    p = sub.add_parser("map", help="probability of stick-slip over one or two config keys "
                                   "(a stochastic stability map) -> zarr store (rerun = resume)")
    p.add_argument("config", help="TOML config: its [uncertainty] tables are the stochastic model")
    p.add_argument("--vary", action="append", required=True, metavar="KEY=START:STOP:N",
                   help="a dotted config key (operation.top_speed, uncertainty.a0.mean, "
                        "drillstring.sections.0.length, ...) and N evenly spaced values; once "
                        "(a curve) or twice (a plane)")
    p.add_argument("--samples", type=int, required=True, help="realizations a point (>= 2)")
    p.add_argument("--jobs", type=int, default=2, help="parallel jobs (default 2)")
    p.add_argument("--seed", type=int, required=True, help="seed of the realizations (the same "
                                                           "draws at every point)")
    p.add_argument("--out", required=True, help="map store (zarr); rerun to resume; locked while "
                                                "a command runs on it")
    p.add_argument("--json", help="output JSON summary (keys, probabilities, boundary)" + REPLACED)
    p.add_argument("--report", help="output folder: index.html, PNG figures, map.json (those "
                                    "are replaced if they exist, other files are left alone)")
    p.add_argument("--transient", type=float, help="start-up left out of the regimes, s "
                                                   "(default [simulation] transient, or min(10 s, duration / 4))")
    p.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="backend (default auto: workers forked from this process on Linux)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_map)

    p = sub.add_parser("sensitivity", help="first-order and total Sobol indices of the indicators "
                                           "to each uncertain input -> netCDF")
    p.add_argument("config", help="TOML config with [uncertainty.<param>] tables (and optionally "
                                  "[uncertainty.torque_factor], ranked as one group)")
    p.add_argument("--samples", type=int, required=True,
                   help="Sobol' base samples N, a power of 2 (N (D + 2) runs for D inputs)")
    p.add_argument("--out", required=True, help="output netCDF (first_order, total_order, their "
                                                "bootstrap bounds, the design)" + REPLACED)
    p.add_argument("--report", help="output folder: index.html and sensitivity.png (replaced if "
                                    "they exist)")
    p.add_argument("--jobs", type=int, default=2, help="parallel jobs (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the design, the fluctuation "
                                                       "paths and the bootstrap (default 0)")
    p.add_argument("--resamples", type=int, default=200, help="bootstrap resamples (default 200)")
    p.add_argument("--backend", default="auto", choices=BACKENDS, help="backend (default auto)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_sensitivity)


def _one_line_warnings(verb: str):
    """A ``warnings.showwarning`` that prints each distinct user warning once, on one line."""
    seen = set()

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message).splitlines()[0] if str(message) else category.__name__
        if text not in seen:
            seen.add(text)
            print(f"stickslip {verb}: warning: {text}", file=sys.stderr)

    return show


def _sigterm(signum, frame):
    raise KeyboardInterrupt("SIGTERM")


def main(argv=None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # said by the verb's parser, which names the verb and its --help
        parser.verb_parsers[args.verb].error(f"unrecognized arguments: {' '.join(unknown)}")
    previous = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, _sigterm)  # stop as on Ctrl-C: workers killed, store resumable
    except ValueError:  # not the main thread (an embedding caller): leave signals alone
        previous = None
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warnings(args.verb)
            args.run(args)
    except KeyboardInterrupt as err:
        if args.debug:
            raise
        how = "SIGTERM" if str(err) == "SIGTERM" else "Ctrl-C (SIGINT)"
        hint = "; rerun the command to resume" if args.verb in ("campaign", "demo", "map") else ""
        print(f"stickslip {args.verb}: interrupted by {how}{hint}", file=sys.stderr)
        return 130
    except (StickslipError, OSError, WorkerDied, MemoryError) as err:
        if args.debug:
            raise
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        if isinstance(err, MemoryError):
            message = f"out of memory ({message}); use smaller inputs"
        elif isinstance(err, OSError) and err.filename and str(err.filename) not in message:
            message = f"{err.filename}: {message}"
        elif isinstance(err, OSError):  # e.g. a full disk while zarr writes: name the output
            target = getattr(args, "out", None) or getattr(args, "json", None)
            message = f"{target}: {message}" if target else message
        print(f"stickslip {args.verb}: error: {message}", file=sys.stderr)
        return 2
    except Exception as err:  # noqa: BLE001 - a bug: still one line, the traceback on --debug
        if args.debug:
            raise
        first = str(err).splitlines()[0] if str(err) else ""
        print(f"stickslip {args.verb}: internal error: {type(err).__name__}: {first} (rerun "
              "with --debug for the traceback and report it)", file=sys.stderr)
        return 3
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
