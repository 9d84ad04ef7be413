"""stickslip: stochastic torsional dynamics of drillstrings (stick-slip)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("stickslip")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"

from .errors import StickslipError  # noqa: E402

__all__ = ["StickslipError", "__version__"]
