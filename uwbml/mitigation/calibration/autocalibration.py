"""Anchor autocalibration of seed 001 (De Preter et al., Sec. IV, eqs. 5-6).

A tag is moved through the covered area; at ``M`` epochs it ranges to all ``N``
anchors.  Each range is modelled as (eq. 5)

    R_nm = d(A_n, T_m) + b_n + f(R_nm, RSSi_nm, p) + w,

with ``f`` the shared part of the range-bias model (:mod:`.bias_model`, known
from a prior calibration) and the per-anchor constants ``b_n``, the anchor
coordinates ``A_n`` and the tag positions ``T_m`` all unknown.  They are found
jointly by minimising eq. (6),
``sum_nm ((R_nm - b_n - f_nm) - d(A_n, T_m))^2``, a sparse non-linear least
squares problem: each residual depends on one anchor (2 coordinates + ``b_n``)
and one tag position (2 coordinates), so the Jacobian is assembled analytically
as a sparse matrix and solved by scipy's trust-region reflective method with an
LSMR inner solver (a damped Gauss-Newton / Levenberg-Marquardt step); thousands
of epochs stay fast.

The 2-D frame is fixed as in the paper (after [25]): anchor ``origin`` at
(0, 0), anchor ``axis`` on the positive x axis, and the sign of y chosen so that
anchor ``positive`` has y > 0.  Heights are known (tape measure in the paper) and
enter the modelled distance as a fixed vertical offset.

The initial guess follows the paper: anchor coordinates from anchor-to-anchor
ranges (classical multidimensional scaling, :func:`classical_mds`; or rough
nominal coordinates), zero biases, and tag positions by multilateration on those
anchors (:func:`~uwbml.mitigation.calibration.bias_model.locate_lm`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ...errors import DataValidationError, InvalidValueError, SchemaError
from ._common import SCHEMA_VERSION, check_dict
from .bias_model import CalibrationError, CalibrationWarning, RangeBiasModel, locate_lm

__all__ = [
    "AnchorCalibration",
    "AutocalibrationResult",
    "autocalibrate",
    "classical_mds",
    "frame_transform",
]



def classical_mds(distance_m, dim: int = 2) -> np.ndarray:
    """Classical (Torgerson) multidimensional scaling of a distance matrix.

    Parameters
    ----------
    distance_m : array_like of shape (n, n)
        Symmetric pairwise distances (m); the diagonal is ignored.
    dim : int
        Embedding dimension.

    Returns
    -------
    ndarray of shape (n, dim)
        Coordinates whose pairwise distances best match ``distance_m`` (up to a
        rigid motion and reflection).

    Examples
    --------
    >>> X = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    >>> D = np.linalg.norm(X[:, None] - X[None], axis=-1)
    >>> Y = classical_mds(D)
    >>> bool(np.allclose(np.linalg.norm(Y[:, None] - Y[None], axis=-1), D))
    True
    """
    D = np.asarray(distance_m, dtype=float)
    n = D.shape[0]
    if D.shape != (n, n) or n < dim + 1:
        raise InvalidValueError(f"distance_m must be square with >= {dim + 1} rows, got {D.shape}")
    if not np.isfinite(D).all():
        raise DataValidationError("classical_mds: distance matrix has NaN entries")
    D = 0.5 * (D + D.T)
    np.fill_diagonal(D, 0.0)
    J = np.eye(n) - 1.0 / n
    B = -0.5 * J @ (D**2) @ J
    w, V = np.linalg.eigh(B)
    idx = np.argsort(w)[::-1][:dim]
    return V[:, idx] * np.sqrt(np.maximum(w[idx], 0.0))


def frame_transform(anchors_m, origin: int = 0, axis: int = -1, positive: int | None = None):
    """The rigid motion (and reflection) that puts anchors in the paper's 2-D frame.

    Returns ``(M, t)`` such that ``x_frame = (x - t) @ M.T``: anchor ``origin``
    maps to (0, 0), anchor ``axis`` to the positive x axis and, when given,
    anchor ``positive`` to y > 0.
    """
    A = np.asarray(anchors_m, dtype=float)[:, :2]
    t = A[origin].copy()
    v = A[axis] - t
    if np.hypot(*v) < 1e-9:
        raise InvalidValueError(f"anchors {origin} and {axis} coincide; cannot fix the frame")
    c, s = v / np.hypot(*v)
    M = np.array([[c, s], [-s, c]])
    if positive is not None and ((A[positive] - t) @ M.T)[1] < 0:
        M = np.diag([1.0, -1.0]) @ M
    return M, t


@dataclass
class AutocalibrationResult:
    """Output of :func:`autocalibrate` (all in the fixed frame, metres)."""

    anchors_m: np.ndarray  # (N, 2)
    anchor_bias_m: np.ndarray  # (N,)
    tags_m: np.ndarray  # (M, 2)
    initial_anchors_m: np.ndarray  # (N, 2)
    residual_m: np.ndarray  # (M, N), NaN where no range
    nfev: int
    cost: float
    message: str
    anchor_std_m: np.ndarray | None = None  # (N, 2) Gauss-Newton standard deviation, 0 if fixed
    bias_std_m: np.ndarray | None = None  # (N,)


def autocalibrate(
    ranges_m,
    *,
    anchor_init_m,
    shared_bias_m=None,
    anchor_z_m=None,
    tag_z_m=None,
    origin: int = 0,
    axis: int = -1,
    positive: int | None = 1,
    loss: str = "linear",
    max_nfev: int = 2000,
    min_ranges_per_epoch: int = 3,
    ftol: float = 1e-10,
) -> AutocalibrationResult:
    """Joint estimate of anchors, per-anchor biases and tag positions (eq. 6).

    Parameters
    ----------
    ranges_m : array_like of shape (n_epochs, n_anchors)
        Measured ranges ``R_nm`` (m); NaN where missing.
    anchor_init_m : array_like of shape (n_anchors, 2)
        Initial anchor coordinates in any frame (MDS output, rough survey).
    shared_bias_m : array_like of shape (n_epochs, n_anchors), optional
        ``f(R, RSSi, p)`` of the bias model, subtracted from the ranges; default 0.
    anchor_z_m, tag_z_m : array_like, optional
        Known heights (per anchor; scalar or per epoch for the tag); default 0.
    origin, axis, positive : int
        Frame anchors (indices): origin, positive x axis, positive y.
    loss : str
        scipy ``least_squares`` loss; ``"linear"`` is eq. (6) itself.
    max_nfev : int
        Cap on function evaluations; reaching it raises :class:`CalibrationError`.
    ftol : float
        Relative cost-reduction tolerance of the solver.
    min_ranges_per_epoch : int
        Epochs with fewer ranges are dropped (their tag position is NaN).

    Raises
    ------
    CalibrationError
        Too few anchors / epochs, or the solver did not converge.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import csr_matrix

    R = np.atleast_2d(np.asarray(ranges_m, dtype=float))
    n_e, n_a = R.shape
    if n_a < 3:
        raise CalibrationError(f"2-D autocalibration needs >= 3 anchors, got {n_a}")
    A0 = np.asarray(anchor_init_m, dtype=float)[:, :2]
    if A0.shape != (n_a, 2) or not np.isfinite(A0).all():
        raise InvalidValueError(f"anchor_init_m must be a finite ({n_a}, 2) array, got {A0.shape}")
    origin, axis = origin % n_a, axis % n_a
    if positive is not None:
        positive %= n_a
    f = np.zeros_like(R) if shared_bias_m is None else np.asarray(shared_bias_m, dtype=float)
    az = np.zeros(n_a) if anchor_z_m is None else np.nan_to_num(np.asarray(anchor_z_m, float))
    tz = np.zeros(n_e) if tag_z_m is None else np.broadcast_to(
        np.nan_to_num(np.asarray(tag_z_m, float)), (n_e,)
    )
    dz2 = (az[None, :] - tz[:, None]) ** 2
    y = R - f
    keep_e = np.isfinite(y).sum(1) >= min_ranges_per_epoch
    n_k = int(keep_e.sum())
    # unknowns: 2N - 3 anchor coordinates + N biases + 2M tag coordinates (2-D frame fixed)
    n_unknown = 2 * n_a - 3 + n_a + 2 * n_k
    n_obs = int(np.isfinite(y[keep_e]).sum())
    if n_k < 3 or n_obs < n_unknown + n_a:
        raise CalibrationError(
            f"too few epochs for autocalibration: {n_k} usable epochs (>= "
            f"{min_ranges_per_epoch} ranges each) give {n_obs} ranges for {n_unknown} "
            f"unknowns; move the tag through more positions (need about "
            f"{int(np.ceil((4 * n_a - 3) / max(n_a - 2, 1)))}+ epochs, many more for accuracy)"
        )
    M, t = frame_transform(A0, origin, axis, positive)
    A_init = (A0 - t) @ M.T
    # initial tags: multilateration on the initial anchors with zero biases (paper Sec. IV-C)
    T_init, _ = locate_lm(A_init, y[keep_e], dz_m=np.sqrt(dz2[keep_e]))
    T_init = np.where(np.isfinite(T_init), T_init, A_init.mean(0))

    # parameter layout
    col_ax = np.full(n_a, -1)
    col_ay = np.full(n_a, -1)
    c = 0
    for n in range(n_a):
        if n == origin:
            continue
        col_ax[n] = c
        c += 1
        if n != axis:
            col_ay[n] = c
            c += 1
    col_b = c + np.arange(n_a)
    c += n_a
    col_t = c + 2 * np.arange(n_k)
    n_par = c + 2 * n_k

    yk, dz2k = y[keep_e], dz2[keep_e]
    mm, nn = np.nonzero(np.isfinite(yk))
    obs, dzo = yk[mm, nn], dz2k[mm, nn]
    k = np.arange(len(obs))
    rows = np.concatenate([k, k, k, k, k])
    cols = np.concatenate([col_ax[nn], col_ay[nn], col_b[nn], col_t[mm], col_t[mm] + 1])
    jmask = cols >= 0
    rows, cols = rows[jmask], cols[jmask]

    def unpack(theta):
        A = np.zeros((n_a, 2))
        fa = col_ax >= 0
        A[fa, 0] = theta[col_ax[fa]]
        fy = col_ay >= 0
        A[fy, 1] = theta[col_ay[fy]]
        return A, theta[col_b], theta[c:].reshape(n_k, 2)

    def geometry(theta):
        A, b, T = unpack(theta)
        diff = A[nn] - T[mm]
        d = np.sqrt((diff**2).sum(1) + dzo)
        return diff, d, b

    def fun(theta):
        diff, d, b = geometry(theta)
        return d + b[nn] - obs  # eq. (6): d(A_n, T_m) - (R_nm - b_n - f_nm)

    def jac(theta):
        diff, d, _ = geometry(theta)
        u = diff / np.maximum(d, 1e-9)[:, None]
        data = np.concatenate([u[:, 0], u[:, 1], np.ones(len(d)), -u[:, 0], -u[:, 1]])[jmask]
        return csr_matrix((data, (rows, cols)), shape=(len(obs), n_par))

    theta0 = np.zeros(n_par)
    fa, fy = col_ax >= 0, col_ay >= 0
    theta0[col_ax[fa]] = A_init[fa, 0]
    theta0[col_ay[fy]] = A_init[fy, 1]
    theta0[c:] = T_init.ravel()
    sol = least_squares(
        fun, theta0, jac=jac, method="trf", tr_solver="lsmr", loss=loss,
        x_scale="jac", max_nfev=max_nfev, ftol=ftol, xtol=1e-9, gtol=1e-9,
    )
    if not sol.success or sol.status == 0:
        raise CalibrationError(
            f"autocalibration did not converge after {sol.nfev} evaluations ({sol.message}); "
            "check the initial anchor guess, drive a wider pattern or raise max_nfev"
        )
    A, b, T = unpack(sol.x)
    a_std = b_std = None
    if n_par <= 4000:  # Gauss-Newton covariance sigma^2 (J^T J)^-1 of the anchor/bias block
        Jd = jac(sol.x).toarray()
        sigma2 = float(sol.fun @ sol.fun) / max(len(obs) - n_par, 1)
        try:
            var = np.diag(np.linalg.inv(Jd.T @ Jd))[:c] * sigma2
            sd = np.sqrt(np.maximum(var, 0.0))
            a_std = np.zeros((n_a, 2))
            a_std[fa, 0] = sd[col_ax[fa]]
            a_std[fy, 1] = sd[col_ay[fy]]
            b_std = sd[col_b]
        except np.linalg.LinAlgError:
            pass
    if positive is not None and A[positive, 1] < 0:  # reflection is a symmetry of eq. (6)
        A[:, 1] *= -1
        T[:, 1] *= -1
    tags = np.full((n_e, 2), np.nan)
    tags[keep_e] = T
    resid = np.full((n_e, n_a), np.nan)
    rk = np.full((n_k, n_a), np.nan)
    rk[mm, nn] = sol.fun
    resid[keep_e] = rk
    return AutocalibrationResult(
        anchors_m=A, anchor_bias_m=b, tags_m=tags, initial_anchors_m=A_init,
        residual_m=resid, nfev=int(sol.nfev), cost=float(sol.cost), message=str(sol.message),
        anchor_std_m=a_std, bias_std_m=b_std,
    )


def _nlos_check(resid: np.ndarray, stacklevel: int = 3) -> float:
    r = resid[np.isfinite(resid)]
    sigma = 1.4826 * np.median(np.abs(r - np.median(r)))
    frac = float(np.mean(np.abs(r) > max(5 * sigma, 0.3)))
    if frac > 0.02:
        warnings.warn(
            f"{frac:.1%} of the autocalibration residuals exceed max(5 sigma, 0.3 m): the "
            "ranges look NLOS / multipath-affected and the anchors may be biased; remove "
            "obstructed epochs or pass loss='soft_l1'",
            CalibrationWarning,
            stacklevel=stacklevel,
        )
    return frac


@dataclass
class AnchorCalibration:
    """Autocalibrated anchor coordinates and per-anchor range biases (seed 001 Sec. IV).

    Coordinates are in the frame fixed by the calibration (``frame``): anchor
    ``origin_anchor`` at (0, 0), ``axis_anchor`` on +x, ``positive_anchor`` at y > 0.
    """

    anchor_ids: list[str]
    anchor_x_m: list[float]
    anchor_y_m: list[float]
    anchor_z_m: list[float]
    anchor_bias_m: list[float]
    frame: dict
    device: str | None = None
    residual_rms_m: float | None = None
    n_epochs: int | None = None
    nfev: int | None = None
    tag_positions_m: np.ndarray | None = field(default=None, repr=False, compare=False)

    kind = "anchor_autocalibration_depreter"

    def _lookup(self, ids: np.ndarray) -> np.ndarray:
        unknown = sorted(set(ids) - set(self.anchor_ids))
        if unknown:
            raise KeyError(
                f"AnchorCalibration has no anchors {unknown[:10]}; calibrated: {self.anchor_ids}"
            )
        return pd.Index(self.anchor_ids).get_indexer(ids)

    def apply(self, df: pd.DataFrame, *, subtract_bias: bool = True) -> pd.DataFrame:
        """Replace ``anchor_x/y/z_m`` by the calibrated ones (and subtract ``b_n``).

        The originals go to ``uncalibrated_anchor_x_m`` ... (and
        ``uncalibrated_distance_m`` when ``subtract_bias``, unless already
        present from an earlier calibration); ``calibration_status`` is set.
        """
        if "anchor_id" not in df.columns:
            raise SchemaError("AnchorCalibration.apply needs the anchor_id column")
        if subtract_bias and "measured_distance_m" not in df.columns:
            raise SchemaError("AnchorCalibration.apply(subtract_bias=True) needs measured_distance_m")
        if subtract_bias:  # anchor positions alone may follow a range calibration; range biases may not
            from .zscore import refuse_calibrated

            refuse_calibrated(df, "AnchorCalibration(subtract_bias=True)")
        idx = self._lookup(df["anchor_id"].astype(str).to_numpy())
        out = df.copy()
        for ax in "xyz":
            col = f"anchor_{ax}_m"
            if col in out.columns and f"uncalibrated_{col}" not in out.columns:
                out[f"uncalibrated_{col}"] = out[col]
            out[col] = np.asarray(getattr(self, col), dtype=float)[idx]
        if subtract_bias:
            R = out["measured_distance_m"].to_numpy(dtype=float)
            if "uncalibrated_distance_m" not in out.columns:
                out["uncalibrated_distance_m"] = R
            out["measured_distance_m"] = R - np.asarray(self.anchor_bias_m)[idx]
        prev = out["calibration_status"].astype(str) + "+" if "calibration_status" in out else ""
        out["calibration_status"] = prev + "anchor_autocalibration"
        return out

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "schema_version": SCHEMA_VERSION,
            "device": self.device,
            "frame": dict(self.frame),
            "anchors": [
                {"anchor_id": a, "x_m": float(x), "y_m": float(y), "z_m": float(z),
                 "bias_m": float(b)}
                for a, x, y, z, b in zip(
                    self.anchor_ids, self.anchor_x_m, self.anchor_y_m, self.anchor_z_m,
                    self.anchor_bias_m, strict=True,
                )
            ],
            "residual_rms_m": None if self.residual_rms_m is None else float(self.residual_rms_m),
            "n_epochs": self.n_epochs,
            "nfev": self.nfev,
        }

    @classmethod
    def from_dict(cls, d: dict) -> AnchorCalibration:
        check_dict(d, cls.kind)
        an = d["anchors"]
        return cls(
            anchor_ids=[str(a["anchor_id"]) for a in an],
            anchor_x_m=[float(a["x_m"]) for a in an],
            anchor_y_m=[float(a["y_m"]) for a in an],
            anchor_z_m=[float(a["z_m"]) for a in an],
            anchor_bias_m=[float(a["bias_m"]) for a in an],
            frame=dict(d["frame"]),
            device=d.get("device"),
            residual_rms_m=d.get("residual_rms_m"),
            n_epochs=d.get("n_epochs"),
            nfev=d.get("nfev"),
        )

    @classmethod
    def calibrate_from_frame(
        cls,
        df: pd.DataFrame,
        *,
        bias_model: RangeBiasModel | dict | None = None,
        anchor_ranges_m=None,
        anchor_init_m=None,
        tag_z_m: float | None = None,
        origin_anchor: str | None = None,
        axis_anchor: str | None = None,
        positive_anchor: str | None = None,
        loss: str = "linear",
        max_nfev: int = 2000,
        min_epochs: int = 10,
    ) -> AnchorCalibration:
        """Autocalibrate from tag-anchor ranges of a moving tag (data-contract rows).

        Parameters
        ----------
        df : DataFrame
            Rows with ``anchor_id``, ``measured_distance_m``, ``epoch`` (and
            ``session``); ``anchor_z_m`` / ``tag_z_m`` give known heights;
            ``anchor_x_m`` / ``anchor_y_m`` serve as the rough initial guess when
            neither ``anchor_ranges_m`` nor ``anchor_init_m`` is given.
        bias_model : RangeBiasModel or dict, optional
            Its shared part ``f`` is removed from the ranges (eq. 5); its ``b_j``
            are *not* used (they are re-estimated).  Needs ``rx_power_dbm`` when
            the model has RSSi terms.
        anchor_ranges_m : DataFrame or ndarray, optional
            Anchor-to-anchor ranges: a square matrix ordered like the sorted
            anchor ids, or a DataFrame indexed and columned by anchor id; the
            initial anchors come from classical MDS of it (paper Sec. IV-B).
        anchor_init_m : dict of str to (x, y), optional
            Rough anchor coordinates.
        tag_z_m : float, optional
            Tag height when the rows have no ``tag_z_m``.
        origin_anchor, axis_anchor, positive_anchor : str, optional
            Frame anchors (default: first, last and second of the sorted ids; the
            paper's Table I puts A1 at the origin and A4 on the x axis).
        loss, max_nfev : see :func:`autocalibrate`.
        min_epochs : int
            Minimum number of epochs with >= 3 ranges.

        Raises
        ------
        SchemaError, DataValidationError, CalibrationError
        """
        need = ["anchor_id", "measured_distance_m", "epoch"]
        missing = [c_ for c_ in need if c_ not in df.columns]
        if missing:
            raise SchemaError(f"autocalibration needs columns {missing}")
        device = None
        if "device" in df.columns:
            devs = sorted(df["device"].dropna().astype(str).unique())
            if len(devs) > 1:
                raise DataValidationError(
                    f"autocalibration got rows of several devices {devs}; the per-anchor bias "
                    "b_n assumes one tag device -- calibrate per device"
                )
            device = devs[0] if devs else None
        if isinstance(bias_model, dict):
            bias_model = RangeBiasModel.from_dict(bias_model)
        ids = sorted(df["anchor_id"].astype(str).unique())
        n_a = len(ids)
        if n_a < 3:
            raise CalibrationError(f"2-D autocalibration needs >= 3 anchors, the data have {ids}")
        key = df["session"].astype(str) + "/" if "session" in df.columns else ""
        key = key + df["epoch"].astype(str)
        if "tag_id" in df.columns:
            key = key + "/" + df["tag_id"].astype(str)
        e_codes, e_uni = pd.factorize(key)
        a_codes = pd.Index(ids).get_indexer(df["anchor_id"].astype(str))
        Rrow = df["measured_distance_m"].to_numpy(dtype=float)
        frow = np.zeros(len(df))
        if bias_model is not None:
            S = None
            if bias_model.needs_rssi:
                if "rx_power_dbm" not in df.columns:
                    raise SchemaError(
                        f"the bias model has RSSi terms {bias_model.terms}; rows need rx_power_dbm"
                    )
                S = df["rx_power_dbm"].to_numpy(dtype=float)
            frow = bias_model.f_m(Rrow, S)
        n_e = len(e_uni)
        sums = np.zeros((n_e, n_a))
        cnt = np.zeros((n_e, n_a))
        fsum = np.zeros((n_e, n_a))
        good = np.isfinite(Rrow) & np.isfinite(frow)
        np.add.at(sums, (e_codes[good], a_codes[good]), Rrow[good])
        np.add.at(fsum, (e_codes[good], a_codes[good]), frow[good])
        np.add.at(cnt, (e_codes[good], a_codes[good]), 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            R = np.where(cnt > 0, sums / cnt, np.nan)
            fm = np.where(cnt > 0, fsum / cnt, 0.0)
        n_usable = int((np.isfinite(R).sum(1) >= 3).sum())
        if n_usable < min_epochs:
            raise CalibrationError(
                f"too few epochs for autocalibration: {n_usable} epochs with >= 3 ranges, "
                f"need >= {min_epochs}; drive a widespread pattern through the area"
            )
        first = df.groupby(df["anchor_id"].astype(str)).first()
        az = (
            first["anchor_z_m"].reindex(ids).to_numpy(dtype=float)
            if "anchor_z_m" in df.columns else np.zeros(n_a)
        )
        az = np.nan_to_num(az)
        if tag_z_m is not None:
            tz = np.full(n_e, float(tag_z_m))
        elif "tag_z_m" in df.columns:
            tz = pd.Series(df["tag_z_m"].to_numpy(float)).groupby(e_codes).first().to_numpy()
            tz = np.where(np.isfinite(tz), tz, 0.0)
        else:
            tz = np.zeros(n_e)
        if anchor_ranges_m is not None:
            D = (
                anchor_ranges_m.reindex(index=ids, columns=ids).to_numpy(dtype=float)
                if isinstance(anchor_ranges_m, pd.DataFrame)
                else np.asarray(anchor_ranges_m, dtype=float)
            )
            # horizontal part of the anchor-to-anchor ranges (heights are known)
            Dh = np.sqrt(np.maximum(D**2 - (az[:, None] - az[None, :]) ** 2, 0.0))
            A0 = classical_mds(Dh, 2)
            init = "mds"
        elif anchor_init_m is not None:
            A0 = np.asarray([anchor_init_m[a][:2] for a in ids], dtype=float)
            init = "given"
        else:
            if not {"anchor_x_m", "anchor_y_m"} <= set(df.columns):
                raise SchemaError("no initial anchor guess: pass anchor_ranges_m or anchor_init_m")
            A0 = first[["anchor_x_m", "anchor_y_m"]].reindex(ids).to_numpy(dtype=float)
            init = "nominal"
            if not np.isfinite(A0).all():
                raise DataValidationError(
                    "nominal anchor_x_m/anchor_y_m have NaN; pass anchor_ranges_m or anchor_init_m"
                )
        o = ids.index(origin_anchor) if origin_anchor is not None else 0
        x = ids.index(axis_anchor) if axis_anchor is not None else n_a - 1
        p = ids.index(positive_anchor) if positive_anchor is not None else 1
        res = autocalibrate(
            R, anchor_init_m=A0, shared_bias_m=fm, anchor_z_m=az, tag_z_m=tz,
            origin=o, axis=x, positive=p, loss=loss, max_nfev=max_nfev,
        )
        _nlos_check(res.residual_m)
        r = res.residual_m[np.isfinite(res.residual_m)]
        return cls(
            anchor_ids=ids,
            anchor_x_m=res.anchors_m[:, 0].tolist(),
            anchor_y_m=res.anchors_m[:, 1].tolist(),
            anchor_z_m=az.tolist(),
            anchor_bias_m=res.anchor_bias_m.tolist(),
            frame={"origin_anchor": ids[o], "axis_anchor": ids[x], "positive_anchor": ids[p],
                   "initial_guess": init, "dims": 2},
            device=device,
            residual_rms_m=float(np.sqrt(np.mean(r**2))),
            n_epochs=int(np.isfinite(res.tags_m[:, 0]).sum()),
            nfev=res.nfev,
            tag_positions_m=res.tags_m,
        )
