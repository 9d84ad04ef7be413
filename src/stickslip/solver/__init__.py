"""Time integration of the reduced model: the scheme, the bridge to the compiled step
(``csrc/``) and its NumPy fallback."""

from stickslip.solver.scheme import integrate, simulate, stability_limit

__all__ = ["integrate", "simulate", "stability_limit"]
