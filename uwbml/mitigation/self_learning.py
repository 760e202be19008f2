"""Self-learning NLOS detection for a deployment: learn in an initial phase, then classify at constant cost.

P4's workflow (Flueratoru et al., IPIN 2021, Fig. 1) as one object::

    det = SelfLearningNlos(anchors)                  # (N, D) anchor layout
    det.fit(ranges, cir_features)                    # initial phase: (E, N) ranges, (E, N, F) CIR features
    nlos = det.predict(ranges, cir_features)         # afterwards: no subset enumeration
    positions, status = det.locate(ranges, cir_features)   # P4 Algorithm 1 on the decisions

The initial phase self-labels the ranges by their average anchor residuals (P4 eqs.
6-9, all subsets) and trains a random forest on the self-labelled measurements only.
With ``residual_features=True`` (default, ours) the forest also sees two
constant-cost range features -- the range's residual against the all-anchor position
and that residual minus the epoch's median -- which on the simulated and the
Kolakowski databases lifts the held-out balanced accuracy from about 70 % (CIR
features alone, as P4) to 80-88 % (``docs/p4_results.md``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidValueError
from ..labeling import LABEL_AMBIGUOUS, LABEL_NLOS, kde_labels
from ..localization import localize, subset_residuals
from .nlos import p4_mitigation

__all__ = ["SelfLearningNlos"]


class SelfLearningNlos:
    """LOS/NLOS classifier trained on residual self-labels (see the module docstring).

    Parameters
    ----------
    anchors : array_like (N, D)
    h : float
        KDE bandwidth (m); choose it with :func:`uwbml.labeling.choose_bandwidth` on a
        labelled development scene of the setup (P4: 0.04 m for their 3db database).
    residual_features : bool
        Add the two constant-cost residual features to the CIR features.
    n_estimators, min_samples_leaf, seed
        Random-forest settings.
    """

    def __init__(self, anchors, *, h: float = 0.07, residual_features: bool = True, n_estimators: int = 100,
                 min_samples_leaf: int = 5, seed: int = 0):
        self.anchors = np.asarray(anchors, dtype=float)
        if self.anchors.ndim != 2 or self.anchors.shape[1] not in (2, 3):
            raise InvalidValueError(f"anchors must have shape (N, 2) or (N, 3), got {self.anchors.shape}")
        self.h = float(h)
        self.residual_features = bool(residual_features)
        self.n_estimators = int(n_estimators)
        self.min_samples_leaf = int(min_samples_leaf)
        self.seed = int(seed)
        self.forest_ = None
        self.fit_info_: dict[str, Any] = {}

    # ---- features ------------------------------------------------------------------
    def _check(self, ranges, features) -> tuple[np.ndarray, np.ndarray]:
        r = np.asarray(ranges, dtype=float)
        f = np.asarray(features, dtype=float)
        n = len(self.anchors)
        if r.ndim != 2 or r.shape[1] != n:
            raise InvalidValueError(f"ranges must have shape (epochs, {n}), got {r.shape}")
        if f.ndim != 3 or f.shape[:2] != r.shape:
            raise InvalidValueError(f"features must have shape {r.shape + ('F',)}, got {f.shape}")
        return r, f

    def features(self, ranges, features) -> np.ndarray:
        """The classifier's input ``(E, N, F [+ 2])`` (NaN replaced by 0)."""
        r, f = self._check(ranges, features)
        if self.residual_features:
            res = localize(self.anchors, r).residuals
            f = np.concatenate([f, np.stack([res, res - np.nanmedian(res, axis=1, keepdims=True)], axis=2)], axis=2)
        return np.nan_to_num(f)

    # ---- the two phases -----------------------------------------------------------
    def fit(self, ranges, features) -> SelfLearningNlos:
        """Initial phase: self-label ``ranges`` by residuals and train the forest on the labelled ones.

        Raises
        ------
        ValueError
            Fewer than D+2 anchors (no subsets to compare), or the self-labels hold one
            class only (all epochs LOS, say: P4 notes < 1 % of all-LOS epochs get labels).
        """
        from sklearn.ensemble import RandomForestClassifier

        r, _ = self._check(ranges, features)
        d = self.anchors.shape[1]
        if len(self.anchors) < d + 2:
            raise InvalidValueError(f"self-labelling needs at least {d + 2} anchors in {d}-D, got {len(self.anchors)}")
        labels, status = kde_labels(subset_residuals(self.anchors, r).anchor_residual, self.h)
        done = labels != LABEL_AMBIGUOUS
        y = labels[done] == LABEL_NLOS
        if y.all() or not y.any():
            raise InvalidValueError(
                f"the self-labels hold one class only ({int(done.sum())} labelled ranges, {int(y.sum())} NLOS); "
                "collect the initial phase where some anchors are obstructed"
            )
        x = self.features(r, features)[done]
        self.forest_ = RandomForestClassifier(n_estimators=self.n_estimators, min_samples_leaf=self.min_samples_leaf,
                                              random_state=self.seed, n_jobs=1).fit(x, y)
        values, counts = np.unique(status, return_counts=True)
        self.fit_info_ = {"labelled_ranges": int(done.sum()), "nlos_share": float(y.mean()),
                          "epochs": int(len(r)), "epoch_status": {str(v): int(c) for v, c in zip(values, counts, strict=True)}}
        return self

    def predict_proba(self, ranges, features) -> np.ndarray:
        """NLOS probability of every range ``(E, N)``."""
        if self.forest_ is None:
            raise RuntimeError("call fit() on an initial phase first")
        x = self.features(ranges, features)
        p = self.forest_.predict_proba(x.reshape(-1, x.shape[2]))[:, list(self.forest_.classes_).index(True)]
        return p.reshape(x.shape[:2])

    def predict(self, ranges, features, threshold: float = 0.5) -> np.ndarray:
        """NLOS decision of every range ``(E, N)`` (bool)."""
        return self.predict_proba(ranges, features) >= threshold

    def locate(self, ranges, features) -> tuple[np.ndarray, np.ndarray]:
        """Positions by P4 Algorithm 1 on the forest's decisions; returns ``(positions, status)``."""
        r, _ = self._check(ranges, features)
        return p4_mitigation(self.anchors, r, self.predict(r, features))
