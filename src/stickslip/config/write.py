"""Config -> TOML: the one writer of configs (``parse_config(write_config(c))`` equals ``c``)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from stickslip.config.parse import check_whole
from stickslip.errors import StickslipError
from stickslip.model.bitrock.effects import configurable

TABLE_ORDER = ("model", "operation", "bit", "simulation")


def toml_value(v) -> str:
    """A TOML literal of a str, bool, int, float or list of those (floats round-trip exactly)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            raise ValueError(f"config values must be finite, got {v!r}")
        return repr(float(v))
    return str(int(v))


def _inline(values: dict) -> str:
    return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in values.items()) + "}"


def _table(name: str, values: dict) -> list[str]:
    return [f"[{name}]"] + [f"{k} = {toml_value(v)}" for k, v in values.items()]


def write_config(config, header: str = "") -> str:
    """The TOML text of ``config`` (a :class:`stickslip.config.parse.Config`), every table written
    out in full, so that the text alone defines the run."""
    ds = config.drillstring
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    lines += ["[drillstring]", f"density = {toml_value(float(ds.density))}",
              f"shear_modulus = {toml_value(float(ds.shear_modulus))}"]
    if ds.bit_inertia:
        lines.append(f"bit_inertia = {toml_value(float(ds.bit_inertia))}")
    for sec in ds.sections:
        lines += ["", "[[drillstring.sections]]", f"name = {toml_value(sec.name)}",
                  f"length = {toml_value(float(sec.length))}",
                  f"outer_diameter = {toml_value(float(sec.outer_diameter))}",
                  f"inner_diameter = {toml_value(float(sec.inner_diameter))}"]
        lines += [f"{key} = {toml_value(float(getattr(sec, key)))}"
                  for key in ("shear_modulus", "density") if getattr(sec, key) is not None]
    for name in TABLE_ORDER:
        settings = getattr(config, name)
        values = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)
                  if getattr(settings, f.name) is not None}  # an unset optional key
        values.update({p: float(v) for p, v in config.effects.items()
                       if configurable()[p].table == name})
        if "damping_ratios" in values:
            values["damping_ratios"] = [float(x) for x in values["damping_ratios"]]
        lines += [""] + _table(name, values)
    drive = config.top_drive.written()
    if drive.get("record"):  # the record as an absolute path: the text may be written elsewhere
        from stickslip.config.parse import posterior_path

        drive["record"] = str(posterior_path({"samples": drive["record"]}, config.source))
    if drive:
        lines += ["", "[top_drive]"] + [f"{k} = {_inline(v) if isinstance(v, dict) else toml_value(v)}"
                                        for k, v in drive.items()]
    if config.sensor.written():
        lines += [""] + _table("sensor", config.sensor.written())
    for name, spec in config.uncertainty.items():
        lines += [""] + _table(f"uncertainty.{name}", spec)
    if config.discrepancy:
        lines += ["", "# the calibration record's indicators minus the model's predictive medians",
                  "[discrepancy]"] + [f"{k} = {toml_value(v)}" for k, v in config.discrepancy.items()]
    return "\n".join(lines) + "\n"


# what makes the model and its predictive distribution, which a [discrepancy] was measured on
MODEL_TABLES = ("bit", "effects", "drillstring", "model", "top_drive", "uncertainty")


def replace(config, **tables):
    """A copy of ``config`` with whole settings replaced, e.g. ``bit=BitSettings(...)``, or
    fields of one table changed, e.g. ``simulation={"duration": 310.0}``; ``effects`` changes
    the values of the effect keys it names. The copy's ``text`` is its own TOML (what a
    campaign's workers and a calibration's simulations parse), not the original's. A change
    of the model (any of MODEL_TABLES, effects in any table) drops its ``[discrepancy]``
    unless it gives a new one."""
    changes, effects = {}, dict(config.effects)
    for name, value in tables.items():
        if name == "discrepancy":
            from stickslip.config.parse import discrepancy_table

            value = discrepancy_table(dict(value), config.source)
        if name == "effects":
            effects.update(_effect_values(config.source, value, None))
            continue
        if isinstance(value, dict) and name not in ("uncertainty", "discrepancy"):
            settings = getattr(config, name)
            own = {k for k, e in configurable().items() if e.table == name}
            effects.update(_effect_values(config.source, {k: v for k, v in value.items() if k in own},
                                          name))
            value = {k: v for k, v in value.items() if k not in own}
            unknown = sorted(set(value) - {f.name for f in dataclasses.fields(settings)})
            if unknown:
                raise StickslipError(f"{config.source}: [{name}] has no key {unknown[0]!r}")
            try:
                value = dataclasses.replace(settings, **value)
            except StickslipError as err:
                raise StickslipError(f"{config.source}: [{name}] {err}") from None
        changes[name] = value
    copy = dataclasses.replace(config, **changes, effects=effects)
    if "discrepancy" not in tables and any(getattr(copy, t) != getattr(config, t) for t in MODEL_TABLES):
        copy = dataclasses.replace(copy, discrepancy={})  # measured on the old model, not this one
    check_whole(copy)
    return dataclasses.replace(copy, text=write_config(copy))


def _effect_values(source: str, values: dict, table: str | None) -> dict:
    """``values`` of effect keys checked as the config's parser checks them (``table``: the
    table they were given in; None: given as ``effects=``)."""
    known = configurable()
    out = {}
    for key, value in values.items():
        if key not in known:
            raise StickslipError(f"{source}: effects has no key {key!r}; allowed: "
                                 + ", ".join(sorted(known)))
        where = f"[{table or known[key].table}]"
        try:
            out[key] = known[key].check(value)
        except StickslipError as err:
            raise StickslipError(f"{source}: {where} {err}") from None
    return out
