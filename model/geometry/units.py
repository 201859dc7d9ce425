"""Length units. Public APIs and files use metres; metrics report cm, cm², cm³.

Use these helpers at the edges (file import/export, metric reports) so that
no module carries its own magic ``* 100``.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

__all__ = ["UNITS", "from_metres", "m2_to_cm2", "m3_to_cm3", "m_to_cm", "to_metres"]

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Size of one unit in metres."""

Value = TypeVar("Value", float, np.ndarray)


def _unit_size(units: str) -> float:
    try:
        return UNITS[units]
    except (KeyError, TypeError):
        accepted = ", ".join(repr(name) for name in UNITS)
        raise ValueError(f"unknown length unit {units!r}; accepted: {accepted}") from None


def to_metres(x: Value, units: str) -> Value:
    """Convert lengths given in ``units`` ("m", "cm" or "mm") to metres."""
    return x * _unit_size(units)


def from_metres(x: Value, units: str) -> Value:
    """Convert lengths in metres to ``units`` ("m", "cm" or "mm")."""
    return x / _unit_size(units)


def m_to_cm(x: Value) -> Value:
    """Length, metres -> centimetres."""
    return x * 100.0


def m2_to_cm2(x: Value) -> Value:
    """Area (or squared distance, e.g. Chamfer), m² -> cm²."""
    return x * 1e4


def m3_to_cm3(x: Value) -> Value:
    """Volume, m³ -> cm³."""
    return x * 1e6
