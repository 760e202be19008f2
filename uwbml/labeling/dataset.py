"""Residual-based self-labelling of a contract DataFrame (P4 sec. III-B), the ``uwbml label`` step.

:func:`label_dataset` takes measurements in the data contract (one row per
range), groups them into *epochs* (one tag location / time), localises every
epoch with every anchor subset of at least ``D + 1`` anchors, averages the
anchor residuals (P4 eq. 8, :func:`uwbml.localization.subset_residuals`) and
labels them with the residual KDE (P4 eq. 9, :func:`~uwbml.labeling.kde_labels`).
It returns the input rows, in their order and with all their columns, plus

``label_nlos`` (pandas nullable ``"boolean"``)
    True: NLOS, False: LOS, NA: no label.
``label_source`` (str)
    ``"residual_kde"`` for a labelled row; ``"ambiguous:<status>"`` when the
    epoch's KDE has no or several minima (``ambiguous:one_cluster``,
    ``ambiguous:several_minima``, ``ambiguous:too_few_anchors`` when too few
    subset solves succeeded); ``"excluded:<reason>"`` for a row that cannot be
    labelled at all (see :data:`EXCLUSION_REASONS`).

Rows are never dropped.  Exclusions are decided per row first (a NaN or
non-positive range, an unknown anchor position: that row is left out and the
rest of its epoch is analysed as if the anchor were absent), then per epoch (a
duplicated anchor makes the whole epoch ambiguous; fewer than ``min_anchors``
usable anchors leaves no subsets to compare).

Epochs with the same number of usable anchors are solved in one batched
call (per-epoch anchor positions, so moving or differing anchor sets are
fine); the only Python loop is over the handful of distinct anchor counts.

The KDE bandwidth defaults to :data:`DEFAULT_BANDWIDTH_M` = 0.04 m, the value P4
sec. V-A froze for 5-8 anchors on its development scene.  For another setup
(anchor count, ranging noise, NLOS biases) re-choose it with
:func:`~uwbml.labeling.choose_bandwidth` on a labelled development scene and
pass it as ``h`` (``uwbml label --h``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from ..errors import InvalidTypeError, InvalidValueError, SchemaError
from ..localization import subset_residuals
from .residual_kde import LABEL_AMBIGUOUS, LABEL_NLOS, kde_labels

__all__ = [
    "DEFAULT_BANDWIDTH_M",
    "DEFAULT_EPOCH_COLUMNS",
    "EXCLUSION_REASONS",
    "LABEL_COLUMNS",
    "SOURCE_KDE",
    "infer_dims",
    "label_dataset",
]

#: P4 sec. V-A: the bandwidth frozen on the development scene for N = 5-8 anchors (m)
DEFAULT_BANDWIDTH_M = 0.04
#: rows sharing these values (those present in the frame) form one epoch
DEFAULT_EPOCH_COLUMNS = ("session", "epoch", "tag_id")
#: the columns :func:`label_dataset` adds
LABEL_COLUMNS = ("label_nlos", "label_source")
#: ``label_source`` of a row labelled by the residual KDE
SOURCE_KDE = "residual_kde"
#: why a row gets ``label_source = "excluded:<reason>"``
EXCLUSION_REASONS = {
    "nan_range": "the measured distance is NaN, infinite or not positive",
    "missing_anchor_position": "anchor_x_m / anchor_y_m (and anchor_z_m in 3-D) is null",
    "missing_anchor_id": "anchor_id is null, so duplicates cannot be told apart",
    "duplicate_anchor": "an anchor_id appears more than once in the epoch",
    "too_few_anchors": "fewer than min_anchors (default D + 2) usable anchors in the epoch",
    "no_residual": "the anchor is in no successfully solved subset",
}

_POSITION_COLUMNS = ("anchor_x_m", "anchor_y_m", "anchor_z_m")
_NEEDED = ("anchor_id", "anchor_x_m", "anchor_y_m", "measured_distance_m")


def infer_dims(df: pd.DataFrame) -> int:
    """2 when anchor heights are absent, all null or all equal; else 3.

    Anchors at one height leave the tag's height unobservable (the vertical
    offset then enters every range the same way), so the plane is the only
    well-posed localisation.

    Parameters
    ----------
    df : pandas.DataFrame
        With ``anchor_z_m`` (optional).

    Returns
    -------
    int
        2 or 3.
    """
    if "anchor_z_m" not in df.columns:
        return 2
    z = pd.to_numeric(df["anchor_z_m"], errors="coerce").to_numpy(dtype=float)
    z = z[np.isfinite(z)]
    return 3 if z.size and np.ptp(z) > 0 else 2


def _check_input(df, h, dims, epoch_columns, min_anchors) -> list[str]:
    if not isinstance(df, pd.DataFrame):
        raise InvalidTypeError(f"df must be a pandas DataFrame, got {type(df).__name__}")
    if isinstance(epoch_columns, str):
        epoch_columns = (epoch_columns,)
    keys = [c for c in epoch_columns if c in df.columns]
    missing = [c for c in _NEEDED if c not in df.columns]
    if missing or not keys:
        what = [*missing] + (
            [] if keys else [f"one of the epoch columns {', '.join(epoch_columns)}"]
        )
        raise SchemaError(
            f"label needs the column{'s' if len(what) > 1 else ''} {', '.join(what)}; "
            f"the data has {', '.join(map(str, df.columns)) or 'no columns'}"
        )
    if len(df) == 0:
        raise SchemaError("label: the data has no rows")
    if not (isinstance(h, (int, float, np.floating)) and np.isfinite(h) and h > 0):
        raise InvalidValueError(f"h (KDE bandwidth) must be a positive number of metres, got {h!r}")
    if dims is not None and dims not in (2, 3):
        raise InvalidValueError(
            f"dims must be 2, 3 or None (inferred from the anchor heights), got {dims!r}"
        )
    if dims == 3 and "anchor_z_m" not in df.columns:
        raise SchemaError("dims=3 needs the column anchor_z_m; the data has none (use dims=2)")
    if min_anchors is not None and (int(min_anchors) != min_anchors or min_anchors < 1):
        raise InvalidValueError(f"min_anchors must be a positive integer or None, got {min_anchors!r}")
    return keys


#: measurements per batched solve of :func:`label_dataset` (whole epochs; bounds its memory)
EPOCH_CHUNK_ROWS = 20_000


def label_dataset(
    df: pd.DataFrame,
    *,
    h: float = DEFAULT_BANDWIDTH_M,
    dims: int | None = None,
    epoch_columns: Sequence[str] = DEFAULT_EPOCH_COLUMNS,
    min_anchors: int | None = None,
    **gn,
) -> tuple[pd.DataFrame, dict]:
    """Self-label every measurement LOS / NLOS from its epoch's anchor-subset residuals.

    Parameters
    ----------
    df : pandas.DataFrame
        Measurements with at least ``anchor_id``, ``anchor_x_m``, ``anchor_y_m``,
        ``measured_distance_m`` (m) and one of ``epoch_columns``; ``anchor_z_m``
        for 3-D.
    h : float, default 0.04
        KDE bandwidth (m).  P4's frozen value for 5-8 anchors; re-choose it with
        :func:`~uwbml.labeling.choose_bandwidth` for another setup.
    dims : {2, 3}, optional
        Localisation dimension ``D``; default :func:`infer_dims`.
    epoch_columns : sequence of str, default ("session", "epoch", "tag_id")
        Rows sharing the values of those of these columns present in ``df``
        form one epoch (nulls are a value of their own).
    min_anchors : int, optional
        Fewest usable anchors for an epoch to be labelled; default and minimum
        ``D + 2`` (with ``D + 1`` anchors there is one subset and nothing to
        compare).
    **gn
        Passed to :func:`~uwbml.localization.subset_residuals` (``c``,
        ``tol_m``, ``max_iter``...).

    Returns
    -------
    labelled : pandas.DataFrame
        ``df``'s rows and columns (same order and index) plus ``label_nlos``
        (``"boolean"``) and ``label_source`` (str); existing columns of those
        names are replaced.
    summary : dict
        ``rows``, ``epochs``, ``epochs_labelled``, ``labelled_rows``,
        ``nlos_rows``, ``h``, ``dims``, ``min_anchors``, ``epoch_columns``,
        ``label_source`` (row count per source, sorted) and ``epoch_status``
        (epoch count per status).

    Raises
    ------
    SchemaError
        A needed column is missing (named) or ``df`` has no rows.
    ValueError
        ``h``, ``dims`` or ``min_anchors`` out of range.

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> a = np.array([[0, 0], [8, 0], [8, 6], [0, 6], [4, 0], [4, 6]], float)
    >>> d = np.linalg.norm(a - [4.0, 3.0], axis=1) + [0, 0, 0, 0, 0.6, 0.6]
    >>> df = pd.DataFrame({"epoch": 0, "anchor_id": list("abcdef"), "anchor_x_m": a[:, 0],
    ...                    "anchor_y_m": a[:, 1], "measured_distance_m": d})
    >>> out, summary = label_dataset(df)
    >>> out["label_nlos"].tolist(), summary["dims"]
    ([False, False, False, False, True, True], 2)
    """
    keys = _check_input(df, h, dims, epoch_columns, min_anchors)
    d = infer_dims(df) if dims is None else int(dims)
    need = d + 2
    if min_anchors is not None and min_anchors < need:
        raise InvalidValueError(
            f"min_anchors={min_anchors} is too small for {d}-D: P4's subset comparison needs at "
            f"least D + 2 = {need} anchors per epoch"
        )
    need = need if min_anchors is None else int(min_anchors)
    n = len(df)
    epoch = df.groupby(keys, sort=False, dropna=False).ngroup().to_numpy()
    n_epochs = int(epoch.max()) + 1

    rng_m = pd.to_numeric(df["measured_distance_m"], errors="coerce").to_numpy(dtype=float)
    pos = np.column_stack(
        [pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float) for c in _POSITION_COLUMNS[:d]]
    )
    aid = df["anchor_id"]
    # row-level exclusions, first reason wins
    reason = np.full(n, "", dtype=object)
    reason[aid.isna().to_numpy()] = "missing_anchor_id"
    reason[(reason == "") & ~np.isfinite(pos).all(axis=1)] = "missing_anchor_position"
    reason[(reason == "") & ~(np.isfinite(rng_m) & (rng_m > 0))] = "nan_range"
    # epoch-level: duplicates (over all rows with an id) and too few usable anchors
    dup_row = pd.DataFrame({"e": epoch, "a": aid.to_numpy()}).duplicated(keep=False).to_numpy()
    dup_row = dup_row & aid.notna().to_numpy()
    dup_epoch = np.bincount(epoch, weights=dup_row, minlength=n_epochs) > 0
    usable = reason == ""
    n_usable = np.bincount(epoch, weights=usable, minlength=n_epochs).astype(int)
    few_epoch = ~dup_epoch & (n_usable < need)
    reason[usable & dup_epoch[epoch]] = "duplicate_anchor"
    reason[usable & few_epoch[epoch]] = "too_few_anchors"
    usable = reason == ""

    label = np.full(n, LABEL_AMBIGUOUS, dtype=np.int8)
    source = np.where(reason == "", "", np.char.add("excluded:", reason.astype(str))).astype(object)
    epoch_status = np.full(n_epochs, "", dtype=object)
    epoch_status[dup_epoch] = "excluded:duplicate_anchor"
    epoch_status[few_epoch] = "excluded:too_few_anchors"

    rows = np.flatnonzero(usable)
    slot = pd.Series(epoch[rows]).groupby(epoch[rows]).cumcount().to_numpy()
    count = n_usable[epoch[rows]]
    for k in np.unique(count):  # batched solves per distinct anchor count ...
        sel_k = rows[count == k]
        s_all = slot[count == k]
        order = np.argsort(epoch[sel_k], kind="stable")
        sel_k, s_all = sel_k[order], s_all[order]
        ep_all = np.unique(epoch[sel_k])
        # ... in chunks of epochs: the all-subset arrays grow with C(k, D+1..k) per epoch, so a
        # whole 1e6-row dataset at once needed ~17 KB per row (issue 16); every epoch is solved
        # and labelled on its own, so chunking changes no result
        step = max(1, EPOCH_CHUNK_ROWS // k)
        bounds = np.searchsorted(epoch[sel_k], ep_all[::step])
        bounds = np.r_[bounds, len(sel_k)]
        for c in range(len(bounds) - 1):
            sel, s_k = sel_k[bounds[c]:bounds[c + 1]], s_all[bounds[c]:bounds[c + 1]]
            ep_k = ep_all[c * step:(c + 1) * step]
            local = np.searchsorted(ep_k, epoch[sel])
            anchors = np.empty((len(ep_k), k, d))
            ranges = np.empty((len(ep_k), k))
            anchors[local, s_k] = pos[sel]
            ranges[local, s_k] = rng_m[sel]
            analysis = subset_residuals(anchors, ranges, **gn)  # P4 eqs. (6)-(8)
            lab, status = kde_labels(analysis.anchor_residual, float(h))  # P4 eq. (9)
            label[sel] = lab[local, s_k]
            st = np.where(
                status == "labelled", SOURCE_KDE, np.char.add("ambiguous:", status.astype(str))
            ).astype(object)
            epoch_status[ep_k] = st
            src = st[local]
            no_res = (src == SOURCE_KDE) & ~np.isfinite(analysis.anchor_residual[local, s_k])
            src[no_res] = "excluded:no_residual"
            source[sel] = src

    out = df.copy()
    values = pd.array(np.where(label == LABEL_NLOS, True, False), dtype="boolean")
    values[label == LABEL_AMBIGUOUS] = pd.NA
    out["label_nlos"] = values  # positional: df's index may repeat
    out["label_source"] = source.astype(str)

    src_counts = pd.Series(source).value_counts()
    st_counts = pd.Series(epoch_status).value_counts()
    summary = {
        "rows": n,
        "epochs": n_epochs,
        "epochs_labelled": int(st_counts.get(SOURCE_KDE, 0)),
        "labelled_rows": int((label != LABEL_AMBIGUOUS).sum()),
        "nlos_rows": int((label == LABEL_NLOS).sum()),
        "h": float(h),
        "dims": d,
        "min_anchors": need,
        "epoch_columns": list(keys),
        "label_source": {str(k): int(v) for k, v in sorted(src_counts.items())},
        "epoch_status": {str(k): int(v) for k, v in sorted(st_counts.items())},
    }
    return out, summary
