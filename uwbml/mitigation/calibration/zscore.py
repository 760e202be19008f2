"""Z-score range correction of Smaoui et al. (seed 002, sec. IV, eqs. (3)-(4), Algorithm 1).

A reference campaign records many ranges ``D_i`` at known distances ``i``
(1 m steps in the paper, any set of distances here).  Each reference
distribution is summarised by the mean measured range ``d_i``, its standard
deviation ``sigma_i`` and the mean error ``e_i = mean(D_i - i)``.  A set of
measurements ``X`` taken at an unknown location is compared with every
reference distribution by its Z score (eq. (3))::

    ZS_i = (mean(X) - d_i) / sigma_i

the two reference distances with the smallest ``|ZS|`` (Algorithm 1: "two
locations with closest Z score") are kept, and their mean errors are weighted
against each other (eq. (4))::

    CR_k = X_k - (e_i |ZS_j| + e_j |ZS_i|) / (|ZS_i| + |ZS_j|)

Reading of the garbled formula: the printed eq. (4) has ``ED_i + ZS_{i+1}`` in
the denominator and Algorithm 1 ``ZS_i + ZS_i``; both are typesetting slips of
``ZS_i + ZS_j``.  The numerator pairs each error with the *other* distance's
score, i.e. weights ``w_i = |ZS_j| / (|ZS_i| + |ZS_j|)``, which is the
inverse-|Z| weighting ``w_i ∝ 1 / |ZS_i|``: the closer reference
distribution counts more, and the weights sum to one.  Absolute values are
required: a location between ``i`` and ``i + 1`` has ``ZS_i > 0 > ZS_{i+1}``,
and with signed scores the denominator would vanish exactly where the method
is meant to work.  When both scores are zero the two errors are averaged.

This module also holds the frame plumbing shared by the calibration objects
of this package (:mod:`.regression`, :mod:`.linear_frame`): per-device (or
per-device-and-anchor) keys, input checks, the ``calibration_status`` column.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field

from ...config_files import read_yaml_mapping, validate_model
from ...errors import ConfigError, DataValidationError, InvalidValueError, SchemaError
from ._common import SCHEMA_VERSION, check_dict

__all__ = [
    "ZScoreCalibration",
    "ZScoreOptions",
    "load_zscore_options",
    "zscore_error_estimate",
    "reference_distributions",
    "calibration_keys",
    "STATUS_OK",
    "STATUS_EXTRAPOLATED",
    "STATUS_NAN",
]

KEY_SEP = "::"
STATUS_OK = "ok"
STATUS_EXTRAPOLATED = "extrapolated"
STATUS_NAN = "nan_measurement"
#: rows per block of the (n, K) Z-score matrix, to bound memory on large frames
_BLOCK = 65_536


# ---- shared frame plumbing --------------------------------------------------------
def calibration_keys(df: pd.DataFrame, per_anchor: bool) -> np.ndarray:
    """Calibration key of every row: ``device`` or ``device::anchor_id``.

    Raises
    ------
    SchemaError
        ``df`` lacks ``device`` (or ``anchor_id`` with ``per_anchor``).
    """
    need = ["device"] + (["anchor_id"] if per_anchor else [])
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise SchemaError(f"calibration needs column(s) {missing}; the frame has {list(df.columns)}")
    dev = df["device"].astype(str).to_numpy()
    if not per_anchor:
        return dev.astype(object)
    return (df["device"].astype(str) + KEY_SEP + df["anchor_id"].astype(str)).to_numpy(dtype=object)


def check_reference_frame(df: pd.DataFrame, *, allow_nlos: bool, what: str) -> None:
    """Input checks of a calibration (reference) campaign.

    Needs ``measured_distance_m`` and ``true_distance_m`` finite, and (when a
    ``los`` column is there) LOS rows only unless ``allow_nlos``.
    """
    for col in ("measured_distance_m", "true_distance_m"):
        if col not in df.columns:
            raise SchemaError(f"{what}: the calibration frame needs column {col!r}")
    if len(df) == 0:
        raise DataValidationError(f"{what}: the calibration frame is empty")
    for col in ("measured_distance_m", "true_distance_m"):
        v = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DataValidationError(
                f"{what}: {int(bad.sum())} rows have a non-finite {col} (first: row {i}); "
                "drop them before calibrating (a reference campaign needs every range and its truth)"
            )
    if "los" in df.columns:
        los = df["los"]
        nlos = los.notna() & ~los.fillna(True).astype(bool)
        if nlos.any():
            msg = (
                f"{what}: {int(nlos.sum())} of {len(df)} calibration rows are NLOS (los == False); "
                "the method models the LOS error only, so NLOS rows bias it"
            )
            if not allow_nlos:
                raise DataValidationError(msg + "; filter them (df[df.los]) or pass allow_nlos=True")
            warnings.warn(msg, UserWarning, stacklevel=3)


def refuse_calibrated(df: pd.DataFrame, what: str) -> None:
    """Raise when ``df`` already carries a calibration (its raw ranges in ``uncalibrated_distance_m``):
    a second one would correct corrected ranges and overwrite the raw ones (issue 16)."""
    if "uncalibrated_distance_m" in df.columns and df["uncalibrated_distance_m"].notna().any():
        raise DataValidationError(
            f"{what}: the data already carry a calibration (column 'uncalibrated_distance_m' holds the raw "
            "ranges); applying another would correct corrected ranges and overwrite the raw ones. Apply it to "
            "the raw data, or set measured_distance_m = uncalibrated_distance_m and drop that column first"
        )


def start_apply(df: pd.DataFrame, keys: np.ndarray, known: set[str], what: str) -> tuple[pd.DataFrame, np.ndarray]:
    """Copy ``df``, keep ``uncalibrated_distance_m``, check every key is calibrated."""
    refuse_calibrated(df, what)
    if "measured_distance_m" not in df.columns:
        raise SchemaError(f"{what}.apply needs column 'measured_distance_m'")
    unknown = sorted(set(keys) - known)
    if unknown:
        raise DataValidationError(
            f"{what}: no calibration for {unknown[:5]}{' ...' if len(unknown) > 5 else ''} "
            f"({int(np.isin(keys, unknown).sum())} rows); calibrated keys: {sorted(known)}. "
            "Calibrate these devices/anchors or drop their rows"
        )
    out = df.copy()
    x = pd.to_numeric(out["measured_distance_m"], errors="coerce").to_numpy(dtype=float)
    out["uncalibrated_distance_m"] = x
    return out, x


def finish_apply(out: pd.DataFrame, corrected: np.ndarray, status: np.ndarray, what: str) -> pd.DataFrame:
    """Write the corrected ranges and ``calibration_status``; warn about extrapolation."""
    out["measured_distance_m"] = corrected
    out["calibration_status"] = status
    n_ext = int(np.sum(status == STATUS_EXTRAPOLATED))
    if n_ext:
        warnings.warn(
            f"{what}: {n_ext} of {len(status)} rows lie outside the calibrated range of measured "
            "distances and were extrapolated (calibration_status == 'extrapolated')",
            UserWarning,
            stacklevel=3,
        )
    return out




def reference_distributions(
    true_distance_m,
    measured_distance_m,
    *,
    distance_resolution_m: float = 0.01,
    min_measurements_per_distance: int = 5,
    min_distances: int = 2,
    robust: bool = False,
    what: str = "calibration",
) -> dict[str, np.ndarray]:
    """Per reference distance: mean and std of the measured range, mean error (seed 002 sec. IV-B).

    Rows are grouped by the true distance rounded to ``distance_resolution_m``.
    With ``robust`` the centre is the median and the scale ``1.4826 * MAD``
    (a Gaussian's std), so a few outliers (a fading null, a lost first path)
    do not widen a reference distribution: a wide reference has a small
    ``|Z|`` for *every* observation and would otherwise capture eq. (4).

    Returns
    -------
    dict of ndarray of shape (K,)
        ``distance_m``, ``mean_measured_m``, ``std_measured_m`` (ddof=1),
        ``mean_error_m`` (= ``mean_measured_m - distance_m``), ``count``;
        sorted by distance.

    Raises
    ------
    DataValidationError
        Fewer than ``min_distances`` distinct distances, or a distance with
        fewer than ``min_measurements_per_distance`` measurements.
    """
    t = np.asarray(true_distance_m, dtype=float)
    m = np.asarray(measured_distance_m, dtype=float)
    if min_measurements_per_distance < 2:
        raise ConfigError("min_measurements_per_distance must be >= 2 (a standard deviation needs two)")
    q = np.round(t / distance_resolution_m).astype(np.int64)
    uq, inv, cnt = np.unique(q, return_inverse=True, return_counts=True)
    if len(uq) < min_distances:
        raise DataValidationError(
            f"{what}: {len(uq)} distinct reference distance(s) {np.unique(np.round(t, 3)).tolist()[:5]}; "
            f"this method needs at least {min_distances}"
        )
    few = cnt < min_measurements_per_distance
    if few.any():
        k = int(np.flatnonzero(few)[0])
        raise DataValidationError(
            f"{what}: reference distance {uq[k] * distance_resolution_m:.3f} m has {int(cnt[k])} "
            f"measurement(s); need >= min_measurements_per_distance={min_measurements_per_distance} "
            f"({int(few.sum())} distance(s) short): record more or lower the threshold"
        )
    s1 = np.bincount(inv, weights=m)
    s2 = np.bincount(inv, weights=m * m)
    st = np.bincount(inv, weights=t)
    mean = s1 / cnt
    var = np.maximum(s2 - cnt * mean * mean, 0.0) / (cnt - 1)
    dist = st / cnt
    if robust:
        order = np.lexsort((m, inv))
        ms, gs = m[order], inv[order]
        start = np.r_[0, np.cumsum(cnt)[:-1]]

        def _median(v):  # per group, v sorted within each group
            lo, hi = start + (cnt - 1) // 2, start + cnt // 2
            return 0.5 * (v[lo] + v[hi])

        mean = _median(ms)
        dev = np.abs(ms - mean[gs])
        dev = dev[np.lexsort((dev, gs))]
        var = (1.4826 * _median(dev)) ** 2
    return {
        "distance_m": dist,
        "mean_measured_m": mean,
        "std_measured_m": np.sqrt(var),
        "mean_error_m": mean - dist,
        "count": cnt.astype(np.int64),
    }


def measured_span_m(ref: dict[str, np.ndarray], n_sigma: float = 3.0) -> list[float]:
    """Measured distances a fit covers: first mean - ``n_sigma`` std .. last mean + ``n_sigma`` std."""
    k_lo, k_hi = int(np.argmin(ref["mean_measured_m"])), int(np.argmax(ref["mean_measured_m"]))
    return [
        float(ref["mean_measured_m"][k_lo] - n_sigma * ref["std_measured_m"][k_lo]),
        float(ref["mean_measured_m"][k_hi] + n_sigma * ref["std_measured_m"][k_hi]),
    ]


# ---- the kernel --------------------------------------------------------------------
def zscore_error_estimate(
    obs_mean_m, ref_mean_m, ref_std_m, ref_error_m, *, neighbours: str = "closest_z"
) -> dict[str, np.ndarray]:
    """Error estimate of seed 002 eq. (4) for each observation set.

    Parameters
    ----------
    obs_mean_m : array_like of shape (n,)
        Mean measured range of each observation set ``X`` (a single range is
        a set of one), metres.
    ref_mean_m, ref_std_m, ref_error_m : array_like of shape (K,)
        ``d_i``, ``sigma_i`` (> 0) and ``e_i`` of the reference distributions, metres.
    neighbours : {"closest_z", "bracket"}
        ``closest_z`` (Algorithm 1): the two references with the smallest ``|Z|``,
        adjacent or not.  ``bracket`` (the sec. IV-B assumption ``i < x < i + 1``):
        the two references whose mean ranges bracket the observation (the
        first / last two outside them).  Both weight by eq. (4).  A reference
        distribution much wider than the others (a fading null) has a small
        ``|Z|`` for every observation and captures ``closest_z``; ``bracket``
        is immune to that.

    Returns
    -------
    dict
        ``error_m`` (n,): estimated error ``(e_i |Z_j| + e_j |Z_i|) / (|Z_i| + |Z_j|)``;
        ``i``, ``j`` (n,): indices of the two reference distributions with the
        smallest ``|Z|`` (``|Z_i| <= |Z_j|``); ``z_i``, ``z_j`` (n,): their signed
        Z scores (eq. (3)).

    Examples
    --------
    Observation 5.4 m against references with means 4.1, 5.2, 6.3 m, std 0.1 m
    and errors 0.1, 0.2, 0.3 m: ``|Z| = 13, 2, 9``, so ``i = 1``, ``j = 2`` and
    the error is ``(0.2 * 9 + 0.3 * 2) / 11``:

    >>> r = zscore_error_estimate([5.4], [4.1, 5.2, 6.3], [0.1, 0.1, 0.1], [0.1, 0.2, 0.3])
    >>> round(float(r["error_m"][0]), 6), int(r["i"][0]), int(r["j"][0])
    (0.218182, 1, 2)
    """
    x = np.atleast_1d(np.asarray(obs_mean_m, dtype=float))
    mu = np.asarray(ref_mean_m, dtype=float)
    sd = np.asarray(ref_std_m, dtype=float)
    e = np.asarray(ref_error_m, dtype=float)
    if mu.ndim != 1 or mu.shape != sd.shape or mu.shape != e.shape or mu.size < 2:
        raise InvalidValueError("ref_mean_m, ref_std_m, ref_error_m must be 1-D of equal length >= 2")
    if not np.all(sd > 0):
        raise InvalidValueError("ref_std_m must be > 0 (floor it, e.g. ZScoreCalibration min_std_m)")
    n = x.size
    out = {k: np.empty(n, dtype=float) for k in ("error_m", "z_i", "z_j")}
    out["i"] = np.empty(n, dtype=np.int64)
    out["j"] = np.empty(n, dtype=np.int64)
    for a in range(0, n, _BLOCK):
        b = min(a + _BLOCK, n)
        z = (x[a:b, None] - mu[None, :]) / sd[None, :]  # seed 002 eq. (3)
        az = np.abs(z)
        r = np.arange(b - a)[:, None]
        if neighbours == "closest_z":
            two = np.argpartition(az, 1, axis=1)[:, :2]  # Algorithm 1: two closest Z scores
        elif neighbours == "bracket":
            order = np.argsort(mu, kind="stable")
            k = np.clip(np.searchsorted(mu[order], x[a:b]), 1, mu.size - 1)
            two = np.c_[order[k - 1], order[k]]
        else:
            raise InvalidValueError(f"neighbours must be 'closest_z' or 'bracket', got {neighbours!r}")
        swap = az[r, two][:, 0] > az[r, two][:, 1]
        two[swap] = two[swap][:, ::-1]
        i, j = two[:, 0], two[:, 1]
        zi, zj = z[r[:, 0], i], z[r[:, 0], j]
        den = np.abs(zi) + np.abs(zj)
        with np.errstate(invalid="ignore", divide="ignore"):
            wi = np.where(den > 0, np.abs(zj) / den, 0.5)  # eq. (4), inverse-|Z| weights
        out["error_m"][a:b] = wi * e[i] + (1.0 - wi) * e[j]
        out["i"][a:b], out["j"][a:b], out["z_i"][a:b], out["z_j"][a:b] = i, j, zi, zj
    return out


# ---- options -----------------------------------------------------------------------
class ZScoreOptions(BaseModel):
    """Options of :meth:`ZScoreCalibration.calibrate_from_frame` (``configs/calibration/zscore.yaml``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    per_anchor: bool = False
    group_by: tuple[str, ...] | None = None
    distance_resolution_m: float = Field(default=0.01, gt=0)
    min_measurements_per_distance: int = Field(default=5, ge=2)
    min_distances: int = Field(default=2, ge=2)
    min_std_m: float = Field(default=0.005, gt=0)
    robust: bool = False
    neighbours: Literal["closest_z", "bracket"] = "closest_z"
    extrapolation_sigma: float = Field(default=3.0, ge=0)
    allow_nlos: bool = False


def load_zscore_options(path: str | Path | None = None) -> ZScoreOptions:
    """Read ``configs/calibration/zscore.yaml`` (or ``path``); the ``calibration`` mapping."""
    from ...paths import config_dir

    path = Path(path) if path is not None else config_dir("calibration") / "zscore.yaml"
    raw = read_yaml_mapping(path, "z-score calibration config")
    return validate_model(ZScoreOptions, raw.get("calibration", {}), "z-score calibration config", path)


# ---- the calibration object ------------------------------------------------------------
@dataclass
class ZScoreCalibration:
    """Reference error distributions per device (or device and anchor), applied by eq. (4).

    Attributes
    ----------
    references : dict of str -> dict of list
        Per key (``device`` or ``device::anchor_id``): ``distance_m``,
        ``mean_measured_m``, ``std_measured_m`` (floored at ``min_std_m``),
        ``mean_error_m``, ``count``.
    per_anchor : bool
    group_by : tuple of str or None
        Columns whose equal values form one observation set ``X`` (Algorithm 1
        corrects a whole set with one error estimate).  None: every row is
        its own set (online, single-range use).
    min_std_m : float
    robust : bool
        Median / ``1.4826 * MAD`` for the reference distributions and the
        median of each observation set instead of mean / std (an extension;
        the paper uses mean and std).
    neighbours : {"closest_z", "bracket"}
        Which two references eq. (4) weighs (:func:`zscore_error_estimate`).
    extrapolation_sigma : float
        A set whose mean lies more than this many reference stds below the
        first or above the last reference mean is flagged ``extrapolated``.

    Examples
    --------
    >>> import pandas as pd, numpy as np
    >>> t = np.repeat([1.0, 2.0, 3.0], 10)
    >>> m = t + 0.1 + np.tile(np.linspace(-0.02, 0.02, 10), 3)
    >>> ref = pd.DataFrame({"device": "dw1000", "true_distance_m": t, "measured_distance_m": m})
    >>> cal = ZScoreCalibration.calibrate_from_frame(ref)
    >>> out = cal.apply(pd.DataFrame({"device": ["dw1000"], "measured_distance_m": [2.6]}))
    >>> round(float(out["measured_distance_m"][0]), 3), out["calibration_status"][0]
    (2.5, 'ok')
    """

    references: dict[str, dict[str, list]] = field(default_factory=dict)
    per_anchor: bool = False
    group_by: tuple[str, ...] | None = None
    min_std_m: float = 0.005
    extrapolation_sigma: float = 3.0
    robust: bool = False
    neighbours: str = "closest_z"

    kind = "zscore"

    # -- fitting
    @classmethod
    def calibrate_from_frame(cls, df: pd.DataFrame, **options: Any) -> ZScoreCalibration:
        """Build the reference distributions from a campaign at known distances.

        Parameters
        ----------
        df : DataFrame
            Data-contract rows with ``device``, ``measured_distance_m``,
            ``true_distance_m`` (and ``anchor_id`` with ``per_anchor``);
            LOS only (``los`` column checked when present).
        **options
            Fields of :class:`ZScoreOptions`.

        Raises
        ------
        SchemaError, DataValidationError
            Missing columns, non-finite ranges or truth, NLOS rows (unless
            ``allow_nlos``), fewer than ``min_distances`` reference distances,
            a distance with fewer than ``min_measurements_per_distance`` rows.
        """
        opt = ZScoreOptions(**options)
        check_reference_frame(df, allow_nlos=opt.allow_nlos, what="ZScoreCalibration")
        keys = calibration_keys(df, opt.per_anchor)
        t = df["true_distance_m"].to_numpy(dtype=float)
        m = df["measured_distance_m"].to_numpy(dtype=float)
        refs = {}
        for key in sorted(set(keys)):
            sel = keys == key
            r = reference_distributions(
                t[sel], m[sel],
                distance_resolution_m=opt.distance_resolution_m,
                min_measurements_per_distance=opt.min_measurements_per_distance,
                min_distances=opt.min_distances,
                robust=opt.robust,
                what=f"ZScoreCalibration[{key}]",
            )
            r["std_measured_m"] = np.maximum(r["std_measured_m"], opt.min_std_m)
            refs[key] = {k: v.tolist() for k, v in r.items()}
        return cls(
            references=refs, per_anchor=opt.per_anchor, group_by=opt.group_by,
            min_std_m=opt.min_std_m, extrapolation_sigma=opt.extrapolation_sigma, robust=opt.robust,
            neighbours=opt.neighbours,
        )

    # -- applying
    def apply(self, df: pd.DataFrame, *, group_by: tuple[str, ...] | None | str = "default") -> pd.DataFrame:
        """Correct ``measured_distance_m`` by eq. (4); keep the raw value in ``uncalibrated_distance_m``.

        Parameters
        ----------
        df : DataFrame
        group_by : tuple of str, None, or "default"
            Observation sets (see the class attribute); "default" uses ``self.group_by``.

        Returns
        -------
        DataFrame
            Copy with corrected ``measured_distance_m``, ``uncalibrated_distance_m``,
            ``calibration_status`` (``ok`` / ``extrapolated`` / ``nan_measurement``:
            NaN stays NaN) and ``calibration_error_estimate_m``.

        Raises
        ------
        DataValidationError
            A row whose device (or anchor) has no reference distributions.
        """
        gb = self.group_by if group_by == "default" else group_by
        keys = calibration_keys(df, self.per_anchor)
        out, x = start_apply(df, keys, set(self.references), "ZScoreCalibration")
        finite = np.isfinite(x)
        if gb:
            missing = [c for c in gb if c not in df.columns]
            if missing:
                raise SchemaError(f"ZScoreCalibration.apply: group_by column(s) {missing} not in the frame")
            frame = pd.DataFrame({"_k": keys, "_x": np.where(finite, x, np.nan)}, index=df.index)
            for c in gb:
                frame[c] = df[c].to_numpy()
            obs = frame.groupby(["_k", *gb], sort=False, dropna=False)["_x"].transform("median" if self.robust else "mean").to_numpy(dtype=float)
        else:
            obs = x
        err = np.full(len(x), np.nan)
        status = np.full(len(x), STATUS_OK, dtype=object)
        for key in set(keys):
            ref = self.references[key]
            sel = (keys == key) & finite & np.isfinite(obs)
            if not sel.any():
                continue
            mu = np.asarray(ref["mean_measured_m"])
            sd = np.asarray(ref["std_measured_m"])
            r = zscore_error_estimate(obs[sel], mu, sd, ref["mean_error_m"], neighbours=self.neighbours)
            err[sel] = r["error_m"]
            lo = mu[0] - self.extrapolation_sigma * sd[0]
            hi = mu[-1] + self.extrapolation_sigma * sd[-1]
            ext = (obs[sel] < min(lo, mu.min())) | (obs[sel] > max(hi, mu.max()))
            status[np.flatnonzero(sel)[ext]] = STATUS_EXTRAPOLATED
        status[~finite] = STATUS_NAN
        out["calibration_error_estimate_m"] = err
        return finish_apply(out, x - err, status, "ZScoreCalibration")

    # -- serialisation
    def to_dict(self) -> dict:
        """JSON-safe dict (``kind``, ``schema_version``, references, options)."""
        return {
            "kind": self.kind,
            "schema_version": SCHEMA_VERSION,
            "method": "Smaoui et al. (seed 002) eq. (4), inverse-|Z| weighting of the two closest references",
            "per_anchor": bool(self.per_anchor),
            "group_by": None if self.group_by is None else list(self.group_by),
            "min_std_m": float(self.min_std_m),
            "extrapolation_sigma": float(self.extrapolation_sigma),
            "robust": bool(self.robust),
            "neighbours": self.neighbours,
            "references": {
                k: {c: [int(v) if c == "count" else float(v) for v in vals] for c, vals in r.items()}
                for k, r in self.references.items()
            },
        }

    @classmethod
    def from_dict(cls, d: dict) -> ZScoreCalibration:
        """Inverse of :meth:`to_dict`; raises :class:`ConfigError` on a wrong kind or version."""
        check_dict(d, cls.kind)
        need = ("distance_m", "mean_measured_m", "std_measured_m", "mean_error_m", "count")
        refs = {}
        for k, r in d.get("references", {}).items():
            if any(c not in r for c in need) or len({len(r[c]) for c in need}) != 1 or len(r["distance_m"]) < 2:
                raise ConfigError(f"zscore: reference {k!r} must hold equal-length lists (>= 2) {need}")
            refs[k] = {c: list(r[c]) for c in need}
        if not refs:
            raise ConfigError("zscore: the dict holds no references")
        gb = d.get("group_by")
        return cls(
            references=refs, per_anchor=bool(d.get("per_anchor", False)),
            group_by=None if gb is None else tuple(gb),
            min_std_m=float(d.get("min_std_m", 0.005)),
            extrapolation_sigma=float(d.get("extrapolation_sigma", 3.0)),
            robust=bool(d.get("robust", False)),
            neighbours=str(d.get("neighbours", "closest_z")),
        )
