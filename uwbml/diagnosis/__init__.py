"""The diagnosis layer: find, trace and add the structure left in ranging residuals.

:mod:`uwbml.diagnosis.structure` ranks candidate covariates by how much of the
residual each explains out of sample, against a permutation null (issue 3,
section 2 step 1).
"""

from __future__ import annotations

from .attribution import EffectFit, fit_best_effect
from .cir_level import cir_level_report, compare_cir_features
from .closed_loop import closed_loop_main, run_closed_loop
from .loop import diagnose, model_effects
from .model import RangeModel, load_range_model, predict_offsets
from .report import write_diagnosis_report
from .structure import candidate_covariates, cv_groups, rank_covariates

__all__ = [
    "EffectFit",
    "RangeModel",
    "load_range_model",
    "predict_offsets",
    "candidate_covariates",
    "cir_level_report",
    "compare_cir_features",
    "closed_loop_main",
    "cv_groups",
    "diagnose",
    "fit_best_effect",
    "model_effects",
    "rank_covariates",
    "run_closed_loop",
    "write_diagnosis_report",
]
