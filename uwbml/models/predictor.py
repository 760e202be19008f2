"""The importable predictor: a representation plus an NLOS classifier and/or a range-error regressor.

::

    from uwbml import Predictor
    p = Predictor.load("models/dw1000-rf")   # metadata.json + estimator files
    df = p.correct(df)   # + pred_nlos_prob, pred_error_m, corrected_distance_m, pred_status

A model directory holds ``metadata.json`` (what the model was made for, how it was
trained, the SHA-256 of every file) and one or two estimator heads written by
:mod:`uwbml.models.persistence` (skops or safetensors + JSON, never pickle).

Rows are never dropped.  A row whose input cannot be turned into the model's features
(no CIR, NaN/inf samples, ``fp_index`` outside the buffer, a CIR the representation
rejects, a diagnostic register the model needs and the row lacks, non-finite features)
gets NaN predictions and a ``pred_status`` naming the reason (:data:`PRED_STATUS`);
``correct(df, on_invalid="raise")`` raises instead.

Models trained by this version also carry an out-of-distribution guard
(:class:`uwbml.models.ood.DistributionGuard`, fitted on the training features) and the
constant-offset baseline (median range error of the training rows).  A row the guard
flags gets ``pred_status = "out_of_distribution"`` and, by default, the constant-offset
correction instead of the model's extrapolation; ``pred_ood_score`` (> 1: outside) is
reported for every scored row, the share in ``out.attrs["uwbml"]`` and in an
:class:`~uwbml.models.ood.OutOfDistributionWarning`.
"""

from __future__ import annotations

import datetime as _dt
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import DataValidationError, InvalidTypeError, InvalidValueError, SchemaError
from .ood import DistributionGuard, OutOfDistributionWarning
from .persistence import (
    ModelFileError,
    estimator_files,
    file_sha256,
    load_estimator,
    save_estimator,
)

__all__ = ["positive_column",
    "METADATA_NAME",
    "PRED_COLUMNS",
    "PRED_STATUS",
    "SCHEMA_VERSION",
    "Predictor",
    "cir_row_status",
    "transform_rows",
]

#: version of the metadata.json layout written by :meth:`Predictor.save`
SCHEMA_VERSION = 1
METADATA_NAME = "metadata.json"
#: metadata.json's own SHA-256 (sha256sum format)
METADATA_SHA_NAME = "metadata.json.sha256"
#: human-readable summary written beside metadata.json (not read back)
MODEL_CARD_NAME = "MODEL_CARD.md"
#: columns :meth:`Predictor.correct` adds
PRED_COLUMNS = ("pred_nlos_prob", "pred_nlos", "pred_error_m", "corrected_distance_m", "pred_ood_score", "pred_status")
#: values of ``pred_status``: ``ok`` or why the row has NaN predictions
PRED_STATUS = (
    "ok",
    "missing_cir",  # cir_re null (or cir_im null for a complex-baseband device and cir_re not a magnitude >= 0)
    "invalid_cir",  # NaN/inf samples, empty buffer, cir_re/cir_im lengths differ, bad cir_period_ns
    "missing_fp_index",  # fp_index null or NaN
    "fp_index_out_of_range",  # fp_index outside [0, CIR length)
    "representation_error",  # the representation rejected the row
    "nonfinite_features",  # the representation returned NaN/inf
    "missing_diagnostics",  # a diagnostic register the model needs is absent (diagnostic_features)
    "out_of_distribution",  # outside the training distribution (see on_ood): fallback, not the model
)
#: what :meth:`Predictor.correct` does with rows outside the training distribution
ON_OOD = ("fallback", "predict", "nan")
HEADS = ("classifier", "regressor")
#: data columns every CIR model reads
BASE_COLUMNS = ("device", "measured_distance_m", "cir_re", "fp_index", "cir_period_ns")
#: data columns a model without CIR input (``diagnostic_features``) reads
DIAG_BASE_COLUMNS = ("device", "measured_distance_m")


def needs_cir(rep: Any) -> bool:
    """Whether a representation reads CIRs (every one except ``diagnostic_features``)."""
    return bool(getattr(rep, "needs_cir", True))


def represent(rep: Any, frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """A fitted representation's matrix and ``pred_status`` for every row (NaN rows where not ``ok``).

    CIR representations: :func:`cir_row_status`, then :func:`transform_rows`; a representation
    with ``transform_status`` (``diagnostic_features``) gives both in one pass over the inputs."""
    if needs_cir(rep):
        from ..features.cir_windows import CirBlocks

        blocks = CirBlocks(frame)  # each buffer copied once, for the checks and the representation
        return transform_rows(rep, frame, cir_row_status(frame, cir_blocks=blocks), cir_blocks=blocks)
    X, status = rep.transform_status(frame)
    status = np.asarray(status, dtype=object).copy()
    status[(status == "ok") & ~np.isfinite(X).all(axis=1)] = "nonfinite_features"
    X[status != "ok"] = np.nan
    return X, status


def _cir_kinds(devices: np.ndarray) -> dict[str, str]:
    from ..devices import get_device

    return {d: get_device(d).cir_kind for d in pd.unique(devices)}


def cir_row_status(frame: pd.DataFrame, *, cir_blocks: Any = None) -> np.ndarray:
    """Per-row validity of the CIR inputs, before any representation runs.

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows.
    cir_blocks : uwbml.features.cir_windows.CirBlocks, optional
        ``frame``'s buffers, already stacked (made here otherwise).

    Returns
    -------
    ndarray of object (str), shape (n,)
        ``"ok"`` or one of the reasons in :data:`PRED_STATUS`.
    """
    n = len(frame)
    status = np.full(n, "ok", dtype=object)
    if n == 0:
        return status
    if cir_blocks is None:
        from ..features.cir_windows import CirBlocks

        cir_blocks = CirBlocks(frame)
    devices = frame["device"].astype(str).to_numpy()
    kinds = _cir_kinds(devices)
    has_re = ~frame["cir_re"].isna().to_numpy()
    lengths = cir_blocks.lengths("cir_re")
    rows = np.arange(n)
    # a NaN or inf anywhere in a buffer makes its float64 sum non-finite
    sums = cir_blocks.row_sums("cir_re", rows)
    bad = has_re & ((lengths == 0) | ~np.isfinite(sums))
    complex_rows = np.isin(devices, [d for d, k in kinds.items() if k == "complex_baseband"])
    if complex_rows.any():
        # a complex chip's row without cir_im is a magnitude-only CIR (the contract: every
        # cir_re sample >= 0, e.g. eWINE); with a negative sample it is missing its imaginary part
        has_im = (~frame["cir_im"].isna().to_numpy()) if "cir_im" in frame.columns else np.zeros(n, dtype=bool)
        idx = np.flatnonzero(complex_rows & has_re)
        mag = idx[~has_im[idx]]
        mins = cir_blocks.row_mins("cir_re", mag)
        status[mag[~(mins >= 0)]] = "missing_cir"
        if "cir_im" in frame.columns:
            with_im = idx[has_im[idx]]
            same = cir_blocks.lengths("cir_im")[with_im] == lengths[with_im]
            bad[with_im[~same]] = True
            with_im = with_im[same]
            bad[with_im[~np.isfinite(cir_blocks.row_sums("cir_im", with_im))]] = True
    period = pd.to_numeric(frame["cir_period_ns"], errors="coerce").to_numpy(dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad |= ~(period > 0)
    status[bad] = "invalid_cir"
    status[~has_re] = "missing_cir"
    fp = pd.to_numeric(frame["fp_index"], errors="coerce").to_numpy(dtype=np.float64)
    ok = status == "ok"
    status[ok & ~np.isfinite(fp)] = "missing_fp_index"
    ok = status == "ok"
    with np.errstate(invalid="ignore"):
        status[ok & ((fp < 0) | (fp >= lengths))] = "fp_index_out_of_range"
    return status


def transform_rows(
    rep: Any, frame: pd.DataFrame, status: np.ndarray, *, cir_blocks: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """``rep.transform`` on the rows whose status is ``ok``; NaN rows elsewhere.

    A ``ValueError`` from the representation on the batch is resolved row by row
    (only then), so one bad row costs its own prediction, not the batch.  With
    ``cir_blocks`` (``frame``'s stacked buffers, :class:`~uwbml.features.cir_windows.CirBlocks`)
    a uwbml representation reads its CIRs from them instead of stacking them again.

    Returns
    -------
    X : ndarray of float32, shape (n, d)
    status : ndarray of object, shape (n,)
        Updated with ``representation_error`` / ``nonfinite_features``.
    """
    status = status.copy()
    idx = np.flatnonzero(status == "ok")
    d = len(rep.feature_names)
    X = np.full((len(frame), d), np.nan, dtype=np.float32)
    if idx.size:
        sub = frame.iloc[idx]
        try:
            X[idx] = _transform(rep, sub, None if cir_blocks is None else cir_blocks.subset(idx))
        except ValueError:
            for i in idx:
                try:
                    X[i] = rep.transform(frame.iloc[[i]])[0]
                except ValueError:
                    status[i] = "representation_error"
    nonfinite = (status == "ok") & ~np.isfinite(X).all(axis=1)
    status[nonfinite] = "nonfinite_features"
    X[status != "ok"] = np.nan
    return X, status


def _transform(rep: Any, frame: pd.DataFrame, cir_blocks: Any) -> np.ndarray:
    """``rep.transform(frame)``, from ``cir_blocks`` where the representation reads them."""
    from ..features.representation import Representation

    if cir_blocks is not None and isinstance(rep, Representation) and type(rep).transform is Representation.transform:
        return rep._transform(frame, cir_blocks)
    return rep.transform(frame)


def _representation_from_state(name: str, state: dict) -> Any:
    from ..features.representation import REPRESENTATIONS, make_representation

    if name not in REPRESENTATIONS:
        raise ModelFileError(
            f"unknown representation {name!r}; known: {', '.join(REPRESENTATIONS)}"
        )
    return type(make_representation(name)).from_state(state)


def positive_column(est: Any) -> int:
    """Column of ``est.predict_proba`` that is the NLOS class (1, True or "nlos")."""
    classes = list(getattr(est, "classes_", [0, 1]))
    for c in (1, True, "nlos"):
        if c in classes:
            return classes.index(c)
    return len(classes) - 1



def _check_metadata_shape(meta: dict, mpath: Path) -> None:
    """The structure the loader walks: a clear error for a list where a mapping belongs."""

    def need(value, kind, where):
        if not isinstance(value, kind):
            want = "a mapping" if kind is dict else "a string"
            raise ModelFileError(f"{mpath}: {where} must be {want}, got {type(value).__name__} {value!r:.60}")

    need(meta.get("representation"), dict, "'representation'")
    estimators = meta.get("estimators")
    if estimators is None:
        return
    need(estimators, dict, "'estimators'")
    for head, info in estimators.items():
        if info is None:
            continue
        need(info, dict, f"'estimators.{head}'")
        files = info.get("files")
        if files is not None:
            need(files, dict, f"'estimators.{head}.files'")
            for name, digest in files.items():
                need(digest, str, f"'estimators.{head}.files.{name}'")

class Predictor:
    """Detect and correct ranging errors with a saved representation + estimators.

    Parameters
    ----------
    representation : fitted representation
        A :mod:`uwbml.features.representation` object (``transform``,
        ``feature_names``, ``get_state``, ``name``).
    classifier : fitted estimator, optional
        NLOS classifier (``predict_proba``; the positive class is NLOS).
    regressor : fitted estimator, optional
        Range-error regressor: ``measured - true`` distance in metres.
    devices : sequence of str
        Device ids the model was trained for.
    device_agnostic : bool
        Accept rows of any device (only sensible with a device-agnostic
        representation); otherwise :meth:`correct` refuses other devices.
    metadata : dict, optional
        Training record (``training_data``, ``metrics``, ``config``,
        ``estimators`` names, ``inputs``, ``feature_stats``), kept in ``metadata.json``.
    """

    def __init__(
        self,
        representation: Any,
        *,
        classifier: Any = None,
        regressor: Any = None,
        devices: tuple[str, ...] | list[str] = (),
        device_agnostic: bool = False,
        metadata: dict | None = None,
    ) -> None:
        if classifier is None and regressor is None:
            raise InvalidValueError("Predictor needs a classifier, a regressor or both; got neither")
        self.representation = representation
        self.classifier = classifier
        self.regressor = regressor
        self.devices = tuple(sorted(devices))
        self.device_agnostic = bool(device_agnostic)
        self.metadata = dict(metadata or {})
        self.source = None  # the directory it was loaded from, for messages

    # ------------------------------------------------------------------ info
    @property
    def feature_names(self) -> list[str]:
        return list(self.representation.feature_names)

    def __repr__(self) -> str:
        heads = [h for h in HEADS if getattr(self, h) is not None]
        return (
            f"Predictor(representation={self.representation.name!r}, heads={heads}, devices={list(self.devices)}, "
            f"device_agnostic={self.device_agnostic})"
        )

    def _label(self) -> str:
        return (
            f"model {self.source}"
            if self.source
            else f"model {self.metadata.get('name') or self!r}"
        )

    # ------------------------------------------------------------ prediction
    def predict_matrix(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both heads on a representation matrix (all rows assumed valid).

        Parameters
        ----------
        X : ndarray of shape (n, n_features)
            Output of the representation's ``transform``.

        Returns
        -------
        nlos_prob, error_m : ndarray of float64, shape (n,)
            NaN where the head is absent.
        """
        X = np.asarray(X, dtype=np.float32)
        n = len(X)
        prob = np.full(n, np.nan)
        err = np.full(n, np.nan)
        if n == 0:
            return prob, err
        if self.classifier is not None:
            prob = np.asarray(self.classifier.predict_proba(X), dtype=np.float64)[
                :, positive_column(self.classifier)
            ]
        if self.regressor is not None:
            err = np.asarray(self.regressor.predict(X), dtype=np.float64).reshape(n)
        return prob, err

    def check_frame(self, df: pd.DataFrame) -> None:
        """Raise if ``df`` lacks a needed column or holds data the model was not made for.

        Raises
        ------
        SchemaError
            A required column is missing (the message names it).
        DataValidationError
            Rows of a device outside :attr:`devices` (unless device-agnostic), or
            a device whose CIR sampling differs from the training data.
        """
        base = BASE_COLUMNS if needs_cir(self.representation) else DIAG_BASE_COLUMNS
        for c in base:
            if c not in df.columns:
                hint = (" (this model reads CIRs; a log with only diagnostic registers needs a "
                        "diagnostic_features model such as configs/models/dw1000-diag-gbt.yaml)"
                        if c.startswith(("cir", "fp_index")) else "")
                raise SchemaError(
                    f"{self._label()}: input frame has no column {c!r} (needed: {', '.join(base)}){hint}"
                )
        present = sorted(map(str, pd.unique(df["device"].astype(str))))
        calibrated = getattr(self.representation, "calibrated_devices", None)
        if calibrated is not None:
            uncal = [d for d in present if d not in calibrated]
            if uncal:
                raise DataValidationError(
                    f"{self._label()}: no LOS calibration for device(s) {', '.join(uncal)} "
                    f"({int(df['device'].astype(str).isin(uncal).sum())} rows; calibrated: {', '.join(calibrated) or 'none'}). "
                    "Call Predictor.calibrate(los_rows) with that device's LOS rows at known distances "
                    "(true_distance_m, condition 'los') first."
                )
        if self.device_agnostic:
            return
        foreign = [d for d in present if d not in self.devices]
        if foreign:
            raise DataValidationError(
                f"{self._label()} was trained for device(s) {', '.join(self.devices)} and is not device-agnostic; "
                f"refusing rows of device {', '.join(foreign)} ({int(df['device'].astype(str).isin(foreign).sum())} rows). "
                "Use a model trained on that device or a device-agnostic one."
            )
        inputs = self.metadata.get("inputs") or {}
        if "cir_period_ns" in df.columns:
            for d in present:
                want = (inputs.get(d) or {}).get("cir_period_ns")
                if want is None:
                    continue
                got = pd.to_numeric(
                    df.loc[df["device"].astype(str) == d, "cir_period_ns"], errors="coerce"
                ).median()
                if np.isfinite(got) and not np.isclose(got, want, rtol=1e-3):
                    raise DataValidationError(
                        f"{self._label()}: device {d} rows have cir_period_ns {got:g}, the model was trained on "
                        f"{want:g} ns CIRs; its representation {self.representation.name!r} is not device-agnostic"
                    )

    def features(self, df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        """The representation of every row plus its ``pred_status`` (NaN rows where not ``ok``)."""
        self.check_frame(df)
        return represent(self.representation, df)

    @property
    def guard(self) -> DistributionGuard | None:
        """The out-of-distribution guard fitted at training (None for older model files)."""
        state = self.metadata.get("ood_guard")
        if not state:
            return None
        cached = getattr(self, "_guard", None)
        if cached is None or cached[0] is not state:
            try:
                g = DistributionGuard.from_state(state)
            except ValueError as exc:
                raise ModelFileError(f"{self._label()}: {exc}") from None
            if g.feature_names != self.feature_names:
                raise ModelFileError(
                    f"{self._label()}: ood_guard features {g.feature_names} differ from the model's {self.feature_names}"
                )
            self._guard = (state, g)
        return self._guard[1]

    @property
    def threshold(self) -> float:
        """NLOS-probability threshold of ``pred_nlos`` (learned at training: the best out-of-fold
        balanced accuracy; 0.5 for models without one).  An adaptation moves the probabilities
        (a logit shift), not this threshold."""
        t = self.metadata.get("classifier_threshold")
        return 0.5 if t is None else float(t)

    def adapt(self, df: pd.DataFrame, labels: Any = None, **kw) -> Predictor:
        """A copy adapted to a target site's rows (:func:`uwbml.models.adaptation.adapt`):
        unlabelled (``labels=None``: the NLOS threshold from the target's own probabilities, the
        offsets from residual self-labels where epochs have enough anchors) or few-shot
        (``labels=True`` to use the truth columns of ``df``, or an array of range errors)."""
        from .adaptation import adapt

        return adapt(self, df, labels=labels, **kw)

    @property
    def fallback_offset_m(self) -> float | None:
        """Constant-offset correction (median training range error, m) used for out-of-distribution rows."""
        v = (self.metadata.get("baseline") or {}).get("constant_offset_m")
        return None if v is None else float(v)

    def correct(self, df: pd.DataFrame, *, on_invalid: str = "nan", on_ood: str = "fallback",
                policy: str = "learned") -> pd.DataFrame:
        """Predict the NLOS probability and range error of every row and correct the range.

        Parameters
        ----------
        df : DataFrame
            Data-contract rows with ``device``, ``measured_distance_m`` and the model's
            inputs: ``cir_re`` (+ ``cir_im`` for complex devices), ``fp_index``,
            ``cir_period_ns`` for a CIR model; the diagnostic registers of
            :attr:`~uwbml.features.diagnostics.DiagnosticFeatures.required_inputs` for a
            ``diagnostic_features`` model.
        on_invalid : "nan" or "raise"
            Rows whose input is unusable: NaN predictions with the reason in
            ``pred_status`` (default), or a :class:`DataValidationError` naming
            the first such row.
        on_ood : "fallback", "predict" or "nan"
            Rows outside the training distribution (:attr:`guard`): the constant-offset
            correction and no NLOS probability (default), the model's own prediction, or
            NaN.  Their status is ``out_of_distribution`` in every case.
        policy : "learned" or "model"
            ``pred_error_m`` from the correction policy learned at training
            (:mod:`uwbml.models.policy`: shrinkage toward the constant offset and an NLOS
            gate, chosen so that the correction does not harm LOS rows; default), or the
            regressor's own prediction.  Models without a policy use the regressor's.

        Returns
        -------
        DataFrame
            A copy of ``df`` (same index and row order) with ``pred_nlos_prob``
            (0-1; NaN without a classifier), ``pred_error_m`` (m; NaN without a
            regressor), ``corrected_distance_m = measured_distance_m -
            pred_error_m`` (NaN without a regressor), ``pred_nlos`` (``pred_nlos_prob >=``
            :attr:`threshold`, nullable boolean), ``pred_ood_score`` (guard score,
            > 1 outside; NaN without a guard) and ``pred_status``.  ``out.attrs["uwbml"]``
            holds the status counts and the out-of-distribution share.
        """
        if on_invalid not in ("nan", "raise"):
            raise InvalidValueError(f"on_invalid must be 'nan' or 'raise', got {on_invalid!r}")
        if on_ood not in ON_OOD:
            raise InvalidValueError(f"on_ood must be one of {', '.join(ON_OOD)}, got {on_ood!r}")
        if policy not in ("learned", "model"):
            raise InvalidValueError(f"policy must be 'learned' or 'model', got {policy!r}")
        X, status = self.features(df)
        ok = status == "ok"
        if on_invalid == "raise" and not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            raise DataValidationError(
                f"{self._label()}: row {i} (index {df.index[i]!r}, device {df['device'].iloc[i]}) has unusable input: "
                f"{status[i]}; {int((~ok).sum())} of {len(df)} rows are affected (on_invalid='nan' keeps them with NaN)"
            )
        n = len(df)
        prob, err, score = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        ood = np.zeros(n, dtype=bool)
        by_feature: dict[str, int] = {}
        if ok.any():
            prob[ok], err[ok] = self.predict_matrix(X[ok])
            from .policy import shift_probability

            ad = self.metadata.get("adaptation") or {}
            shift = float(ad.get("logit_shift") or 0.0)
            # the correction's NLOS gate moves with the threshold only where adapt() had evidence
            # (self-labels, labelled rows); older adapted models have no gate_shift: both move
            gate_shift = float(ad.get("gate_shift", shift) or 0.0)
            raw = prob[ok]
            if self.classifier is not None:
                prob[ok] = shift_probability(raw, shift)  # the target site's threshold (adapt)
            pol = self.metadata.get("correction_policy")
            if policy == "learned" and pol and self.regressor is not None:
                from .policy import apply_policy

                gate = shift_probability(raw, gate_shift) if self.classifier is not None else None
                # in the regressor's target space (before a calibrated chip's offset is added back)
                err[ok] = apply_policy(pol, err[ok], gate)
            if hasattr(self.representation, "error_from_residual") and self.regressor is not None:
                # calibrated representation: the regressor predicts the error beyond the chip's offset
                err[ok] = self.representation.error_from_residual(err[ok], df[ok])
            recal = (self.metadata.get("adaptation") or {}).get("error_recalibration")
            if recal and self.regressor is not None:  # adapt(): e' = a + b e (m), fitted on the target site
                err[ok] = float(recal["a_m"]) + float(recal["b"]) * err[ok]
            g = self.guard
            if g is not None:
                s, out_rng, outside = g.score(X[ok])
                score[ok] = s
                ood[np.flatnonzero(ok)[outside]] = True
                by_feature = g.explain(X[ok], out_rng)
        if ood.any():
            status[ood] = "out_of_distribution"
            if on_ood == "fallback":
                prob[ood] = np.nan
                resid = (self.metadata.get("baseline") or {}).get("residual_offset_m")
                if self.regressor is None or self.fallback_offset_m is None:
                    err[ood] = np.nan
                elif resid is not None and hasattr(self.representation, "error_from_residual"):
                    # a calibrated chip's own offset plus the training median beyond it
                    err[ood] = self.representation.error_from_residual(np.full(int(ood.sum()), float(resid)), df[ood])
                else:
                    err[ood] = self.fallback_offset_m
            elif on_ood == "nan":
                prob[ood], err[ood] = np.nan, np.nan
        scored = int(ok.sum())
        summary = {
            "n_rows": n,
            "status_counts": {k: int(v) for k, v in pd.Series(status).value_counts().items()},
            "out_of_distribution_share": float(ood.sum() / scored) if scored else float("nan"),
            "out_of_distribution_by_feature": by_feature,
            "on_ood": on_ood,
            "policy": (self.metadata.get("correction_policy") or {}).get("kind") if policy == "learned" else "model",
        }
        if ood.any():
            top = ", ".join(f"{k} ({v})" for k, v in sorted(by_feature.items(), key=lambda kv: -kv[1])[:4])
            what = {"fallback": f"the constant-offset correction ({self.fallback_offset_m:+.3f} m) is used for them"
                    if self.fallback_offset_m is not None else "they get no correction (the model has no baseline offset)",
                    "predict": "the model's predictions are kept (on_ood='predict')",
                    "nan": "their predictions are NaN (on_ood='nan')"}[on_ood]
            warnings.warn(
                f"{self._label()}: {int(ood.sum())} of {scored} rows ({100 * ood.sum() / scored:.1f} %) are outside the "
                f"training distribution{'; out of range: ' + top if top else ' (multivariate score)'}; {what}",
                OutOfDistributionWarning, stacklevel=2)
        out = df.copy()
        out["pred_nlos_prob"] = prob
        nlos = pd.array(prob >= self.threshold, dtype="boolean")
        nlos[~np.isfinite(prob)] = pd.NA
        out["pred_nlos"] = nlos
        out["pred_error_m"] = err
        out["corrected_distance_m"] = (
            pd.to_numeric(df["measured_distance_m"], errors="coerce").to_numpy(float) - err
        )
        out["pred_ood_score"] = score
        out["pred_status"] = status.astype(str)
        out.attrs["uwbml"] = summary
        return out

    def calibrate(self, df: pd.DataFrame) -> Predictor:
        """Add (or replace) the LOS calibration of the devices in ``df``; returns ``self``.

        Only for a calibrated representation (``agnostic_link_features``): the chip's
        antenna-delay offset and LOS link budget, from its LOS rows at known distances
        (``true_distance_m``, ``condition == "los"`` or ``los``), as every UWB deployment
        calibrates the antenna delay.  :meth:`save` keeps it.

        Raises
        ------
        DataValidationError
            The representation needs no calibration, or ``df`` has no usable LOS rows.
        """
        if not hasattr(self.representation, "add_calibration"):
            raise DataValidationError(
                f"{self._label()}: representation {self.representation.name!r} takes no per-device calibration"
            )
        self.representation.add_calibration(df)
        return self

    # ------------------------------------------------------------ persistence
    def save(self, path_dir: str | Path) -> Path:
        """Write ``metadata.json`` and the estimator files into ``path_dir``.

        Returns
        -------
        Path of ``metadata.json``.
        """
        from .._version import __version__

        d = Path(path_dir)
        d.mkdir(parents=True, exist_ok=True)
        estimators: dict[str, Any] = {}
        for head in HEADS:
            est = getattr(self, head)
            for stale in d.glob(f"{head}.*"):
                if stale.suffix in (".skops", ".safetensors", ".json"):
                    stale.unlink()
            if est is None:
                estimators[head] = None
                continue
            info = save_estimator(est, d, head)
            prev = (self.metadata.get("estimators") or {}).get(head) or {}
            estimators[head] = {"name": prev.get("name"), "params": prev.get("params", {}), **info}
        rep = self.representation
        meta = {
            "schema_version": SCHEMA_VERSION,
            "uwbml_version": __version__,
            "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "name": self.metadata.get("name"),
            "devices": list(self.devices),
            "device_agnostic": self.device_agnostic,
            "representation": {
                "name": rep.name,
                "kind": getattr(rep, "kind", None),
                "state": rep.get_state(),
            },
            "features": self.feature_names,
            "estimators": estimators,
        }
        for k, v in self.metadata.items():
            meta.setdefault(k, v)
        path = d / METADATA_NAME
        path.write_text(json.dumps(meta, indent=2, default=_json_default) + "\n")
        # metadata.json's own SHA-256: it holds every other file's digest (issue 16)
        (d / METADATA_SHA_NAME).write_text(f"{file_sha256(path)}  {METADATA_NAME}\n")
        self.metadata = meta
        (d / MODEL_CARD_NAME).write_text(model_card(meta))
        return path

    @classmethod
    def load(cls, path_dir: str | Path) -> Predictor:
        """Read a model directory written by :meth:`save` (or ``uwbml train``).

        Every estimator file is checked against the SHA-256 recorded in
        ``metadata.json`` and loaded with the safe loaders of
        :mod:`uwbml.models.persistence`.

        Raises
        ------
        ModelFileError
            Missing/invalid metadata, an unknown schema version or
            representation, a file whose digest changed.
        UntrustedModelError
            A file that names types or classes outside the trusted lists.
        """
        d = Path(path_dir)
        mpath = d / METADATA_NAME
        if not mpath.is_file():
            raise ModelFileError(f"{d}: not a model directory (no {METADATA_NAME})")
        spath = d / METADATA_SHA_NAME
        if not spath.is_file():
            raise ModelFileError(f"{spath}: missing; {METADATA_NAME} cannot be verified (a model directory written "
                                 "by this uwbml has it: re-save the model with Predictor.save)")
        if spath.read_text().split()[:1] != [file_sha256(mpath)]:
            raise ModelFileError(f"{mpath}: SHA-256 differs from {METADATA_SHA_NAME}; the metadata was modified "
                                 "after the model was saved")
        try:
            meta = json.loads(mpath.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ModelFileError(f"{mpath}: not valid JSON ({exc})") from exc
        if not isinstance(meta, dict) or meta.get("schema_version") != SCHEMA_VERSION:
            got = meta.get("schema_version") if isinstance(meta, dict) else None
            raise ModelFileError(
                f"{mpath}: schema_version {got!r}, this uwbml reads {SCHEMA_VERSION}"
            )
        _check_metadata_shape(meta, mpath)
        try:
            rep_meta = meta["representation"]
            rep = _representation_from_state(rep_meta["name"], rep_meta.get("state") or {})
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ModelFileError):
                raise ModelFileError(f"{mpath}: {exc}") from None
            raise ModelFileError(
                f"{mpath}: bad representation entry ({type(exc).__name__}: {exc})"
            ) from exc
        heads: dict[str, Any] = {}
        for head in HEADS:
            info = (meta.get("estimators") or {}).get(head)
            if not info:
                heads[head] = None
                continue
            listed = info.get("files") or {}
            # every file the loader will read must carry a digest: an emptied or shortened list
            # must not skip the check
            unlisted = [f for f in estimator_files(d, head) if f not in listed]
            if unlisted or not listed:
                first = unlisted[0] if unlisted else f"{head}.*"
                raise ModelFileError(f"{d / first}: read by the {head} loader but not listed with a SHA-256 in "
                                     f"{METADATA_NAME} (an emptied or shortened files list); refusing to load")
            for fname, digest in listed.items():
                fpath = d / fname
                if not fpath.is_file():
                    raise ModelFileError(
                        f"{fpath}: missing ({head} file listed in {METADATA_NAME})"
                    )
                if file_sha256(fpath) != digest:
                    raise ModelFileError(
                        f"{fpath}: SHA-256 differs from {METADATA_NAME}; the file was modified after the model was saved"
                    )
            est = load_estimator(d, head)
            got = (
                type(est).__name__
                if info.get("format") == "safetensors"
                else f"{type(est).__module__}.{type(est).__qualname__}"
            )
            if info.get("class") and got != info["class"]:
                raise ModelFileError(
                    f"{d}: {head} file holds a {got}, {METADATA_NAME} says {info['class']}"
                )
            heads[head] = est
        p = cls(
            rep,
            classifier=heads["classifier"],
            regressor=heads["regressor"],
            devices=meta.get("devices") or (),
            device_agnostic=bool(meta.get("device_agnostic", False)),
            metadata=meta,
        )
        p.source = str(d)
        return p


def _fmt(x: Any, spec: str = ".3f") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and x == x else "n/a"


def model_card(meta: dict) -> str:
    """A short markdown model card from ``metadata.json``: what the model needs, what it was
    trained on, how it did on held-out sessions beside the constant offset, what it does by default."""
    rep = meta.get("representation") or {}
    m = meta.get("metrics") or {}
    reg, dc, clf = m.get("regressor") or {}, m.get("default_correction") or {}, m.get("classifier") or {}
    needs = (f"the diagnostic registers {', '.join(meta['required_inputs'])} (no CIR)"
             if meta.get("needs_cir") is False and meta.get("required_inputs")
             else "CIRs (cir_re, cir_im for complex chips), fp_index, cir_period_ns")
    dropped = ((rep.get("state") or {}).get("dropped") or {})
    pol = meta.get("correction_policy") or {}
    td = meta.get("training_data") or {}
    L = [f"# Model card: {meta.get('name') or 'unnamed model'}", "",
         f"- Devices: {', '.join(meta.get('devices') or []) or 'any'} (device-agnostic: {meta.get('device_agnostic')})",
         f"- Representation: `{rep.get('name')}`, {len(meta.get('features') or [])} features: "
         + ", ".join(meta.get("features") or []),
         f"- Inputs each row needs: device, measured_distance_m and {needs}"]
    if dropped:
        L.append("- Left out at training (inputs missing): " + "; ".join(f"{k} ({v})" for k, v in dropped.items()))
    L += [f"- Trained on: {td.get('source') or 'unknown source'}, {td.get('n_rows')} rows, {td.get('n_sessions')} sessions "
          f"(SHA-256 {str(td.get('sha256'))[:12]}...)",
          "- Heads: " + ", ".join(f"{h}: {(e or {}).get('name')}" for h, e in (meta.get("estimators") or {}).items()), "",
          "## Held-out sessions", ""]
    if reg:
        co = reg.get("constant_offset") or {}
        L += [f"- Range error MAE: none {_fmt(reg.get('mu_init_m'))} m, constant offset {_fmt(co.get('mu_corr_m'))} m, "
              f"model {_fmt(reg.get('mu_corr_m'))} m, default correction {_fmt(dc.get('mu_corr_m'))} m",
              f"- LOS rows (MAE after / before - 1): model {_fmt((reg.get('los_rows') or {}).get('harm'), '+.1%')}, "
              f"default {_fmt((dc.get('los_rows') or {}).get('harm'), '+.1%')}"]
    if clf:
        L.append(f"- NLOS: balanced accuracy {_fmt(clf.get('balanced_accuracy'))} at threshold "
                 f"{_fmt(clf.get('threshold'))}, AUC {_fmt(clf.get('auc'))}")
    if not reg and not clf:
        L.append("- none (trained without held-out sessions)")
    L += ["", "## What `Predictor.correct` does by default", "",
          f"- Correction policy: {pol.get('kind', 'model as is')}, alpha {pol.get('alpha')}, NLOS gate {pol.get('tau')} "
          f"(uwbml.models.policy)",
          f"- Rows outside the training distribution (uwbml.models.ood): constant offset "
          f"{_fmt((meta.get('baseline') or {}).get('constant_offset_m'), '+.3f')} m, no NLOS probability",
          f"- Adaptation: {(meta.get('adaptation') or {}).get('mode', 'none')}", ""]
    return "\n".join(L)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set)):
        return list(o)
    raise InvalidTypeError(f"not JSON serialisable: {type(o).__name__}")
