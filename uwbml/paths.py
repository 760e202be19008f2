"""Where configs and measured datasets live.

* Configs: ``$UWBML_CONFIG_DIR`` if set, else ``configs/`` at the repository
  root (the package is installed editable by ``make``).
* Measured data: ``--data-root`` / ``$UWBML_DATA``, else ``../shared/datasets``
  beside the repository when it exists.  Third-party data is never copied
  into the repository.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import ConfigError

__all__ = ["config_dir", "data_root", "repo_root"]


def repo_root() -> Path:
    """The repository checkout that holds this package."""
    return Path(__file__).resolve().parents[1]


def config_dir(sub: str | None = None) -> Path:
    """Directory of YAML configs (optionally a sub-folder such as ``devices``)."""
    base = Path(os.environ.get("UWBML_CONFIG_DIR", repo_root() / "configs"))
    path = base / sub if sub else base
    if not path.is_dir():
        raise ConfigError(
            f"config directory {path} not found; set UWBML_CONFIG_DIR to the repository's configs/ folder"
        )
    return path


def data_root(explicit: str | os.PathLike | None = None, *, required: bool = True) -> Path | None:
    """Root folder of measured datasets.

    Order: ``explicit`` (the CLI's ``--data-root``), ``$UWBML_DATA``, then
    ``../shared/datasets`` relative to the repository.  With ``required`` a
    missing root raises :class:`ConfigError`; otherwise ``None`` is returned.
    """
    candidates = []
    if explicit is not None:
        candidates.append(Path(explicit))
    elif os.environ.get("UWBML_DATA"):
        candidates.append(Path(os.environ["UWBML_DATA"]))
    else:
        candidates.append(repo_root().parent / "shared" / "datasets")
    for c in candidates:
        if c.is_dir():
            return c
    if required:
        raise ConfigError(
            f"data root {candidates[0]} does not exist; pass --data-root or set UWBML_DATA"
        )
    return None
