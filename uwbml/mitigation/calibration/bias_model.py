"""Range-bias model of seed 001 (De Preter et al.), eqs. (1)-(4).

The range bias ``RB = R - d`` (measured minus true range) is modelled per anchor
``j`` as ``RB_j = b_j + f(R, RSSi, p)`` (eq. 3): a constant ``b_j`` per anchor and
a function ``f`` of the *measured* range ``R`` and a signal-strength indicator
``RSSi`` whose parameters ``p`` are shared by all anchors.  The structure of
``f`` is found in two steps:

1. an over-complete dictionary of basis functions of ``R`` and ``RSSi``
   (:data:`BASIS_TERMS`) is fitted by l1-regularised least squares (eq. 1)
   along a sweep of the regularisation ``lambda`` (scikit-learn ``lasso_path``);
2. the terms kept at the chosen ``lambda`` are re-estimated by ordinary least
   squares (eq. 2), which removes the shrinkage of the l1 penalty.

The per-anchor constants are not penalised: the lasso runs on features and
targets demeaned within each anchor, which is exactly the lasso with free
per-anchor intercepts (the optimal ``b_j`` for fixed ``p`` is the anchor mean
of ``RB - F p``).  ``lambda`` is chosen by BIC of the refitted model (or fixed
by the caller).  The seed does not print its dictionary; the one here is
documented in ``docs/calibration_depreter.md``.

Positioning (eq. 4) is a Levenberg-Marquardt least-squares fit per epoch,
vectorised over epochs: :func:`locate_lm`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from ...errors import (
    CalibrationError,
    CalibrationWarning,
    DataValidationError,
    InvalidValueError,
    SchemaError,
)
from ...localization.solve import DEPRETER_LM, RangeResiduals, solve
from ._common import SCHEMA_VERSION, check_dict

__all__ = [
    "BASIS_TERMS",
    "CalibrationError",
    "CalibrationWarning",
    "RangeBiasModel",
    "basis_matrix",
    "fit_sparse_bias",
    "locate_lm",
]



#: normalisation of the basis inputs: r = R / R_SCALE_M, s = (RSSi - S_REF_DBM) / S_SCALE_DB
R_SCALE_M = 10.0
S_REF_DBM = -80.0
S_SCALE_DB = 10.0
R_MIN_M = 0.1  # ranges are clipped here before 1/r and log r

_R_TERMS = {
    "r": lambda r, s: r,
    "r^2": lambda r, s: r**2,
    "r^3": lambda r, s: r**3,
    "sqrt(r)": lambda r, s: np.sqrt(r),
    "log(r)": lambda r, s: np.log(r),
    "1/r": lambda r, s: 1.0 / r,
    "exp(-r)": lambda r, s: np.exp(-r),
}
_S_TERMS = {
    "s": lambda r, s: s,
    "s^2": lambda r, s: s**2,
    "s^3": lambda r, s: s**3,
    "tanh(s)": lambda r, s: np.tanh(s),
    "r*s": lambda r, s: r * s,
    "r^2*s": lambda r, s: r**2 * s,
    "r*s^2": lambda r, s: r * s**2,
}
_TERM_FUNCS = {**_R_TERMS, **_S_TERMS}

#: the over-complete dictionary (names; r = R/10 m, s = (RSSi + 80 dBm)/10 dB)
BASIS_TERMS: tuple[str, ...] = tuple(_TERM_FUNCS)


def _needs_rssi(terms) -> bool:
    return any(t in _S_TERMS for t in terms)


def basis_matrix(range_m, rssi_dbm, terms=BASIS_TERMS) -> np.ndarray:
    """Evaluate basis terms on measured range and signal strength.

    Parameters
    ----------
    range_m : array_like of shape (n,)
        Measured range ``R`` (m).
    rssi_dbm : array_like of shape (n,) or None
        Signal-strength indicator (dBm); may be ``None`` when no ``s`` term is used.
    terms : sequence of str
        Names from :data:`BASIS_TERMS`.

    Returns
    -------
    ndarray of shape (n, len(terms))
    """
    unknown = [t for t in terms if t not in _TERM_FUNCS]
    if unknown:
        raise InvalidValueError(f"unknown basis terms {unknown}; choose from {list(BASIS_TERMS)}")
    r = np.maximum(np.asarray(range_m, dtype=float), R_MIN_M) / R_SCALE_M
    if _needs_rssi(terms):
        if rssi_dbm is None:
            raise InvalidValueError(f"terms {[t for t in terms if t in _S_TERMS]} need rssi_dbm")
        s = (np.asarray(rssi_dbm, dtype=float) - S_REF_DBM) / S_SCALE_DB
    else:
        s = np.zeros_like(r)
    if not terms:
        return np.empty((r.size, 0))
    return np.column_stack([_TERM_FUNCS[t](r, s) for t in terms])


def _demean(values: np.ndarray, groups: np.ndarray, n_groups: int) -> np.ndarray:
    """Subtract the per-group mean (rows of ``values``, groups as integer codes)."""
    counts = np.bincount(groups, minlength=n_groups).astype(float)
    v = values.reshape(len(values), -1)
    sums = np.zeros((n_groups, v.shape[1]))
    np.add.at(sums, groups, v)
    return (v - (sums / counts[:, None])[groups]).reshape(values.shape)


def _refit(F: np.ndarray, y: np.ndarray, groups: np.ndarray, n_groups: int):
    """Eq. (2): ordinary least squares of the kept terms with per-anchor intercepts."""
    Fd, yd = _demean(F, groups, n_groups), _demean(y, groups, n_groups)
    if F.shape[1]:
        p, *_ = np.linalg.lstsq(Fd, yd, rcond=None)
    else:
        p = np.zeros(0)
    resid_raw = y - F @ p
    b = np.bincount(groups, weights=resid_raw, minlength=n_groups) / np.bincount(
        groups, minlength=n_groups
    )
    resid = resid_raw - b[groups]
    return p, b, resid


def fit_sparse_bias(
    range_m,
    rssi_dbm,
    bias_m,
    anchor_codes,
    *,
    terms=BASIS_TERMS,
    lambda_: float | None = None,
    n_lambdas: int = 60,
    max_terms: int | None = None,
    prune: bool = True,
) -> dict:
    """Eqs. (1)-(3): lasso sweep over the dictionary, BIC choice, least-squares refit.

    Parameters
    ----------
    range_m, rssi_dbm, bias_m : array_like of shape (n,)
        Measured range (m), signal strength (dBm, or None), range bias ``R - d`` (m).
    anchor_codes : array_like of int, shape (n,)
        Anchor index ``0..n_anchors-1`` of each row (one ``b_j`` each).
    terms : sequence of str
        Dictionary (default: all of :data:`BASIS_TERMS`).
    lambda_ : float, optional
        Fixed lasso penalty (scikit-learn ``alpha`` on standardised features);
        default: the sweep point with the lowest BIC after refitting.
    n_lambdas : int
        Points of the sweep.
    max_terms : int, optional
        Ignore sweep points with more kept terms than this.
    prune : bool
        After the lasso choice, drop kept terms by backward elimination while the
        BIC of the refit decreases (not in the paper; see the comment in the code).

    Returns
    -------
    dict
        ``terms`` (kept), ``coef`` (refitted, eq. 2), ``anchor_bias`` (b_j),
        ``lambda_``, ``sweep`` (list of {lambda, n_terms, terms, rss_m2, bic}),
        ``residual_m`` (refit residuals).
    """
    from sklearn.linear_model import lasso_path

    terms = list(terms)
    F = basis_matrix(range_m, rssi_dbm, terms)
    y = np.asarray(bias_m, dtype=float)
    g = np.asarray(anchor_codes, dtype=np.int64)
    n_g = int(g.max()) + 1
    n = len(y)
    Fd, yd = _demean(F, g, n_g), _demean(y, g, n_g)
    scale = Fd.std(axis=0)
    usable = scale > 1e-12 * max(1.0, float(np.abs(F).max(initial=0.0)))
    Z = np.zeros_like(Fd)
    Z[:, usable] = Fd[:, usable] / scale[usable]
    if lambda_ is not None:
        alphas = np.asarray([float(lambda_)])
    else:
        alpha_max = float(np.abs(Z.T @ yd).max()) / n
        if alpha_max <= 0:
            alphas = np.asarray([1.0])
        else:
            alphas = np.geomspace(alpha_max, alpha_max * 1e-5, n_lambdas)
    # eq. (1): the sweep (coordinate descent, warm-started along the path)
    # The dictionary is strongly collinear (r, sqrt r, log r ...), so coordinate descent
    # may stop short of its duality-gap tolerance at small lambda; only the support is
    # used (eq. 2 refits it exactly), so the warning is recorded, not raised.
    from sklearn.exceptions import ConvergenceWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        _, coefs, _ = lasso_path(Z, yd, alphas=alphas, max_iter=5000, tol=1e-6)
    n_unconverged = sum(issubclass(w.category, ConvergenceWarning) for w in caught)
    sweep, seen = [], {}
    for k, alpha in enumerate(alphas):
        support = tuple(np.flatnonzero(np.abs(coefs[:, k]) > 0))
        if max_terms is not None and len(support) > max_terms:
            continue
        if support not in seen:
            p, b, resid = _refit(F[:, list(support)], y, g, n_g)
            rss = float(resid @ resid)
            bic = n * np.log(max(rss, 1e-300) / n) + (len(support) + n_g) * np.log(n)
            seen[support] = (p, b, resid, rss, bic)
        p, b, resid, rss, bic = seen[support]
        sweep.append(
            {
                "lambda": float(alpha),
                "n_terms": len(support),
                "terms": [terms[i] for i in support],
                "rss_m2": rss,
                "bic": float(bic),
            }
        )
    if not sweep:
        raise CalibrationError(f"no sweep point keeps <= max_terms={max_terms} terms")
    best = min(range(len(sweep)), key=lambda i: sweep[i]["bic"]) if lambda_ is None else 0
    kept = tuple(terms.index(t) for t in sweep[best]["terms"])
    p, b, resid, rss, bic = seen[kept]
    pruned = []
    if prune and lambda_ is None:
        # The dictionary violates the lasso's irrepresentable condition (r, sqrt r, s, s^2 ...
        # are strongly correlated, and RSSi itself falls with range), so the path can keep a
        # superset of the true terms.  Backward elimination on the eq. (2) refit removes terms
        # while BIC decreases (an addition to the paper; prune=False gives its procedure).
        while len(kept) > 0:
            trials = []
            for i in kept:
                sub = tuple(k for k in kept if k != i)
                p_, b_, r_ = _refit(F[:, list(sub)], y, g, n_g)
                rss_ = float(r_ @ r_)
                bic_ = n * np.log(max(rss_, 1e-300) / n) + (len(sub) + n_g) * np.log(n)
                trials.append((bic_, i, sub, p_, b_, r_))
            bic_, i, sub, p_, b_, r_ = min(trials, key=lambda t: t[0])
            if bic_ >= bic:
                break
            kept, p, b, resid, bic = sub, p_, b_, r_, bic_
            pruned.append(terms[i])
    return {
        "terms": [terms[i] for i in kept],
        "coef": p,
        "anchor_bias": b,
        "lambda_": sweep[best]["lambda"],
        "sweep": sweep,
        "residual_m": resid,
        "lasso_unconverged_points": int(n_unconverged),
        "pruned_terms": pruned,
    }


# ---- positioning, eq. (4) ----------------------------------------------------------
def locate_lm(
    anchors_m,
    ranges_m,
    x0_m=None,
    *,
    dz_m=None,
    max_iter: int = 100,
    tol_m: float = 1e-10,
    mu0: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt multilateration of every epoch at once (seed 001 eq. 4).

    Minimises ``sum_j (R_j - sqrt(|T - A_j|^2 + dz_j^2))^2`` over the tag position
    ``T`` for each epoch independently; the damped normal equations of all epochs
    are solved as one batch.

    Parameters
    ----------
    anchors_m : array_like of shape (n_anchors, dim) or (n_epochs, n_anchors, dim)
        Anchor coordinates in the solved dimensions (m).
    ranges_m : array_like of shape (n_epochs, n_anchors)
        Bias-corrected ranges (m); NaN marks a missing range.
    x0_m : array_like of shape (n_epochs, dim), optional
        Start (default: mean of the anchors an epoch hears).
    dz_m : array_like of shape (n_anchors,) or (n_epochs, n_anchors), optional
        Known offset along the unsolved axis (e.g. anchor height minus tag
        height in 2-D), included in the modelled distance.
    max_iter, tol_m, mu0
        Iteration cap, step-size convergence threshold (m), initial damping.

    Returns
    -------
    positions : ndarray of shape (n_epochs, dim)
    converged : ndarray of bool, shape (n_epochs,)
        The step fell below ``tol_m`` (or the damping ran out) with at least ``dim + 1``
        ranges.  With exactly ``dim`` ranges the position is kept (a start for a joint
        fit) but never flagged converged: it may be the mirror solution.  Positions are
        NaN where fewer than ``dim`` ranges are present.

    Examples
    --------
    >>> A = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 8.0]])
    >>> T = np.array([[3.0, 4.0]])
    >>> R = np.linalg.norm(T[:, None] - A[None], axis=-1)
    >>> np.round(locate_lm(A, R)[0], 6)
    array([[3., 4.]])
    """
    R = np.atleast_2d(np.asarray(ranges_m, dtype=float))
    n_e, n_a = R.shape
    A = np.asarray(anchors_m, dtype=float)
    if A.ndim == 2:
        A = np.broadcast_to(A, (n_e, *A.shape))
    if A.shape[:2] != (n_e, n_a):
        raise InvalidValueError(f"anchors_m shape {A.shape} does not match ranges_m shape {R.shape}")
    dim = A.shape[2]
    w = np.isfinite(R).astype(float)
    if x0_m is None:
        x = (A * w[..., None]).sum(1) / np.maximum(w.sum(1), 1)[:, None]
    else:
        x = np.array(x0_m, dtype=float, copy=True).reshape(n_e, dim)
    ok = w.sum(1) >= dim
    model = RangeResiduals(A, R, w, dz=dz_m, floor_m=1e-9)
    lm = replace(DEPRETER_LM, mu0=float(mu0))
    it = solve(model, x, active=ok, damping=lm, tol_m=tol_m, max_iter=max_iter)
    x, converged = it.x, it.converged
    x[~ok] = np.nan
    # exactly dim ranges: two circles (spheres) meet twice, so the fix may be the mirror one
    return x, converged & (w.sum(1) >= dim + 1)


# ---- the calibration object --------------------------------------------------------
@dataclass
class RangeBiasModel:
    """Seed 001 eq. (3): ``RB_j = b_j + sum_k p_k phi_k(R, RSSi)``; apply ``R - RB_j``.

    Attributes
    ----------
    terms : list of str
        Kept basis terms (names of :data:`BASIS_TERMS`).
    coefficients_m : list of float
        Refitted ``p`` (eq. 2), metres per unit basis value.
    anchor_bias_m : dict of str to float
        ``b_j`` per anchor id (m).
    device : str or None
        Device profile the model was fitted on (``apply`` refuses others).
    lambda_ : float or None
        Lasso penalty chosen by the sweep.
    sweep : list of dict
        The lambda sweep (lambda, kept terms, refit RSS, BIC).
    train_rmse_m : float or None
        RMS of the refit residuals on the calibration rows.

    Examples
    --------
    >>> m = RangeBiasModel(terms=["r"], coefficients_m=[0.01], anchor_bias_m={"A1": 0.1})
    >>> df = pd.DataFrame({"anchor_id": ["A1"], "measured_distance_m": [10.0]})
    >>> round(float(m.apply(df)["measured_distance_m"][0]), 3)
    9.89
    """

    terms: list[str]
    coefficients_m: list[float]
    anchor_bias_m: dict[str, float]
    device: str | None = None
    lambda_: float | None = None
    sweep: list[dict] = field(default_factory=list)
    train_rmse_m: float | None = None
    n_rows: int | None = None

    kind = "range_bias_depreter"

    @property
    def needs_rssi(self) -> bool:
        return _needs_rssi(self.terms)

    def f_m(self, range_m, rssi_dbm=None) -> np.ndarray:
        """The shared part ``f(R, RSSi, p)`` (m)."""
        return basis_matrix(range_m, rssi_dbm, self.terms) @ np.asarray(
            self.coefficients_m, dtype=float
        )

    def bias_m(self, range_m, rssi_dbm, anchor_id) -> np.ndarray:
        """Modelled bias ``b_j + f`` (m) for arrays of rows."""
        ids = np.asarray(anchor_id).astype(str)
        unknown = sorted(set(ids) - set(self.anchor_bias_m))
        if unknown:
            raise KeyError(
                f"RangeBiasModel has no b_j for anchors {unknown[:10]}; known anchors: "
                f"{sorted(self.anchor_bias_m)} -- calibrate those anchors or pass a model fitted on them"
            )
        b = pd.Series(self.anchor_bias_m).reindex(ids).to_numpy(dtype=float)
        return b + self.f_m(range_m, rssi_dbm)

    def apply(self, df: pd.DataFrame) -> pd.DataFrame:
        """Correct ``measured_distance_m`` by the modelled bias (eq. 4's ``R_j - RB_j``).

        Returns a copy; the input ranges are kept in ``uncalibrated_distance_m``
        (data that already carry a range calibration are refused) and
        ``calibration_status`` is set to ``"bias_model"``.

        Raises
        ------
        SchemaError
            A needed column is missing (``rx_power_dbm`` when the model has RSSi terms).
        DataValidationError
            NaN range or signal strength, or rows of another device.
        KeyError
            An anchor without a fitted ``b_j``.
        """
        from .zscore import refuse_calibrated

        refuse_calibrated(df, "BiasModel")
        need = ["anchor_id", "measured_distance_m"] + (["rx_power_dbm"] if self.needs_rssi else [])
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise SchemaError(
                f"RangeBiasModel.apply needs columns {missing} (model terms {self.terms})"
            )
        if self.device is not None and "device" in df.columns:
            other = sorted(set(df["device"].astype(str)) - {self.device})
            if other:
                raise DataValidationError(
                    f"RangeBiasModel was fitted on device {self.device!r}; rows of {other} "
                    "need their own model (the bias differs between chips)"
                )
        R = df["measured_distance_m"].to_numpy(dtype=float)
        S = df["rx_power_dbm"].to_numpy(dtype=float) if self.needs_rssi else None
        bad = ~np.isfinite(R) if S is None else ~(np.isfinite(R) & np.isfinite(S))
        if bad.any():
            raise DataValidationError(
                f"RangeBiasModel.apply: {int(bad.sum())} rows have NaN measured_distance_m"
                + (" or rx_power_dbm" if S is not None else "")
                + f" (first row index {df.index[np.flatnonzero(bad)[0]]!r}); drop or fill them first"
            )
        out = df.copy()
        if "uncalibrated_distance_m" not in out.columns:
            out["uncalibrated_distance_m"] = R
        out["measured_distance_m"] = R - self.bias_m(R, S, df["anchor_id"].to_numpy())
        out["calibration_status"] = "bias_model"
        return out

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "schema_version": SCHEMA_VERSION,
            "device": self.device,
            "basis": {
                "r": f"measured_range_m / {R_SCALE_M}",
                "s": f"(rx_power_dbm - ({S_REF_DBM})) / {S_SCALE_DB}",
                "range_clip_m": R_MIN_M,
            },
            "terms": list(self.terms),
            "coefficients_m": [float(c) for c in self.coefficients_m],
            "anchor_bias_m": {str(k): float(v) for k, v in self.anchor_bias_m.items()},
            "lambda": None if self.lambda_ is None else float(self.lambda_),
            "train_rmse_m": None if self.train_rmse_m is None else float(self.train_rmse_m),
            "n_rows": self.n_rows,
            "sweep": self.sweep,
        }

    @classmethod
    def from_dict(cls, d: dict) -> RangeBiasModel:
        check_dict(d, cls.kind)
        if len(d["terms"]) != len(d["coefficients_m"]):
            raise InvalidValueError("terms and coefficients_m differ in length")
        basis_matrix(np.ones(1), np.zeros(1), d["terms"])  # validates names
        return cls(
            terms=list(d["terms"]),
            coefficients_m=[float(c) for c in d["coefficients_m"]],
            anchor_bias_m={str(k): float(v) for k, v in d["anchor_bias_m"].items()},
            device=d.get("device"),
            lambda_=d.get("lambda"),
            sweep=list(d.get("sweep", [])),
            train_rmse_m=d.get("train_rmse_m"),
            n_rows=d.get("n_rows"),
        )

    @classmethod
    def calibrate_from_frame(
        cls,
        df: pd.DataFrame,
        *,
        terms=BASIS_TERMS,
        lambda_: float | None = None,
        n_lambdas: int = 60,
        max_terms: int | None = None,
        nlos: str = "exclude",
        min_rows_per_param: int = 5,
        prune: bool = True,
    ) -> RangeBiasModel:
        """Fit the model on rows with ground truth (seed 001 Sec. III-B/D).

        Parameters
        ----------
        df : DataFrame
            Data-contract rows with ``anchor_id``, ``measured_distance_m``,
            ``true_distance_m`` and ``rx_power_dbm`` (when RSSi terms are in
            ``terms``); one ``device``.
        terms, lambda_, n_lambdas, max_terms, prune
            See :func:`fit_sparse_bias`.
        nlos : {"exclude", "keep", "raise"}
            What to do with rows whose ``los`` column is False (a warning is
            issued for "exclude" and "keep").
        min_rows_per_param : int
            At least this many rows per free parameter (dictionary + anchors).

        Raises
        ------
        SchemaError, DataValidationError, CalibrationError
            Missing columns, several devices, NaNs, too few rows.
        """
        terms = list(terms)
        if nlos not in ("exclude", "keep", "raise"):
            raise InvalidValueError(f"nlos must be 'exclude', 'keep' or 'raise', got {nlos!r}")
        need = ["anchor_id", "measured_distance_m", "true_distance_m"]
        if _needs_rssi(terms):
            need.append("rx_power_dbm")
        missing = [c for c in need if c not in df.columns]
        if missing:
            raise SchemaError(
                f"bias calibration needs columns {missing}; true_distance_m is the ground truth "
                "(RTK/tape) of each range" + (
                    "; rx_power_dbm is the signal-strength indicator of eq. (3) -- pass "
                    "terms without s-terms to fit a range-only model" if "rx_power_dbm" in missing
                    else ""
                )
            )
        device = None
        if "device" in df.columns:
            devs = sorted(df["device"].dropna().astype(str).unique())
            if len(devs) > 1:
                raise DataValidationError(
                    f"bias calibration got rows of several devices {devs}; the bias differs "
                    "between chips -- fit one model per device (filter df.device)"
                )
            device = devs[0] if devs else None
        rows = df
        if "los" in df.columns:
            nl = ~df["los"].fillna(True).astype(bool).to_numpy()
            if nl.any():
                msg = f"{int(nl.sum())} of {len(df)} calibration rows are NLOS (los == False)"
                if nlos == "raise":
                    raise DataValidationError(msg + "; calibrate on LOS rows only")
                warnings.warn(
                    msg + ("; they are excluded" if nlos == "exclude" else "; kept as asked"),
                    CalibrationWarning,
                    stacklevel=2,
                )
                if nlos == "exclude":
                    rows = df.loc[~nl]
        cols = need
        vals = rows[cols[1:]].to_numpy(dtype=float)
        bad = ~np.isfinite(vals).all(axis=1)
        if bad.any():
            raise DataValidationError(
                f"{int(bad.sum())} calibration rows have NaN in {cols[1:]}; drop them first"
            )
        codes, anchors = pd.factorize(rows["anchor_id"].astype(str))
        n_params = len(terms) + len(anchors)
        if len(rows) < min_rows_per_param * n_params:
            raise CalibrationError(
                f"too few calibration rows: {len(rows)} for {n_params} parameters "
                f"({len(terms)} terms + {len(anchors)} anchors); need >= "
                f"{min_rows_per_param * n_params} (min_rows_per_param={min_rows_per_param})"
            )
        R = rows["measured_distance_m"].to_numpy(dtype=float)
        S = rows["rx_power_dbm"].to_numpy(dtype=float) if _needs_rssi(terms) else None
        RB = R - rows["true_distance_m"].to_numpy(dtype=float)
        fit = fit_sparse_bias(
            R, S, RB, codes, terms=terms, lambda_=lambda_, n_lambdas=n_lambdas,
            max_terms=max_terms, prune=prune,
        )
        resid = fit["residual_m"]
        sigma = 1.4826 * np.median(np.abs(resid - np.median(resid)))
        outl = float(np.mean(resid > max(5 * sigma, 0.3)))
        if outl > 0.02:
            warnings.warn(
                f"{outl:.1%} of the calibration residuals exceed max(5 sigma, 0.3 m) on the "
                "long side: the data look NLOS / multipath-affected; the fitted bias absorbs it",
                CalibrationWarning,
                stacklevel=2,
            )
        return cls(
            terms=fit["terms"],
            coefficients_m=[float(c) for c in fit["coef"]],
            anchor_bias_m={str(a): float(b) for a, b in zip(anchors, fit["anchor_bias"], strict=True)},
            device=device,
            lambda_=fit["lambda_"],
            sweep=fit["sweep"],
            train_rmse_m=float(np.sqrt(np.mean(resid**2))),
            n_rows=int(len(rows)),
        )
