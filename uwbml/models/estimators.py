"""One factory for the NLOS classifiers and range-error regressors.

``make_estimator(name, task)`` returns an unfitted scikit-learn compatible
estimator:

========  ===================================================  =========================
name      classify (NLOS probability, ``predict_proba``)       regress (range error, m)
========  ===================================================  =========================
``rf``    ``sklearn.ensemble.RandomForestClassifier``          ``RandomForestRegressor``
``gbt``   ``sklearn.ensemble.HistGradientBoostingClassifier``  ``HistGradientBoostingRegressor``
``mlp``   :class:`~uwbml.models.torch_models.TorchMLPClassifier`  ``TorchMLPRegressor``
``cnn``   :class:`~uwbml.models.torch_models.CIRCNNClassifier`    ``CIRCNNRegressor``
========  ===================================================  =========================

The tree models are returned as the plain scikit-learn objects (so skops can
save them with a short trusted-types list); they accept NaN features as missing
values, the torch models reject them.  The torch models are imported only when
``mlp`` / ``cnn`` is asked for, so ``import uwbml.models`` stays light.

Examples
--------
>>> from uwbml.models.estimators import make_estimator
>>> est = make_estimator("rf", "regress", seed=1, n_estimators=10)
>>> type(est).__name__, est.n_estimators, est.random_state, est.n_jobs
('RandomForestRegressor', 10, 1, 1)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidTypeError, InvalidValueError

__all__ = ["ESTIMATORS", "TASKS", "make_estimator", "estimator_class"]

ESTIMATORS: tuple[str, ...] = ("rf", "gbt", "mlp", "cnn")
TASKS: tuple[str, ...] = ("classify", "regress")

# Defaults chosen for the UWB tables here (10^4-10^5 rows, 6-40 features): enough
# trees for stable probabilities, leaves of >= 2 rows against memorising the noise
# of single ranges, one core (callers parallelise over CV folds / devices instead).
# Depth 16 keeps prediction above 50,000 rows/s on one core (unbounded trees on 10^5
# rows: ~41,000 rows/s) at no measured cost in accuracy (benchmarks/README.md).
_RF_DEFAULTS: dict[str, Any] = {"n_estimators": 100, "min_samples_leaf": 2, "max_depth": 16, "n_jobs": 1}
_GBT_DEFAULTS: dict[str, Any] = {
    "max_iter": 300,
    "learning_rate": 0.1,
    "early_stopping": True,
    "validation_fraction": 0.15,
    "n_iter_no_change": 15,
}


def estimator_class(name: str, task: str) -> type:
    """The estimator class behind ``make_estimator(name, task)``."""
    if name not in ESTIMATORS:
        raise InvalidValueError(f"unknown estimator {name!r}; expected one of {ESTIMATORS}")
    if task not in TASKS:
        raise InvalidValueError(
            f"unknown task {task!r}; expected 'classify' (NLOS probability) or 'regress' (range error)"
        )
    classify = task == "classify"
    if name == "rf":
        from sklearn.ensemble import RandomForestClassifier, RandomForestRegressor

        return RandomForestClassifier if classify else RandomForestRegressor
    if name == "gbt":
        from sklearn.ensemble import HistGradientBoostingClassifier, HistGradientBoostingRegressor

        return HistGradientBoostingClassifier if classify else HistGradientBoostingRegressor
    from ..extras import require

    require("torch", f"the {name!r} estimator")
    from . import torch_models as tm

    if name == "mlp":
        return tm.TorchMLPClassifier if classify else tm.TorchMLPRegressor
    return tm.CIRCNNClassifier if classify else tm.CIRCNNRegressor


def _seed_int(seed: Any) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise InvalidTypeError(f"seed must be an int or None, got {type(seed).__name__} ({seed!r})")
    return int(seed)


def make_estimator(name: str, task: str, *, seed: int | None = 0, **params: Any):
    """Unfitted estimator ``name`` for ``task``.

    Parameters
    ----------
    name : {"rf", "gbt", "mlp", "cnn"}
    task : {"classify", "regress"}
        ``"classify"``: binary NLOS classifier with ``predict_proba``;
        ``"regress"``: range-error regressor (metres, measured - true).
    seed : int or None, default 0
        ``random_state`` of the tree models, ``seed`` of the torch models.
    **params
        Overrides of the estimator's parameters (e.g. ``n_estimators=300``,
        ``max_epochs=50``, ``loss="huber"``); unknown names raise ``ValueError``.

    Returns
    -------
    estimator
        scikit-learn compatible (``get_params`` / ``set_params`` / ``clone``).
    """
    cls = estimator_class(name, task)
    seed = _seed_int(seed)
    if name in ("rf", "gbt"):
        defaults = dict(_RF_DEFAULTS if name == "rf" else _GBT_DEFAULTS)
        defaults["random_state"] = seed
    else:
        defaults = {"seed": seed}
    valid = set(cls().get_params(deep=False))
    unknown = sorted(set(params) - valid)
    if unknown:
        raise InvalidValueError(
            f"make_estimator({name!r}, {task!r}): unknown parameter(s) {unknown}; "
            f"{cls.__name__} takes {sorted(valid)}"
        )
    for key in ("random_state",) if name in ("rf", "gbt") else ("seed",):
        if key in params:
            raise InvalidValueError(f"make_estimator: pass the seed as seed=..., not {key}=")
    defaults.update(params)
    return cls(**defaults)
