"""Experiments as registered runs: ``uwbml run --list``, ``uwbml run NAME --out DIR``.

Each experiment is a module ``uwbml/experiments/<name>.py`` with a pydantic ``Config``
(every setting, with its default; ``--config FILE`` reads a YAML mapping of them) and
``run(cfg, out, quick) -> Report`` (:class:`uwbml.evaluation.report.Report`).  The scripts
in ``experiments/`` of the repository are thin wrappers around the registered ones where an
experiment has moved (issue 17).
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["EXPERIMENTS", "describe", "load_config", "run_experiment"]

#: registered name -> module
EXPERIMENTS: dict[str, str] = {
    "tdoa_table6": "uwbml.experiments.tdoa_table6",
}


def _module(name: str):
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; registered: {', '.join(sorted(EXPERIMENTS))} (uwbml run --list)")
    return importlib.import_module(EXPERIMENTS[name])


def describe() -> list[dict[str, str]]:
    """Name and one-line description of every registered experiment."""
    out = []
    for name in sorted(EXPERIMENTS):
        doc = (_module(name).__doc__ or "").strip().splitlines()
        out.append({"name": name, "description": doc[0] if doc else ""})
    return out


def load_config(name: str, config: str | Path | dict[str, Any] | None = None):
    """The experiment's ``Config`` from a YAML file, a mapping or the defaults (None)."""
    from pydantic import ValidationError

    from ..config_files import format_validation_error, read_yaml_mapping

    mod = _module(name)
    raw = read_yaml_mapping(Path(config), f"{name} config") if isinstance(config, (str, Path)) else dict(config or {})
    try:
        return mod.Config.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"{config or name}: {format_validation_error(exc)}") from None


def run_experiment(name: str, out: str | Path, *, config=None, quick: bool = False) -> Path:
    """Run a registered experiment and write its report into ``out``; returns ``out/report.json``."""
    mod = _module(name)
    cfg = load_config(name, config)
    t0 = time.perf_counter()
    rep = mod.run(cfg, Path(out), quick)
    rep.data.setdefault("runtime_s", round(time.perf_counter() - t0, 1))
    rep.data.setdefault("config", cfg.model_dump())
    rep.data.setdefault("quick", bool(quick))
    return rep.write(out)
