"""Names, units and long names of the variables of every Dataset (DESIGN.md section 4)."""

SERIES_ATTRS = {
    "bit_speed": {"units": "rad s-1", "long_name": "bit angular speed"},
    "bit_torque": {"units": "N m", "long_name": "torque on bit"},
    "bit_acceleration": {"units": "rad s-2", "long_name": "bit angular acceleration"},
    "top_torque": {"units": "N m", "long_name": "torque transmitted at the top drive"},
    "top_speed": {"units": "rad s-1", "long_name": "top-drive angular speed"},
    "wob": {"units": "N", "long_name": "weight on bit"},
}


def finite_json(payload, indent: int | None = 2) -> str:
    """``payload`` as strict JSON text: NaN and infinities become ``null`` (JSON has no NaN),
    NumPy scalars and arrays plain numbers and lists."""
    import json
    import math

    import numpy as np

    def clean(v):
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.ndarray):
            return clean(v.tolist())
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        if isinstance(v, (np.integer,)):
            return int(v)
        if isinstance(v, (float, np.floating)):
            return float(v) if math.isfinite(v) else None
        return v

    return json.dumps(clean(payload), indent=indent, allow_nan=False, default=str)
