"""The closed loop on a measured dataset: import, diagnose, add the effects, report (issue 3, section 3).

:func:`run_closed_loop` imports a dataset from the data root, runs
:func:`~uwbml.diagnosis.loop.diagnose` from the geometry-only model (every
step's error is out of sample: group CV over sessions, i.e. held-out recording
geometries), writes ``report.json`` / ``report.md`` / figures and the updated
range model ``model.yaml`` (registered simulator effects with the fitted
parameters), optionally copies that model into ``configs/`` and, when the rows
carry CIRs, adds the ``"cir_level"`` section: measured CIR features against CIRs
simulated for the same device, geometry and condition, before and after fitting
the channel configuration (:mod:`uwbml.diagnosis.cir_level`).

:data:`DATASETS` names the loaders of the shared datasets; the registered experiments
``closed_loop_hanyang`` / ``closed_loop_kolakowski`` (:mod:`uwbml.experiments`, also
``experiments/closed_loop_*.py``) and ``uwbml demo`` call :func:`run_closed_loop` with them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .loop import diagnose
from .report import write_diagnosis_report

__all__ = ["ClosedLoopDataset", "DATASETS", "run_closed_loop", "summary"]


@dataclass(frozen=True)
class ClosedLoopDataset:
    """A measured dataset the loop runs on.

    Attributes
    ----------
    name : str
        Used in file names (``configs/fitted/<name>.yaml``).
    load : callable
        ``load(data_root_or_None) -> ImportResult``.
    quick_rows : int or None
        Rows kept (deterministic subsample) in quick mode; ``None``: all.
    cir : bool
        Whether the rows carry CIRs to compare at CIR level.
    """

    name: str
    load: Callable[[str | None], Any]
    quick_rows: int | None = None
    cir: bool = False


def _hanyang_static(root):
    from uwbml.io.importers import read_hanyang2025_static
    from uwbml.paths import data_root

    return read_hanyang2025_static(data_root(root) / "hanyang2025", errors="skip")


def _kolakowski(root):
    from uwbml.io.importers import read_kolakowski2018
    from uwbml.paths import data_root

    return read_kolakowski2018(data_root(root) / "kolakowski2018")


#: the shared datasets the loop is run on (issue 3, section 3)
DATASETS = {
    "hanyang2025_static": ClosedLoopDataset("hanyang2025_static", _hanyang_static, quick_rows=8000),
    "kolakowski2018": ClosedLoopDataset("kolakowski2018", _kolakowski, quick_rows=None, cir=True),
}

_CIR_COLUMNS = ("cir_re", "cir_im")
#: simulated draws per measured geometry of the loop that starts from the simulator (full, quick)
SIM_DRAWS, SIM_DRAWS_QUICK = 128, 16


def run_closed_loop(
    dataset: ClosedLoopDataset,
    out: str | Path,
    *,
    quick: bool = False,
    root: str | None = None,
    write_config: str | Path | None = None,
    cir: bool | None = None,
    simulator: bool = True,
) -> dict[str, Any]:
    """Import, diagnose, write the report and the updated model (and the CIR-level section).

    Parameters
    ----------
    dataset : ClosedLoopDataset
    out : path
        Report directory: ``report.json`` (diagnose shape + ``cir_level`` +
        ``import_counts``), ``report.md``, ``figures/``, ``model.yaml``.
    quick : bool
        3 steps, 10 permutations, ``dataset.quick_rows`` rows, quick CIR level.
    root : str or None
        Data root (default :func:`uwbml.paths.data_root`).
    write_config : path or None
        Also write the updated model there (e.g. ``configs/fitted/<name>.yaml``).
    cir : bool or None
        Run the CIR-level comparison; ``None``: when the dataset has CIRs.
    simulator : bool
        Also run the loop with the simulator as the starting model (``"simulator_loop"``:
        measured minus the median simulated range of each geometry, with the CIR-level
        fitted setup when there is one), writing ``simulator_model.yaml``.
    """
    out = Path(out)
    t0 = time.time()
    imp = dataset.load(root)
    df = imp.frame
    if quick and dataset.quick_rows is not None and len(df) > dataset.quick_rows:
        df = df.sample(n=dataset.quick_rows, random_state=0).sort_index()
    ranges = df.drop(columns=[c for c in _CIR_COLUMNS if c in df.columns])
    rep = diagnose(ranges, max_steps=3 if quick else 6, n_permutations=10 if quick else 20, rng=0)
    rep["dataset"] = dataset.name
    rep["import_counts"] = {k: v for k, v in imp.counts.items() if isinstance(v, (int, float, dict))}
    rep["quick"] = quick
    run_cir = (dataset.cir if cir is None else cir) and "cir_re" in df.columns
    if run_cir:
        from .cir_level import cir_level_report

        rep["cir_level"] = cir_level_report(df, quick=quick, rng=0)
    sim_rep = None
    if simulator:
        sim_rep = _simulator_loop(ranges, rep.get("cir_level"), quick=quick)
        rep["simulator_loop"] = _short(sim_rep)
        g, sm = rep["final"]["rmse_m"], sim_rep["final"]["rmse_m"]
        # issue 13: the route from the simulator must end no worse than 1.2x the route from geometry
        rep["routes"] = {"geometry_final_rmse_m": g, "simulator_final_rmse_m": sm, "ratio": sm / g if g > 0 else None,
                         "goal_ratio": 1.2, "met": bool(g > 0 and sm <= 1.2 * g)}
    rep["runtime_s"] = round(time.time() - t0, 1)
    write_diagnosis_report(rep, out, df=ranges)
    if sim_rep is not None:
        sim_rep["_model"].write(out / "simulator_model.yaml", header=(
            "# The simulator as the range model (predicted = median simulated range of the geometry) plus the\n"
            "# effects the closed loop added to it; see report.json 'simulator_loop'."))
    if write_config is not None:
        _write_fitted(rep, Path(write_config), dataset, quick)
    return rep


def _simulator_loop(ranges, cir: dict | None, *, quick: bool) -> dict[str, Any]:
    from .model import RangeModel

    setup = None
    if cir and cir.get("overrides") is not None:
        setup = {"device": cir.get("device"), "condition_map": cir.get("condition_map"), "overrides": cir["overrides"]}
    # the median of many draws per geometry: the simulator's expected error, not one channel's
    # (the Monte Carlo scatter of a median of 32 draws was ~0.05 m on Hanyang, more than the loop
    # could remove)
    model = RangeModel(simulate={"setup": setup, "draws": SIM_DRAWS_QUICK if quick else SIM_DRAWS, "seed": 0})
    rep = diagnose(ranges, model=model, max_steps=3 if quick else 6, n_permutations=10 if quick else 20, rng=0)
    rep["setup"] = "CIR-level fitted setup" if setup else "simulator defaults"
    return rep


def _short(rep: dict[str, Any]) -> dict[str, Any]:
    keys = ("effect", "mechanism", "scope", "covariates", "explained", "rmse_m", "mae_m", "p95_abs_m",
            "fitted_rmse_m", "model_effect")
    return {"setup": rep.get("setup"), "geometry_only": rep["geometry_only"], "baseline": rep["baseline"],
            "steps": [{k: s[k] for k in keys} for s in rep["steps"]], "final": rep["final"],
            "noise_floor_m": rep["noise_floor_m"], "verdict": rep["verdict"],
            "stop_reason": rep["stop_reason"], "remaining_structure": rep["remaining_structure"][:5],
            "remaining": rep.get("remaining"), "notes": rep.get("notes", [])}


def _write_fitted(rep: dict[str, Any], path: Path, dataset: ClosedLoopDataset, quick: bool) -> None:
    steps = rep["steps"]
    lines = [
        f"# Range model of {dataset.name} fitted by uwbml's closed loop (uwbml.diagnosis.closed_loop{', quick' if quick else ''}).",
        "# predicted distance = true distance + sum of these registered effects' offsets (uwbml.sim.effects).",
        f"# Out-of-sample error ({rep['cv_groups']}), geometry only: RMSE {rep['baseline']['rmse_m']:.4f} m, "
        f"MAE {rep['baseline']['mae_m']:.4f} m, P95 {rep['baseline']['p95_abs_m']:.4f} m",
    ]
    for s in steps:
        lines.append(f"#   + {s['model_effect'].get('label') or s['model_effect']['name']} ({s['effect']}, {s['explained']}): "
                     f"RMSE {s['rmse_m']:.4f}, MAE {s['mae_m']:.4f}, P95 {s['p95_abs_m']:.4f} m")
    rep["_model"].write(path, header="\n".join(lines))
    cir = rep.get("cir_level") or {}
    if cir.get("overrides") is not None:
        import yaml

        cpath = path.with_name(path.stem + "_channel.yaml")
        b, a = cir.get("before", {}), cir.get("after", {})
        head = (f"# Channel/device configuration for {dataset.name} fitted at CIR level (uwbml.diagnosis.cir_level).\n"
                "# Apply with uwbml.diagnosis.cir_level.CirSetup().with_overrides(overrides).\n"
                f"# Held-out sessions: distance {b.get('distance'):.3f} -> {a.get('distance'):.3f}, "
                f"per-condition {b.get('condition_distance'):.3f} -> {a.get('condition_distance'):.3f}, "
                f"AUC {b.get('auc'):.3f} -> {a.get('auc'):.3f}\n")
        body = {"device": cir.get("device"), "condition_map": cir.get("condition_map"), "overrides": cir["overrides"]}
        cpath.write_text(head + yaml.safe_dump(json.loads(json.dumps(body, default=float)), sort_keys=False))


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """The short form printed by the scripts and shown by ``uwbml demo``."""
    out = {"dataset": rep.get("dataset"), "n_rows": rep["n_rows"], "cv_groups": rep["cv_groups"],
           "baseline": rep["baseline"], "final": rep["final"], "noise_floor_m": rep["noise_floor_m"],
           "verdict": rep["verdict"],
           "steps": [{"effect": s["effect"], "explained": s["explained"], "rmse_m": s["rmse_m"],
                      "mae_m": s["mae_m"], "p95_abs_m": s["p95_abs_m"]} for s in rep["steps"]],
           "runtime_s": rep.get("runtime_s")}
    if "simulator_loop" in rep:
        sl = rep["simulator_loop"]
        out["simulator_loop"] = {"setup": sl["setup"], "baseline": sl["baseline"], "final": sl["final"],
                                 "verdict": sl["verdict"], "steps": [s["effect"] for s in sl["steps"]]}
        out["routes"] = rep.get("routes")
    cir = rep.get("cir_level")
    if cir and "before" in cir:
        keys = ("distance", "condition_distance", "auc")
        out["cir_level"] = {"before": {k: cir["before"].get(k) for k in keys},
                            "after": {k: cir.get("after", {}).get(k) for k in keys},
                            "overrides": cir.get("overrides")}
    return out
