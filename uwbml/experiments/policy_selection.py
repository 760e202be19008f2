"""How the correction policy's selection carries over to held-out sessions (issue 14).

For each split seed of the cross-dataset benchmark (same held-out sessions), trains
``dw1000-diag-gbt`` with ``folds`` inner folds on one dataset and scores, on its held-out
sessions, fixed rules beside the learned one: no correction, the constant offset, the LOS
offset, a plain forest, the raw model, the model gated at its own threshold, and the rule the
policy picked.  Per rule: the mean MAE / constant-offset ratio, the median LOS harm and the
share of splits with LOS harm <= 5 %.

Writes ``OUT/report.json`` (``dataset``, ``seeds``, ``inner_folds``, ``rules_picked`` and one
entry per rule) and ``OUT/report.md`` (the same as a table); the script prints the numbers as
JSON, as it did before it was registered (it printed only, and had no ``--out``: the registry
requires ``--out`` of every run).

Usage::

    uwbml run policy_selection --out DIR [--quick] [--config FILE]
    python experiments/policy_selection.py --out DIR --dataset kolakowski2018 --seeds 10 --folds 10 [--data-root DIR]

``--quick``: 1 split seed and 3 inner folds unless ``seeds`` / ``folds`` are given
(full: 10 and 10).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report

__all__ = ["Config", "markdown", "run", "selection_table", "summary"]


class Config(BaseModel):
    """Settings of the policy-selection check (seeds / folds default to 10 / 10; quick 1 / 3)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dataset: str = Field("kolakowski2018", description="the cross-dataset domain whose held-out sessions are scored")
    seeds: int | None = Field(None, ge=1, description="split seeds 0 .. N-1 (default 10; quick 1)")
    folds: int | None = Field(None, ge=2, le=20, description="inner folds of the policy (default 10; quick 3)")
    data_root: str | None = Field(None, description="data root of the shared datasets (default: UWBML_DATA or ../shared/datasets)")


def selection_table(dataset: str, seeds: int, folds: int, data_root: str | None) -> dict[str, Any]:
    """Per rule over the split seeds ``0 .. seeds-1``: ``ratio_mean`` (MAE / constant-offset MAE),
    ``los_harm_median`` and ``los_harm_within_5pct``; plus the rules the policy picked."""
    from sklearn.ensemble import RandomForestRegressor

    from ..evaluation import cross_dataset as cd
    from ..features.diagnostics import DiagnosticFeatures
    from ..models.policy import apply_policy
    from ..models.training import TrainConfig, load_train_config, train_predictor
    from ..paths import config_dir

    doms, _ = cd.load_domains(data_root)
    common, _ = cd._common_features(doms)
    frame = next(d for d in doms if d.name == dataset).frame
    base = load_train_config(config_dir() / "models" / "dw1000-diag-gbt.yaml").model_dump()
    rows = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        held = {d.name: cd._session_split(d.frame, cd.HOLDOUT, rng) for d in doms}[dataset]  # the benchmark's draw
        cfg = TrainConfig(**{**base, "name": "policy-selection", "devices": None, "seed": seed,
                             "representation": {"name": "diagnostic_features", "params": {"features": common}},
                             "validation": {"fraction": 0.0}, "correction_policy": {"inner_folds": folds}})
        tr, te = frame[~held].reset_index(drop=True), frame[held].reset_index(drop=True)
        p = train_predictor(cfg, tr, progress=False, source=dataset)
        pol = p.metadata["correction_policy"]
        raw = p.correct(te, on_ood="predict", policy="model")
        e = np.nan_to_num(raw["pred_error_m"].to_numpy(float))
        prob = raw["pred_nlos_prob"].to_numpy(float)
        y, nlos = cd._truth(te)
        los = nlos == 0
        ytr, _ = cd._truth(tr)
        rep = DiagnosticFeatures(features=common).fit(tr)
        X = rep.transform(tr)
        m = np.isfinite(X).all(axis=1) & np.isfinite(ytr)
        rf = RandomForestRegressor(200, min_samples_leaf=5, n_jobs=-1, random_state=seed).fit(X[m], ytr[m])
        gate = {**pol, "kind": "shrink", "alpha": 1.0, "tau": p.threshold, "base": "all"}
        rules = {"none": np.zeros_like(y), "constant": np.full_like(y, pol["offset_m"]),
                 "los_offset": np.full_like(y, pol["los_offset_m"]),
                 "sklearn_rf": rf.predict(np.nan_to_num(rep.transform(te))), "model": e,
                 "model_gated_at_threshold": apply_policy(gate, e, prob),
                 "learned": np.nan_to_num(p.correct(te, on_ood="predict")["pred_error_m"].to_numpy(float))}
        before = np.mean(np.abs(y[los]))
        c = np.mean(np.abs(y - rules["constant"]))
        rows.append({k: (float(np.mean(np.abs(y - v)) / c), float(np.mean(np.abs((y - v)[los])) / before - 1.0))
                     for k, v in rules.items()})
        rows[-1]["_rule"] = f"{pol['kind']} base {pol.get('base')} alpha {pol['alpha']} tau {pol['tau']}"
        print(f"[policy_selection] seed {seed}: {rows[-1]['_rule']}", file=sys.stderr, flush=True)
    out = {"dataset": dataset, "seeds": seeds, "inner_folds": folds, "rules_picked": [r["_rule"] for r in rows]}
    for k in rows[0]:
        if k.startswith("_"):
            continue
        r = np.array([row[k][0] for row in rows])
        h = np.array([row[k][1] for row in rows])
        out[k] = {"ratio_mean": round(float(r.mean()), 3), "los_harm_median": round(float(np.median(h)), 3),
                  "los_harm_within_5pct": float(np.mean(h <= 0.05))}
    return out


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """The rules side by side on the held-out sessions of ``cfg.dataset``."""
    seeds = cfg.seeds or (1 if quick else 10)
    folds = cfg.folds or (3 if quick else 10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = selection_table(cfg.dataset, seeds, folds, cfg.data_root)
    return Report("policy_selection", data, markdown(data))


def markdown(rep: dict[str, Any]) -> str:
    rules = [k for k, v in rep.items() if isinstance(v, dict) and "ratio_mean" in v]
    L = ["# Correction-policy selection on held-out sessions (issue 14)", "",
         f"Dataset `{rep['dataset']}`, split seeds 0 .. {rep['seeds'] - 1}, {rep['inner_folds']} inner folds. "
         "Ratio: MAE over the constant offset's MAE; LOS harm: LOS MAE after over before, minus 1.", "",
         "| rule | MAE / constant (mean) | LOS harm (median) | splits with LOS harm <= 5 % |", "|---|---|---|---|"]
    for k in rules:
        r = rep[k]
        L.append(f"| {k} | {r['ratio_mean']:.3f} | {r['los_harm_median']:.3f} | {r['los_harm_within_5pct']:.2f} |")
    L += ["", "Rules the policy picked, per split seed:", ""]
    L += [f"- seed {i}: {rule}" for i, rule in enumerate(rep["rules_picked"])]
    return "\n".join(L) + "\n"


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the script prints: the report's numbers (as before it was registered)."""
    return {k: v for k, v in rep.items() if k not in ("config", "quick", "runtime_s", "figures")}
