"""Two-sample tests between measured and simulated CIR features.

* :func:`wasserstein_table` -- per feature, the 1-D Wasserstein distance and
  the same divided by the measured feature's IQR;
* :func:`classifier_test` -- a gradient-boosted classifier that tries to tell
  measured from simulated rows: its cross-validated ROC AUC (0.5:
  indistinguishable) and the permutation importance of every feature.

Why the folds hold out whole sessions
-------------------------------------
The measured rows of one session share one physical channel (a static
geometry: Kolakowski 2018 records ~150 frames per anchor-tag pair), so they sit
in a tight cluster of feature space, while the simulator draws a fresh channel
for every row.  With folds of random rows, a classifier learns the clusters: it
scores a test row as "measured" because rows of the *same session* were in its
training fold.  That is not a difference between the simulator and the chip --
two sets simulated with the *same* setup, one with a static channel per
session, are told apart with a row-fold AUC of 0.999 and a session-fold AUC of
0.55 (``tests/test_cir_loop.py``).  :func:`classifier_test` therefore uses
folds of whole sessions (measured rows and their simulated counterparts
together, :class:`~sklearn.model_selection.GroupKFold`), so the AUC measures
what generalises to a geometry the classifier has not seen; the row-fold AUC
is reported beside it (``auc_rows``) for comparison with earlier reports.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["wasserstein_table", "classifier_test"]


def wasserstein_table(meas: pd.DataFrame, sim: pd.DataFrame, features: Sequence[str]) -> dict:
    """Per-feature 1-D Wasserstein distances, raw and over the measured IQR.

    Returns
    -------
    dict
        ``wasserstein`` (feature's unit), ``wasserstein_normalised`` (divided
        by the measured IQR; where that is 0 -- a discrete feature, or a point
        mass such as ``fp_to_peak_db`` of LOS rows whose first path is their
        peak -- by the IQR of both samples pooled, then by the pooled std: a
        measured std of a point mass would blow any mismatch up without
        bound), ``scale`` (that divisor), ``distance`` (mean of the normalised
        ones).  Non-finite values are left out; a feature without finite
        values on a side gets NaN.
    """
    from scipy.stats import wasserstein_distance

    raw, norm, scale = {}, {}, {}
    for f in features:
        a = meas[f].to_numpy(dtype=float)
        b = sim[f].to_numpy(dtype=float)
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if len(a) == 0 or len(b) == 0:
            raw[f] = norm[f] = scale[f] = float("nan")
            continue
        q75, q25 = np.percentile(a, [75, 25])
        s = q75 - q25
        if not s > 0:  # a discrete feature or a point mass: the pooled spread
            both = np.r_[a, b]
            q75, q25 = np.percentile(both, [75, 25])
            s = q75 - q25 if q75 > q25 else float(np.std(both))
        s = s if s > 0 else 1.0
        raw[f] = float(wasserstein_distance(a, b))
        scale[f] = float(s)
        norm[f] = raw[f] / s
    vals = np.array([v for v in norm.values() if np.isfinite(v)])
    return {
        "wasserstein": raw,
        "wasserstein_normalised": norm,
        "scale": scale,
        "distance": float(vals.mean()) if len(vals) else float("nan"),
    }


def _classifier(seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(
        max_iter=60, learning_rate=0.1, max_leaf_nodes=15, min_samples_leaf=20, early_stopping=False, random_state=seed
    )


def classifier_test(
    meas: pd.DataFrame,
    sim: pd.DataFrame,
    features: Sequence[str],
    *,
    seed: int = 0,
    folds: int = 5,
    importance_repeats: int = 0,
    row_folds: bool = True,
) -> dict:
    """Cross-validated classifier two-sample test: measured (1) against simulated (0) rows.

    Parameters
    ----------
    meas, sim : DataFrame
        Feature rows; a ``session`` column (in both) gives the folds.
    features : sequence of str
    seed : int
        Classifier, fold and permutation seed.
    folds : int
        Number of folds (at most the number of sessions).
    importance_repeats : int
        Permutations per feature and fold for the importance (0: none).
    row_folds : bool
        Also compute the AUC with folds of random rows (``auc_rows``).

    Returns
    -------
    dict
        ``auc``: ROC AUC of the out-of-fold probabilities, folds of whole
        sessions (:class:`~sklearn.model_selection.GroupKFold`; stratified
        random-row folds when there is no ``session`` column or fewer than two
        sessions) -- 0.5 indistinguishable, 1 separable; ``auc_rows``: the
        same with stratified random-row folds (NaN unless ``row_folds``);
        ``folds``: ``"session"`` or ``"row"``; ``n_sessions``;
        ``importance``: feature -> mean decrease of the test-fold AUC when the
        feature is permuted among that fold's rows (``importance_repeats``
        times per fold), empty if not computed.  NaN AUCs where a side has
        fewer than ``2 * folds`` rows.
    """
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import GroupKFold, StratifiedKFold
    from threadpoolctl import threadpool_limits

    feats = list(features)
    x = np.vstack([meas[feats].to_numpy(dtype=float), sim[feats].to_numpy(dtype=float)])
    y = np.r_[np.ones(len(meas)), np.zeros(len(sim))]
    out = {"auc": float("nan"), "auc_rows": float("nan"), "folds": "row", "n_sessions": 0, "importance": {}}
    if min(len(meas), len(sim)) < 2 * folds:
        return out
    groups = None
    if "session" in meas.columns and "session" in sim.columns:
        groups = np.r_[meas["session"].astype(str).to_numpy(), sim["session"].astype(str).to_numpy()]
        out["n_sessions"] = int(len(set(groups)))
    rng = np.random.default_rng(seed)
    if groups is not None and out["n_sessions"] >= 2:
        splits = list(GroupKFold(n_splits=min(folds, out["n_sessions"])).split(x, y, groups))
        out["folds"] = "session"
    else:
        splits = list(StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed).split(x, y))
    prob = np.full(len(y), np.nan)
    drops = {f: [] for f in feats}
    # one OpenMP thread: after the simulator's worker threads, a multi-threaded fit was seen
    # to stall indefinitely on a 2-core machine; single-threaded it takes about a second
    with threadpool_limits(limits=1, user_api="openmp"):
        for train, test in splits:
            clf = _classifier(seed).fit(x[train], y[train])
            prob[test] = clf.predict_proba(x[test])[:, 1]
            if importance_repeats and len(set(y[test])) == 2:
                base = roc_auc_score(y[test], prob[test])
                for j, f in enumerate(feats):
                    for _ in range(importance_repeats):
                        xp = x[test].copy()
                        xp[:, j] = xp[rng.permutation(len(test)), j]
                        drops[f].append(base - roc_auc_score(y[test], clf.predict_proba(xp)[:, 1]))
        out["auc"] = float(roc_auc_score(y, prob))
        if row_folds and out["folds"] == "session":
            from sklearn.model_selection import cross_val_predict

            cv = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
            p = cross_val_predict(_classifier(seed), x, y, cv=cv, method="predict_proba")[:, 1]
            out["auc_rows"] = float(roc_auc_score(y, p))
        elif out["folds"] == "row":
            out["auc_rows"] = out["auc"]
    out["importance"] = {f: float(np.mean(v)) for f, v in drops.items() if v}
    return out
