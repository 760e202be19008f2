"""Experiments as registered runs: ``uwbml run --list``, ``uwbml run NAME --out DIR``.

Each experiment is a module ``uwbml/experiments/<name>.py`` with a pydantic ``Config``
(every setting, with its default; ``--config FILE`` reads a YAML mapping of them) and
``run(cfg, out, quick) -> Report`` (:class:`uwbml.evaluation.report.Report`).  The scripts
in ``experiments/`` of the repository are thin wrappers around the registered ones where an
experiment has moved (issue 17).
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path
from typing import Any

from ..errors import ConfigError, UwbmlError

__all__ = ["EXPERIMENTS", "cli_main", "describe", "load_config", "run_experiment", "written_report"]

#: registered name -> module
EXPERIMENTS: dict[str, str] = {
    "calib_depreter": "uwbml.experiments.calib_depreter",
    "calib_liu": "uwbml.experiments.calib_liu",
    "calib_p2": "uwbml.experiments.calib_p2",
    "calib_smaoui": "uwbml.experiments.calib_smaoui",
    "calibrate_obstacles": "uwbml.experiments.calibrate_obstacles",
    "closed_loop_hanyang": "uwbml.experiments.closed_loop_hanyang",
    "closed_loop_kolakowski": "uwbml.experiments.closed_loop_kolakowski",
    "cross_dataset": "uwbml.experiments.cross_dataset",
    "cross_platform": "uwbml.experiments.cross_platform",
    "ground_hanyang": "uwbml.experiments.ground_hanyang",
    "hanyang_dynamic": "uwbml.experiments.hanyang_dynamic",
    "measure_error_correlation": "uwbml.experiments.measure_error_correlation",
    "open_world": "uwbml.experiments.open_world",
    "p4_cir_ceiling": "uwbml.experiments.p4_cir_ceiling",
    "p4_self_learning": "uwbml.experiments.p4_self_learning",
    "policy_selection": "uwbml.experiments.policy_selection",
    "ppo_anchor_policy": "uwbml.experiments.ppo_anchor_policy",
    "tdoa_table6": "uwbml.experiments.tdoa_table6",
    "train_anchor_policy": "uwbml.experiments.train_anchor_policy",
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


def written_report(name: str, out: str | Path):
    """The :class:`~uwbml.evaluation.report.Report` of a run that wrote its own ``report.json`` /
    ``report.md`` (the library's report writers); rewriting it changes nothing but the added keys."""
    import json

    from ..evaluation.report import Report

    out = Path(out)
    md = out / "report.md"
    return Report(name, json.loads((out / "report.json").read_text()), md.read_text() if md.exists() else "")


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


def _flag_kinds(annotation) -> tuple[set, str | None, list | None]:
    """(scalar types, argparse nargs, choices) of a Config field: ``int | None`` -> ({int, None}, None,
    None); ``tuple[str, ...]`` / ``list[int]`` -> one or more values; ``Literal["a", "b"]`` -> choices."""
    import typing

    args = typing.get_args(annotation)
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return {type(args[0])}, None, list(args)
    if origin in (tuple, list, set, frozenset):
        inner = {a for a in args if a is not Ellipsis}
        return inner or {str}, "+", None
    if args:  # a union: look through it (int | None, tuple[int, ...] | None)
        kinds, nargs, choices = set(), None, None
        for a in args:
            k, n, c = _flag_kinds(a)
            kinds |= k
            nargs, choices = nargs or n, choices or c
        return kinds, nargs, choices
    return {annotation}, None, None


def cli_main(name: str, argv: list[str] | None = None) -> int:
    """``python experiments/<name>.py``: ``--out DIR [--quick] [--config FILE]`` plus one flag per
    ``Config`` field (``--data-root DIR``, ``--write-config PATH``, ``--seed N``; a boolean field
    ``cir`` gives ``--cir`` / ``--no-cir``), which override the file.  Prints the experiment's
    ``summary`` of the report (or the report path) as JSON.  A package error (a bad setting, bad
    data) is printed as one line and gives exit status 2."""
    import argparse
    import json

    mod = _module(name)
    ap = argparse.ArgumentParser(prog=f"{name}.py", description=((mod.__doc__ or name).strip().splitlines() or [name])[0])
    ap.add_argument("--out", required=True, help="report folder")
    ap.add_argument("--quick", action="store_true", help="the quick setting (the test suite runs it)")
    ap.add_argument("--config", default=None, help="YAML mapping of the settings below")
    for field, info in mod.Config.model_fields.items():
        flag = "--" + field.replace("_", "-")
        kinds, nargs, choices = _flag_kinds(info.annotation)
        if bool in kinds and nargs is None:
            ap.add_argument(flag, dest=field, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                            help=info.description)
        else:
            typ = int if int in kinds else (float if float in kinds else str)
            ap.add_argument(flag, dest=field, type=typ, nargs=nargs, choices=choices, default=argparse.SUPPRESS,
                            help=info.description)
    args = vars(ap.parse_args(argv))
    out, quick, config = args.pop("out"), args.pop("quick"), args.pop("config")
    try:
        base = dict(load_config(name, config).model_dump()) if config else {}
        path = run_experiment(name, out, config={**base, **args}, quick=quick)
    except UwbmlError as exc:  # a one-line error and exit status 2, like a usage error of the flags
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    rep = json.loads(path.read_text())
    summary = getattr(mod, "summary", None)
    print(json.dumps(summary(rep) if summary else {"report": str(path)}, indent=2, default=float))
    return 0
