"""Range calibration: the seeds' methods as usable calibration objects.

=====================  ================================================  ==========================
CLI kind               method                                            object (``kind`` in JSON)
=====================  ================================================  ==========================
``antenna-delay``      Liu et al. TWS-IFE, Decawave APS014 (seed 000)    :class:`AntennaDelayCalibration`
``bias``               De Preter et al. range-bias model (seed 001)      :class:`RangeBiasModel`
``anchors``            De Preter et al. anchor autocalibration           :class:`AnchorCalibration`
``zscore``             Smaoui et al. Z-score correction (seed 002)       :class:`ZScoreCalibration`
``regression``         POW / POLY1-3 / NNI baselines (seed 002)          :class:`RegressionCalibration`
``linear``             P2 linear calibration (thesis, P2 appendix A)     :class:`LinearFrameCalibration`
=====================  ================================================  ==========================

Every object has ``to_dict()`` / ``from_dict()`` (JSON-safe, with ``kind`` and
``schema_version``) and ``apply(df)``, which returns a copy of data-contract rows
with the corrected ``measured_distance_m`` (or anchor coordinates) and the
originals kept in ``uncalibrated_*`` columns, so the localization engine and the
``Predictor`` read calibrated values without knowing which method made them.
:func:`calibrate` fits one from contract rows, :func:`load_calibration` reads any
of them back.
"""

from __future__ import annotations

import json
from importlib import import_module
from pathlib import Path
from typing import Any

from ...errors import ConfigError
from .linear import LinearRangeCalibration

__all__ = ["LinearRangeCalibration", "CALIBRATION_KINDS", "calibrate", "load_calibration", "calibration_from_dict"]

#: CLI kind -> (module, object class, JSON ``kind`` values, default config file, config section)
CALIBRATION_KINDS: dict[str, tuple[str, str, tuple[str, ...], str | None, str | None]] = {
    "antenna-delay": ("antenna_delay", "AntennaDelayCalibration", ("antenna_delay",), "antenna_delay.yaml", None),
    "bias": ("bias_model", "RangeBiasModel", ("range_bias_depreter",), "bias.yaml", "fit"),
    "anchors": ("autocalibration", "AnchorCalibration", ("anchor_autocalibration_depreter",), "anchors.yaml", "autocalibration"),
    "zscore": ("zscore", "ZScoreCalibration", ("zscore",), "zscore.yaml", "calibration"),
    "regression": ("regression", "RegressionCalibration", ("regression",), None, None),
    "linear": ("linear_frame", "LinearFrameCalibration", ("linear",), None, None),
}

#: names re-exported lazily from the method modules (they import scipy / scikit-learn)
_LAZY = {
    "AntennaDelayCalibration": "antenna_delay", "AntennaDelayOptions": "antenna_delay",
    "load_antenna_delay_options": "antenna_delay", "SimulatedDelayNetwork": "antenna_delay",
    "calibrate_aps014": "antenna_delay", "calibrate_tws_ife": "antenna_delay", "extend_calibration": "antenna_delay",
    "RangeBiasModel": "bias_model", "BASIS_TERMS": "bias_model", "basis_matrix": "bias_model",
    "fit_sparse_bias": "bias_model", "locate_lm": "bias_model",
    "AnchorCalibration": "autocalibration", "AutocalibrationResult": "autocalibration", "autocalibrate": "autocalibration",
    "classical_mds": "autocalibration", "frame_transform": "autocalibration",
    "ZScoreCalibration": "zscore", "ZScoreOptions": "zscore", "load_zscore_options": "zscore",
    "zscore_error_estimate": "zscore", "reference_distributions": "zscore",
    "RegressionCalibration": "regression", "REGRESSION_MODELS": "regression", "fit_regression": "regression",
    "predict_regression": "regression", "natural_neighbour_1d": "regression",
    "LinearFrameCalibration": "linear_frame",
}
__all__ += sorted(_LAZY)


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'uwbml.mitigation.calibration' has no attribute {name!r}")
    value = getattr(import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def _kind(kind: str) -> tuple:
    if kind not in CALIBRATION_KINDS:
        raise ConfigError(f"unknown calibration kind {kind!r}; known: {', '.join(CALIBRATION_KINDS)}")
    return CALIBRATION_KINDS[kind]


def calibration_options(kind: str, config: str | Path | None = None, overrides: dict | None = None) -> dict:
    """Options of ``kind`` from its YAML config (the shipped default unless ``config``), then ``overrides``."""
    from ...config_files import read_yaml_mapping
    from ...paths import config_dir

    _, _, _, default, section = _kind(kind)
    opts: dict = {}
    path = Path(config) if config is not None else (config_dir("calibration") / default if default else None)
    if path is not None and kind != "antenna-delay":  # antenna-delay reads its YAML itself (typed options)
        raw = read_yaml_mapping(path, f"{kind} calibration config")
        opts = dict(raw.get(section, {}) if section else raw)
        if kind == "bias" and "lambda" in opts:  # YAML key vs Python keyword
            opts["lambda_"] = opts.pop("lambda")
        if kind == "bias" and opts.get("terms") is None:
            opts.pop("terms", None)
        if kind == "anchors":
            opts.pop("initial_guess", None)  # MDS is the only initial guess from contract rows
            opts.pop("min_epochs", None)
    if kind == "antenna-delay" and config is not None:
        opts["config_path"] = str(config)
    opts.update(overrides or {})
    return opts


def calibrate(kind: str, df, *, config: str | Path | None = None, **overrides):
    """Fit a calibration of ``kind`` (a key of :data:`CALIBRATION_KINDS`) on contract rows ``df``."""
    module, cls_name, _, _, _ = _kind(kind)
    mod = import_module(f".{module}", __name__)
    opts = calibration_options(kind, config, overrides)
    if kind == "antenna-delay":
        path = opts.pop("config_path", None)
        applied = opts.pop("applied_delay_units", 0.0)
        _check_options(kind, mod.calibrate_from_frame, opts, config, skip=("applied_delay_units", "options"))
        return mod.calibrate_from_frame(df, applied_delay_units=applied, options=mod.load_antenna_delay_options(path), **opts)
    fit = getattr(mod, cls_name).calibrate_from_frame
    _check_options(kind, fit, opts, config)
    return fit(df, **opts)


def _check_options(kind: str, fit, opts: dict, config, skip: tuple[str, ...] = ()) -> None:
    """Refuse an option the fitting function does not take (a typo in the YAML or a --set key)."""
    import inspect

    params = inspect.signature(fit).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    known = sorted(k for k, p in params.items()
                   if p.kind is p.KEYWORD_ONLY or (p.kind is p.POSITIONAL_OR_KEYWORD and k not in ("df", "cls", "self")))
    known = [k for k in known if k not in skip]
    unknown = sorted(set(opts) - set(known))
    if unknown:
        shown = ["lambda" if k == "lambda_" else k for k in known]  # the YAML spelling
        where = f"config {config}" if config is not None else "the options"
        raise ConfigError(f"calibrate {kind}: unknown option(s) {unknown} in {where}; known: {', '.join(shown)}")


def calibration_from_dict(d: dict):
    """The calibration object a ``to_dict()`` mapping describes (dispatch on its ``kind``)."""
    if not isinstance(d, dict) or "kind" not in d:
        raise ConfigError("a calibration file must be a JSON object with a 'kind' field")
    for module, cls_name, kinds, _, _ in CALIBRATION_KINDS.values():
        if d["kind"] in kinds:
            return getattr(import_module(f".{module}", __name__), cls_name).from_dict(d)
    known = sorted(k for v in CALIBRATION_KINDS.values() for k in v[2])
    raise ConfigError(f"unknown calibration kind {d['kind']!r} in the file; known: {', '.join(known)}")


def load_calibration(path: str | Path):
    """Read a calibration written by ``uwbml calibrate`` (``calibration.json``)."""
    p = Path(path)
    if p.is_dir():
        p = p / "calibration.json"
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"calibration file {p} does not exist") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{p} is not valid JSON: {e}") from None
    try:
        return calibration_from_dict(d)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None
