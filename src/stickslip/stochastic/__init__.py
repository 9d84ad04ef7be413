"""Random processes and samplers (importable by other codes).

Every sampler takes ``rng=`` (a ``numpy.random.Generator`` or a seed), converted once with
``numpy.random.default_rng``; none touches NumPy's global state.
"""

from .processes import LognormalFactor, OrnsteinUhlenbeck

__all__ = ["OrnsteinUhlenbeck", "LognormalFactor"]
