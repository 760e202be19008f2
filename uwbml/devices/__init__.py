"""Device profiles (what a UWB chip is)."""

from .profile import DeviceProfile, DiagnosticSpec, LinkBudget, RadioMode, ToaEstimatorConfig
from .registry import get_device, list_devices, load_device_file

__all__ = [
    "DeviceProfile",
    "DiagnosticSpec",
    "LinkBudget",
    "RadioMode",
    "ToaEstimatorConfig",
    "get_device",
    "list_devices",
    "load_device_file",
]
