"""Bit-rock interaction laws: objects with a vectorised ``torque(speed, acceleration)``.

Laws compose: an effect wraps a law (``Hysteresis(ReversibleLaw(...), g1=..., g2=...)``).
Parameters may be arrays over realizations; they broadcast against speed and acceleration.
"""

from stickslip.model.bitrock.laws import (BitRockLaw, Hysteresis, ReversibleLaw, hysteresis_factor,
                                          hysteretic_law, law_from_parameters,
                                          linear_hysteresis_factor, reversible_torque)

__all__ = ["BitRockLaw", "ReversibleLaw", "Hysteresis", "hysteretic_law", "law_from_parameters",
           "reversible_torque", "hysteresis_factor", "linear_hysteresis_factor"]
