"""The units a netCDF record states for its variables (their ``units`` attribute): converted to
SI where known, refused where not, so that a file in kN m or ms is not read as N m or s."""

from __future__ import annotations

import math

from stickslip.errors import StickslipError

NETCDF_SUFFIXES = (".nc", ".nc4", ".cdf", ".netcdf")
FT_LBF = 1.3558179483314004  # N m
LBF = 4.4482216152605  # N

# record column -> {normalised unit: factor to SI}; the first entry is the SI unit
UNITS = {
    "time": {"s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0, "ms": 1e-3, "msec": 1e-3,
             "secs": 1.0, "millisecond": 1e-3, "milliseconds": 1e-3, "us": 1e-6, "µs": 1e-6,
             "min": 60.0, "minute": 60.0, "minutes": 60.0, "h": 3600.0, "hr": 3600.0,
             "hour": 3600.0, "hours": 3600.0},
    "speed": {"rad/s": 1.0, "rads1": 1.0, "rad/sec": 1.0, "radian/s": 1.0, "radians/s": 1.0,
              "radian/second": 1.0, "radians/second": 1.0, "s1": 1.0, "1/s": 1.0,
              "rpm": 2 * math.pi / 60, "rev/min": 2 * math.pi / 60, "r/min": 2 * math.pi / 60,
              "revolutions/minute": 2 * math.pi / 60, "min1": 2 * math.pi / 60,
              "1/min": 2 * math.pi / 60, "u/min": 2 * math.pi / 60, "rad/second": 1.0,
              "radians/sec": 1.0, "radian/sec": 1.0, "deg/sec": math.pi / 180,
              "hz": 2 * math.pi, "rev/s": 2 * math.pi, "rps": 2 * math.pi,
              "deg/s": math.pi / 180, "degs1": math.pi / 180, "degree/s": math.pi / 180,
              "degrees/s": math.pi / 180, "°/s": math.pi / 180},
    "torque": {"nm": 1.0, "newtonmeter": 1.0, "newtonmetre": 1.0,
               "newtonmeters": 1.0, "newtonmetres": 1.0, "knm": 1e3,
               "ftlbf": FT_LBF, "lbfft": FT_LBF, "ftlb": FT_LBF, "lbft": FT_LBF,
               "ftlbs": FT_LBF, "kftlbs": 1e3 * FT_LBF, "danm": 10.0,
               "kftlbf": 1e3 * FT_LBF, "kftlb": 1e3 * FT_LBF, "klbfft": 1e3 * FT_LBF},
    "force": {"n": 1.0, "newton": 1.0, "newtons": 1.0, "kn": 1e3, "dan": 10.0, "lbf": LBF,
              "klbf": 1e3 * LBF, "klb": 1e3 * LBF, "t": 9806.65, "tf": 9806.65, "tonne": 9806.65,
              "kip": 1e3 * LBF, "kips": 1e3 * LBF},
}
SHOWN = {"time": ("s", "s, ms, us, min, h"), "speed": ("rad/s", "rad/s, rpm, Hz (rev/s), deg/s"),
         "torque": ("N m", "N m, kN m, ft lbf, kft lbf"), "force": ("N", "N, kN, lbf, klbf")}
KIND = {"time": "time", "bit_speed": "speed", "top_speed": "speed", "bit_torque": "torque",
        "wob": "force"}


def normalised(unit: str) -> str:
    """``"kN m"``, ``"kN.m"``, ``"kN*m"`` -> ``"knm"``; ``"rad s-1"`` -> ``"rads1"``."""
    text = unit.strip().lower()
    for mark in (" ", ".", "*", "·", "^", "-", "_", "⋅"):
        text = text.replace(mark, "")
    return text


def known_factor(column: str, unit: str) -> float | None:
    """The factor from ``unit`` to the column's SI unit, None where unknown."""
    return UNITS[KIND[column]].get(normalised(unit))


def unknown_unit(path, column: str, source: str, unit: str) -> StickslipError:
    """The one-line refusal of a variable's stated ``unit`` that :func:`known_factor` lacks."""
    si, known = SHOWN[KIND[column]]
    return StickslipError(f"{path}: variable {source!r} states units {unit!r}, which stickslip "
                          f"does not convert to {column}'s SI unit {si} (it knows {known}); "
                          "convert the variable or remove its units attribute")
