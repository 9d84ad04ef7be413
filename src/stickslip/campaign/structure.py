"""The structural uncertainty of a campaign: what a batch draws and what the store keeps.

A config with a structural ``[uncertainty]`` table (``shear_modulus``, ``density``,
``outer_diameter`` fields, ``matrices``, ``damping_ratios``; see
:mod:`stickslip.model.random_structure`) gives each realization its own modal model, drawn
from its own generator (:func:`stickslip.model.random_structure.structure_rng`). The store
then holds, chunked by batch like the series:

- each field over (realization, x), named after the property, ``x`` the element mid-depths
  (m from the top);
- ``natural_frequency`` (Hz) and ``damping_ratio`` over (realization, mode).

With every dispersion 0 the realizations share the nominal model (the kernel's shared path:
today's bits), and the store still holds the (constant) fields and the nominal frequencies.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from stickslip.config.parse import parse_config
from stickslip.model.random_structure import FIELD_ATTRS, FIELD_PROPERTIES, STRUCTURE_TABLES, structure_of

MODAL_VARIABLES = {
    "natural_frequency": {"units": "Hz", "long_name": "natural frequency of the realization's mode"},
    "damping_ratio": {"units": "1", "long_name": "modal damping ratio of the realization's mode"},
}
# the store entries structural uncertainty may add (a rerun may wipe them) and check
STRUCTURE_ENTRIES = ("x", "mode", *MODAL_VARIABLES, *FIELD_PROPERTIES)
__all__ = ["STRUCTURE_ENTRIES", "STRUCTURE_TABLES", "create_arrays", "draw", "structure_for"]


@lru_cache(maxsize=4)
def structure_for(config_text: str, source: str):
    """The :class:`stickslip.model.random_structure.Structure` of a config text (cached per
    process, like the campaign's prepared model), or None."""
    return structure_of(parse_config(config_text, source))


def stored_names(structure) -> tuple[str, ...]:
    """The per-realization arrays a store holds for ``structure``."""
    if structure is None:
        return ()
    return (*structure.nominal_fields, *MODAL_VARIABLES)


def create_arrays(array, structure, n: int, batch_size: int) -> None:
    """Make the structural arrays of a new store with ``array(name, shape, dims, dtype, attrs,
    fill, chunks)`` (the campaign's own maker)."""
    if structure is None:
        return
    chunk = min(batch_size, n)
    m, n_el = structure.modes, structure.x.size
    array("x", (n_el,), ("x",), "float64",
          {"units": "m", "long_name": "element mid-depth from the top"}, 0.0)[:] = structure.x
    array("mode", (m,), ("mode",), "int32", {"long_name": "mode number"}, 0)[:] = np.arange(1, m + 1)
    for name in structure.nominal_fields:
        array(name, (n, n_el), ("realization", "x"), "float64", FIELD_ATTRS[name], np.nan,
              (chunk, n_el))
    for name, attrs in MODAL_VARIABLES.items():
        array(name, (n, m), ("realization", "mode"), "float64", attrs, np.nan, (chunk, m))


def draw(structure, seed: int, start: int, stop: int) -> dict | None:
    """Realizations ``start..stop-1``'s structure: ``batch`` (None when nothing is random: the
    shared nominal model), ``values`` (the stored arrays), ``valid``."""
    if structure is None:
        return None
    drawn = structure.sample(seed, start, stop)
    values = {**drawn["fields"], "natural_frequency": drawn["natural_frequency"],
              "damping_ratio": drawn["damping_ratio"]}
    if not structure.active:  # the nominal model: its own frequencies, exactly
        n = stop - start
        values["natural_frequency"] = np.broadcast_to(structure.nominal_model.frequencies_hz,
                                                      (n, structure.modes)).copy()
        values["damping_ratio"] = np.broadcast_to(structure.nominal_model.damping_ratio,
                                                  (n, structure.modes)).copy()
    return {"batch": drawn["batch"] if structure.active else None, "values": values,
            "valid": drawn["valid"]}
