"""Benchmarks: each prints its figures and returns a JSON-ready dict."""

from __future__ import annotations

import math


def check_count(name: str, value, lo: int = 1) -> int:
    """``value`` if it is an integer >= ``lo`` (a count of throws, trials, repeats), else ``ValueError`` naming
    ``name`` (the option), the value and the limit; checked before a bench builds or writes anything."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name} = {value!r} must be an integer >= {lo}")
    return value


def check_length(name: str, value, positive: bool = False) -> float:
    """``value`` (m, m/s, a width multiplier) if it is a finite number >= 0 (> 0 with ``positive``), else
    ``ValueError`` naming ``name``, the value and the limit."""
    ok = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
    if not ok or (value <= 0 if positive else value < 0):
        raise ValueError(f"{name} = {value!r} must be a finite number {'> 0' if positive else '>= 0'}")
    return float(value)
