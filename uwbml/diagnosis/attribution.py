"""Trace it: attribute the residual structure to an effect of a library (issue 3, 2.2).

Each candidate effect of a small library is fitted to the ranging residual and
scored by its cross-validated RMSE, with :class:`sklearn.model_selection.GroupKFold`
over the same groups as :func:`uwbml.diagnosis.structure.cv_groups` (sessions, else
tag geometries; never random rows).  The effect with the least
``cv_rmse + penalty_m * n_params`` is chosen.  When no library effect beats the
zero-offset baseline by more than the penalty, or a flexible binned-mean fit of
the top covariate has a clearly lower CV error (:data:`FLEXIBLE_MARGIN`), the
flexible fit is returned flagged ``explained="unexplained"`` instead of forcing a
named effect.

Library (``effect`` / ``covariates``):

* ``constant_offset`` -- ``[]`` (global) or ``[anchor_id]`` / ``[tag_id]`` / ``[device]``;
* ``range_scale`` -- ``residual = k * true_distance_m``, global or per ``device``
  (a clock-drift-like term);
* ``level_bias`` -- piecewise-linear curve in ``rx_power_dbm``, :data:`LEVEL_KNOTS`
  knots at training quantiles;
* ``nlos_bias`` -- per-``condition`` offset;
* ``time_drift`` -- ``a + b * t`` with ``t`` the time since the session start,
  pooled or per session (unseen sessions get the pooled line);
* ``anchor_position`` -- per anchor a 3-D (2-D without heights) position error
  ``delta`` with ``residual ~ -u . delta``, ``u`` the unit vector anchor -> tag;
* ``ground_two_ray`` -- ``residual = a * c * shift`` with ``shift`` the leading-edge
  shift of :func:`uwbml.sim.effects.ground.leading_edge_shift_s` for the row's
  device (generic 499.2 MHz / 6.4896 GHz pulse when the device is unknown); the
  reflection coefficient is chosen on :data:`GROUND_GAMMAS`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd
from sklearn.model_selection import GroupKFold

from uwbml.channel.ground import ground_excess_delay_s
from uwbml.io.derived import derived_columns
from uwbml.rng import RNGLike, as_generator
from uwbml.sim.effects.fitted import hat_basis
from uwbml.sim.effects.ground import gaussian_pulse_sigma_s, leading_edge_shift_s

from .structure import (
    MAX_BINS,
    MIN_ROWS_PER_BIN,
    SHRINK_ROWS,
    _expand_diag,
    _kind,
    candidate_covariates,
    cv_groups,
    rank_covariates,
)

__all__ = ["EffectFit", "fit_best_effect", "FLEXIBLE_MARGIN", "GROUND_GAMMAS", "LEVEL_KNOTS"]

C_M_S = 299_792_458.0
#: knots of the level-dependent bias curve (training quantiles of rx_power_dbm)
LEVEL_KNOTS = 6
#: reflection-coefficient grid of the ground two-ray fit
GROUND_GAMMAS = (-0.9, -0.7, -0.5, -0.3, 0.3, 0.5, 0.7, 0.9)
#: the flexible fit replaces the best library effect when its CV RMSE is this much lower
FLEXIBLE_MARGIN = 0.2
#: pseudo-count (rows) shrinking a per-level mean of a library effect towards the pooled value
LIB_SHRINK_ROWS = 2.0
_GENERIC_PULSE = (6.4896e9, gaussian_pulse_sigma_s(499.2e6, 3.0))


# ---- the prepared frame -----------------------------------------------------------------


def _num(df: pd.DataFrame, name: str) -> np.ndarray:
    if name not in df.columns:
        return np.full(len(df), np.nan)
    return pd.to_numeric(df[name], errors="coerce").to_numpy(float)


def _cat(df: pd.DataFrame, name: str) -> np.ndarray:
    if name not in df.columns:
        return np.full(len(df), "", dtype=object)
    return df[name].astype(str).to_numpy(object)


def _prepare(df: pd.DataFrame) -> dict[str, np.ndarray]:
    """Arrays every library effect reads (derived geometry included)."""
    d = derived_columns(df)
    f: dict[str, np.ndarray] = {c: d[c].to_numpy(float) for c in d.columns}
    for c in ("anchor_id", "tag_id", "device", "condition", "session"):
        f[c] = _cat(df, c)
    for c in ("time_s", "rx_power_dbm", "anchor_x_m", "anchor_y_m", "anchor_z_m", "tag_x_m", "tag_y_m", "tag_z_m"):
        f[c] = _num(df, c)
    t = f["time_s"]
    t0 = pd.Series(t).groupby(f["session"]).transform("min").to_numpy(float)
    f["t_rel_s"] = t - t0
    f["n"] = np.array(len(df))
    return f


def _column(df: pd.DataFrame, name: str) -> pd.Series:
    """A candidate covariate of ``df`` by name (raw, derived or ``diag.<KEY>``)."""
    if name in df.columns:
        return df[name]
    d = derived_columns(df)
    if name in d.columns:
        return d[name]
    if name.startswith("diag.") and "diag" in df.columns:
        ex = _expand_diag(df["diag"])
        if name in ex.columns:
            return ex[name]
    return pd.Series(np.nan, index=df.index)


# ---- library effects: fit(f, y, idx) -> params ; predict(params, f) -> offsets ---------


def _level_means(keys: np.ndarray, y: np.ndarray, idx: np.ndarray, pooled: float) -> dict[str, float]:
    s = pd.Series(y[idx]).groupby(keys[idx]).agg(["sum", "count"])
    vals = (s["sum"] + LIB_SHRINK_ROWS * pooled) / (s["count"] + LIB_SHRINK_ROWS)
    return {str(k): float(v) for k, v in vals.items()}


def _fit_offset(column: str | None):
    def fit(f, y, idx):
        mu = float(y[idx].mean())
        if column is None:
            return {"offset": mu}
        return {"column": column, "offsets": _level_means(f[column], y, idx, mu), "default": mu}

    return fit


def _predict_offset(p, f):
    if "offsets" not in p:
        return np.full(int(f["n"]), p["offset"])
    m = p["offsets"]
    return np.array([m.get(k, p["default"]) for k in f[p["column"]]], dtype=float)


def _fit_scale(per_device: bool):
    def fit(f, y, idx):
        d = np.nan_to_num(f["true_distance_m"])
        k = float(d[idx] @ y[idx] / max(d[idx] @ d[idx], 1e-12))
        if not per_device:
            return {"k": k}
        ks = {}
        for dev in np.unique(f["device"][idx]):
            r = idx[f["device"][idx] == dev]
            ks[str(dev)] = float(d[r] @ y[r] / max(d[r] @ d[r], 1e-12))
        return {"column": "device", "k_per_level": ks, "k": k}

    return fit


def _predict_scale(p, f):
    d = np.nan_to_num(f["true_distance_m"])
    if "k_per_level" not in p:
        return p["k"] * d
    k = np.array([p["k_per_level"].get(v, p["k"]) for v in f["device"]], dtype=float)
    return k * d


def _hat(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear (hat) basis, constant beyond the end knots; NaN rows are 0
    (the basis of the registered ``level_bias`` effect)."""
    return hat_basis(x, knots)


def _fit_level(f, y, idx):
    x = f["rx_power_dbm"]
    r = idx[np.isfinite(x[idx])]
    knots = np.unique(np.quantile(x[r], np.linspace(0, 1, LEVEL_KNOTS)))
    if knots.size < 2:
        return {"knots_dbm": knots.tolist(), "values_m": [float(y[r].mean())] * knots.size}
    b = _hat(x[r], knots)
    vals = np.linalg.solve(b.T @ b + 1e-6 * np.eye(knots.size), b.T @ y[r])
    return {"knots_dbm": knots.tolist(), "values_m": vals.tolist()}


def _predict_level(p, f):
    x = f["rx_power_dbm"]
    knots, vals = np.asarray(p["knots_dbm"]), np.asarray(p["values_m"])
    if knots.size == 0:
        return np.zeros(x.size)
    if knots.size == 1:
        return np.where(np.isfinite(x), vals[0], 0.0)
    return _hat(x, knots) @ vals


def _line(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    if t.size < 3 or np.ptp(t) == 0:
        return float(y.mean()) if y.size else 0.0, 0.0
    b, a = np.polyfit(t, y, 1)
    return float(a), float(b)


def _fit_drift(per_session: bool):
    def fit(f, y, idx):
        t = f["t_rel_s"]
        r = idx[np.isfinite(t[idx])]
        a, b = _line(t[r], y[r])
        p: dict[str, Any] = {"a_m": a, "b_m_per_s": b, "time": "seconds since session start"}
        if per_session:
            p["column"] = "session"
            p["per_level"] = {
                str(s): list(_line(t[r[f["session"][r] == s]], y[r[f["session"][r] == s]]))
                for s in np.unique(f["session"][r])
            }
        return p

    return fit


def _predict_drift(p, f):
    t = f["t_rel_s"]
    per = p.get("per_level", {})
    ab = np.array([per.get(s, (p["a_m"], p["b_m_per_s"])) for s in f["session"]], dtype=float).reshape(-1, 2)
    return np.where(np.isfinite(t), ab[:, 0] + ab[:, 1] * np.nan_to_num(t), 0.0)


def _unit(f) -> np.ndarray:
    """Tag minus anchor position per row (NaN z for 2-D data)."""
    return np.stack([f["tag_x_m"] - f["anchor_x_m"], f["tag_y_m"] - f["anchor_y_m"], f["tag_z_m"] - f["anchor_z_m"]], 1)


#: Gauss-Newton iterations of the anchor-position fit (the first is the linearised solution)
ANCHOR_GN_ITERATIONS = 4


def _anchor_offset(v: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Exact range offset ``||a + delta - t|| - ||a - t||`` with ``v = t - a`` (rows) -- as the
    registered ``anchor_position_error`` effect."""
    return np.linalg.norm(delta - v, axis=1) - np.linalg.norm(v, axis=1)


def _fit_anchor(f, y, idx):
    v = _unit(f)
    deltas = {}
    for a in np.unique(f["anchor_id"][idx]):
        r = idx[f["anchor_id"][idx] == a]
        dims = 3 if np.isfinite(v[r, 2]).all() else 2
        u = v[r, :dims]
        ok = np.isfinite(u).all(axis=1) & (np.linalg.norm(np.nan_to_num(u), axis=1) > 1e-6)
        u, yy = u[ok], y[r][ok]
        if len(yy) < dims + 2:
            continue
        delta = np.zeros(dims)
        for _ in range(ANCHOR_GN_ITERATIONS):  # Gauss-Newton on the exact model
            w = delta - u
            norm = np.linalg.norm(w, axis=1, keepdims=True).clip(1e-9)
            jac = w / norm
            res = yy - _anchor_offset(u, delta)
            step = np.linalg.solve(jac.T @ jac + 1e-9 * np.eye(dims), jac.T @ res)
            delta = delta + step
            if np.linalg.norm(step) < 1e-6:
                break
        deltas[str(a)] = [float(x) for x in delta] + ([None] if dims == 2 else [])
    return {"deltas_m": deltas}


def _predict_anchor(p, f):
    v = _unit(f)
    out = np.zeros(len(v))
    for a, delta in p["deltas_m"].items():
        r = f["anchor_id"] == a
        d3 = np.array([0.0 if x is None else x for x in delta], float)
        vv = np.nan_to_num(v[r])
        out[r] = _anchor_offset(vv, d3)
    return out


def _pulse(device: str) -> tuple[float, float]:
    try:
        from uwbml.devices import get_device

        dev = get_device(device)
        return float(dev.centre_freq_hz), gaussian_pulse_sigma_s(dev.pulse_bandwidth_hz, dev.bandwidth_definition_db)
    except Exception:  # unknown / missing device: the generic 500 MHz pulse
        return _GENERIC_PULSE


def _ground_shift_m(f, gamma: float) -> np.ndarray:
    """``c`` times the two-ray leading-edge shift for reflection coefficient ``gamma``; 0 without heights."""
    ha, ht, dh = f["anchor_z_m"], f["tag_z_m"], f["horizontal_distance_m"]
    ok = np.isfinite(ha) & np.isfinite(ht) & np.isfinite(dh) & (ha > 0) & (ht > 0)
    out = np.zeros(len(ha))
    for dev in np.unique(f["device"][ok]):
        r = ok & (f["device"] == dev)
        fc, sigma = _pulse(str(dev))
        delay = ground_excess_delay_s(dh[r], ha[r], ht[r])
        amp = gamma * np.hypot(dh[r], ha[r] - ht[r]) / np.hypot(dh[r], ha[r] + ht[r])
        shift, _ = leading_edge_shift_s(delay, amp, centre_freq_hz=fc, pulse_sigma_s=sigma, samples_per_sigma=10)
        out[r] = C_M_S * shift
    return out


def _fit_ground(shifts: dict[float, np.ndarray]):
    def fit(f, y, idx):
        best = None
        for g, s in shifts.items():
            den = float(s[idx] @ s[idx])
            a = float(s[idx] @ y[idx] / den) if den > 0 else 0.0
            sse = float(np.sum((y[idx] - a * s[idx]) ** 2))
            if best is None or sse < best[0]:
                best = (sse, g, a)
        return {"reflection_coefficient": best[1], "amplitude": best[2], "ground_z_m": 0.0}

    return fit


def _predict_ground(p, f, shifts: dict[float, np.ndarray] | None = None):
    g = p["reflection_coefficient"]
    s = shifts[g] if shifts is not None and g in shifts else _ground_shift_m(f, g)
    return p["amplitude"] * s


# ---- flexible fit ---------------------------------------------------------------------


def _fit_flexible(x: pd.Series, y: np.ndarray, idx: np.ndarray) -> dict[str, Any]:
    kind = _kind(x)
    mu = float(y[idx].mean())
    if kind == "categorical":
        keys = x.astype(str).to_numpy(object)
        n = pd.Series(y[idx]).groupby(keys[idx]).agg(["sum", "count"])
        m = (n["sum"] + SHRINK_ROWS * mu) / (n["count"] + SHRINK_ROWS)
        return {"kind": kind, "means": {str(k): float(v) for k, v in m.items()}, "default": mu}
    xv = x.to_numpy(float)
    fin = np.isfinite(xv)
    n_bins = int(np.clip(idx.size // MIN_ROWS_PER_BIN, 2, MAX_BINS))
    xt = xv[idx][fin[idx]]
    cuts = np.unique(np.quantile(xt, np.linspace(0, 1, n_bins + 1)[1:-1])) if xt.size else np.empty(0)
    codes = np.searchsorted(cuts, np.nan_to_num(xv), side="right")
    codes[~fin] = cuts.size + 1
    nc = cuts.size + 2
    cnt = np.bincount(codes[idx], minlength=nc)
    s = np.bincount(codes[idx], weights=y[idx], minlength=nc)
    means = (s + SHRINK_ROWS * mu) / (cnt + SHRINK_ROWS)
    return {"kind": kind, "cuts": cuts.tolist(), "means": means.tolist(), "default": mu}


def _predict_flexible(p: dict[str, Any], x: pd.Series) -> np.ndarray:
    if p["kind"] == "categorical":
        return np.array([p["means"].get(k, p["default"]) for k in x.astype(str)], dtype=float)
    xv = pd.to_numeric(x, errors="coerce").to_numpy(float)
    cuts = np.asarray(p["cuts"], float)
    codes = np.searchsorted(cuts, np.nan_to_num(xv), side="right")
    codes[~np.isfinite(xv)] = cuts.size + 1
    return np.asarray(p["means"], float)[codes]


# ---- result ---------------------------------------------------------------------------

_PREDICT: dict[str, Callable[[dict, dict], np.ndarray]] = {
    "constant_offset": _predict_offset,
    "nlos_bias": _predict_offset,
    "range_scale": _predict_scale,
    "level_bias": _predict_level,
    "time_drift": _predict_drift,
    "anchor_position": _predict_anchor,
    "ground_two_ray": _predict_ground,
}


def _n_params(effect: str, p: dict[str, Any]) -> int:
    if "offsets" in p:
        return len(p["offsets"])
    if "k_per_level" in p:
        return len(p["k_per_level"])
    if effect == "level_bias":
        return len(p["values_m"])
    if "per_level" in p:
        return 2 * len(p["per_level"])
    if effect == "anchor_position":
        return sum(sum(v is not None for v in d) for d in p["deltas_m"].values())
    if effect.startswith("flexible:"):
        return len(p["means"])
    return 2 if effect in ("time_drift", "ground_two_ray") else 1


@dataclass
class EffectFit:
    """The effect chosen for a residual, its fitted parameters and CV errors.

    ``predict(df)`` gives the range offset (m) the effect adds to each row of a
    data-contract frame; ``params`` is plain JSON (floats, strings, lists, dicts).
    ``cv_rmse_m`` / ``baseline_cv_rmse_m`` are the group-CV RMSE of the effect and
    of the zero offset; ``candidates`` lists every effect tried (effect, covariates,
    cv_rmse_m, n_params, score).
    """

    effect: str
    covariates: list[str]
    params: dict[str, Any]
    explained: Literal["library", "unexplained"]
    cv_rmse_m: float
    baseline_cv_rmse_m: float
    n_params: int
    candidates: list[dict[str, Any]] = field(default_factory=list)

    def predict(self, df: pd.DataFrame) -> np.ndarray:
        """Range offsets (m) of this effect for the rows of ``df``."""
        if self.effect.startswith("flexible:"):
            return _predict_flexible(self.params, _column(df, self.effect.split(":", 1)[1]))
        return np.asarray(_PREDICT[self.effect](self.params, _prepare(df)), dtype=float)

    def cv_predict(self, df: pd.DataFrame, residual: np.ndarray, folds) -> np.ndarray:
        """Held-out predictions: the same effect (and covariates) refitted on each fold's
        training rows of ``residual``, predicting that fold's test rows.

        ``folds`` is a list of ``(train_index, test_index)`` pairs (group folds).
        """
        y = np.asarray(residual, dtype=float)
        pred = np.zeros(len(y))
        if self.effect.startswith("flexible:"):
            x = _column(df, self.effect.split(":", 1)[1])
            for tr, te in folds:
                pred[te] = _predict_flexible(_fit_flexible(x, y, tr), x)[te]
            return pred
        f = _prepare(df)
        shifts = {g: _ground_shift_m(f, g) for g in GROUND_GAMMAS} if self.effect == "ground_two_ray" else {}
        for effect, covs, fit_fn, predict in _library(f, shifts):
            if effect == self.effect and list(covs) == list(self.covariates):
                for tr, te in folds:
                    pred[te] = np.asarray(predict(fit_fn(f, y, tr), f), dtype=float)[te]
                return pred
        raise RuntimeError(f"effect {self.effect!r} with covariates {self.covariates} is not in the library")


# ---- the search ---------------------------------------------------------------------


def _residual(df: pd.DataFrame, residual: str | Sequence[float] | np.ndarray) -> np.ndarray:
    if isinstance(residual, str):
        if residual in df.columns:
            return pd.to_numeric(df[residual], errors="coerce").to_numpy(float)
        if residual == "range_error_m" and "measured_distance_m" in df.columns:
            return derived_columns(df)["range_error_m"].to_numpy(float)
        raise ValueError(
            f"residual column {residual!r} is not in the frame (columns: {list(df.columns)[:12]}...); "
            "pass the column name or an array of measured-minus-predicted ranges"
        )
    y = np.asarray(residual, dtype=float).reshape(-1)
    if y.size != len(df):
        raise ValueError(f"residual has {y.size} values but the frame has {len(df)} rows")
    return y


def _library(f: dict[str, np.ndarray], shifts: dict[float, np.ndarray]) -> list[tuple[str, list[str], Callable, Callable]]:
    def levels(c):
        return np.unique(f[c]).size >= 2 and not (np.unique(f[c]) == "").all()

    lib: list[tuple[str, list[str], Callable, Callable]] = [("constant_offset", [], _fit_offset(None), _predict_offset)]
    for c in ("anchor_id", "tag_id", "device"):
        if levels(c):
            lib.append(("constant_offset", [c], _fit_offset(c), _predict_offset))
    if np.isfinite(f["true_distance_m"]).any():
        lib.append(("range_scale", ["true_distance_m"], _fit_scale(False), _predict_scale))
        if levels("device"):
            lib.append(("range_scale", ["true_distance_m", "device"], _fit_scale(True), _predict_scale))
    if np.isfinite(f["rx_power_dbm"]).sum() > 2 * LEVEL_KNOTS:
        lib.append(("level_bias", ["rx_power_dbm"], _fit_level, _predict_level))
    if levels("condition"):
        lib.append(("nlos_bias", ["condition"], _fit_offset("condition"), _predict_offset))
    if np.isfinite(f["t_rel_s"]).any() and np.nanmax(f["t_rel_s"]) > 0:
        lib.append(("time_drift", ["time_s"], _fit_drift(False), _predict_drift))
        if levels("session"):
            lib.append(("time_drift", ["time_s", "session"], _fit_drift(True), _predict_drift))
    has_xy = np.isfinite(_unit(f)[:, :2]).all(axis=1).any()
    if has_xy:
        lib.append(("anchor_position", ["anchor_id", "azimuth_deg"], _fit_anchor, _predict_anchor))
    if shifts and any(np.any(s != 0) for s in shifts.values()):
        lib.append(
            ("ground_two_ray", ["anchor_z_m", "tag_z_m", "horizontal_distance_m"], _fit_ground(shifts),
             lambda p, ff: _predict_ground(p, ff, shifts))
        )
    return lib


def fit_best_effect(
    df: pd.DataFrame,
    residual: str | Sequence[float] | np.ndarray = "range_error_m",
    *,
    groups: str | None = None,
    top_covariates: Sequence[str] | None = None,
    penalty_m: float = 0.002,
    rng: RNGLike = 0,
    n_splits: int = 5,
    max_rows: int = 20000,
    flexible: bool = True,
) -> EffectFit:
    """Fit every library effect to ``residual`` and return the best one (or a flexible fit).

    Parameters
    ----------
    df : pandas.DataFrame
        Data-contract rows with ground truth.
    residual : str or array_like
        Column name (``range_error_m`` is derived when absent) or one value per row
        (m, measured minus predicted).  Rows with a NaN residual are left out.
    groups : str or None
        CV group column as in :func:`cv_groups`; ``None`` means the default rule
        (``session`` when it has two values, else tag geometry).
    top_covariates : sequence of str, optional
        Ranked covariates (first = top) for the flexible fit; by default from
        :func:`rank_covariates` (10 permutations).
    penalty_m : float
        Parsimony penalty per fitted parameter (m) added to the CV RMSE.
    rng : Generator, int or None
        Seeds the row subsample and the ranking.
    n_splits, max_rows : int
        GroupKFold folds (capped at the group count) and rows kept.
    flexible : bool
        Also fit the flexible binned mean of the top covariate (and return it,
        flagged unexplained, when no library effect helps).  ``False``: library only.

    Returns
    -------
    EffectFit
        Refitted on all kept rows; ``explained="library"`` for a named effect,
        ``"unexplained"`` with ``effect="flexible:<covariate>"`` otherwise.

    Raises
    ------
    ValueError
        Missing / all-NaN residual, or fewer than 2 CV groups.
    """
    gen = as_generator(rng)
    y_all = _residual(df, residual)
    ok = np.isfinite(y_all)
    if not ok.any():
        raise ValueError("residual is all NaN: no row has ground truth to fit an effect to")
    df = df.loc[ok]
    y = y_all[ok]
    if len(df) > max_rows:
        keep = np.sort(gen.choice(len(df), size=max_rows, replace=False))
        df, y = df.iloc[keep], y[keep]
    try:
        codes, _ = cv_groups(df, "session" if groups is None else groups)
    except ValueError as exc:
        raise ValueError(f"fit_best_effect needs at least 2 cross-validation groups: {exc}") from None
    n_groups = np.unique(codes).size
    folds = list(GroupKFold(n_splits=min(n_splits, n_groups)).split(y, groups=codes))
    all_idx = np.arange(len(y))

    f = _prepare(df)
    has_heights = np.isfinite(f["anchor_z_m"]).any() and np.isfinite(f["tag_z_m"]).any()
    shifts = {g: _ground_shift_m(f, g) for g in GROUND_GAMMAS} if has_heights else {}

    baseline = float(np.sqrt(np.mean(y**2)))

    def cv_rmse(fit, predict) -> float:
        pred = np.zeros(len(y))
        for tr, te in folds:
            pred[te] = predict(fit(f, y, tr), f)[te]
        return float(np.sqrt(np.mean((y - pred) ** 2)))

    tried = []
    for effect, covs, fit, predict in _library(f, shifts):
        rmse = cv_rmse(fit, predict)
        params = fit(f, y, all_idx)
        k = _n_params(effect, params)
        tried.append(
            {"effect": effect, "covariates": covs, "cv_rmse_m": rmse, "n_params": k,
             "score": rmse + penalty_m * k, "params": params}
        )
    best = min(tried, key=lambda t: t["score"])

    # the flexible fit of the top covariate
    if top_covariates:
        top = list(top_covariates)[0]
    elif not flexible:
        top = None
    else:
        ydf = df.assign(_uwbml_residual=y)
        ranked = rank_covariates(ydf, residual="_uwbml_residual", groups=groups or "session",
                                 n_permutations=10, rng=gen, n_splits=n_splits)
        top = str(ranked["covariate"].iloc[0]) if len(ranked) else None
    flex = None
    if top is not None and flexible:
        if top_covariates:
            x = _column(df, top)
        else:
            x = candidate_covariates(df.assign(_uwbml_residual=y), residual="_uwbml_residual")[0][top]
        pred = np.zeros(len(y))
        for tr, te in folds:
            pred[te] = _predict_flexible(_fit_flexible(x, y, tr), x)[te]
        flex_rmse = float(np.sqrt(np.mean((y - pred) ** 2)))
        fp = _fit_flexible(x, y, all_idx)
        flex = {"effect": f"flexible:{top}", "covariates": [top], "cv_rmse_m": flex_rmse,
                "n_params": len(fp["means"]), "params": fp}
        flex["score"] = flex_rmse + penalty_m * flex["n_params"]

    summary = [{k: v for k, v in t.items() if k != "params"} for t in tried + ([flex] if flex else [])]
    no_gain = best["cv_rmse_m"] >= baseline - penalty_m
    flex_wins = flex is not None and flex["cv_rmse_m"] < (1.0 - FLEXIBLE_MARGIN) * best["cv_rmse_m"]
    if flex is not None and (no_gain or flex_wins):
        chosen, explained = flex, "unexplained"
    else:
        chosen, explained = best, "library"
    return EffectFit(
        effect=chosen["effect"],
        covariates=list(chosen["covariates"]),
        params=chosen["params"],
        explained=explained,
        cv_rmse_m=chosen["cv_rmse_m"],
        baseline_cv_rmse_m=baseline,
        n_params=chosen["n_params"],
        candidates=summary,
    )
