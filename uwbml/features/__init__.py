"""CIR features (P3 sec. 5.3 statistics, P4 sec. III-C LOS/NLOS features)."""

from __future__ import annotations

from . import diagnostics as _diagnostics  # noqa: F401  (registers DiagnosticFeatures)
from .cir import (
    CIR_STATISTICS_KEYS,
    P4_FEATURE_KEYS,
    P4_FEATURES,
    CirKind,
    cir_statistics,
    feature_matrix,
    p4_features,
    significant_peaks,
)
from .representation import (
    AGNOSTIC_FEATURES,
    EXTENDED_FEATURES,
    REPRESENTATIONS,
    Representation,
    make_representation,
    toa_window,
)

__all__ = [
    "AGNOSTIC_FEATURES",
    "EXTENDED_FEATURES",
    "REPRESENTATIONS",
    "Representation",
    "make_representation",
    "toa_window",
    "CIR_STATISTICS_KEYS",
    "P4_FEATURE_KEYS",
    "P4_FEATURES",
    "CirKind",
    "cir_statistics",
    "feature_matrix",
    "p4_features",
    "significant_peaks",
]
