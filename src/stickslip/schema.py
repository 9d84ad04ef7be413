"""Names, units and long names of the variables of every Dataset (DESIGN.md section 4)."""

SERIES_ATTRS = {
    "bit_speed": {"units": "rad s-1", "long_name": "bit angular speed"},
    "bit_torque": {"units": "N m", "long_name": "torque on bit"},
    "bit_acceleration": {"units": "rad s-2", "long_name": "bit angular acceleration"},
    "top_torque": {"units": "N m", "long_name": "torque transmitted at the top drive"},
    "top_speed": {"units": "rad s-1", "long_name": "top-drive angular speed"},
    "wob": {"units": "N", "long_name": "weight on bit"},
}
