"""Self-labelling of LOS/NLOS measurements from localization residuals (P4 sec. III-B)."""

from __future__ import annotations

from .dataset import (
    DEFAULT_BANDWIDTH_M,
    DEFAULT_EPOCH_COLUMNS,
    EXCLUSION_REASONS,
    LABEL_COLUMNS,
    SOURCE_KDE,
    infer_dims,
    label_dataset,
)
from .residual_kde import (
    LABEL_AMBIGUOUS,
    LABEL_LOS,
    LABEL_NLOS,
    BandwidthChoice,
    choose_bandwidth,
    kde_labels,
    labelling_scores,
)

__all__ = [
    "DEFAULT_BANDWIDTH_M",
    "DEFAULT_EPOCH_COLUMNS",
    "EXCLUSION_REASONS",
    "LABEL_AMBIGUOUS",
    "LABEL_COLUMNS",
    "LABEL_LOS",
    "LABEL_NLOS",
    "SOURCE_KDE",
    "BandwidthChoice",
    "choose_bandwidth",
    "infer_dims",
    "kde_labels",
    "label_dataset",
    "labelling_scores",
]
