"""What every calibration object's JSON form shares: the schema version and its check."""

from __future__ import annotations

from ...errors import ConfigError

__all__ = ["SCHEMA_VERSION", "check_dict"]

#: version of every calibration object's ``to_dict()`` layout
SCHEMA_VERSION = 1


def check_dict(d, kind: str) -> None:
    """Raise :class:`ConfigError` unless ``d`` is a ``to_dict()`` mapping of ``kind`` in this schema."""
    if not isinstance(d, dict) or d.get("kind") != kind:
        got = d.get("kind") if isinstance(d, dict) else type(d).__name__
        raise ConfigError(f"expected a calibration dict with kind={kind!r}, got {got!r}")
    if d.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{kind}: schema_version {d.get('schema_version')!r} unsupported (expected {SCHEMA_VERSION})")
