"""Dotted-key overrides of a config and the grid of a map.

A key names any numeric value of a config by its dotted path: ``operation.top_speed``,
``bit.a0``, ``uncertainty.a0.mean``, ``drillstring.sections.0.length`` (list items by their
0-based index). An override goes through the config's TOML and :func:`parse_config`, so the
overridden config is checked like any config read from a file.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib

import numpy as np

from stickslip.config.parse import Config, parse_config
from stickslip.config.write import toml_value, write_config
from stickslip.errors import StickslipError

MAX_POINTS_PER_AXIS = 1000


def _dump(table: dict, prefix: str = "") -> list[str]:
    """TOML lines of a nested dict (scalars first, then sub-tables and arrays of tables)."""
    lines, later = [], []
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            later += ["", f"[{name}]"] + _dump(value, f"{name}.")
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                later += ["", f"[[{name}]]"] + _dump(item, f"{name}.")
        else:
            lines.append(f"{key} = {toml_value(value)}")
    return lines + later


def config_tree(config: Config) -> dict:
    """The config as a nested dict, every table written out (defaults included)."""
    return tomllib.loads(write_config(config))


def _walk(tree: dict, key: str):
    """(container, last part) of the dotted ``key`` in ``tree``, or a one-line error."""
    parts = key.split(".")
    node, path = tree, []
    for part in parts[:-1]:
        path.append(part)
        node = _child(node, part, ".".join(path), key)
    last = parts[-1]
    _child(node, last, key, key)
    return node, (int(last) if isinstance(node, list) else last)


def _child(node, part: str, where: str, key: str):
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise StickslipError(f"--vary {key}: {where} must be an index 0..{len(node) - 1}, got {part!r}")
        return node[int(part)]
    if not isinstance(node, dict) or part not in node:
        allowed = ", ".join(sorted(node)) if isinstance(node, dict) else "none"
        raise StickslipError(f"--vary {key}: unknown config key {where!r}; allowed here: {allowed}")
    return node[part]


def check_key(config: Config, key: str) -> None:
    """Refuse a key that does not name a numeric config value, or one that would not change
    the runs (a ``[bit]`` parameter drawn from an ``[uncertainty]`` table)."""
    if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
        raise StickslipError(f"--vary key must be a dotted config path such as "
                             f"operation.top_speed, got {key!r}")
    node, last = _walk(config_tree(config), key)
    value = node[last]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise StickslipError(f"--vary {key}: must name a numeric config value, got "
                             f"{type(value).__name__} {value!r:.40}")
    parts = key.split(".")
    if parts[0] == "bit" and parts[-1] in config.uncertainty:
        raise StickslipError(f"--vary {key}: {parts[-1]} is drawn from [uncertainty.{parts[-1]}], "
                             f"so {key} does not enter the runs; vary uncertainty.{parts[-1]}.mean")


def override(config: Config, values: dict) -> Config:
    """A copy of ``config`` with the dotted keys of ``values`` set (checked as a config)."""
    tree = config_tree(config)
    for key, value in values.items():
        node, last = _walk(tree, key)
        old = node[last]
        if isinstance(old, int) and not isinstance(old, bool):
            if float(value) != round(float(value)):
                raise StickslipError(f"--vary {key}: must take integer values (the config's "
                                     f"{key} is an integer), got {value:g}")
            node[last] = int(round(float(value)))
        else:
            node[last] = float(value)
    header = "; ".join(f"{k} = {v:.10g}" for k, v in values.items())
    text = f"# map point: {header}\n" + "\n".join(_dump(tree)) + "\n"
    try:
        return parse_config(text, config.source)
    except StickslipError as err:
        raise StickslipError(f"map point {header}: {err}") from None


@dataclasses.dataclass(frozen=True)
class Axis:
    """One varied key and its values."""

    key: str
    values: tuple[float, ...]

    @property
    def name(self) -> str:
        """The dimension name: the key's last part (``top_speed``; ``length`` for
        ``drillstring.sections.0.length``)."""
        return self.key.split(".")[-1]


def parse_vary(text: str) -> Axis:
    """``KEY=START:STOP:N`` -> an :class:`Axis` of N evenly spaced values (N >= 2)."""
    if not isinstance(text, str) or "=" not in text:
        raise StickslipError(f"--vary must be KEY=START:STOP:N (e.g. operation.top_speed=5:30:21),"
                             f" got {text!r}")
    key, spec = (s.strip() for s in text.split("=", 1))
    parts = spec.split(":")
    if len(parts) != 3:
        raise StickslipError(f"--vary {key}: must be START:STOP:N (three numbers), got {spec!r}")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise StickslipError(f"--vary {key}: START and STOP must be numbers, got {spec!r}") from None
    if not (math.isfinite(start) and math.isfinite(stop)) or start == stop:
        raise StickslipError(f"--vary {key}: START and STOP must be finite and differ, got {spec!r}")
    try:
        n = int(parts[2])
    except ValueError:
        raise StickslipError(f"--vary {key}: N must be an integer >= 2, got {parts[2]!r}") from None
    if not 2 <= n <= MAX_POINTS_PER_AXIS:
        raise StickslipError(f"--vary {key}: N must be an integer in [2, {MAX_POINTS_PER_AXIS}], got {n}")
    return Axis(key, tuple(float(v) for v in np.linspace(start, stop, n)))


class Grid:
    """The points of a map: the product of one or two axes (the first varies slowest)."""

    def __init__(self, config: Config, axes):
        axes = [parse_vary(a) if isinstance(a, str) else a for a in axes]
        if not 1 <= len(axes) <= 2:
            raise StickslipError(f"--vary must be given once or twice (a curve or a plane), got "
                                 f"{len(axes)} times")
        names = [a.name for a in axes]
        if len(set(a.key for a in axes)) != len(axes) or len(set(names)) != len(names):
            raise StickslipError(f"--vary keys must differ in their last part (the map's "
                                 f"dimension names), got {', '.join(a.key for a in axes)}")
        for axis in axes:
            check_key(config, axis.key)
        self.config = config
        self.axes = tuple(axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def point_values(self, index: int) -> dict[str, float]:
        """``{key: value}`` of the ``index``-th point (C order)."""
        where = np.unravel_index(index, self.shape)
        return {a.key: a.values[i] for a, i in zip(self.axes, where)}

    def point_config(self, index: int) -> Config:
        return override(self.config, self.point_values(index))

    def points(self):
        return itertools.product(*(a.values for a in self.axes))
