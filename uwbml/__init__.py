"""uwbml: simulate, detect, correct and evaluate UWB ranging errors.

Sub-packages follow the layers of DESIGN.md: ``devices``, ``channel``, ``sim``,
``io``, ``features`` ... Heavy pieces (torch, plotting) are imported lazily.
"""

from __future__ import annotations

from ._version import __version__
from .devices import DeviceProfile, get_device, list_devices
from .errors import (
    ConfigError,
    DataValidationError,
    SchemaError,
    SimulationError,
    UnknownDeviceError,
    UwbmlError,
)

__all__ = [
    "__version__",
    "DeviceProfile",
    "get_device",
    "list_devices",
    "ConfigError",
    "DataValidationError",
    "SchemaError",
    "SimulationError",
    "UnknownDeviceError",
    "UwbmlError",
    "Predictor",
]


def __getattr__(name: str):
    # the Predictor pulls in pandas/scikit-learn machinery: import it on first use only
    if name == "Predictor":
        from .models.predictor import Predictor

        globals()["Predictor"] = Predictor
        return Predictor
    raise AttributeError(f"module 'uwbml' has no attribute {name!r}")
