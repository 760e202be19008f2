"""Reading YAML config files: one place for the read / parse / validate errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from .errors import ConfigError

__all__ = ["read_yaml_mapping", "validate_model"]

M = TypeVar("M", bound=BaseModel)


def read_yaml_mapping(path: str | Path, what: str, expect: str = "a mapping") -> dict[str, Any]:
    """Parse a YAML file that must hold a mapping.

    Raises
    ------
    ConfigError
        ``cannot read <what> <path>: ...`` (missing file, YAML syntax) or
        ``<what> <path> must be <expect>, got <type>``.
    """
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc}") from exc
    if not isinstance(raw, dict):
        raise ConfigError(f"{what} {path} must be {expect}, got {type(raw).__name__}")
    return raw


def format_validation_error(exc: ValidationError) -> str:
    """A pydantic error on one line: ``'walls.0.material': unknown material ...; 'seed': ...``.

    Each entry names the field path and says what is wrong; an unknown key reads
    "unknown key (typo?)", and pydantic's documentation links are left out.
    """
    parts = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(x) for x in err["loc"]) or "(root)"
        if err["type"] == "extra_forbidden":
            msg = "unknown key (typo?)"
        else:
            msg = err["msg"].removeprefix("Value error, ")
            if "input" in err and err["type"] not in ("missing",) and not isinstance(err["input"], (dict, list)):
                msg += f" (got {err['input']!r})"
        parts.append(f"{loc!r}: {msg}")
    return "; ".join(parts)


def validate_model(model: type[M], raw: Any, what: str, source: str | Path) -> M:
    """``model.model_validate(raw)`` with a one-line :class:`ConfigError` naming ``source``."""
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"invalid {what} {source}: {format_validation_error(exc)}") from exc
