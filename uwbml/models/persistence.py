"""Saving and loading fitted estimators without executing code on load.

A model directory may come from anywhere (downloaded, shared), so nothing in it
is unpickled.  Two formats, chosen by the estimator type:

* scikit-learn estimators (random forest, gradient-boosted trees) are written
  with `skops <https://skops.readthedocs.io>`_ (``NAME.skops``).  On load every
  type the file names is checked against :data:`TRUSTED_SKLEARN_TYPES`
  (skops' own list of safe scikit-learn/numpy types plus the tree internals
  named here); any other type, e.g. a function reference such as
  ``posix.system`` or a class of some other package, raises
  :class:`UntrustedModelError` *before* the object is built.  The loaded object
  must then be one of :data:`SKLEARN_ESTIMATOR_TYPES`.
* torch estimators (:mod:`uwbml.models.torch_models`) are written as a
  `safetensors <https://huggingface.co/docs/safetensors>`_ file of the module's
  tensors (``NAME.safetensors``, plain numbers only) plus a JSON config
  (``NAME.json``) naming the estimator class, its parameters and scalers.  The
  class name must be a key of ``TORCH_ESTIMATORS``; anything else is rejected.

:class:`uwbml.models.predictor.Predictor` additionally records the SHA-256 of
every file in ``metadata.json`` and refuses a file whose digest changed.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from ..errors import InvalidTypeError, UwbmlError

__all__ = [
    "ModelFileError",
    "UntrustedModelError",
    "SKLEARN_ESTIMATOR_TYPES",
    "TRUSTED_SKLEARN_TYPES",
    "estimator_files",
    "file_sha256",
    "load_estimator",
    "save_estimator",
]


class ModelFileError(UwbmlError, ValueError):
    """A model file is missing, malformed or does not match its metadata."""


class UntrustedModelError(ModelFileError):
    """A model file names a type or class that loading must not construct."""


#: top-level estimator classes a ``.skops`` file may hold (module.qualname)
SKLEARN_ESTIMATOR_TYPES = (
    "sklearn.ensemble._forest.RandomForestClassifier",
    "sklearn.ensemble._forest.RandomForestRegressor",
    "sklearn.ensemble._forest.ExtraTreesClassifier",
    "sklearn.ensemble._forest.ExtraTreesRegressor",
    "sklearn.ensemble._hist_gradient_boosting.gradient_boosting.HistGradientBoostingClassifier",
    "sklearn.ensemble._hist_gradient_boosting.gradient_boosting.HistGradientBoostingRegressor",
)

#: types trusted on top of skops' defaults: the fitted-tree containers of the
#: estimators above (plain arrays of node values, no code)
TRUSTED_SKLEARN_TYPES = (
    "sklearn.tree._tree.Tree",
    "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
    "sklearn.ensemble._hist_gradient_boosting.binning._BinMapper",
    "sklearn.ensemble._hist_gradient_boosting._loss.BaseLoss",
    "sklearn._loss.loss.HalfSquaredError",
    "sklearn._loss.loss.HalfBinomialLoss",
    "sklearn._loss.loss.HalfMultinomialLoss",
    "sklearn._loss.loss.AbsoluteError",
    "sklearn._loss.loss.PinballLoss",
    "sklearn._loss.loss.HuberLoss",
    "sklearn._loss.link.IdentityLink",
    "sklearn._loss.link.LogitLink",
    "sklearn._loss.link.MultinomialLogit",
    "sklearn._loss._loss.CyHalfSquaredError",
    "sklearn._loss._loss.CyHalfBinomialLoss",
    "sklearn._loss._loss.CyHalfMultinomialLoss",
    "sklearn._loss._loss.CyAbsoluteError",
    "sklearn._loss._loss.CyPinballLoss",
    "sklearn._loss._loss.CyHuberLoss",
    "sklearn.tree._classes.DecisionTreeClassifier",
    "sklearn.tree._classes.DecisionTreeRegressor",
    "sklearn.tree._classes.ExtraTreeClassifier",
    "sklearn.tree._classes.ExtraTreeRegressor",
    *SKLEARN_ESTIMATOR_TYPES,
)


def _qualname(obj_type: type) -> str:
    return f"{obj_type.__module__}.{obj_type.__qualname__}"


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _torch_classes() -> dict[str, type]:
    from ..extras import require

    require("torch", "a torch model file (NAME.json + NAME.safetensors)")
    from .torch_models import TORCH_ESTIMATORS

    return dict(TORCH_ESTIMATORS)


def _is_torch_estimator(est: Any) -> bool:
    return all(hasattr(est, a) for a in ("state_config", "state_tensors")) and hasattr(
        type(est), "from_state"
    )


def estimator_files(path_dir: str | Path, name: str) -> list[str]:
    """Names of the files :func:`save_estimator` wrote for ``name`` in ``path_dir``."""
    d = Path(path_dir)
    if (d / f"{name}.skops").exists():
        return [f"{name}.skops"]
    return [f for f in (f"{name}.json", f"{name}.safetensors") if (d / f).exists()]


def save_estimator(est: Any, path_dir: str | Path, name: str) -> dict[str, Any]:
    """Write a fitted estimator as ``path_dir/NAME.skops`` or ``NAME.safetensors`` + ``NAME.json``.

    Parameters
    ----------
    est : fitted estimator
        A scikit-learn estimator of :data:`SKLEARN_ESTIMATOR_TYPES` or a torch
        estimator of :mod:`uwbml.models.torch_models` (``state_config`` /
        ``state_tensors`` / ``from_state``).
    path_dir : path
        Directory (created if needed).
    name : str
        File stem, e.g. ``"classifier"``.

    Returns
    -------
    dict
        ``{"format", "class", "files": {file name: sha256}}`` for ``metadata.json``.

    Raises
    ------
    TypeError
        For an estimator of any other kind (it could not be loaded back safely).
    """
    d = Path(path_dir)
    d.mkdir(parents=True, exist_ok=True)
    if _is_torch_estimator(est):
        from ..extras import require

        require("safetensors", "saving a torch model")
        from safetensors.torch import save_file

        config = est.state_config()
        cls_name = config.get("class", type(est).__name__)
        config = {**config, "class": cls_name}
        tensors = {k: v.detach().cpu().contiguous() for k, v in est.state_tensors().items()}
        (d / f"{name}.json").write_text(json.dumps(config, indent=2, sort_keys=True))
        save_file(tensors, str(d / f"{name}.safetensors"))
        fmt, files = "safetensors", [f"{name}.json", f"{name}.safetensors"]
    else:
        qn = _qualname(type(est))
        if qn not in SKLEARN_ESTIMATOR_TYPES:
            raise InvalidTypeError(
                f"save_estimator: cannot save a {qn} safely; expected one of {', '.join(SKLEARN_ESTIMATOR_TYPES)} "
                "or a uwbml torch estimator (uwbml.models.torch_models)"
            )
        import skops.io as sio

        sio.dump(est, d / f"{name}.skops")
        fmt, cls_name, files = "skops", qn, [f"{name}.skops"]
    return {"format": fmt, "class": cls_name, "files": {f: file_sha256(d / f) for f in files}}


def _load_skops(path: Path) -> Any:
    import skops.io as sio

    try:
        untrusted = sio.get_untrusted_types(file=path)
    except Exception as exc:  # zip/JSON errors of a corrupt file: report which file
        raise ModelFileError(
            f"{path}: not a readable skops file ({type(exc).__name__}: {exc})"
        ) from exc
    bad = sorted(set(untrusted) - set(TRUSTED_SKLEARN_TYPES))
    if bad:
        raise UntrustedModelError(
            f"{path}: refusing to load, the file names types outside the trusted list: {', '.join(bad)}. "
            "A uwbml model file only holds scikit-learn tree ensembles; this one was tampered with or "
            "was not written by uwbml.models.save_estimator"
        )
    trusted = [t for t in TRUSTED_SKLEARN_TYPES if t in set(untrusted)]
    try:
        est = sio.load(path, trusted=trusted)
    except Exception as exc:
        raise ModelFileError(
            f"{path}: cannot load skops file ({type(exc).__name__}: {exc})"
        ) from exc
    qn = _qualname(type(est))
    if qn not in SKLEARN_ESTIMATOR_TYPES:
        raise UntrustedModelError(
            f"{path}: holds a {qn}, expected one of {', '.join(SKLEARN_ESTIMATOR_TYPES)}"
        )
    return est


def _load_torch(d: Path, name: str) -> Any:
    cfg_path, st_path = d / f"{name}.json", d / f"{name}.safetensors"
    for p in (cfg_path, st_path):
        if not p.exists():
            raise ModelFileError(
                f"{p}: missing (a torch estimator is NAME.json + NAME.safetensors)"
            )
    try:
        config = json.loads(cfg_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{cfg_path}: not valid JSON ({exc})") from exc
    if not isinstance(config, dict) or not isinstance(config.get("class"), str):
        raise ModelFileError(f"{cfg_path}: expected a JSON object with a string 'class'")
    classes = _torch_classes()
    cls = classes.get(config["class"])
    if cls is None:
        raise UntrustedModelError(
            f"{cfg_path}: unknown estimator class {config['class']!r}; only {', '.join(sorted(classes))} "
            "(uwbml.models.torch_models.TORCH_ESTIMATORS) can be loaded"
        )
    from ..extras import require

    require("safetensors", "loading a torch model")
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        tensors = load_file(str(st_path), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelFileError(f"{st_path}: not a readable safetensors file ({exc})") from exc
    try:
        return cls.from_state(config, tensors)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise ModelFileError(
            f"{d / name}: config and tensors do not build a {config['class']} ({type(exc).__name__}: {exc})"
        ) from exc


def load_estimator(path_dir: str | Path, name: str) -> Any:
    """Load what :func:`save_estimator` wrote, without executing code from the files.

    Raises
    ------
    UntrustedModelError
        The skops file names a type outside :data:`TRUSTED_SKLEARN_TYPES`, or the
        torch config names a class outside ``TORCH_ESTIMATORS``.
    ModelFileError
        Missing, corrupt or inconsistent files.
    """
    d = Path(path_dir)
    if (d / f"{name}.skops").exists():
        return _load_skops(d / f"{name}.skops")
    if (d / f"{name}.json").exists() or (d / f"{name}.safetensors").exists():
        return _load_torch(d, name)
    raise ModelFileError(
        f"{d}: no estimator {name!r} ({name}.skops or {name}.json + {name}.safetensors)"
    )
