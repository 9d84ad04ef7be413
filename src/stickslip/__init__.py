"""stickslip: stochastic torsional dynamics of drillstrings (stick-slip)."""

# the one place of the version (pyproject.toml reads it; importlib.metadata costs 70 ms a process)
__version__ = "0.1.0"

from stickslip.errors import StickslipError  # noqa: E402

__all__ = ["StickslipError", "__version__"]
