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

from ..errors import InvalidValueError

__all__ = ["expand_diag", "is_scalar_column", "candidate_covariates", "cv_groups", "rank_covariates", "rank_structure", "MAX_BINS", "SHRINK_ROWS",
           "STRUCTURE_COLUMNS"]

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
_NEVER_PREFIXES = ("truth_", "pred_", "label_", "_uwbml")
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


def expand_diag(diag: pd.Series) -> pd.DataFrame:
    """``diag`` map column (dicts or lists of (key, value) pairs) as ``diag.<KEY>`` columns.

    Columns in the order the keys first appear (row by row); a key a row lacks is NaN.
    Vectorised through an Arrow map array (no dict per row: bounded memory at 1e6 rows);
    values Arrow cannot read as numbers take the per-row path (``pd.to_numeric``, coerced).
    """
    import pyarrow as pa

    from uwbml.io import diag_arrow

    arr = diag_arrow(diag)  # a diag column kept in Arrow (read_parquet(diag="arrow"))
    if arr is None:
        cells = [d if isinstance(d, (dict, list, tuple)) else None for d in diag.tolist()]
        try:
            arr = pa.array(cells, type=pa.map_(pa.string(), pa.float64()))
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError):
            records = [dict(d) if d is not None else {} for d in cells]
            out = pd.DataFrame.from_records(records, index=diag.index)
            return out.apply(pd.to_numeric, errors="coerce").add_prefix("diag.")
        del cells
    offsets = arr.offsets.to_numpy()
    keys = np.asarray(arr.keys.to_numpy(zero_copy_only=False), dtype=object)
    vals = arr.items.to_numpy(zero_copy_only=False).astype(np.float64)
    row = np.repeat(np.arange(len(arr)), np.diff(offsets))
    if keys.size == 0:
        return pd.DataFrame(index=diag.index)
    uniq, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    cols = {}
    for j in np.argsort(first, kind="stable"):  # first appearance order, as from_records
        col = np.full(len(arr), np.nan)
        m = inv == j
        col[row[m]] = vals[m]
        cols[f"diag.{uniq[j]}"] = col
    return pd.DataFrame(cols, index=diag.index)


def is_scalar_column(s: pd.Series) -> bool:
    """Whether a column holds scalars (not lists, dicts or arrays per row)."""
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
        the derived geometry/power columns, ``diag.<KEY>`` for each diag key and, with
        several sessions, ``time_in_session_s``.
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
        elif not is_scalar_column(df[name]):
            excluded[name] = "not a scalar column"
        else:
            parts[name] = df[name]
    derived = derived_columns(df)
    for name in derived.columns:
        if name in _GEOMETRY and name not in never:
            parts[name] = derived[name]  # fills NaN true distance from geometry
    if "diag" in df.columns and "diag" not in set(exclude):
        for name, col in expand_diag(df["diag"]).items():
            if name not in never:
                parts[name] = col
    if ("time_in_session_s" not in parts and "time_s" in df.columns and "session" in df.columns
            and df["session"].nunique() >= 2 and "time_in_session_s" not in never):
        # a drift or change that restarts with every session lives in the time since its start
        t = pd.to_numeric(df["time_s"], errors="coerce")
        parts["time_in_session_s"] = t - t.groupby(df["session"].astype(str)).transform("min")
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


#: a session whose tag takes at least this many distinct positions (0.1 m) is a moving-tag session
MOVING_POSITIONS = 20
#: time-contiguous blocks per session (several sessions) / of the only session, for moving tags:
#: short, so that a held-out block holding a sharp change point (which no model fitted on the other
#: blocks can place exactly) is a small share of the rows
SESSION_BLOCKS, SINGLE_SESSION_BLOCKS = 40, 50


def _tag_key(df: pd.DataFrame) -> pd.Series | None:
    """Integer code of the tag position rounded to :data:`GEOMETRY_ROUND_M` (None without positions)."""
    tag = [c for c in ("tag_x_m", "tag_y_m", "tag_z_m") if c in df.columns and df[c].notna().any()]
    if not tag:
        return None
    q = np.round(df[tag].apply(pd.to_numeric, errors="coerce").to_numpy(float) / GEOMETRY_ROUND_M)
    codes = pd.MultiIndex.from_arrays([np.nan_to_num(q[:, i], nan=-1e12) for i in range(q.shape[1])]).factorize()[0]
    return pd.Series(codes, index=df.index)


def _time_blocks(df: pd.DataFrame, session: pd.Series, n_blocks: int) -> np.ndarray | None:
    """Time-contiguous block (0 .. n_blocks-1) of every row within its session, or None without time."""
    for col in ("time_s", "epoch"):
        if col in df.columns:
            t = pd.to_numeric(df[col], errors="coerce")
            if t.notna().all():
                q = t.groupby(session.to_numpy()).rank(method="first", pct=True).to_numpy()
                return np.minimum((q * n_blocks).astype(np.int64), n_blocks - 1)
    return None


def cv_groups(df: pd.DataFrame, groups: str | None = "session") -> tuple[np.ndarray, str]:
    """Group label per row for cross-validation, and what it is.

    ``groups`` names a column: ``df[groups]`` when it has at least two values.
    ``None`` chooses: sessions when every session is one (or a few) static
    geometries, since rows of one geometry share its multipath and must be held out
    together; when the tag moves inside the sessions (at least
    :data:`MOVING_POSITIONS` distinct positions in the median session),
    time-contiguous blocks of each session (:data:`SESSION_BLOCKS` per session,
    :data:`SINGLE_SESSION_BLOCKS` for a single one), so that an effect confined to
    one session (one anchor changing mid-session) can still be held out and
    predicted.  Without sessions (or with one static session): the tag geometry
    (tag position rounded to :data:`GEOMETRY_ROUND_M`, or anchor and rounded true
    distance when tag positions are unknown).  Rows are never grouped at random.

    Raises
    ------
    ValueError
        When no rule gives two groups (the message says what is missing).
    """
    if groups is not None and groups in df.columns and df[groups].nunique() >= 2:
        return pd.factorize(df[groups].astype(str))[0], groups
    tag = _tag_key(df)
    if groups is None:
        session = df["session"].astype(str) if "session" in df.columns else pd.Series("", index=df.index)
        n_sess = session.nunique()
        moving = tag is not None and float(tag.groupby(session.to_numpy()).nunique().median()) >= MOVING_POSITIONS
        blocks = _time_blocks(df, session, SESSION_BLOCKS if n_sess >= 2 else SINGLE_SESSION_BLOCKS) if moving else None
        if blocks is not None:
            codes = pd.MultiIndex.from_arrays([pd.factorize(session)[0], blocks]).factorize()[0]
            per = SESSION_BLOCKS if n_sess >= 2 else SINGLE_SESSION_BLOCKS
            return codes, f"time blocks ({per} per session: the tag moves within a session)"
        if n_sess >= 2:
            return pd.factorize(session)[0], "session"
    if tag is not None:
        key, how = tag, "tag geometry"
    else:
        true = derived_columns(df)["true_distance_m"].round(1).astype(str)
        key = df.get("anchor_id", pd.Series("", index=df.index)).astype(str) + "|" + true
        how = "anchor and true distance"
    codes = pd.factorize(key)[0]
    if np.unique(codes).size < 2:
        given = "no grouping column" if groups is None else (
            f"groups={groups!r} gives {0 if groups not in df.columns else df[groups].nunique()} value(s)")
        raise InvalidValueError(
            f"at least 2 cross-validation groups are needed to hold anything out; {given}, there is one "
            f"session and the {how} fallback gives 1. Add a 'session' column with several recordings, vary "
            "the tag position, or pass groups=COLUMN."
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


def _oos_r2_many(variants_per_fold, y: np.ndarray, folds) -> np.ndarray:
    """:func:`_oos_r2` of V code variants at once (the observed codes and their permutations).

    ``variants_per_fold``: per fold, ``(C, n_codes)`` with ``C`` of shape (V, n).  One bincount
    per fold for all variants (each in its own block of bins, rows in the same order), so every
    variant's sums, means and R^2 are those :func:`_oos_r2` computes for it, bit for bit."""
    n_var = len(variants_per_fold[0][0]) if variants_per_fold else 0
    sse = np.zeros(n_var)
    sst = 0.0
    for (train, test), (C, n_codes) in zip(folds, variants_per_fold, strict=True):
        yt = y[train]
        mu = yt.mean()
        flat = (C[:, train] + (np.arange(n_var) * n_codes)[:, None]).ravel()
        n = np.bincount(flat, minlength=n_var * n_codes).reshape(n_var, n_codes)
        sm = np.bincount(flat, weights=np.tile(yt, n_var), minlength=n_var * n_codes).reshape(n_var, n_codes)
        means = (sm + SHRINK_ROWS * mu) / (n + SHRINK_ROWS)
        resid = y[test][None, :] - np.take_along_axis(means, C[:, test], axis=1)
        for v in range(n_var):
            r = resid[v].copy()
            sse[v] += float(r @ r)
        base = y[test] - mu
        sst += float(base @ base)
    return 1.0 - sse / sst if sst > 0 else np.zeros(n_var)


def _variants(codes_per_fold, perms) -> list[tuple[np.ndarray, int]]:
    """Per fold: the codes and their ``perms`` permutations stacked, (1 + len(perms), n)."""
    return [(np.stack([c] + [c[p] for p in perms]), m) for c, m in codes_per_fold]


def _prepare_rows(df, residual, groups, n_splits, n_permutations, max_rows, gen):
    """Subsampled rows, residual, group folds and permutations shared by every ranking."""
    if n_splits < 2 or n_permutations < 1 or max_rows < 2:
        raise InvalidValueError(
            f"need n_splits >= 2, n_permutations >= 1 and max_rows >= 2; got {n_splits}, {n_permutations}, {max_rows}"
        )
    if residual not in df.columns:
        if residual == "range_error_m" and "measured_distance_m" in df.columns:
            df = df.assign(range_error_m=derived_columns(df)["range_error_m"])
        else:
            raise InvalidValueError(
                f"residual column {residual!r} is not in the frame (columns: {list(df.columns)[:12]}...); "
                "pass residual= naming the measured-minus-predicted column"
            )
    y_all = pd.to_numeric(df[residual], errors="coerce").to_numpy(float)
    ok = np.isfinite(y_all)
    if not ok.any():
        raise InvalidValueError(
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
    perms = [gen.permutation(len(y)) for _ in range(n_permutations)]
    return df, y, folds, perms, group_how


def _score_codes(codes, y, folds, perms) -> dict:
    r2 = _oos_r2_many(_variants(codes, perms), y, folds)
    return _row(float(r2[0]), r2[1:])


def _row(r2: float, null: np.ndarray) -> dict:
    return {"r2_oos": r2, "null_mean": float(null.mean()), "null_p95": float(np.quantile(null, 0.95)),
            "p_value": float(np.mean(null >= r2))}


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
    gen = as_generator(rng)
    df, y, folds, perms, group_how = _prepare_rows(df, residual, groups, n_splits, n_permutations, max_rows, gen)
    cands, excluded = candidate_covariates(df, residual=residual, exclude=exclude)
    out = _rank_1d(cands, y, folds, perms)
    out.attrs.update(excluded=excluded, groups=group_how, n_rows=len(y))
    return out


def _rank_1d(cands: pd.DataFrame, y, folds, perms) -> pd.DataFrame:
    rows = []
    for name, s in cands.items():
        kind = _kind(s)
        # bin edges come from the train fold; permuting the codes keeps the bins
        # and only breaks the link between covariate and residual
        codes = [_codes(s, kind, train) for train, _ in folds]
        sc = _score_codes(codes, y, folds, perms)
        rows.append({"covariate": name, "kind": kind, **sc, "n_rows": int(s.notna().sum()),
                     "explains": bool(sc["r2_oos"] > sc["null_p95"] and sc["r2_oos"] > MIN_R2)})
    return pd.DataFrame(rows, columns=_COLUMNS).sort_values("r2_oos", ascending=False, ignore_index=True)


# ---- structure beyond one covariate ------------------------------------------------------

#: columns of :func:`rank_structure`
STRUCTURE_COLUMNS = ["structure", "covariate", "by", "kind", "r2_oos", "null_mean", "null_p95", "p_value",
                     "n_rows", "gain_over_parts", "explains"]
#: the grouping columns an interaction or a scoped change point may use
INTERACTION_GROUPS = ("anchor_id", "tag_id", "device", "session", "condition")
#: most levels of an interaction's grouping
MAX_GROUP_LEVELS = 64
#: quantile bins of the covariate inside each level of an interaction
INTERACTION_BINS = 8
#: cells per axis of the 2-D spatial structure (train-fold quantiles of the tag position): about
#: SPATIAL_ROWS_PER_CELL training rows per cell, between 4 and 12 per axis
SPATIAL_CELLS, SPATIAL_ROWS_PER_CELL = (4, 12), 60
#: an interaction / 2-D / scoped structure must beat its parts by this much R^2
PART_MARGIN = 0.01
#: time covariates scanned for change points
CHANGE_TIMES = ("time_s", "time_in_session_s")


def _permute_within(levels: np.ndarray, gen: np.random.Generator, n_perm: int) -> list[np.ndarray]:
    """Permutations that move every row to another row of the same level."""
    out = []
    base = np.argsort(levels, kind="stable")
    for _ in range(n_perm):
        shuffled = np.lexsort((gen.random(levels.size), levels))
        p = np.empty(levels.size, np.int64)
        p[base] = shuffled
        out.append(p)
    return out


def _binned(x: np.ndarray, train: np.ndarray, n_bins: int) -> tuple[np.ndarray, int]:
    finite = np.isfinite(x)
    xt = x[train & finite]
    cuts = np.unique(np.quantile(xt, np.linspace(0, 1, n_bins + 1)[1:-1])) if xt.size else np.empty(0)
    codes = np.searchsorted(cuts, np.where(finite, x, 0.0), side="right")
    codes[~finite] = cuts.size + 1
    return codes, cuts.size + 2


def _change_r2(t, y, lev, n_lev, folds, orders, perm=None) -> float:
    """Out-of-sample R^2 of a change point per level (chosen on each fold's training rows).

    ``orders``: per fold, the finite-time training rows sorted by level and time.  The
    null (``perm``, a permutation within the levels) shuffles the residual, which breaks
    its link with time exactly as shuffling time would, and keeps the sort orders."""
    from .hypotheses import scan_change_points

    yy = y if perm is None else y[perm]
    sse = sst = 0.0
    for (train, test), order in zip(folds, orders, strict=True):
        ch = scan_change_points(t, yy, lev, n_lev, order, order=order)
        after = np.isfinite(t) & (t >= np.where(np.isfinite(ch), ch, np.inf)[lev])
        code = lev * 2 + after
        means = _shrunk_means(code, yy, train, 2 * n_lev)
        r = yy[test] - means[code[test]]
        sse += float(r @ r)
        b = yy[test] - yy[train].mean()
        sst += float(b @ b)
    return 1.0 - sse / sst if sst > 0 else 0.0


def rank_structure(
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
    """Where the residual has structure: one covariate, interactions, 2-D space, change points.

    Everything is scored as in :func:`rank_covariates` (out-of-sample R^2 with the
    same group folds, against a permutation null with the same number of
    permutations):

    * ``covariate``: the 1-D ranking of :func:`rank_covariates`;
    * ``interaction``: a numeric covariate inside each level of a grouping
      (``by``: anchor, tag, device, session, condition): binned means per
      (level, bin of the covariate, :data:`INTERACTION_BINS` bins).  Null: the
      covariate permuted *within* each level (the grouping's own offsets stay).  It
      explains when it beats that null and both of its parts (the covariate alone,
      the grouping alone) by :data:`PART_MARGIN`;
    * ``spatial``: binned means over a grid of the tag's (x, y) (:data:`SPATIAL_CELLS`
      quantile cells per axis), globally and per anchor (``by``); it explains when
      it beats its null and the tag's x and y alone (and, per anchor, the global
      grid and the anchor alone) by :data:`PART_MARGIN`;
    * ``change_point``: in a time covariate (``time_s``, ``time_in_session_s``), one
      change point per level of ``by`` (``""``: global), located on the training
      folds by a two-segment scan.  Null: time permuted within the levels, the scan
      redone; per level it must also beat the global change point.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`STRUCTURE_COLUMNS` (``by`` is ``""`` for a global structure,
        ``gain_over_parts`` the R^2 above the best part, NaN for 1-D rows), sorted by
        ``r2_oos``.  ``attrs`` as :func:`rank_covariates`.
    """
    gen = as_generator(rng)
    df, y, folds, perms, group_how = _prepare_rows(df, residual, groups, n_splits, n_permutations, max_rows, gen)
    cands, excluded = candidate_covariates(df, residual=residual, exclude=exclude)
    one = _rank_1d(cands, y, folds, perms)
    r1 = dict(zip(one["covariate"], one["r2_oos"], strict=True))
    rows = [{"structure": "covariate", "by": "", **r, "gain_over_parts": np.nan} for r in one.to_dict("records")]
    n = len(y)

    def level_codes(col):
        if col not in df.columns:
            return None
        lv = pd.factorize(df[col].astype(str))[0]
        k = int(lv.max()) + 1 if lv.size else 0
        return (lv, k) if 2 <= k <= MAX_GROUP_LEVELS else None

    groups_ok = {g: level_codes(g) for g in INTERACTION_GROUPS}
    groups_ok = {g: v for g, v in groups_ok.items() if v is not None}
    numeric = [c for c in cands.columns if _kind(cands[c]) == "numeric" and c not in INTERACTION_GROUPS
               and not c.startswith("time")]

    def add(structure, cov, by, sc, n_rows, parts):
        gain = sc["r2_oos"] - max(parts) if parts else np.nan
        explains = sc["r2_oos"] > sc["null_p95"] and sc["r2_oos"] > MIN_R2 and (not parts or gain > PART_MARGIN)
        rows.append({"structure": structure, "covariate": cov, "by": by, "kind": "numeric", **sc,
                     "n_rows": n_rows, "gain_over_parts": gain, "explains": bool(explains)})

    # interactions: covariate x grouping
    for g, (lv, k) in groups_ok.items():
        pw = _permute_within(lv, gen, len(perms))
        for c in numeric:
            x = cands[c].to_numpy(float)
            binned = [_binned(x, train, INTERACTION_BINS) for train, _ in folds]
            # the null moves the covariate's bins within the levels (the grouping's offsets stay)
            r2 = _oos_r2_many([(lv * nb + np.stack([b] + [b[p] for p in pw]), k * nb) for b, nb in binned], y, folds)
            add("interaction", c, g, _row(float(r2[0]), r2[1:]), int(np.isfinite(x).sum()),
                [r1.get(c, 0.0), r1.get(g, 0.0)])

    # 2-D spatial structure over the tag position, global and per anchor
    if {"tag_x_m", "tag_y_m"} <= set(df.columns):
        tx = pd.to_numeric(df["tag_x_m"], errors="coerce").to_numpy(float)
        ty = pd.to_numeric(df["tag_y_m"], errors="coerce").to_numpy(float)
        per_axis = int(np.clip(np.sqrt(0.8 * n / SPATIAL_ROWS_PER_CELL), *SPATIAL_CELLS))
        if np.isfinite(tx).sum() > 10 * SPATIAL_CELLS[0] ** 2 and np.nanstd(tx) > 0 and np.nanstd(ty) > 0:
            cells = []
            for train, _ in folds:
                bx, nx = _binned(tx, train, per_axis)
                by_, ny = _binned(ty, train, per_axis)
                cells.append((bx * ny + by_, nx * ny))
            sc = _score_codes(cells, y, folds, perms)
            add("spatial", "tag_x_m,tag_y_m", "", sc, int(np.isfinite(tx).sum()),
                [r1.get("tag_x_m", 0.0), r1.get("tag_y_m", 0.0)])
            if "anchor_id" in groups_ok:
                lv, k = groups_ok["anchor_id"]
                pw = _permute_within(lv, gen, len(perms))
                r2 = _oos_r2_many([(lv * m + np.stack([c] + [c[p] for p in pw]), k * m) for c, m in cells], y, folds)
                add("spatial", "tag_x_m,tag_y_m", "anchor_id", _row(float(r2[0]), r2[1:]), int(np.isfinite(tx).sum()),
                    [sc["r2_oos"], r1.get("anchor_id", 0.0)])

    # change points in time: global, per session (time in session), per group
    for tcol in CHANGE_TIMES:
        if tcol not in cands.columns:
            continue
        t = cands[tcol].to_numpy(float)
        if np.isfinite(t).sum() < 40 or not np.nanstd(t) > 0:
            continue
        zero = np.zeros(n, np.int64)

        def orders(lev, t=t):
            out = []
            for train, _ in folds:
                tr = np.flatnonzero(train & np.isfinite(t))
                out.append(tr[np.lexsort((t[tr], lev[tr]))])
            return out

        o0 = orders(zero)
        r2g = _change_r2(t, y, zero, 1, folds, o0)
        nullg = np.array([_change_r2(t, y, zero, 1, folds, o0, p) for p in perms])
        add("change_point", tcol, "", _row(r2g, nullg), int(np.isfinite(t).sum()), [])
        for g, (lv, k) in groups_ok.items():
            if g == "session" and tcol != "time_in_session_s":
                continue  # a change per session is located in the time since its start
            ol = orders(lv)
            r2 = _change_r2(t, y, lv, k, folds, ol)
            null = np.array([_change_r2(t, y, lv, k, folds, ol, p) for p in _permute_within(lv, gen, len(perms))])
            add("change_point", tcol, g, _row(r2, null), int(np.isfinite(t).sum()), [r2g, r1.get(g, 0.0)])

    out = pd.DataFrame(rows, columns=STRUCTURE_COLUMNS).sort_values("r2_oos", ascending=False, ignore_index=True)
    out.attrs.update(excluded=excluded, groups=group_how, n_rows=n)
    return out
