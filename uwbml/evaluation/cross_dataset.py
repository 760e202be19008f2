"""Cross-dataset benchmark: train on each measured dataset, test on every other (issue 14).

Every dataset of the data root that an importer of :data:`DOMAINS` can read becomes a domain.
All models are ``configs/models/dw1000-diag-gbt.yaml`` (the chip's diagnostic registers,
``diagnostic_features``, restricted to the features every domain carries, so that a model can
be applied everywhere), and every cell
``train A -> test B`` is scored on the same evaluation rows for every method:

* ``A == B``: the held-out sessions of A (a fraction :data:`HOLDOUT` of them, drawn by seed);
* ``A != B``: half of B's sessions (the *evaluation half*); the other half is the *adaptation
  pool*: unlabelled rows for the unlabelled adaptation, ``k`` labelled rows drawn from it for
  the few-shot adaptation.

Methods (regression: mean absolute error, RMSE, LOS-rows harm = LOS MAE after / before - 1;
classification: balanced accuracy, AUC):

``none``            no correction (the measured range);
``constant``        subtract the training median range error;
``sklearn_rf``      a plain ``RandomForestRegressor`` / ``RandomForestClassifier`` (200 trees,
                    ``min_samples_leaf=5``) on the same features, threshold 0.5;
``model``           the predictor's raw heads;
``default``         what ``Predictor.correct`` does by default (policy, threshold, OOD fallback);
``adapted``         :meth:`Predictor.adapt` on the unlabelled adaptation pool;
``adapted_k10`` / ``adapted_k50``  with 10 / 50 labelled rows of the pool.
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InvalidValueError

__all__ = ["DOMAINS", "HOLDOUT", "Domain", "load_domains", "run_cross_dataset", "run_cross_dataset_seeds"]

#: dataset name -> importer format (uwbml.io.importers.IMPORTERS) of every domain tried
DOMAINS = {
    "kolakowski2018": "kolakowski2018",
    "hanyang2025": "hanyang2025",
    "ewine": "ewine",
    "ghent_idlab": "ghent_idlab",
    "cliansang": "cliansang",
}
#: share of a domain's sessions held out for the within-domain cell
HOLDOUT = 0.3
#: few-shot sizes
SHOTS = (10, 50)
#: rows per domain in --quick (whole sessions, drawn by seed)
QUICK_ROWS = 4000


@dataclass
class Domain:
    name: str
    frame: pd.DataFrame
    note: str = ""


def _say(msg: str) -> None:
    print(f"[cross_dataset] {msg}", file=sys.stderr, flush=True)


def _subsample_sessions(df: pd.DataFrame, max_rows: int, rng: np.random.Generator) -> pd.DataFrame:
    """Whole sessions in random order until ``max_rows`` (never a partial session)."""
    sizes = df.groupby("session").size()
    order = rng.permutation(sizes.index.to_numpy())
    keep, total = [], 0
    for s in order:
        keep.append(s)
        total += int(sizes[s])
        if total >= max_rows:
            break
    return df[df["session"].isin(keep)].reset_index(drop=True)


def load_domains(root: str | Path | None = None, *, quick: bool = False, seed: int = 0) -> tuple[list[Domain], dict]:
    """Import every domain found; returns the domains and, per dataset, why it was skipped."""
    from ..io.importers import IMPORTERS
    from ..paths import data_root

    base = data_root(root)
    rng = np.random.default_rng(seed)
    doms, skipped = [], {}
    for name, fmt in DOMAINS.items():
        if fmt not in IMPORTERS:
            skipped[name] = f"no importer {fmt!r} in this version"
            continue
        if not (Path(base) / name).exists():
            skipped[name] = f"not in the data root {base}"
            continue
        try:
            res = IMPORTERS[fmt](Path(base) / name)
        except Exception as exc:  # noqa: BLE001 - a broken dataset must not stop the others; reported
            skipped[name] = f"import failed: {type(exc).__name__}: {exc}"
            continue
        df = res.frame.assign(session=res.frame["session"].astype(str))  # CIRs kept: FP amplitudes are read off them
        if df["session"].nunique() < 4:
            skipped[name] = f"{df['session'].nunique()} sessions (need 4 to hold some out)"
            continue
        if quick and len(df) > QUICK_ROWS:
            df = _subsample_sessions(df, QUICK_ROWS, rng)
        doms.append(Domain(name, df))
        _say(f"{name}: {len(df)} rows, {df['session'].nunique()} sessions")
    return doms, skipped


def _common_features(domains: list[Domain]) -> tuple[list[str], dict]:
    from ..features.diagnostics import DiagnosticFeatures

    per = {}
    for d in domains:
        per[d.name] = DiagnosticFeatures().fit(d.frame).feature_names
    common = [f for f in per[domains[0].name] if all(f in v for v in per.values())]
    return common, per


def _session_split(df: pd.DataFrame, share: float, rng: np.random.Generator) -> np.ndarray:
    s = np.array(sorted(df["session"].unique()))
    n = max(1, min(len(s) - 1, int(round(share * len(s)))))
    chosen = rng.choice(s, size=n, replace=False)
    return df["session"].isin(chosen).to_numpy()


def _truth(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    from ..io import range_error_m

    err = range_error_m(df)
    nlos = np.full(len(df), np.nan)
    if "los" in df.columns:
        k = df["los"].notna().to_numpy()
        nlos[k] = (~df["los"][k].astype(bool)).to_numpy(float)
    if "condition" in df.columns:
        f = np.isnan(nlos) & df["condition"].notna().to_numpy()
        nlos[f] = (df["condition"][f].astype(str) != "los").to_numpy(float)
    return err, nlos


def _reg(y: np.ndarray, e_hat: np.ndarray, los: np.ndarray) -> dict[str, float] | None:
    """Regression metrics on the rows with a range truth (None without any: range-only labels)."""
    m = np.isfinite(y)
    if not m.any():
        return None
    y, e_hat, los = y[m], e_hat[m], los[m]
    r = y - e_hat
    base = float(np.mean(np.abs(y[los]))) if los.any() else float("nan")
    return {"mae_m": float(np.mean(np.abs(r))), "rmse_m": float(np.sqrt(np.mean(r**2))),
            "los_harm": float(np.mean(np.abs(r[los])) / base - 1.0) if los.any() and base > 0 else float("nan")}


def _cls(y: np.ndarray, prob: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    from sklearn.metrics import balanced_accuracy_score, roc_auc_score

    ok = np.isfinite(prob) & np.isfinite(y)
    if len(np.unique(y[ok])) < 2:
        return {"balanced_accuracy": float("nan"), "auc": float("nan"), "scored": float(ok.mean())}
    # on the rows the method gives a probability for (the default refuses out-of-distribution rows);
    # the share is reported beside
    ba = balanced_accuracy_score(y[ok].astype(int), pred[ok].astype(int))
    return {"balanced_accuracy": float(ba), "auc": float(roc_auc_score(y[ok].astype(int), prob[ok])),
            "scored": float(ok.mean())}


def _score_predictor(p, df, y, nlos, los, **kw) -> dict[str, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = p.correct(df, **kw)
    e = out["pred_error_m"].to_numpy(float)
    e = np.where(np.isfinite(e), e, 0.0)  # unusable rows are left uncorrected (and counted)
    prob = out["pred_nlos_prob"].to_numpy(float)
    pred = out["pred_nlos"].fillna(False).to_numpy(bool)
    res = {"regression": _reg(y, e, los) if p.regressor is not None else None,
           "classification": _cls(nlos, prob, pred) if p.classifier is not None else None,
           "ood_share": out.attrs["uwbml"]["out_of_distribution_share"],
           "unscored_rows": int((~out["pred_status"].isin(["ok", "out_of_distribution"])).sum())}
    return res


def _cell(p, rf, feats_rep, train_df, test_df, pool_df, rng, seed) -> dict[str, Any]:
    y, nlos = _truth(test_df)
    keep = np.isfinite(y) | np.isfinite(nlos)  # range truth, a LOS/NLOS label, or both
    test_df, y, nlos = test_df[keep].reset_index(drop=True), y[keep], nlos[keep]
    los = nlos == 0.0
    c = float((p.metadata.get("baseline") or {}).get("constant_offset_m") or 0.0)
    out: dict[str, Any] = {"n_eval": int(len(test_df)), "n_los": int(los.sum()),
                           "n_range_truth": int(np.isfinite(y).sum())}
    out["none"] = {"regression": _reg(y, np.zeros_like(y), los)}
    out["constant"] = {"regression": _reg(y, np.full_like(y, c), los)}
    X = feats_rep.transform(test_df)
    fin = np.isfinite(X).all(axis=1)
    e_rf = np.zeros(len(y))
    if rf["regressor"] is not None:
        e_rf[fin] = rf["regressor"].predict(X[fin])
    prob_rf = np.full(len(y), np.nan)
    if rf["classifier"] is not None:
        prob_rf[fin] = rf["classifier"].predict_proba(X[fin])[:, 1]
    out["sklearn_rf"] = {"regression": _reg(y, e_rf, los) if rf["regressor"] is not None else None,
                         "classification": _cls(nlos, prob_rf, prob_rf >= 0.5)}
    out["model"] = _score_predictor(p, test_df, y, nlos, los, on_ood="predict", policy="model")
    out["default"] = _score_predictor(p, test_df, y, nlos, los)
    if pool_df is not None and len(pool_df):
        a = p.adapt(pool_df)
        out["adapted"] = {**_score_predictor(a, test_df, y, nlos, los), "adaptation": _brief(a)}
        py, pn = _truth(pool_df)
        lab = np.flatnonzero(np.isfinite(py) | np.isfinite(pn))
        for k in SHOTS:
            if lab.size < k:
                continue
            idx = rng.choice(lab, size=k, replace=False)
            a = p.adapt(pool_df.iloc[idx].reset_index(drop=True), labels=True, seed=seed)
            out[f"adapted_k{k}"] = {**_score_predictor(a, test_df, y, nlos, los), "adaptation": _brief(a)}
    return out


def _brief(p) -> dict:
    a = p.metadata.get("adaptation") or {}
    return {k: a.get(k) for k in ("mode", "logit_shift", "threshold_equivalent", "threshold_from",
                                  "error_recalibration", "target_nlos_prior_em", "offset") if k in a}


def run_cross_dataset(out: str | Path, *, root: str | Path | None = None, quick: bool = False,
                      seed: int = 0, domains: list[Domain] | None = None,
                      config: str | Path | None = None) -> dict[str, Any]:
    """Run the benchmark and write ``report.json``, ``report.md`` and the heatmaps into ``out``.

    ``domains`` replaces the import from the data root (tests, or data of your own); ``config``
    a train YAML other than ``configs/models/dw1000-diag-gbt.yaml`` (its representation is
    replaced by the diagnostic features common to every domain).
    """
    from sklearn.ensemble import RandomForestClassifier, RandomForestRegressor

    from ..features.diagnostics import DiagnosticFeatures
    from ..models.training import TrainConfig, train_predictor

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    domains, skipped = load_domains(root, quick=quick, seed=seed) if domains is None else (domains, {})
    if not domains:
        raise FileNotFoundError(f"no dataset of {list(DOMAINS)} could be read: {skipped}")
    common, per = _common_features(domains)
    _say(f"common diagnostic features: {common}")
    from ..models.training import load_train_config
    from ..paths import config_dir

    base_cfg = load_train_config(config if config is not None else config_dir() / "models" / "dw1000-diag-gbt.yaml")
    cfg = TrainConfig(**{**base_cfg.model_dump(), "name": "cross-dataset-diag-gbt", "devices": None,
                         "representation": {"name": "diagnostic_features", "params": {"features": common}},
                         "validation": {"fraction": 0.0}, "seed": seed})
    rng = np.random.default_rng(seed)
    held = {d.name: _session_split(d.frame, HOLDOUT, rng) for d in domains}
    halves = {d.name: _session_split(d.frame, 0.5, rng) for d in domains}
    cells: dict[str, dict[str, Any]] = {}
    models: dict[str, Any] = {}
    for a in domains:
        tr = a.frame[~held[a.name]].reset_index(drop=True)
        y, nlos = _truth(tr)
        # a range-only LOS/NLOS set without range truth trains the classifier alone
        ranged = bool(np.isfinite(y).mean() > 0.5)
        labelled = bool(np.isfinite(nlos).mean() > 0.5 and len(np.unique(nlos[np.isfinite(nlos)])) == 2)
        _say(f"training on {a.name} ({len(tr)} rows; heads: {'regressor ' if ranged else ''}"
             f"{'classifier' if labelled else ''})")
        cfg_a = cfg.model_copy(update={"regressor": cfg.regressor if ranged else None,
                                       "classifier": cfg.classifier if labelled else None})
        p = train_predictor(cfg_a, tr, progress=False, source=a.name)
        rep = DiagnosticFeatures(features=common).fit(tr)
        X = rep.transform(tr)
        m = np.isfinite(X).all(axis=1) & np.isfinite(y)
        rf_r = (RandomForestRegressor(200, min_samples_leaf=5, n_jobs=-1, random_state=seed).fit(X[m], y[m])
                if ranged else None)
        mc = np.isfinite(X).all(axis=1) & np.isfinite(nlos)
        rf_c = (RandomForestClassifier(200, min_samples_leaf=5, n_jobs=-1, random_state=seed).fit(X[mc], nlos[mc].astype(int))
                if len(np.unique(nlos[mc])) == 2 else None)
        pol = p.metadata.get("correction_policy") or {}
        models[a.name] = {"policy": pol.get("kind"), "alpha": pol.get("alpha"), "tau": pol.get("tau"),
                          "heads": [h for h in ("classifier", "regressor") if getattr(p, h) is not None],
                          "threshold": p.threshold, "n_train": int(len(tr))}
        for b in domains:
            if b.name == a.name:
                test, pool = a.frame[held[a.name]].reset_index(drop=True), None
            else:
                test = b.frame[halves[b.name]].reset_index(drop=True)
                pool = b.frame[~halves[b.name]].reset_index(drop=True)
            _say(f"  {a.name} -> {b.name}: {len(test)} evaluation rows")
            cells[f"{a.name}->{b.name}"] = {"train": a.name, "test": b.name,
                                           **_cell(p, {"regressor": rf_r, "classifier": rf_c}, rep, tr, test, pool,
                                                   rng, seed)}
    report = {"quick": quick, "seed": seed, "domains": {d.name: {"rows": int(len(d.frame)),
                                                               "sessions": int(d.frame["session"].nunique())}
                                                      for d in domains},
              "skipped": skipped, "features": common, "features_per_domain": per, "models": models,
              "cells": cells, "runtime_s": round(time.perf_counter() - t0, 1)}
    from .cross_dataset_report import write_report

    write_report(report, out)
    return report


def run_cross_dataset_seeds(out: str | Path, seeds: list[int], *, root: str | Path | None = None,
                            quick: bool = False, domains: list[Domain] | None = None,
                            config: str | Path | None = None) -> dict[str, Any]:
    """:func:`run_cross_dataset` for each split seed (into ``out/seed_<s>``), then ``summary.json``,
    ``summary.md`` and a figure of every split's ratio in ``out``: with a few dozen sessions per
    dataset one split is one draw, and the spread over splits is part of the answer."""
    from .cross_dataset_report import write_summary

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    domains, skipped = load_domains(root, quick=quick, seed=seeds[0]) if domains is None else (domains, {})
    if not domains:
        raise FileNotFoundError(f"no dataset of {list(DOMAINS)} could be read: {skipped}")
    if len(set(seeds)) != len(seeds):
        raise InvalidValueError(f"--seeds {seeds} repeats a seed")
    reports = []
    for s in seeds:
        _say(f"split seed {s}")
        rep = run_cross_dataset(out / f"seed_{s}", quick=quick, seed=s, domains=domains, config=config)
        rep["skipped"] = skipped
        reports.append(rep)
    return write_summary(reports, out)
