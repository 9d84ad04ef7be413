"""A stochastic bit model: random law parameters and a torque-fluctuation process, whose draws
are ordinary bit-rock laws (parameters as arrays over realizations)."""

from __future__ import annotations

import numpy as np

from stickslip.model.bitrock import BitRockLaw, law_from_parameters
from stickslip.errors import check
from stickslip.schema import PARAMETER_NAMES, SEED_VALUES
from stickslip.stochastic.distributions import Distribution
from stickslip.stochastic.processes import TorqueFluctuation

PARAMETER_ORDER = PARAMETER_NAMES
DEFAULTS = SEED_VALUES


class StochasticBitModel:
    """Random bit-rock laws.

    Parameters
    ----------
    law : {"hysteretic", "reversible"}
    parameters : dict
        Parameter name -> float (fixed) or :class:`~stickslip.stochastic.Distribution`;
        missing names take the seed's values.
    fluctuation : TorqueFluctuation, optional
        A multiplicative torque-on-bit process.

    Notes
    -----
    Draws are made in a fixed order (parameters in ``a0 .. g2`` order, then the fluctuation),
    so the same generator state always gives the same realization.
    """

    def __init__(self, law: str = "hysteretic", parameters: dict | None = None,
                 fluctuation: TorqueFluctuation | None = None):
        check(law in ("hysteretic", "reversible"), "law", law, "be 'hysteretic' or 'reversible'")
        self.law = law
        self.parameters = {**DEFAULTS, **(parameters or {})}
        for name in self.parameters:
            check(name in PARAMETER_ORDER, "parameters", name, f"be one of {', '.join(PARAMETER_ORDER)}")
        self.fluctuation = fluctuation

    @property
    def random_names(self) -> list[str]:
        return [n for n in PARAMETER_ORDER if isinstance(self.parameters.get(n), Distribution)]

    def sample_parameters(self, n: int, rng=None) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(rng)
        out = {}
        for name in PARAMETER_ORDER:
            value = self.parameters[name]
            out[name] = value.sample(n, rng) if isinstance(value, Distribution) else np.full(n, float(value))
        return out

    def sample(self, n: int, rng=None) -> BitRockLaw:
        """A law whose parameters are arrays over ``n`` realizations."""
        p = self.sample_parameters(n, rng)
        keys = PARAMETER_ORDER if self.law == "hysteretic" else PARAMETER_ORDER[:4]
        return law_from_parameters(self.law, **{k: p[k] for k in keys})

    def sample_fluctuation(self, n: int, n_times: int, rate: float, rng=None, expansion=None,
                           parameters: dict | None = None):
        """Torque-factor paths (n, n_times), or None without a fluctuation process
        (``parameters``, the drawn law parameters, do not enter this model's process)."""
        if self.fluctuation is None:
            return None
        return self.fluctuation.sample(n, n_times, rate, rng, expansion)
