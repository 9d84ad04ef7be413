"""Stochastic stability maps and global sensitivity (``stickslip map``, ``stickslip sensitivity``)."""

from stickslip.maps.grid import Axis, Grid, override, parse_vary
from stickslip.maps.map import StabilityMap, open_map, stability_map, wilson_interval
from stickslip.maps.sensitivity import sensitivity, sobol_indices
from stickslip.maps.stability import linear_stability, mean_config

__all__ = ["Axis", "Grid", "override", "parse_vary", "StabilityMap", "open_map", "stability_map",
           "wilson_interval", "sensitivity", "sobol_indices", "linear_stability", "mean_config"]
