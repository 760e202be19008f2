"""LOS/NLOS labels from the average anchor residuals of one epoch (P4 eq. 9, sec. III-B, V-A).

Per epoch (one tag location, N anchors) the N average anchor residuals ``R_i``
(P4 eq. 8, :func:`uwbml.localization.subsets.subset_residuals`) get a Gaussian
kernel density estimate with bandwidth ``h`` (eq. 9).  Exactly one local minimum:
anchors whose residual lies above it are NLOS, the others LOS.  No minimum (one
cluster) or several minima: the epoch is ambiguous and every anchor of it is left
unlabelled (P4 labels "only unambiguous cases in which the distribution has
exactly one minimum").

The bandwidth is chosen by :func:`choose_bandwidth` on a labelled *development*
scene only (P4 sec. V-A: the harmonic mean of the balanced accuracy and the share
of labelled epochs, over Q = 30 % and 50 % NLOS anchors) and then frozen.

Everything is vectorised over epochs: the densities of all epochs are evaluated on
one ``(E, G)`` grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError

__all__ = [
    "LABEL_LOS",
    "LABEL_NLOS",
    "LABEL_AMBIGUOUS",
    "kde_labels",
    "labelling_scores",
    "BandwidthChoice",
    "choose_bandwidth",
    "GRID_POINTS",
]

LABEL_LOS, LABEL_NLOS, LABEL_AMBIGUOUS = 0, 1, -1
#: density evaluation points per epoch (spanning min(R) - 3h .. max(R) + 3h)
GRID_POINTS = 512


def kde_labels(anchor_residuals: np.ndarray, h: float, *, grid_points: int = GRID_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Label the anchors of every epoch from the KDE of their average residuals.

    Parameters
    ----------
    anchor_residuals : ndarray of shape (E, N)
        Average anchor residuals ``R_i`` (m); NaN for an anchor not measured in that
        epoch (it is ignored and stays unlabelled).
    h : float
        Gaussian kernel bandwidth (m), > 0.
    grid_points : int
        Density evaluation points per epoch.

    Returns
    -------
    labels : ndarray of int8, shape (E, N)
        :data:`LABEL_NLOS` (1), :data:`LABEL_LOS` (0) or :data:`LABEL_AMBIGUOUS` (-1).
    status : ndarray of str, shape (E,)
        ``"labelled"``, ``"one_cluster"`` (no minimum), ``"several_minima"``,
        ``"too_few_anchors"`` (fewer than 2 finite residuals).

    Raises
    ------
    ValueError
        ``h`` not positive or ``anchor_residuals`` not 2-D.
    """
    r = np.asarray(anchor_residuals, dtype=float)
    if r.ndim != 2:
        raise InvalidValueError(f"anchor_residuals must have shape (epochs, anchors), got {r.shape}")
    if not (np.isfinite(h) and h > 0):
        raise InvalidValueError(f"KDE bandwidth h must be a positive number of metres, got {h!r}")
    e, _ = r.shape
    fin = np.isfinite(r)
    n_fin = fin.sum(axis=1)
    lo = np.where(n_fin > 0, np.nanmin(np.where(fin, r, np.inf), axis=1), 0.0) - 3 * h
    hi = np.where(n_fin > 0, np.nanmax(np.where(fin, r, -np.inf), axis=1), 0.0) + 3 * h
    t = np.linspace(0.0, 1.0, grid_points)
    x = lo[:, None] + (hi - lo)[:, None] * t[None, :]  # (E, G)
    z = (x[:, :, None] - np.where(fin, r, 0.0)[:, None, :]) / h  # (E, G, N)
    dens = np.where(fin[:, None, :], np.exp(-0.5 * z * z), 0.0).sum(axis=2)
    mid = dens[:, 1:-1]
    is_min = (mid < dens[:, :-2]) & (mid <= dens[:, 2:])
    n_min = is_min.sum(axis=1)
    first = np.argmax(is_min, axis=1) + 1
    thr = x[np.arange(e), first]
    ok = (n_min == 1) & (n_fin >= 2)
    labels = np.full(r.shape, LABEL_AMBIGUOUS, dtype=np.int8)
    lab = np.where(r > thr[:, None], LABEL_NLOS, LABEL_LOS).astype(np.int8)
    labels[ok] = np.where(fin[ok], lab[ok], LABEL_AMBIGUOUS)
    status = np.where(n_fin < 2, "too_few_anchors",
                      np.where(n_min == 0, "one_cluster", np.where(n_min == 1, "labelled", "several_minima")))
    return labels, status.astype(object)


def labelling_scores(labels: np.ndarray, truth_nlos: np.ndarray) -> dict[str, float]:
    """LOS / NLOS / balanced accuracy over the labelled anchors and the labelled share of epochs.

    ``classified_pct`` is P4's P_C: the percentage of epochs whose anchors all got a
    label.  Accuracies are NaN when a class has no labelled anchor.
    """
    lab = np.asarray(labels)
    truth = np.asarray(truth_nlos, dtype=bool)
    done = lab != LABEL_AMBIGUOUS
    los, nlos = done & ~truth, done & truth
    acc_los = float(np.mean(lab[los] == LABEL_LOS)) if los.any() else float("nan")
    acc_nlos = float(np.mean(lab[nlos] == LABEL_NLOS)) if nlos.any() else float("nan")
    bal = np.nanmean([acc_los, acc_nlos]) if np.isfinite([acc_los, acc_nlos]).any() else float("nan")
    epochs = done.any(axis=1)
    return {"acc_los": 100 * acc_los, "acc_nlos": 100 * acc_nlos, "acc_balanced": 100 * float(bal),
            "classified_pct": 100 * float(np.mean(epochs)) if len(epochs) else float("nan")}


@dataclass(frozen=True)
class BandwidthChoice:
    """The frozen bandwidth and the score table it was chosen from.

    ``table`` rows: ``{"h", "score", "per_set": [labelling_scores ...]}``.
    """

    h: float
    score: float
    table: list[dict]


def choose_bandwidth(
    dev_sets: Sequence[tuple[np.ndarray, np.ndarray]],
    candidates: Sequence[float] = tuple(np.round(np.arange(0.01, 0.205, 0.01), 3)),
) -> BandwidthChoice:
    """The KDE bandwidth maximising P4's score on labelled development sets.

    Parameters
    ----------
    dev_sets : sequence of (anchor_residuals (E, N), truth_nlos (E, N))
        One per NLOS share (P4: Q = 30 % and 50 %) of a labelled development scene.
    candidates : sequence of float
        Bandwidths tried (m).

    Returns
    -------
    BandwidthChoice
        Score = harmonic mean of the balanced accuracy and the classified share of
        every set (all in [0, 1]); 0 when any of them is 0 or NaN.
    """
    if not dev_sets:
        raise InvalidValueError("choose_bandwidth needs at least one labelled development set")
    table = []
    for h in candidates:
        per = [labelling_scores(kde_labels(r, float(h))[0], t) for r, t in dev_sets]
        vals = np.array([[p["acc_balanced"], p["classified_pct"]] for p in per], float).ravel() / 100.0
        score = float(len(vals) / np.sum(1.0 / vals)) if np.all(np.isfinite(vals)) and np.all(vals > 0) else 0.0
        table.append({"h": float(h), "score": score, "per_set": per})
    best = max(table, key=lambda r: r["score"])
    return BandwidthChoice(h=best["h"], score=best["score"], table=table)
