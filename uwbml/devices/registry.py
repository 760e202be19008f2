"""Load device profiles from ``configs/devices/*.yaml``.

A new chip is one YAML file there; nothing else changes.  Profiles are cached
per process (they are frozen).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from ..config_files import read_yaml_mapping, validate_model
from ..errors import ConfigError, UnknownDeviceError
from ..paths import config_dir
from .profile import DeviceProfile

__all__ = ["get_device", "list_devices", "load_device_file"]


def load_device_file(path: str | Path) -> DeviceProfile:
    """Parse and validate one device YAML file."""
    path = Path(path)
    return validate_model(DeviceProfile, read_yaml_mapping(path, "device config"), "device config", path)


@cache
def _all_profiles(directory: str) -> dict[str, DeviceProfile]:
    profiles: dict[str, DeviceProfile] = {}
    for f in sorted(Path(directory).glob("*.yaml")):
        p = load_device_file(f)
        if p.id != f.stem:
            raise ConfigError(f"device config {f} declares id {p.id!r}; the file must be named {p.id}.yaml")
        profiles[p.id] = p
    return profiles


def list_devices() -> list[str]:
    """Ids of all known device profiles, sorted."""
    return sorted(_all_profiles(str(config_dir("devices"))))


def get_device(device_id: str | DeviceProfile) -> DeviceProfile:
    """Return the profile for ``device_id`` (a profile is passed through).

    Raises
    ------
    UnknownDeviceError
        With the list of known ids.
    """
    if isinstance(device_id, DeviceProfile):
        return device_id
    profiles = _all_profiles(str(config_dir("devices")))
    try:
        return profiles[device_id]
    except KeyError:
        raise UnknownDeviceError(
            f"unknown device id {device_id!r}; known devices: {', '.join(sorted(profiles))}. "
            "Add configs/devices/<id>.yaml to define a new one."
        ) from None
