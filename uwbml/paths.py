"""Where configs and measured datasets live.

* Configs (device profiles, channel tables, model and experiment YAMLs) are package data,
  ``uwbml/configs/``, read with :mod:`importlib.resources`, so a wheel install has them.
  ``$UWBML_CONFIG`` (or the older ``$UWBML_CONFIG_DIR``) points to a folder of your own with
  the same layout instead.  In a checkout, ``configs/`` at the repository root is a link to
  the package folder.
* Measured data: ``--data-root``, then ``$UWBML_DATA``, then ``../shared/datasets`` beside a
  checkout (development), then the per-user cache that ``uwbml data fetch`` fills
  (:func:`cache_dir`).  Third-party data is never copied into the repository.
"""

from __future__ import annotations

import os
from functools import lru_cache
from importlib import resources
from pathlib import Path

from .errors import ConfigError

__all__ = ["cache_dir", "config_dir", "data_root", "package_config_dir", "repo_root", "resolve_config"]

#: environment variables that replace the packaged configs (first set wins)
CONFIG_ENV = ("UWBML_CONFIG", "UWBML_CONFIG_DIR")


def repo_root() -> Path:
    """The folder above the package (the repository root in a checkout)."""
    return Path(__file__).resolve().parents[1]


@lru_cache(maxsize=1)  # the package does not move while it is imported (resources.files costs ~0.1 ms)
def package_config_dir() -> Path:
    """The configs shipped inside the package."""
    base = resources.files("uwbml") / "configs"
    if not isinstance(base, Path):  # pragma: no cover - zip imports are not supported
        raise ConfigError(f"uwbml's configs are inside an archive ({base}); install uwbml unpacked (pip does)")
    return base


def config_dir(sub: str | None = None) -> Path:
    """Directory of YAML configs (optionally a sub-folder such as ``devices``)."""
    env = next((v for v in CONFIG_ENV if os.environ.get(v)), None)
    base = Path(os.environ[env]) if env else package_config_dir()
    path = base / sub if sub else base
    if not path.is_dir():
        origin = f"${env}" if env else "the installed package"
        raise ConfigError(f"config directory {path} (from {origin}) not found"
                          + (f"; {env} must point to a folder laid out like uwbml/configs" if env else ""))
    return path


def cache_dir() -> Path:
    """The per-user folder ``uwbml data fetch`` downloads into (``$UWBML_CACHE`` overrides;
    else platformdirs' user cache, else ``~/.cache/uwbml``)."""
    if os.environ.get("UWBML_CACHE"):
        return Path(os.environ["UWBML_CACHE"])
    try:
        import platformdirs
    except ModuleNotFoundError:  # the [data] extra is what downloads; the folder is known without it
        return Path.home() / ".cache" / "uwbml"
    return Path(platformdirs.user_cache_dir("uwbml"))


def data_root(explicit: str | os.PathLike | None = None, *, required: bool = True) -> Path | None:
    """Root folder of measured datasets.

    Order: ``explicit`` (the CLI's ``--data-root``), ``$UWBML_DATA``, then
    ``../shared/datasets`` beside the checkout, then :func:`cache_dir` when it exists.  An
    explicit or environment root that does not exist is an error (a typo must not fall through
    to other data).  With ``required`` a missing root raises :class:`ConfigError`; otherwise
    ``None`` is returned.
    """
    if explicit is not None or os.environ.get("UWBML_DATA"):
        c = Path(explicit) if explicit is not None else Path(os.environ["UWBML_DATA"])
        if c.is_dir():
            return c
        if required:
            how = "--data-root" if explicit is not None else "$UWBML_DATA"
            raise ConfigError(f"data root {c} (from {how}) does not exist")
        return None
    for c in (repo_root().parent / "shared" / "datasets", cache_dir()):
        if c.is_dir():
            return c
    if required:
        raise ConfigError(
            f"no data root: pass --data-root DIR, set UWBML_DATA, or fetch a dataset with "
            f"`uwbml data fetch NAME` (into {cache_dir()})"
        )
    return None


def resolve_config(arg: str | os.PathLike, kind: str) -> Path:
    """A config argument as a file: ``arg`` itself when it is a file, else the packaged
    ``configs/<kind>/<arg>.yaml`` (so ``uwbml train dw1000-diag-gbt`` works from a wheel).

    Raises
    ------
    ConfigError
        Neither exists; the message lists the packaged names of ``kind``.
    """
    p = Path(arg)
    if p.is_file():
        return p
    stem = p.name[:-5] if p.name.endswith(".yaml") else p.name
    cand = config_dir(kind) / f"{stem}.yaml"
    if p.parent == Path(".") and cand.is_file():
        return cand
    names = sorted(q.stem for q in config_dir(kind).glob("*.yaml"))
    raise ConfigError(f"config {str(arg)!r} is neither a file nor a packaged {kind} config ({', '.join(names)})")
