"""Names, units and long names of the variables of every Dataset (DESIGN.md section 4), the
table of the bit-law parameters and the status of a realization."""

from dataclasses import dataclass
from enum import IntEnum

SERIES_ATTRS = {
    "bit_speed": {"units": "rad s-1", "long_name": "bit angular speed"},
    "bit_torque": {"units": "N m", "long_name": "torque on bit"},
    "bit_acceleration": {"units": "rad s-2", "long_name": "bit angular acceleration"},
    "top_torque": {"units": "N m", "long_name": "torque transmitted at the top drive"},
    "top_speed": {"units": "rad s-1", "long_name": "top-drive angular speed"},
    "wob": {"units": "N", "long_name": "weight on bit"},
}



@dataclass(frozen=True)
class BitParameter:
    """One parameter of the bit-rock laws (seed Eqs. 11-13)."""

    name: str
    unit: str
    long_name: str
    seed: float  # the seed's identified value (Sect. 6)
    minimum: float  # the law's support: value > minimum for a0, >= minimum for the others
    strict: bool  # whether the minimum itself is excluded
    limit: float  # beyond this magnitude no law is physical (and the solver's products overflow)
    hysteretic_only: bool = False

    @property
    def rule(self) -> str:
        return f"{'>' if self.strict else '>='} {self.minimum:g}{' ' + self.unit if self.unit != '1' else ''}"

    def allows(self, value) -> bool:
        return value > self.minimum if self.strict else value >= self.minimum

    @property
    def attrs(self) -> dict:
        return {"units": self.unit, "long_name": self.long_name}


# the one table of the law parameters: config, samplers, laws, CLI, kernel bridge and dataset
# attributes read it
BIT_PARAMETERS = {p.name: p for p in (
    BitParameter("a0", "N m", "bit torque scale a0", 4705.80, 0.0, True, 1e8),
    BitParameter("a1", "s rad-1", "Coulomb regularisation a1", 8105.70, 0.0, False, 1e8),
    # a2 < 0: a weakening law (the torque falls from rest), with a2 > -2 sqrt(a3) (laws.py)
    BitParameter("a2", "s rad-1", "Stribeck slope a2", 4.02, -1e4, False, 1e4),
    BitParameter("a3", "s2 rad-2", "Stribeck decay a3", 4.00, 0.0, False, 1e4),
    BitParameter("g1", "1", "hysteresis amplitude g1", 1.95, 0.0, False, 1e3, True),
    BitParameter("g2", "s2 rad-1", "hysteresis acceleration scale g2", 3.00e-3, 0.0, False, 1e3, True),
)}
PARAMETER_NAMES = tuple(BIT_PARAMETERS)  # the kernel's order a0 .. g2
REVERSIBLE_NAMES = tuple(n for n, p in BIT_PARAMETERS.items() if not p.hysteretic_only)
SEED_VALUES = {n: p.seed for n, p in BIT_PARAMETERS.items()}


def law_parameter_names(law: str) -> tuple[str, ...]:
    """The parameters of ``law`` ("hysteretic" or "reversible")."""
    return PARAMETER_NAMES if law == "hysteretic" else REVERSIBLE_NAMES


class Status(IntEnum):
    """The status of one realization (the ``status`` variable of simulations and stores)."""

    NOT_RUN = -1  # a store's realization that no batch has written yet
    OK = 0
    DIVERGED = 1  # a non-finite value or a bit speed beyond the speed limit
    FAILED = 2  # the realization raised (recorded, not fatal)

    @classmethod
    def attrs(cls, *members: "Status") -> dict:
        """CF flag attributes of a status variable holding ``members`` (default all)."""
        import numpy as np

        members = members or tuple(cls)
        return {"flag_values": np.array([int(m) for m in members], dtype=np.int8),
                "flag_meanings": " ".join(m.name.lower() for m in members),
                "long_name": "realization status"}


def finite(payload):
    """``payload`` with plain Python numbers: NaN and infinities become ``None`` (JSON has no
    NaN), NumPy scalars and arrays plain numbers and lists."""
    import math

    import numpy as np

    if isinstance(payload, dict):
        return {str(k): finite(x) for k, x in payload.items()}
    if isinstance(payload, (list, tuple)):
        return [finite(x) for x in payload]
    if isinstance(payload, np.ndarray):
        return finite(payload.tolist())
    if isinstance(payload, (bool, np.bool_)):
        return bool(payload)
    if isinstance(payload, np.integer):
        return int(payload)
    if isinstance(payload, (float, np.floating)):
        return float(payload) if math.isfinite(payload) else None
    return payload


def finite_json(payload, indent: int | None = 2) -> str:
    """``payload`` as strict JSON text (see :func:`finite`)."""
    import json

    return json.dumps(finite(payload), indent=indent, allow_nan=False, default=str)
