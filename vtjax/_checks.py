"""Argument checks shared by the library's entry points."""

from __future__ import annotations

import dataclasses
import typing


def is_int(value, low: int | None = None, high: int | None = None) -> bool:
    """`value` is an int (not a bool, which Python counts as one) within [low, high]."""
    return (isinstance(value, int) and not isinstance(value, bool) and (low is None or value >= low)
            and (high is None or value <= high))


def field_types(cls) -> dict:
    """{field name: resolved type} of a config dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}
