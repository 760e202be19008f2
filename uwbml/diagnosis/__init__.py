"""The diagnosis layer: find, trace and add the structure left in ranging residuals.

:mod:`uwbml.diagnosis.structure` ranks candidate covariates by how much of the
residual each explains out of sample, against a permutation null (issue 3,
section 2 step 1).
"""

from __future__ import annotations

from .structure import candidate_covariates, cv_groups, rank_covariates

__all__ = ["candidate_covariates", "cv_groups", "rank_covariates"]

from .attribution import EffectFit, fit_best_effect  # noqa: E402

__all__ += ["EffectFit", "fit_best_effect"]

from .loop import diagnose, model_effects  # noqa: E402
from .report import write_diagnosis_report  # noqa: E402

__all__ += ["diagnose", "model_effects", "write_diagnosis_report"]
