"""Argument checks shared by the library's entry points."""

from __future__ import annotations


def is_int(value, low: int | None = None, high: int | None = None) -> bool:
    """`value` is an int (not a bool, which Python counts as one) within [low, high]."""
    return (isinstance(value, int) and not isinstance(value, bool) and (low is None or value >= low)
            and (high is None or value <= high))


def check_positive_int(value, name: str, error: type[Exception] = ValueError, unit: str = "") -> None:
    """`error` naming `name` unless `value` is a positive int (not a bool)."""
    if not is_int(value, 1):
        raise error(f"{name} must be a positive integer{unit}, got {value!r}")
