"""The calibration that ``stickslip calibrate`` and ``stickslip demo`` run: with the config's
damping ratios, and where that model misses its own record beyond chance, once more with every
mode's damping unknown (Rayleigh, ``Calibration(structure=("rayleigh",))``); the model that
holds more of the record's indicators is kept, the first on a tie (docs/calibration.md)."""

from __future__ import annotations

import sys
from pathlib import Path

CHANCE_PERCENTILES = (0.5, 99.5)  # one indicator outside its band, but within these: maybe chance


def consistent_count(summary: dict) -> int:
    """How many of its record's indicators a calibration's predictive check holds."""
    return sum(row.get("verdict") == "consistent" for row in summary.get("predictive_check", []))


def misses_own_record(summary: dict) -> bool:
    """Whether the model misses its own record beyond chance (calibrate's misfit warning's rule):
    two indicators or more outside their bands, or one far outside."""
    missed = [row for row in summary.get("predictive_check", []) if row.get("verdict") != "consistent"]
    low, high = CHANCE_PERCENTILES
    percentile = missed[0].get("percentile") if len(missed) == 1 else None
    chance = isinstance(percentile, (int, float)) and low <= percentile <= high  # None: not available
    return bool(missed) and not chance


def rayleigh_checkpoint(checkpoint):
    """Where the second calibration keeps its finished rounds (beside the first's)."""
    if checkpoint is None:
        return None
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + ".rayleigh.npz")


def _stderr_note(text: str) -> None:
    print(f"stickslip: note: {text}", file=sys.stderr)


def calibrate(config, record, *, structure: tuple = (), retry: bool = True, note=_stderr_note,
              **options):
    """``Calibration(config, structure=structure, **options).fit(record)``, and, without a
    ``structure`` and with ``retry``, the Rayleigh calibration where the first misses its own
    record beyond chance. Returns the calibration kept; its ``damping_retry_`` says what was
    tried (None when nothing was) and its ``fits_`` holds every calibration run (their
    checkpoints are theirs to forget). ``note`` is told of the retry and its outcome."""
    from stickslip.identify.calibration import (SIMULATIONS_PER_ROUND, Calibration,
                                                simulations_needed, structure_names)

    first = Calibration(config, structure=structure, **options).fit(record)
    first.damping_retry_, first.fits_ = None, (first,)
    summary = first.summary()
    if structure or not retry or not misses_own_record(summary):
        return first
    before, n = consistent_count(summary), len(summary.get("predictive_check", []))
    retry = {"structure": ["rayleigh"], "consistent_config_damping": f"{before} of {n}"}
    need = simulations_needed(len(first.names_) + len(structure_names(("rayleigh",))))
    per_round = options.get("simulations_per_round", SIMULATIONS_PER_ROUND)
    if per_round < need:
        note(f"with the config's damping ratios the model holds {before} of {n} of its own "
             f"record's indicators; the calibration with every mode's damping unknown needs "
             f"--simulations-per-round >= {need} (got {per_round}), so "
             "it is not tried: the config's damping is kept")
        first.damping_retry_ = {**retry, "kept": "config",
                                "skipped": f"simulations_per_round below {need}"}
        return first
    note(f"with the config's damping ratios the model holds {before} of {n} of its own record's "
         "indicators: calibrating again with every mode's damping unknown (--structure rayleigh; "
         "--structure none keeps the config's)")
    again = {**options, "checkpoint": rayleigh_checkpoint(options.get("checkpoint"))}
    second = Calibration(config, structure=("rayleigh",), **again).fit(record)
    after = consistent_count(second.summary())
    keep = second if after > before else first
    note(f"with Rayleigh damping it holds {after} of {n}: kept "
         + ("the Rayleigh damping" if keep is second else "the config's damping"))
    keep.damping_retry_ = {**retry, "consistent_rayleigh": f"{after} of {n}",
                           "kept": "rayleigh" if keep is second else "config"}
    keep.fits_ = (first, second)
    return keep
