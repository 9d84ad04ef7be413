"""Stick-slip cycles of a record: phases, segmentation, sliding-window averages, indicators."""

from stickslip.cycles.segmentation import Segmentation, cycle_grids, segment, sliding_window_average

__all__ = ["Segmentation", "cycle_grids", "segment", "sliding_window_average"]
