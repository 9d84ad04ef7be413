"""The discrepancy workflow: gap, candidate effects, the diagnosis and its report."""
