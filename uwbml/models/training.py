"""Training a :class:`~uwbml.models.predictor.Predictor` from a YAML config (``uwbml train``).

A train config (``configs/models/*.yaml``)::

    name: dw1000-rf
    representation: extended_features        # or {name: ..., params: {...}}, or auto
    classifier: {name: rf, params: {n_estimators: 200}}   # NLOS probability; null: none
    regressor: {name: rf, params: {n_estimators: 200}}    # range error (m); null: none
    devices: [dw1000]                        # rows used (null: every device in the data)
    device_agnostic: false                   # true only with an agnostic_* representation
    validation: {fraction: 0.2}              # sessions held out for the metrics
    seed: 0

Targets: the regressor learns ``measured - true`` distance
(:func:`uwbml.io.range_error_m`), the classifier ``not los`` (from ``los``, else
``condition != "los"``).  The validation split is by session (whole recordings /
scenes held out, never random rows).  Rows without a usable CIR or without the
head's ground truth are left out of training and counted in
``metrics["excluded_rows"]``.

``representation: auto`` takes ``extended_features`` when every training row has a CIR and
``diagnostic_features`` (chip registers only) otherwise; a CIR representation on data without
CIRs is refused with that advice.

Honest validation (``metrics``): the held-out sessions' metrics are reported beside the
constant-offset baseline (the median range error of the training rows, subtracted from every
held-out range) and the harm on held-out LOS rows; ``mu_init_m`` is always the mean absolute
range error ``|measured - true|`` of the held-out rows before any correction, whatever the
representation.  ``metrics["default_correction"]`` is the same for what ``Predictor.correct``
applies by default: the model through the correction policy (:mod:`uwbml.models.policy`,
``correction_policy: {inner_folds: 4}``, learned on the training sessions only; ``null``: the
model as is).  The fitted out-of-distribution guard (:mod:`uwbml.models.ood`) and the
baseline offset are stored in ``metadata.json`` (``ood_guard``, ``baseline``).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ..config_files import read_yaml_mapping, validate_model
from ..errors import ConfigError, InvalidValueError
from ..metrics import correction_stats
from .predictor import Predictor, cir_row_status, needs_cir, represent, transform_rows

__all__ = [
    "AGNOSTIC_REPRESENTATIONS",
    "EstimatorSpec",
    "PolicySpec",
    "RepresentationSpec",
    "TrainConfig",
    "ValidationSpec",
    "data_fingerprint",
    "load_train_config",
    "train_predictor",
]

#: representations that need no per-device fit, the only ones a device-agnostic model may use
AGNOSTIC_REPRESENTATIONS = ("agnostic_window", "agnostic_features", "agnostic_link_features")


class EstimatorSpec(BaseModel):
    """An estimator of :func:`uwbml.models.estimators.make_estimator`: name + parameters."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    params: dict[str, Any] = Field(default_factory=dict)


class RepresentationSpec(BaseModel):
    """A representation of :func:`uwbml.features.representation.make_representation`."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    params: dict[str, Any] = Field(default_factory=dict)


class ValidationSpec(BaseModel):
    """Session-wise hold-out: ``fraction`` of the sessions (at least one) when > 0."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    fraction: float = Field(0.2, ge=0.0, lt=1.0)


class PolicySpec(BaseModel):
    """The default correction rule (:mod:`uwbml.models.policy`), learned by an inner
    cross-validation over ``inner_folds`` groups of the training sessions."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    inner_folds: int = Field(4, ge=2, le=20)


class TrainConfig(BaseModel):
    """What ``uwbml train`` fits; see the module docstring for the YAML."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str | None = None
    representation: RepresentationSpec
    classifier: EstimatorSpec | None = None
    regressor: EstimatorSpec | None = None
    devices: tuple[str, ...] | None = None
    device_agnostic: bool = False
    validation: ValidationSpec = ValidationSpec()
    #: the rule that keeps the default correction from doing harm (null: apply the model as is)
    correction_policy: PolicySpec | None = PolicySpec()
    seed: int = Field(default=0, ge=0, description="random seed (numpy SeedSequence entropy: a non-negative integer)")

    @field_validator("representation", "classifier", "regressor", mode="before")
    @classmethod
    def _name_shorthand(cls, v: Any) -> Any:
        return {"name": v} if isinstance(v, str) else v

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        from ..features.representation import REPRESENTATIONS

        if self.classifier is None and self.regressor is None:
            raise InvalidValueError("give a classifier, a regressor or both")
        if self.representation.name not in (*REPRESENTATIONS, "auto"):
            raise InvalidValueError(
                f"representation {self.representation.name!r} unknown; known: {', '.join(REPRESENTATIONS)}"
            )
        from .estimators import ESTIMATORS

        for head in ("classifier", "regressor"):
            spec = getattr(self, head)
            if spec is not None and spec.name not in ESTIMATORS:
                raise InvalidValueError(f"{head} {spec.name!r} unknown; known: {', '.join(ESTIMATORS)}")
        if self.device_agnostic and self.representation.name not in AGNOSTIC_REPRESENTATIONS:
            raise InvalidValueError(
                f"device_agnostic: true needs a device-agnostic representation ({', '.join(AGNOSTIC_REPRESENTATIONS)}); "
                f"{self.representation.name!r} is fitted per device"
            )
        return self


def load_train_config(path: str | Path, **overrides: Any) -> TrainConfig:
    """Read and validate a train YAML (``overrides`` replace top-level keys, e.g. ``seed``)."""
    raw = read_yaml_mapping(path, "train config")
    raw.update({k: v for k, v in overrides.items() if v is not None})
    return validate_model(TrainConfig, raw, "train config", path)


def data_fingerprint(frame: pd.DataFrame) -> dict[str, Any]:
    """SHA-256 fingerprint of a training frame: sorted sessions, row count, columns and labels.

    ``sha256`` covers ``sessions`` (sorted unique ``session`` values),
    ``n_rows``, the sorted column names and the bytes of
    ``measured_distance_m`` / ``true_distance_m`` in row order (``columns_sha256``).
    """
    sessions = (
        sorted(map(str, pd.unique(frame["session"].astype(str))))
        if "session" in frame.columns
        else []
    )
    h = hashlib.sha256()
    for c in sorted(frame.columns):
        h.update(c.encode() + b"\0")
    for c in ("measured_distance_m", "true_distance_m"):
        if c in frame.columns:
            h.update(pd.to_numeric(frame[c], errors="coerce").to_numpy(dtype=np.float64).tobytes())
    columns_sha = h.hexdigest()
    sessions_sha = hashlib.sha256(json.dumps(sessions).encode()).hexdigest()
    top = hashlib.sha256(json.dumps([sessions_sha, len(frame), columns_sha]).encode()).hexdigest()
    return {
        "sha256": top,
        "n_rows": int(len(frame)),
        "n_sessions": len(sessions),
        "sessions_sha256": sessions_sha,
        "columns_sha256": columns_sha,
    }


def _targets(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    from ..io import range_error_m

    err = range_error_m(frame)
    nlos = np.full(len(frame), np.nan)
    if "los" in frame.columns:
        los = frame["los"]
        known = los.notna().to_numpy()
        nlos[known] = (~los[known].astype(bool)).to_numpy(dtype=float)
    if "condition" in frame.columns:
        cond = frame["condition"]
        fill = np.isnan(nlos) & cond.notna().to_numpy()
        nlos[fill] = (cond[fill].astype(str) != "los").to_numpy(dtype=float)
    return err, nlos


def _session_split(frame: pd.DataFrame, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Boolean mask of validation rows (whole sessions)."""
    if fraction <= 0:
        return np.zeros(len(frame), dtype=bool)
    if "session" not in frame.columns:
        raise ConfigError(
            "validation by session needs a 'session' column; set validation.fraction: 0"
        )
    sessions = np.array(sorted(map(str, pd.unique(frame["session"].astype(str)))))
    if len(sessions) < 2:
        raise ConfigError(
            f"validation by session needs >= 2 sessions, the data has {len(sessions)}; "
            "set validation.fraction: 0 to train without held-out metrics"
        )
    n_val = min(len(sessions) - 1, max(1, int(round(fraction * len(sessions)))))
    val = rng.choice(sessions, size=n_val, replace=False)
    return frame["session"].astype(str).isin(val).to_numpy()


def _regression_metrics(y: np.ndarray, pred: np.ndarray, *, offset_m: float | None = None,
                        los: np.ndarray | None = None) -> dict[str, Any]:
    """Held-out regression metrics; ``y``, ``pred`` are full range errors (m).

    With ``offset_m`` (the training median error) the constant-offset baseline is reported
    beside the model; with ``los`` (bool per row) the harm on LOS rows: the ratio of their
    mean absolute error after correction to before (> 1: the correction makes LOS worse).
    """
    stats = correction_stats(y, pred, ("n", "mu_init_m", "mu_corr_m", "reduction", "std_corr_m", "p95_init_m",
                                       "p95_corr_m", "rmse_init_m", "rmse_corr_m"))
    init, corr = np.abs(y), np.abs(y - pred)
    mu_corr = stats["mu_corr_m"]
    extra: dict[str, Any] = {}
    if offset_m is not None:
        base = np.abs(y - offset_m)
        extra["constant_offset"] = {
            "offset_m": float(offset_m),
            "mu_corr_m": float(base.mean()),
            "rmse_corr_m": float(np.sqrt(np.mean((y - offset_m) ** 2))),
        }
        extra["ratio_to_constant_offset"] = float(mu_corr / base.mean()) if base.mean() > 0 else float("nan")
    if los is not None and los.any():
        li, lc = float(init[los].mean()), float(corr[los].mean())
        extra["los_rows"] = {"n": int(los.sum()), "mu_init_m": li, "mu_corr_m": lc,
                             "harm": float(lc / li - 1.0) if li > 0 else float("nan")}
    return {**stats, **extra}


def _classification_metrics(y: np.ndarray, prob: np.ndarray, threshold: float = 0.5) -> dict[str, float]:
    """Held-out NLOS metrics; balanced accuracy at ``threshold`` (the model's) and at 0.5."""
    from sklearn.metrics import balanced_accuracy_score, roc_auc_score

    y = y.astype(int)
    both = len(np.unique(y)) == 2
    return {
        "n": int(len(y)),
        "nlos_fraction": float(y.mean()),
        "threshold": float(threshold),
        "balanced_accuracy": float(balanced_accuracy_score(y, prob >= threshold)) if both else float("nan"),
        "balanced_accuracy_at_0.5": float(balanced_accuracy_score(y, prob >= 0.5)) if both else float("nan"),
        "auc": float(roc_auc_score(y, prob)) if both else float("nan"),
    }


def _feature_stats(X: np.ndarray) -> dict[str, list[float]]:
    return {
        k: [float(v) for v in f(X, axis=0)]
        for k, f in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std))
    }


def _inputs(frame: pd.DataFrame, rep: Any) -> dict[str, dict[str, Any]]:
    from ..devices import get_device

    out = {}
    for dev, g in frame.groupby(frame["device"].astype(str), sort=True):
        if not needs_cir(rep):
            out[dev] = {"registers": dict(getattr(rep, "sources_", {})), "n_rows": int(len(g))}
            continue
        lengths = g["cir_re"].map(lambda x: len(x) if x is not None else 0)
        out[dev] = {
            "cir_kind": get_device(dev).cir_kind,
            "cir_period_ns": float(pd.to_numeric(g["cir_period_ns"], errors="coerce").median()),
            "cir_length": int(lengths.median()),
            "n_rows": int(len(g)),
        }
    return out


def _has_cir(frame: pd.DataFrame) -> np.ndarray:
    if "cir_re" not in frame.columns:
        return np.zeros(len(frame), dtype=bool)
    return frame["cir_re"].notna().to_numpy()


def _choose_representation(spec: Any, frame: pd.DataFrame) -> tuple[str, dict]:
    """Resolve ``auto`` and refuse a CIR representation on data without CIRs (with advice)."""
    from ..features.representation import make_representation

    has = _has_cir(frame)
    if spec.name == "auto":
        return ("extended_features", {}) if has.all() else ("diagnostic_features", dict(spec.params))
    if needs_cir(make_representation(spec.name, **spec.params)) and not has.any():
        raise ConfigError(
            f"representation {spec.name!r} reads CIRs, but the training data has "
            f"{'no cir_re column' if 'cir_re' not in frame.columns else 'no CIR in any row'}; "
            "train on the chip's diagnostic registers instead (representation: diagnostic_features, "
            "e.g. configs/models/dw1000-diag-gbt.yaml) or use representation: auto"
        )
    return spec.name, dict(spec.params)


def _inner_cv(config, X, err, nlos, frame, train, say) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
    """Out-of-fold regressor and classifier predictions over groups of the training sessions.

    Returns ``(e_oof, p_oof, note)``: arrays over the frame's rows (NaN outside the training
    rows; None for an absent head) or ``(None, None, why)`` when there are fewer than two
    training sessions."""
    from .estimators import make_estimator
    from .predictor import positive_column

    truth = np.isfinite(err) if config.regressor is not None else np.isfinite(nlos)
    rows = np.flatnonzero(train & truth)
    sessions = frame["session"].astype(str).to_numpy() if "session" in frame.columns else None
    uniq = sorted(set(sessions[rows])) if sessions is not None else []
    folds = config.correction_policy.inner_folds if config.correction_policy is not None else 4
    k = min(folds, len(uniq))
    if k < 2:
        return None, None, "not learned: fewer than 2 training sessions"
    rng = np.random.default_rng(config.seed + 1)
    fold_of = dict(zip(rng.permutation(uniq), np.arange(len(uniq)) % k, strict=True))
    fold = np.array([fold_of[s] for s in sessions[rows]])
    e_oof = np.full(len(frame), np.nan) if config.regressor is not None else None
    p_oof = np.full(len(frame), np.nan) if config.classifier is not None else None
    say(f"inner CV for the correction policy and the NLOS threshold: {k} folds over {len(uniq)} training sessions")
    for f in range(k):
        tr, te = rows[fold != f], rows[fold == f]
        if tr.size < 2 or te.size == 0:
            continue
        if e_oof is not None:
            rtr = tr[np.isfinite(err[tr])]
            reg = make_estimator(config.regressor.name, "regress", seed=config.seed, **config.regressor.params)
            reg.fit(X[rtr], err[rtr])
            e_oof[te] = np.asarray(reg.predict(X[te]), dtype=float)
        if p_oof is not None:
            ctr = tr[np.isfinite(nlos[tr])]
            if len(np.unique(nlos[ctr])) == 2:
                clf = make_estimator(config.classifier.name, "classify", seed=config.seed, **config.classifier.params)
                clf.fit(X[ctr], nlos[ctr].astype(int))
                p_oof[te] = clf.predict_proba(X[te])[:, positive_column(clf)]
    return e_oof, p_oof, None


def _learn_policy(err, e_oof, p_oof, los_rows, train, note, say, sessions=None, seed=0, threshold=None) -> dict:
    """:func:`~uwbml.models.policy.fit_policy` on the inner-CV predictions, in the regressor's
    target space: the range error, or for a calibrated representation the error beyond each
    chip's offset (so that the rule carries over to a chip calibrated later)."""
    from .policy import fit_policy

    rows = np.flatnonzero(train & np.isfinite(err))
    c = float(np.median(err[rows])) if rows.size else 0.0
    if e_oof is None:
        say(f"correction policy {note}; the model is applied as is")
        return {"kind": "shrink", "alpha": 1.0, "tau": None, "offset_m": c, "los_offset_m": c,
                "note": f"{note} (the model is applied as is)"}
    rows = rows[np.isfinite(e_oof[rows])]
    los_tr = rows[los_rows[rows]]
    c_los = float(np.median(err[los_tr])) if los_tr.size else None
    pol = fit_policy(err[rows], e_oof[rows], None if p_oof is None else p_oof[rows], los_rows[rows], c, c_los,
                     groups=None if sessions is None else sessions[rows], seed=seed, threshold=threshold)
    o = pol["oof"]
    say(f"correction policy: {pol['kind']} alpha {pol['alpha']} tau {pol['tau']} (out of fold: MAE {o['chosen_mae_m']:.3f} m, "
        f"model {o['model_mae_m']:.3f}, offset {o['constant_offset_mae_m']:.3f}, none {o['no_correction_mae_m']:.3f}; "
        f"LOS harm {100 * o['chosen_los_harm']:+.1f} %)")
    return pol


def _offsets_or_nan(rep: Any, frame: pd.DataFrame) -> np.ndarray:
    dev = frame["device"].astype(str).to_numpy()
    cal = getattr(rep, "calibration_", {})
    return np.array([cal[d]["offset_m"] if d in cal else np.nan for d in dev], dtype=float)


def train_predictor(
    config: TrainConfig,
    frame: pd.DataFrame,
    *,
    progress: bool = True,
    source: str | None = None,
) -> Predictor:
    """Fit the representation and the heads of ``config`` on ``frame``.

    Parameters
    ----------
    config : TrainConfig
    frame : DataFrame
        Data-contract rows with CIRs and ground truth (``true_distance_m`` or
        positions; ``los`` or ``condition``), several sessions.
    progress : bool
        One line per stage on stderr.
    source : str, optional
        Where the data came from (kept in ``metadata.json``).

    Returns
    -------
    Predictor
        With ``metadata`` holding ``training_data`` (fingerprint), ``metrics``
        (held-out sessions), ``config``, ``inputs`` and ``feature_stats``.
    """
    from ..features.representation import make_representation
    from .estimators import make_estimator

    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if progress:
            print(f"[train {time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)

    for c in ("device", "measured_distance_m"):
        if c not in frame.columns:
            raise ConfigError(f"training data has no column {c!r}")
    if config.devices is not None:
        present = set(frame["device"].astype(str))
        missing = [d for d in config.devices if d not in present]
        if missing:
            raise ConfigError(
                f"config devices {missing} have no rows in the data (present: {sorted(present)})"
            )
        frame = frame[frame["device"].astype(str).isin(config.devices)]
    frame = frame.reset_index(drop=True)
    if frame.empty:
        raise ConfigError("no training rows")
    rng = np.random.default_rng(config.seed)
    val_mask = _session_split(frame, config.validation.fraction, rng)
    devices = tuple(sorted(map(str, pd.unique(frame["device"].astype(str)))))
    say(f"{len(frame)} rows, devices {', '.join(devices)}, {int(val_mask.sum())} held-out rows")

    rep_name, rep_params = _choose_representation(config.representation, frame)
    rep = make_representation(rep_name, **rep_params)
    if needs_cir(rep):
        status = cir_row_status(frame)
        train_ok = (status == "ok") & ~val_mask
        say(f"fitting representation {rep.name} on {int(train_ok.sum())} rows")
        rep.fit(frame[train_ok])
    else:
        say(f"fitting representation {rep.name} on {int((~val_mask).sum())} rows")
        rep.fit(frame[~val_mask])
        if rep.dropped_:
            say("left out (inputs missing): " + "; ".join(f"{k}: {v}" for k, v in rep.dropped_.items()))
    X, status = transform_rows(rep, frame, status) if needs_cir(rep) else represent(rep, frame)
    ok = status == "ok"
    err_full, nlos = _targets(frame)
    err = err_full
    offsets = np.zeros(len(frame))
    if hasattr(rep, "error_offset"):
        # calibrated representation (agnostic_link_features): the regressor learns e - c_dev,
        # the error beyond each chip's antenna-delay offset (the Predictor adds it back)
        offsets = _offsets_or_nan(rep, frame)  # NaN (row not trained on) for an uncalibrated device
        err = err_full - offsets
    excluded = {k: int(v) for k, v in pd.Series(status[status != "ok"]).value_counts().items()}
    los_rows = nlos == 0.0
    tr_rows = ok & ~val_mask
    truth_tr = tr_rows & np.isfinite(err_full)
    baseline = {
        "constant_offset_m": float(np.median(err_full[truth_tr])) if truth_tr.any() else None,
        "nlos_fraction": float(np.nanmean(nlos[tr_rows])) if np.isfinite(nlos[tr_rows]).any() else None,
        "los_offset_m": float(np.median(err_full[truth_tr & los_rows])) if (truth_tr & los_rows).any() else None,
        "definition": "median range error (measured - true, m) of the training rows",
    }
    if hasattr(rep, "error_offset") and (truth_tr & np.isfinite(err)).any():
        # the same beyond each chip's own offset, for a chip calibrated after training
        baseline["residual_offset_m"] = float(np.median(err[truth_tr & np.isfinite(err)]))

    heads: dict[str, Any] = {}
    metrics: dict[str, Any] = {
        "n_train_rows": int((ok & ~val_mask).sum()),
        "n_validation_rows": int((ok & val_mask).sum()),
        "validation_sessions": sorted(
            map(str, pd.unique(frame.loc[val_mask, "session"].astype(str)))
        )
        if val_mask.any()
        else [],
    }
    estimators_meta: dict[str, Any] = {}
    for head, task, y in (("classifier", "classify", nlos), ("regressor", "regress", err)):
        spec = getattr(config, head)
        if spec is None:
            heads[head] = None
            estimators_meta[head] = None
            continue
        has_y = np.isfinite(y)
        excluded[f"{head}_no_truth"] = int((ok & ~has_y).sum())
        tr = ok & has_y & ~val_mask
        if tr.sum() < 2:
            raise ConfigError(
                f"{head}: {int(tr.sum())} usable training rows (need "
                f"{'CIRs' if needs_cir(rep) else 'the diagnostic registers'} and ground truth)"
            )
        est = make_estimator(spec.name, task, seed=config.seed, **spec.params)
        say(
            f"training {head} {spec.name} ({type(est).__name__}) on {int(tr.sum())} rows x {X.shape[1]} inputs"
        )
        t_fit = time.perf_counter()
        est.fit(X[tr], y[tr].astype(int) if task == "classify" else y[tr])
        metrics[f"{head}_fit_s"] = round(time.perf_counter() - t_fit, 3)
        heads[head] = est
        estimators_meta[head] = {"name": spec.name, "params": dict(spec.params)}
        va = ok & has_y & val_mask
        if va.any():
            if task == "classify":
                from .predictor import positive_column

                prob = est.predict_proba(X[va])[:, positive_column(est)]
                metrics[head] = _classification_metrics(y[va], prob)
            else:
                # full range errors, so mu_init means |measured - true| for every representation
                pred = np.asarray(est.predict(X[va]), dtype=float) + offsets[va]
                metrics[head] = _regression_metrics(
                    err_full[va], pred, offset_m=baseline["constant_offset_m"], los=los_rows[va]
                )
            say(
                f"{head} validation: "
                + ", ".join(f"{k} {v:.4g}" for k, v in metrics[head].items()
                            if k != "n" and isinstance(v, float))
            )
            if task == "regress":
                m = metrics[head]
                say(f"{head} vs constant offset {m['constant_offset']['offset_m']:+.3f} m: MAE "
                    f"{m['mu_corr_m']:.3f} vs {m['constant_offset']['mu_corr_m']:.3f} m "
                    f"(ratio {m['ratio_to_constant_offset']:.2f}); LOS harm "
                    + (f"{100 * m['los_rows']['harm']:+.1f} %" if "los_rows" in m else "n/a (no LOS rows held out)"))
    metrics["excluded_rows"] = excluded
    policy, threshold = None, 0.5
    if config.correction_policy is not None:
        e_oof, p_oof, note = _inner_cv(config, X, err, nlos, frame, ok & ~val_mask, say)
        if p_oof is not None and heads["classifier"] is not None:
            from .policy import balanced_threshold

            t = balanced_threshold(nlos[ok & ~val_mask], p_oof[ok & ~val_mask])
            if t is not None:
                threshold = t
                say(f"NLOS threshold {threshold:.3f} (best out-of-fold balanced accuracy; 0.5 was the default)")
        if heads["regressor"] is not None:
            policy = _learn_policy(err, e_oof, p_oof, los_rows, ok & ~val_mask, note, say,
                                   frame["session"].astype(str).to_numpy() if "session" in frame.columns else None,
                                   config.seed, threshold if heads["classifier"] is not None else None)
            metrics["correction_policy"] = {k: policy[k] for k in ("kind", "alpha", "tau", "base", "oof", "note")
                                            if k in policy}
    from .predictor import positive_column

    va = ok & val_mask
    if heads["classifier"] is not None and (va & np.isfinite(nlos)).any():
        vc = va & np.isfinite(nlos)
        clf = heads["classifier"]
        metrics["classifier"] = _classification_metrics(
            nlos[vc], clf.predict_proba(X[vc])[:, positive_column(clf)], threshold)
    if policy is not None and (va & np.isfinite(err_full)).any():
        from .policy import apply_policy

        vr = va & np.isfinite(err_full)
        e_model = np.asarray(heads["regressor"].predict(X[vr]), dtype=float)
        clf = heads["classifier"]
        prob = clf.predict_proba(X[vr])[:, positive_column(clf)] if clf is not None else None
        metrics["default_correction"] = _regression_metrics(
            err_full[vr], apply_policy(policy, e_model, prob) + offsets[vr],
            offset_m=baseline["constant_offset_m"], los=los_rows[vr])
        m = metrics["default_correction"]
        say(f"default correction (policy {policy['kind']}, alpha {policy['alpha']}, tau {policy['tau']}) "
            f"validation: MAE {m['mu_corr_m']:.3f} m (model {metrics['regressor']['mu_corr_m']:.3f}, constant "
            f"offset {m['constant_offset']['mu_corr_m']:.3f}, none {m['mu_init_m']:.3f}); LOS harm "
            + (f"{100 * m['los_rows']['harm']:+.1f} %" if "los_rows" in m else "n/a"))
    from .ood import DistributionGuard

    guard = None
    finite_tr = tr_rows & np.isfinite(X).all(axis=1)
    if finite_tr.sum() >= 10:
        guard = DistributionGuard().fit(X[finite_tr], rep.feature_names).get_state()
        if val_mask.any() and (ok & val_mask).any():
            _, _, outside = DistributionGuard.from_state(guard).score(X[ok & val_mask])
            metrics["validation_ood_share"] = float(outside.mean())
            say(f"out-of-distribution guard: {100 * outside.mean():.1f} % of the held-out rows flagged")
    meta = {
        "name": config.name,
        "estimators": estimators_meta,
        "inputs": _inputs(frame[tr_rows], rep),
        "needs_cir": needs_cir(rep),
        "required_inputs": list(getattr(rep, "required_inputs", [])) or None,
        "feature_stats": _feature_stats(X[tr_rows]),
        "ood_guard": guard,
        "baseline": baseline,
        "correction_policy": policy,
        "classifier_threshold": threshold if heads["classifier"] is not None else None,
        "training_data": {**data_fingerprint(frame), "source": source},
        "metrics": metrics,
        "config": config.model_dump(mode="json"),
    }
    say("done")
    return Predictor(
        rep,
        classifier=heads["classifier"],
        regressor=heads["regressor"],
        devices=devices,
        device_agnostic=config.device_agnostic,
        metadata=meta,
    )
