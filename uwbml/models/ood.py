"""Out-of-distribution guard: is a row like the rows the model was trained on? (issue 14)

A model applied far outside its training range (another building, another firmware's units,
another preamble length) extrapolates, and a tree or network extrapolates silently.
:class:`DistributionGuard` scores every row of a representation matrix against the training
matrix in two ways and flags it when either fails:

1. **Per-feature range.**  Each feature's training quantiles ``q_lo`` / ``q_hi``
   (0.1 % / 99.9 %) widened by ``margin`` times their spread
   (``w = max(q_hi - q_lo, 1e-6 max(1, |q_hi|))``): a value below ``q_lo - margin w`` or above
   ``q_hi + margin w`` is outside.  Catches a unit change in one register.
2. **Multivariate score.**  The squared Mahalanobis distance of the robustly standardised row
   (median / IQR per feature) under the Ledoit-Wolf shrunk covariance of the standardised
   training rows.  The threshold is the larger of ``inflation`` times the training rows' own
   99.9 % quantile and the chi-square 99.9 % quantile for the number of features (a Gaussian
   reference, so that a small training set does not give a tight threshold).  Catches
   combinations never seen together (a strong RX level with a weak first path at a short
   range, ...) even when each value is in range.

``score`` returns ``d2 / threshold`` (> 1: outside) and the per-row verdict; the state is plain
JSON (lists of floats) kept in ``metadata.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidValueError

__all__ = ["DistributionGuard", "OutOfDistributionWarning"]


class OutOfDistributionWarning(UserWarning):
    """Rows outside the model's training distribution were corrected by the fallback."""


@dataclass
class DistributionGuard:
    """Per-feature range + Mahalanobis check of rows against a training matrix.

    Parameters
    ----------
    quantile : float
        Training quantile (both tails) for the range check and for the score threshold.
    margin : float
        Range widening, in units of the feature's training quantile spread.
    inflation : float
        Multiplier on the training rows' own score quantile (they are the rows the
        covariance was fitted on, so their scores are optimistic).
    """

    quantile: float = 0.999
    margin: float = 0.5
    inflation: float = 1.5
    feature_names: list[str] = field(default_factory=list)
    lo_: np.ndarray | None = None
    hi_: np.ndarray | None = None
    center_: np.ndarray | None = None
    scale_: np.ndarray | None = None
    precision_: np.ndarray | None = None
    threshold_: float | None = None

    def fit(self, X: np.ndarray, feature_names: list[str] | None = None) -> DistributionGuard:
        """Fit on the training representation matrix (finite rows only)."""
        from scipy.stats import chi2
        from sklearn.covariance import LedoitWolf

        X = np.asarray(X, dtype=np.float64)
        X = X[np.isfinite(X).all(axis=1)]
        if X.ndim != 2 or len(X) < 10:
            raise InvalidValueError(f"DistributionGuard.fit needs >= 10 finite rows, got {len(X)}")
        d = X.shape[1]
        self.feature_names = list(feature_names) if feature_names is not None else [f"x{i}" for i in range(d)]
        q = (1.0 - self.quantile, self.quantile)
        self.lo_, self.hi_ = np.quantile(X, q[0], axis=0), np.quantile(X, q[1], axis=0)
        self.center_ = np.median(X, axis=0)
        iqr = np.subtract(*np.quantile(X, [0.75, 0.25], axis=0))
        std = X.std(axis=0)
        self.scale_ = np.where(iqr > 0, iqr / 1.349, np.where(std > 0, std, 1.0))
        Z = (X - self.center_) / self.scale_
        self.precision_ = LedoitWolf().fit(Z).precision_
        d2 = self._d2(Z)
        self.threshold_ = float(max(self.inflation * np.quantile(d2, self.quantile), chi2.ppf(self.quantile, d)))
        return self

    def _d2(self, Z: np.ndarray) -> np.ndarray:
        return np.einsum("ij,jk,ik->i", Z, self.precision_, Z)

    @property
    def fitted(self) -> bool:
        return self.threshold_ is not None

    def _widths(self) -> np.ndarray:
        return np.maximum(self.hi_ - self.lo_, 1e-6 * np.maximum(1.0, np.abs(self.hi_)))

    def score(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Score rows of a representation matrix.

        Returns
        -------
        score : ndarray of float64, shape (n,)
            Squared Mahalanobis distance over the threshold (> 1: outside); NaN for
            rows with non-finite features.
        outside_range : ndarray of bool, shape (n, d)
            Which feature of each row is outside its widened training range.
        outside : ndarray of bool, shape (n,)
            Either check failed.
        """
        if not self.fitted:
            raise RuntimeError("DistributionGuard is not fitted")
        X = np.asarray(X, dtype=np.float64)
        w = self._widths()
        with np.errstate(invalid="ignore"):
            out_rng = (X < self.lo_ - self.margin * w) | (X > self.hi_ + self.margin * w)
            s = self._d2((X - self.center_) / self.scale_) / self.threshold_
        finite = np.isfinite(X).all(axis=1)
        s = np.where(finite, s, np.nan)
        outside = finite & (out_rng.any(axis=1) | (s > 1.0))
        return s, out_rng & finite[:, None], outside

    def explain(self, X: np.ndarray, outside_range: np.ndarray) -> dict[str, int]:
        """Rows outside per feature (range check), for messages and reports."""
        counts = outside_range.sum(axis=0)
        return {self.feature_names[j]: int(c) for j, c in enumerate(counts) if c}

    # ----------------------------------------------------------------- state
    def get_state(self) -> dict:
        if not self.fitted:
            raise RuntimeError("DistributionGuard is not fitted")
        return {
            "method": "range + mahalanobis (median/IQR standardised, Ledoit-Wolf)",
            "quantile": self.quantile,
            "margin": self.margin,
            "inflation": self.inflation,
            "features": self.feature_names,
            "lo": self.lo_.tolist(),
            "hi": self.hi_.tolist(),
            "center": self.center_.tolist(),
            "scale": self.scale_.tolist(),
            "precision": self.precision_.tolist(),
            "threshold": self.threshold_,
        }

    @classmethod
    def from_state(cls, state: dict) -> DistributionGuard:
        try:
            g = cls(quantile=float(state["quantile"]), margin=float(state["margin"]),
                    inflation=float(state["inflation"]), feature_names=list(state["features"]))
            g.lo_, g.hi_ = np.asarray(state["lo"], float), np.asarray(state["hi"], float)
            g.center_, g.scale_ = np.asarray(state["center"], float), np.asarray(state["scale"], float)
            g.precision_ = np.asarray(state["precision"], float)
            g.threshold_ = float(state["threshold"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidValueError(f"bad ood_guard entry ({type(exc).__name__}: {exc})") from exc
        d = len(g.feature_names)
        if not (g.lo_.shape == g.hi_.shape == g.center_.shape == g.scale_.shape == (d,)
                and g.precision_.shape == (d, d) and g.threshold_ > 0):
            raise InvalidValueError(f"bad ood_guard entry: shapes do not match {d} features")
        return g
