"""Self-labelling of LOS/NLOS measurements from localization residuals (P4 sec. III-B)."""

from __future__ import annotations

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
    "LABEL_AMBIGUOUS",
    "LABEL_LOS",
    "LABEL_NLOS",
    "BandwidthChoice",
    "choose_bandwidth",
    "kde_labels",
    "labelling_scores",
]
