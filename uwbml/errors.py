"""The uwbml exception hierarchy.

Every error a user can trigger with bad input derives from :class:`UwbmlError`
and from the matching built-in (``ValueError``, ``KeyError``...), so callers can
catch either.  Messages name the parameter, file, column or row at fault and say
what was expected.
"""

from __future__ import annotations

__all__ = [
    "UwbmlError",
    "InvalidValueError",
    "InvalidTypeError",
    "ConfigError",
    "UnknownDeviceError",
    "SchemaError",
    "DataValidationError",
    "ImplausibleDataError",
    "SimulationError",
    "CalibrationError",
    "CalibrationWarning",
]


class UwbmlError(Exception):
    """Base class of all uwbml errors."""


class InvalidValueError(UwbmlError, ValueError):
    """An argument the function cannot use: a wrong shape, a value out of range, an unknown name.

    The message names the argument and what was expected.  (Files, tables and configs
    have their own subclasses below; this is the rest.)
    """


class InvalidTypeError(UwbmlError, TypeError):
    """An argument of the wrong type (a list where a DataFrame is needed, a float seed).

    The message names the argument, the type expected and the type given.
    """


class ConfigError(UwbmlError, ValueError):
    """A configuration file or object is malformed or inconsistent."""


class UnknownDeviceError(UwbmlError, KeyError):
    """A device id that has no profile in ``configs/devices``."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else "unknown device"


class SchemaError(UwbmlError, ValueError):
    """A table does not follow the data contract (missing column, wrong type)."""


class DataValidationError(UwbmlError, ValueError):
    """Values out of physical range (negative distance, NaN CIR, wrong CIR length)."""


class ImplausibleDataError(DataValidationError):
    """Values that pass the contract but cannot be right together (a unit mistake, most often)."""


class SimulationError(UwbmlError, RuntimeError):
    """The simulator cannot produce what was asked (e.g. an empty scene)."""


class CalibrationError(UwbmlError, RuntimeError):
    """A calibration cannot be computed (non-convergence, degenerate data)."""


class CalibrationWarning(UserWarning):
    """A calibration ran but its data look suspicious (NLOS, heterogeneous devices, outliers)."""
