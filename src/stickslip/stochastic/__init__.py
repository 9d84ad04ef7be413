"""Random variables, processes and fields, and samplers of stochastic bit models.

Everything here is importable by other codes. Every sampler takes ``rng=`` (a
``numpy.random.Generator`` or a seed), converted once with ``numpy.random.default_rng``;
none touches NumPy's global state.

>>> from stickslip.stochastic import Gamma, StochasticBitModel
>>> model = StochasticBitModel(law="hysteretic", parameters={"a0": Gamma(mean=4705.8, dispersion=0.1)})
>>> law = model.sample(8, rng=1)            # an ordinary bit-rock law with 8 realizations
>>> law.torque(10.0, 0.0).shape
(8,)
"""

from stickslip.stochastic.bitmodel import StochasticBitModel
from stickslip.stochastic.distributions import (Beta, Distribution, Gamma, Lognormal, TruncatedNormal, Uniform,
                            fit_distribution, from_spec, goodness_of_fit, plot_fit)
from stickslip.stochastic.posterior import PosteriorBitModel, lognormal_ou_paths
from stickslip.stochastic.processes import (KarhunenLoeve, LognormalFactor, LognormalField, OrnsteinUhlenbeck,
                        SpectralProcess, TorqueFluctuation, estimate_torque_fluctuation, translate)

__all__ = ["Beta", "Distribution", "Gamma", "Lognormal", "TruncatedNormal", "Uniform",
           "fit_distribution", "from_spec", "goodness_of_fit", "plot_fit", "KarhunenLoeve",
           "LognormalFactor", "LognormalField", "OrnsteinUhlenbeck", "SpectralProcess",
           "TorqueFluctuation", "estimate_torque_fluctuation", "translate", "StochasticBitModel",
           "PosteriorBitModel", "lognormal_ou_paths"]
