"""The laws from a record: least squares on the slip phase (the starting point) and the
simulation-based calibration of the stochastic model."""
