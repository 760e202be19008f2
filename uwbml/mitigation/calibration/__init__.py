"""Range calibration methods (P2 linear calibration, ...)."""

from .linear import LinearRangeCalibration

__all__ = ["LinearRangeCalibration"]
