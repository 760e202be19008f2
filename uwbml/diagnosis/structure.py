"""Find structure: which covariates explain the ranging residual out of sample.

For every candidate covariate alone, a flexible one-dimensional model of the
residual is fitted and scored by its out-of-sample fraction of variance
explained (R^2), cross-validated with :class:`sklearn.model_selection.GroupKFold`
over sessions (or, with a single session, over tag geometries) so that a
covariate that only tells rows of one recording apart cannot score.  The score
is compared with a permutation null: the same procedure with the covariate
shuffled across rows.

The models are deliberately simple so that ``n_permutations`` refits per
candidate stay cheap and fully vectorised (``numpy.bincount``):

* numeric: a binned-mean regression on train-fold quantile bins (up to
  :data:`MAX_BINS`), missing values in a bin of their own;
* categorical: the per-category mean, shrunk towards the train-fold mean with
  weight ``n / (n + SHRINK_ROWS)`` (categories unseen in training get the mean).

Both bin means are shrunk the same way, so a bin of a handful of rows cannot
chase noise.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd
from sklearn.model_selection import GroupKFold

from uwbml.io.derived import DERIVED_COLUMNS, derived_columns
from uwbml.rng import RNGLike, as_generator

__all__ = ["candidate_covariates", "cv_groups", "rank_covariates", "MAX_BINS", "SHRINK_ROWS"]

#: most quantile bins of a numeric covariate (about 3 % of the rows each)
MAX_BINS = 32
#: fewest training rows a bin needs on average (bins = n_train // this, capped)
MIN_ROWS_PER_BIN = 20
#: pseudo-count of the shrinkage of a bin / category mean towards the fold mean
SHRINK_ROWS = 10.0
#: least R^2 that counts as "explains" besides beating the null's 95th percentile
MIN_R2 = 0.01
#: |correlation| with measured distance above which a column is a copy of it
LEAK_CORR = 0.999
#: rounding of tag positions (metres) when geometries are the CV groups
GEOMETRY_ROUND_M = 0.1

# never candidates: the target, the raw measurement, arrays and pipeline outputs
_NEVER = frozenset({"measured_distance_m", "range_error_m", "cir_re", "cir_im", "diag"})
_NEVER_PREFIXES = ("truth_", "pred_", "label_")
_FORCED = (
    "time_s",
    "anchor_id",
    "tag_id",
    "device",
    "session",
    "condition",
    "rx_power_dbm",
    "fp_power_dbm",
)
_GEOMETRY = frozenset(DERIVED_COLUMNS) - {"range_error_m"}

_COLUMNS = ["covariate", "kind", "r2_oos", "null_mean", "null_p95", "p_value", "n_rows", "explains"]


def _expand_diag(diag: pd.Series) -> pd.DataFrame:
    """``diag`` map column (dicts or lists of (key, value) pairs) as ``diag.<KEY>`` columns."""
    records = [dict(d) if isinstance(d, (dict, list, tuple)) else {} for d in diag.tolist()]
    out = pd.DataFrame.from_records(records, index=diag.index)
    return out.apply(pd.to_numeric, errors="coerce").add_prefix("diag.")


def _is_scalar_column(s: pd.Series) -> bool:
    if not pd.api.types.is_object_dtype(s.dtype):
        return True
    first = s.dropna()
    return first.empty or not isinstance(first.iloc[0], (list, tuple, dict, np.ndarray))


def _kind(s: pd.Series) -> str:
    if pd.api.types.is_bool_dtype(s.dtype) or not pd.api.types.is_numeric_dtype(s.dtype):
        return "categorical"
    return "numeric"


def _abs_corr(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return 0.0
    return float(abs(np.corrcoef(a[ok], b[ok])[0, 1]))


def candidate_covariates(
    df: pd.DataFrame, *, residual: str = "range_error_m", exclude: Iterable[str] = ()
) -> tuple[pd.DataFrame, dict[str, str]]:
    """Candidate covariates of ``df`` and why the others were left out.

    Parameters
    ----------
    df : pandas.DataFrame
        Data-contract rows (any extra columns are candidates too).
    residual : str
        The target column; it is never a candidate.
    exclude : iterable of str
        Further columns to leave out.

    Returns
    -------
    candidates : pandas.DataFrame
        One column per candidate, indexed like ``df``: scalar columns of ``df``,
        the derived geometry/power columns and ``diag.<KEY>`` for each diag key.
        Constant columns are dropped.
    excluded : dict of str -> str
        Column name -> reason (target, measurement copy, array, constant ...).
    """
    excluded: dict[str, str] = {}
    never = _NEVER | {residual} | set(exclude)
    parts: dict[str, pd.Series] = {}
    for name in df.columns:
        if name in never or name.startswith(_NEVER_PREFIXES):
            excluded[name] = "target, measurement, array or pipeline output"
        elif not _is_scalar_column(df[name]):
            excluded[name] = "not a scalar column"
        else:
            parts[name] = df[name]
    derived = derived_columns(df)
    for name in derived.columns:
        if name in _GEOMETRY and name not in never:
            parts[name] = derived[name]  # fills NaN true distance from geometry
    if "diag" in df.columns and "diag" not in set(exclude):
        for name, col in _expand_diag(df["diag"]).items():
            if name not in never:
                parts[name] = col
    cands = pd.DataFrame(parts, index=df.index)

    measured = df["measured_distance_m"].to_numpy(float) if "measured_distance_m" in df else None
    target = df[residual].to_numpy(float) if residual in df else None
    true_corr = (
        _abs_corr(derived["true_distance_m"].to_numpy(float), measured)
        if measured is not None
        else 0.0
    )
    keep = []
    for name in cands.columns:
        s = cands[name]
        if s.nunique(dropna=False) <= 1:
            excluded[name] = "constant"
            continue
        if _kind(s) == "numeric" and name not in _GEOMETRY and name not in _FORCED:
            x = s.to_numpy(float)
            # a column tracking the measured range better than the truth does is a
            # copy of the measurement (DW1000 logs carry ToF / Dist): pure leakage
            if measured is not None:
                c = _abs_corr(x, measured)
                if c > LEAK_CORR and c > true_corr + 1e-9:
                    excluded[name] = f"copy of measured_distance_m (|r|={c:.4f})"
                    continue
            if target is not None and _abs_corr(x, target) > LEAK_CORR:
                excluded[name] = f"copy of the residual {residual!r}"
                continue
        keep.append(name)
    return cands[keep], excluded


def cv_groups(df: pd.DataFrame, groups: str | None = "session") -> tuple[np.ndarray, str]:
    """Group label per row for cross-validation, and what it is.

    ``df[groups]`` when it has at least two values; otherwise the tag geometry
    (tag position rounded to :data:`GEOMETRY_ROUND_M`, or anchor and rounded true
    distance when tag positions are unknown).  Rows are never grouped at random.

    Raises
    ------
    ValueError
        When neither gives two groups.
    """
    if groups is not None and groups in df.columns and df[groups].nunique() >= 2:
        return pd.factorize(df[groups].astype(str))[0], groups
    tag = [c for c in ("tag_x_m", "tag_y_m", "tag_z_m") if c in df.columns and df[c].notna().any()]
    if tag:
        key = df[tag].round(int(-np.log10(GEOMETRY_ROUND_M))).astype(str).agg("|".join, axis=1)
        how = "tag geometry"
    else:
        true = derived_columns(df)["true_distance_m"].round(1).astype(str)
        key = df.get("anchor_id", pd.Series("", index=df.index)).astype(str) + "|" + true
        how = "anchor and true distance"
    codes = pd.factorize(key)[0]
    if np.unique(codes).size < 2:
        raise ValueError(
            f"rank_covariates needs at least 2 cross-validation groups; groups={groups!r} "
            f"gives {0 if groups not in df.columns else df[groups].nunique()} and the {how} fallback gives 1. "
            "Pass a column with several sessions or geometries as groups=."
        )
    return codes, how


def _codes(s: pd.Series, kind: str, train: np.ndarray) -> tuple[np.ndarray, int]:
    """Integer bin/category code per row (fitted on ``train`` rows) and the code count."""
    if kind == "categorical":
        codes, uniques = pd.factorize(s.astype(str), use_na_sentinel=False)
        return codes, len(uniques)
    x = s.to_numpy(float)
    finite = np.isfinite(x)
    n_bins = int(np.clip(train.sum() // MIN_ROWS_PER_BIN, 2, MAX_BINS))
    xt = x[train & finite]
    cuts = (
        np.unique(np.quantile(xt, np.linspace(0, 1, n_bins + 1)[1:-1])) if xt.size else np.empty(0)
    )
    codes = np.searchsorted(cuts, np.where(finite, x, 0.0), side="right")
    codes[~finite] = cuts.size + 1  # missing values: a bin of their own
    return codes, cuts.size + 2


def _shrunk_means(codes: np.ndarray, y: np.ndarray, train: np.ndarray, n_codes: int) -> np.ndarray:
    """Per-code train means shrunk towards the train mean; shape (n_codes,)."""
    mu = y[train].mean()
    n = np.bincount(codes[train], minlength=n_codes)
    s = np.bincount(codes[train], weights=y[train], minlength=n_codes)
    return (s + SHRINK_ROWS * mu) / (n + SHRINK_ROWS)


def _oos_r2(codes_per_fold, y: np.ndarray, folds, order: np.ndarray | None) -> float:
    """Out-of-sample R^2 against each fold's train mean; ``order`` permutes the covariate."""
    sse = sst = 0.0
    for (train, test), (codes, n_codes) in zip(folds, codes_per_fold, strict=True):
        c = codes if order is None else codes[order]
        means = _shrunk_means(c, y, train, n_codes)
        resid = y[test] - means[c[test]]
        sse += float(resid @ resid)
        base = y[test] - y[train].mean()
        sst += float(base @ base)
    return 1.0 - sse / sst if sst > 0 else 0.0


def rank_covariates(
    df: pd.DataFrame,
    *,
    residual: str = "range_error_m",
    groups: str | None = "session",
    n_splits: int = 5,
    n_permutations: int = 20,
    rng: RNGLike = 0,
    max_rows: int = 20000,
    exclude: Iterable[str] = (),
) -> pd.DataFrame:
    """Rank candidate covariates by the out-of-sample share of the residual they explain.

    Parameters
    ----------
    df : pandas.DataFrame
        Measurements with ground truth (data contract plus any extra columns).
        ``range_error_m`` is derived from the measured and true distances when
        absent.
    residual : str
        Column to explain, metres for ``range_error_m``.
    groups : str or None
        Cross-validation groups (:func:`cv_groups`): a column with at least two
        values, else tag geometry.
    n_splits : int
        GroupKFold folds (capped at the number of groups).
    n_permutations : int
        Permutations of each candidate for the null distribution.
    rng : Generator, int or None
        Seeds the row subsample and the permutations.
    max_rows : int
        Rows kept (a deterministic random subsample for a fixed ``rng``).
    exclude : iterable of str
        Columns that must not be candidates (e.g. known leakage).

    Returns
    -------
    pandas.DataFrame
        One row per candidate, sorted by ``r2_oos`` descending, with columns
        ``covariate``, ``kind`` (``"numeric"`` / ``"categorical"``), ``r2_oos``,
        ``null_mean``, ``null_p95``, ``p_value`` (share of permutations with
        R^2 >= observed), ``n_rows`` (rows with a value of that covariate) and
        ``explains`` (``r2_oos > null_p95`` and ``r2_oos > 0.01``).
        ``attrs`` holds ``excluded`` (column -> reason), ``groups`` (what the
        CV groups were) and ``n_rows``.

    Raises
    ------
    ValueError
        When ``residual`` is missing or all NaN, or there are fewer than 2 groups.
    """
    if n_splits < 2 or n_permutations < 1 or max_rows < 2:
        raise ValueError(
            f"need n_splits >= 2, n_permutations >= 1 and max_rows >= 2; got {n_splits}, {n_permutations}, {max_rows}"
        )
    gen = as_generator(rng)
    if residual not in df.columns:
        if residual == "range_error_m" and "measured_distance_m" in df.columns:
            df = df.assign(range_error_m=derived_columns(df)["range_error_m"])
        else:
            raise ValueError(
                f"residual column {residual!r} is not in the frame (columns: {list(df.columns)[:12]}...); "
                "pass residual= naming the measured-minus-predicted column"
            )
    y_all = pd.to_numeric(df[residual], errors="coerce").to_numpy(float)
    ok = np.isfinite(y_all)
    if not ok.any():
        raise ValueError(
            f"residual column {residual!r} is all NaN: no row has ground truth; "
            "fill true_distance_m or tag positions before diagnosing"
        )
    df = df.loc[ok]
    if len(df) > max_rows:
        df = df.iloc[np.sort(gen.choice(len(df), size=max_rows, replace=False))]
    y = pd.to_numeric(df[residual]).to_numpy(float)
    group_codes, group_how = cv_groups(df, groups)
    n_groups = np.unique(group_codes).size
    splitter = GroupKFold(n_splits=min(n_splits, n_groups))
    folds = []
    for tr, te in splitter.split(y, groups=group_codes):
        train = np.zeros(len(y), dtype=bool)
        train[tr] = True
        folds.append((train, te))

    cands, excluded = candidate_covariates(df, residual=residual, exclude=exclude)
    perms = [gen.permutation(len(y)) for _ in range(n_permutations)]
    rows = []
    for name, s in cands.items():
        kind = _kind(s)
        # bin edges come from the train fold; permuting the codes keeps the bins
        # and only breaks the link between covariate and residual
        codes = [_codes(s, kind, train) for train, _ in folds]
        r2 = _oos_r2(codes, y, folds, None)
        null = np.array([_oos_r2(codes, y, folds, p) for p in perms])
        p95 = float(np.quantile(null, 0.95))
        rows.append(
            {
                "covariate": name,
                "kind": kind,
                "r2_oos": r2,
                "null_mean": float(null.mean()),
                "null_p95": p95,
                "p_value": float(np.mean(null >= r2)),
                "n_rows": int(s.notna().sum()),
                "explains": bool(r2 > p95 and r2 > MIN_R2),
            }
        )
    out = pd.DataFrame(rows, columns=_COLUMNS).sort_values(
        "r2_oos", ascending=False, ignore_index=True
    )
    out.attrs.update(excluded=excluded, groups=group_how, n_rows=len(y))
    return out
