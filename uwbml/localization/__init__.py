"""Range-based localisation: multilateration, anchor-subset residuals, error bounds.

* :mod:`.multilateration` -- closed-form start and the regularised Gauss-Newton
  of P4 eqs. (4)-(5), batched over epochs / anchor masks, per-row status.
* :mod:`.subsets` -- all anchor subsets, P4 eqs. (6)-(8), residual weighting.
* :mod:`.bounds` -- Cramer-Rao position error bound from geometry and range noise.
* :mod:`.solve` -- the one batched Gauss-Newton / Levenberg-Marquardt core every position
  solver of the package runs on (ranges, ranges with a height offset or a bias model's
  correction, TDOA pairs; P4, P6 and De Preter presets) and its one-epoch fast path.
"""

from __future__ import annotations

from .bounds import fisher_information, position_error_bound
from .multilateration import (
    DEGENERATE_RTOL,
    STATUS,
    Solution,
    gauss_newton,
    linear_ls,
    localize,
    select_dims,
)
from .solve import (
    DEPRETER_LM,
    P4,
    P6_LM,
    Damping,
    Iterates,
    P4Settings,
    RangeResiduals,
    TdoaResiduals,
    solve,
    solve_ranges_one,
)
from .subsets import (
    MAX_SUBSET_ANCHORS,
    SubsetAnalysis,
    anchor_subsets,
    subset_residuals,
    weighted_subset_position,
)

__all__ = [
    "DEGENERATE_RTOL",
    "DEPRETER_LM",
    "P4",
    "P6_LM",
    "Damping",
    "Iterates",
    "P4Settings",
    "RangeResiduals",
    "TdoaResiduals",
    "solve",
    "solve_ranges_one",
    "MAX_SUBSET_ANCHORS",
    "STATUS",
    "Solution",
    "SubsetAnalysis",
    "anchor_subsets",
    "fisher_information",
    "gauss_newton",
    "linear_ls",
    "localize",
    "position_error_bound",
    "select_dims",
    "subset_residuals",
    "weighted_subset_position",
]
