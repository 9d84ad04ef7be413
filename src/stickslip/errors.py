"""The one place that builds argument errors: name, value and rule in one line."""

from __future__ import annotations


class StickslipError(ValueError):
    """A bad input: the message names the argument (or file/key), the value and the rule."""


def _show(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return repr(str(value)) if isinstance(value, str) else str(value)  # np.str_ as str


def argument_error(name: str, value, rule: str, where: str | None = None) -> StickslipError:
    """Return (not raise) the error ``"<where>: <name> must <rule>, got <value>"``."""
    prefix = f"{where}: " if where else ""
    return StickslipError(f"{prefix}{name} must {rule}, got {_show(value)}")


def check(condition: bool, name: str, value, rule: str, where: str | None = None) -> None:
    """Raise :func:`argument_error` unless ``condition`` holds."""
    if not condition:
        raise argument_error(name, value, rule, where)
