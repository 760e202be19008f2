"""The diagnosis layer: find, trace and add the structure left in ranging residuals.

:mod:`~uwbml.diagnosis.structure` finds structure in the residual (single
covariates, interactions, 2-D space, change points) against permutation nulls;
:mod:`~uwbml.diagnosis.hypotheses` is the mechanism x scope space that traces it;
:mod:`~uwbml.diagnosis.attribution` chooses (one-SE rule, rivals);
:mod:`~uwbml.diagnosis.noise` estimates the noise floor from the data;
:mod:`~uwbml.diagnosis.loop` runs find-trace-add-re-simulate (:func:`diagnose`).
"""

from __future__ import annotations

from .attribution import EffectFit, attribute, fit_best_effect
from .cir_level import cir_level_report, compare_cir_features
from .closed_loop import run_closed_loop
from .hypotheses import Design, Hypothesis, enumerate_hypotheses
from .loop import diagnose, model_effects
from .model import RangeModel, load_range_model, predict_offsets, resimulate
from .noise import noise_floor
from .report import write_diagnosis_report
from .selection import select
from .structure import candidate_covariates, cv_groups, rank_covariates, rank_structure

__all__ = [
    "Design",
    "EffectFit",
    "Hypothesis",
    "attribute",
    "enumerate_hypotheses",
    "noise_floor",
    "rank_structure",
    "resimulate",
    "select",
    "RangeModel",
    "load_range_model",
    "predict_offsets",
    "candidate_covariates",
    "cir_level_report",
    "compare_cir_features",
    "cv_groups",
    "diagnose",
    "fit_best_effect",
    "model_effects",
    "rank_covariates",
    "run_closed_loop",
    "write_diagnosis_report",
]
