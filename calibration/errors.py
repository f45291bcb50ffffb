"""Typed failures of calibration: each says what was wrong with the data and what to do about it."""

from __future__ import annotations


class CalibrationError(ValueError):
    """Calibration cannot proceed with the given data (too few views, degenerate motion, bad input)."""


class BoardNotFound(CalibrationError):
    """The calibration board was not detected (or too few of its corners) in an image."""


class DegenerateMotion(CalibrationError):
    """The robot poses do not constrain the solution (e.g. all rotations about parallel axes)."""
