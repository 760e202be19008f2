"""Torch estimators with the scikit-learn contract: an MLP and a 1-D CIR CNN.

Four estimators, one training loop:

* :class:`TorchMLPRegressor` / :class:`TorchMLPClassifier`: P3's fully connected
  net (three dense ReLU layers of 256 and a linear output) over any feature
  vector or CIR window.
* :class:`CIRCNNRegressor` / :class:`CIRCNNClassifier`: a 1-D convolution stack
  over a TOA-aligned CIR window of shape ``(n, L)`` (one input channel).

Regressors predict the range error in metres and train with the Focal-R loss of
Yang et al. (2021) by default (``loss="focal_r"``; :func:`focal_r_loss`), or
Huber / MSE.  Classifiers predict the NLOS probability and train with binary
cross-entropy.  Inputs and (for regressors) targets are standardised inside the
estimator; the fitted means / standard deviations travel with the model.

Training is seeded: on CPU, the same ``seed`` gives bit-identical weights and
predictions (the torch global RNG state of the caller is left untouched).  A
random ``validation_fraction`` of the training rows drives early stopping with
``patience`` epochs; the weights of the best validation epoch are restored.
Pass ``eval_set=(X_val, y_val)`` to ``fit`` to validate on a split of your own
(for example by location, as the cross-platform harness does).

Persistence contract (``uwbml.models.persistence`` uses it, never pickle):
``est.state_config()`` is a JSON-serialisable dict, ``est.state_tensors()`` the
module's ``state_dict`` as contiguous CPU float32 tensors, and
``cls.from_state(config, tensors)`` rebuilds the fitted estimator.
``est.onnx_module()`` is an ``nn.Module`` from the raw float32 input ``(n, d)``
to the final output ``(n, 1)`` (error in metres, or NLOS probability) for
``torch.onnx.export``; ``predict`` runs through that same module, so the two
agree exactly.

torch is imported by this module; ``uwbml.models`` imports it lazily.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from sklearn.base import BaseEstimator, ClassifierMixin, RegressorMixin
from sklearn.utils.multiclass import type_of_target
from sklearn.utils.validation import check_is_fitted, validate_data
from torch import nn

from ..errors import InvalidValueError
from ..rng import as_generator
from .torch_nets import CIRCNNNet, MLPNet, RawInputModel, focal_r_loss

__all__ = [
    "focal_r_loss",
    "TorchMLPRegressor",
    "TorchMLPClassifier",
    "CIRCNNRegressor",
    "CIRCNNClassifier",
    "TORCH_ESTIMATORS",
    "estimator_from_state",
]

STATE_FORMAT = "uwbml.torch_estimator/1"
REGRESSION_LOSSES = ("focal_r", "huber", "mse")
_PREDICT_BATCH = 65536
_STD_FLOOR = 1e-8  # a constant feature / target is left unscaled rather than divided by ~0


# ---------------------------------------------------------------------------------------------
# the shared estimator
# ---------------------------------------------------------------------------------------------
def _resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise InvalidValueError(f"device must be 'auto', 'cpu' or 'cuda[:i]', got {device!r}") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InvalidValueError(
            f"device={device!r} but torch sees no CUDA GPU; use device='auto' or 'cpu'"
        )
    return dev


def _mean_loss(core: nn.Module, loss_fn, x: torch.Tensor, y: torch.Tensor) -> float:
    """Loss over a whole (validation) set, in chunks, weighted by chunk size."""
    total = 0.0
    with torch.no_grad():
        for s in range(0, len(x), _PREDICT_BATCH):
            xb, yb = x[s : s + _PREDICT_BATCH], y[s : s + _PREDICT_BATCH]
            total += float(loss_fn(core(xb), yb)) * len(xb)
    return total / len(x)


class _TorchEstimator(BaseEstimator):
    """Training loop, validation, scaling and persistence shared by the four estimators."""

    _probability = False  # classifiers: True
    _architecture_params: tuple[str, ...] = ()
    _tuple_params: tuple[str, ...] = ()

    # -- subclasses -----------------------------------------------------------------------
    def _build_core(self, n_features: int) -> nn.Module:  # pragma: no cover - abstract
        raise NotImplementedError

    def _x_scaler(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-feature standardisation (the CNN overrides with one scalar pair)."""
        mean = X.mean(axis=0)
        std = X.std(axis=0)
        return mean, np.where(std > _STD_FLOOR, std, 1.0)

    # -- parameter checks -----------------------------------------------------------------
    def _check_params(self) -> None:
        def bad(name: str, expected: str) -> ValueError:
            return ValueError(
                f"{type(self).__name__}: parameter {name}={getattr(self, name)!r}; expected {expected}"
            )

        if not (isinstance(self.max_epochs, (int, np.integer)) and self.max_epochs >= 1):
            raise bad("max_epochs", "an int >= 1")
        if not (isinstance(self.patience, (int, np.integer)) and self.patience >= 1):
            raise bad("patience", "an int >= 1")
        if not (isinstance(self.batch_size, (int, np.integer)) and self.batch_size >= 1):
            raise bad("batch_size", "an int >= 1")
        if not (0.0 <= float(self.validation_fraction) < 1.0):
            raise bad("validation_fraction", "a float in [0, 1) (0 disables early stopping)")
        if not float(self.lr) > 0:
            raise bad("lr", "a float > 0")
        if not float(self.weight_decay) >= 0:
            raise bad("weight_decay", "a float >= 0")
        if not 0.0 <= float(self.dropout) < 1.0:
            raise bad("dropout", "a float in [0, 1)")
        if self.n_threads is not None and not (
            isinstance(self.n_threads, (int, np.integer)) and self.n_threads >= 1
        ):
            raise bad("n_threads", "None or an int >= 1")

    # -- data -----------------------------------------------------------------------------
    def _validate_X(self, X: Any, *, reset: bool) -> np.ndarray:
        X = validate_data(
            self, X, reset=reset, dtype=[np.float32, np.float64], ensure_min_samples=1
        )
        return np.ascontiguousarray(X, dtype=np.float32)

    def _encode_y(self, y: Any, *, fitting: bool) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover

    # -- training -------------------------------------------------------------------------
    def _loss_fn(self):
        raise NotImplementedError  # pragma: no cover

    def fit(self, X: Any, y: Any, *, eval_set: tuple[Any, Any] | None = None):
        """Train on ``X`` (n, d) and ``y`` (n,).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features), finite
        y : array-like of shape (n_samples,)
            Range error in metres (regressors) or the binary NLOS label (classifiers).
        eval_set : (X_val, y_val), optional
            Validation data for early stopping; replaces the random
            ``validation_fraction`` split of ``X``.

        Returns
        -------
        self
        """
        self._check_params()
        X, y = validate_data(
            self,
            X,
            y,
            reset=True,
            dtype=[np.float32, np.float64],
            y_numeric=not self._probability,
            ensure_min_samples=2,
        )
        X = np.ascontiguousarray(X, dtype=np.float32)
        y_enc = self._encode_y(y, fitting=True)

        rng = as_generator(self.seed)
        split_seed, torch_seed, shuffle_seed = (int(s) for s in rng.integers(0, 2**62, size=3))

        if eval_set is not None:
            X_val = self._validate_X(eval_set[0], reset=False)
            y_val = self._encode_y(np.asarray(eval_set[1]), fitting=False)
            if len(X_val) != len(y_val):
                raise InvalidValueError(
                    f"eval_set: X_val has {len(X_val)} rows but y_val has {len(y_val)}"
                )
            X_tr, y_tr = X, y_enc
        elif self.validation_fraction > 0:
            n_val = max(1, int(round(self.validation_fraction * len(X))))
            if n_val >= len(X):
                raise InvalidValueError(
                    f"validation_fraction={self.validation_fraction} leaves no training rows "
                    f"out of {len(X)}; lower it or pass more data"
                )
            perm = np.random.default_rng(split_seed).permutation(len(X))
            val_idx, tr_idx = np.sort(perm[:n_val]), np.sort(perm[n_val:])
            X_tr, y_tr, X_val, y_val = X[tr_idx], y_enc[tr_idx], X[val_idx], y_enc[val_idx]
        else:
            X_tr, y_tr, X_val, y_val = X, y_enc, None, None

        x_mean, x_std = self._x_scaler(X_tr.astype(np.float64))
        self.x_mean_ = np.asarray(x_mean, dtype=np.float32)
        self.x_std_ = np.asarray(x_std, dtype=np.float32)
        if self._probability:
            self.y_mean_, self.y_std_ = np.float32(0.0), np.float32(1.0)
        else:
            std = float(np.std(y_tr.astype(np.float64)))
            self.y_mean_ = np.float32(np.mean(y_tr.astype(np.float64)))
            self.y_std_ = np.float32(std if std > _STD_FLOOR else 1.0)

        device = _resolve_device(self.device)
        prev_threads = torch.get_num_threads()
        if self.n_threads is not None:
            torch.set_num_threads(int(self.n_threads))
        try:
            fork_devices = [device.index or 0] if device.type == "cuda" else []
            with torch.random.fork_rng(devices=fork_devices):
                torch.manual_seed(torch_seed)
                self._train(X_tr, y_tr, X_val, y_val, device, shuffle_seed)
        finally:
            if self.n_threads is not None:
                torch.set_num_threads(prev_threads)
        return self

    def _standardise(self, X: np.ndarray, y: np.ndarray | None, device: torch.device):
        xs = torch.from_numpy((X - self.x_mean_) / self.x_std_).to(device)
        if y is None:
            return xs, None
        ys = (y - self.y_mean_) / self.y_std_ if not self._probability else y
        return xs, torch.from_numpy(np.asarray(ys, dtype=np.float32).reshape(-1, 1)).to(device)

    def _train(self, X_tr, y_tr, X_val, y_val, device, shuffle_seed) -> None:
        core = self._build_core(X_tr.shape[1]).to(device)
        opt = torch.optim.Adam(
            core.parameters(), lr=float(self.lr), weight_decay=float(self.weight_decay)
        )
        loss_fn = self._loss_fn()
        xt, yt = self._standardise(X_tr, y_tr, device)
        if X_val is not None:
            xv, yv = self._standardise(X_val, y_val, device)
        shuffle_rng = np.random.default_rng(shuffle_seed)
        n = len(xt)
        bs = int(min(self.batch_size, n))

        epochs = range(1, int(self.max_epochs) + 1)
        if self.verbose:
            from tqdm.auto import tqdm

            epochs = tqdm(epochs, desc=type(self).__name__, unit="epoch")

        self.history_: list[dict[str, Any]] = []
        best_val, best_state, best_epoch, since_best = math.inf, None, 0, 0
        self.stopped_early_ = False
        for epoch in epochs:
            core.train()
            perm = torch.from_numpy(shuffle_rng.permutation(n)).to(device)
            total = 0.0
            for start in range(0, n, bs):
                idx = perm[start : start + bs]
                opt.zero_grad(set_to_none=True)
                loss = loss_fn(core(xt[idx]), yt[idx])
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            record: dict[str, Any] = {"epoch": epoch, "train_loss": total / n, "val_loss": None}
            if X_val is not None:
                core.eval()
                val = _mean_loss(core, loss_fn, xv, yv)
                record["val_loss"] = val
                if val < best_val:
                    best_val, best_epoch, since_best = val, epoch, 0
                    best_state = copy.deepcopy(core.state_dict())
                else:
                    since_best += 1
            self.history_.append(record)
            if self.verbose:
                epochs.set_postfix(train=f"{record['train_loss']:.4g}", val=f"{record['val_loss']}")
            if not math.isfinite(record["train_loss"]):
                raise FloatingPointError(
                    f"{type(self).__name__}: training loss became {record['train_loss']} at epoch "
                    f"{epoch}; lower lr (now {self.lr}) or check the targets for outliers"
                )
            if X_val is not None and since_best >= self.patience:
                self.stopped_early_ = True
                break

        if best_state is not None:
            core.load_state_dict(best_state)
        else:
            best_epoch = len(self.history_)
        self.best_epoch_ = best_epoch
        self.n_epochs_ = len(self.history_)
        self.module_ = core.to("cpu").eval()

    # -- inference ------------------------------------------------------------------------
    def onnx_module(self) -> nn.Module:
        """``nn.Module`` from the raw float32 input ``(n, d)`` to the final output ``(n, 1)``.

        Regressors: range error in metres (target de-standardised).  Classifiers:
        NLOS probability.  The scalers are buffers of the module, so
        ``torch.onnx.export(est.onnx_module(), torch.zeros(1, d), ...)`` exports
        the complete model.  Shares its weights with ``module_`` (CPU, eval mode).
        """
        check_is_fitted(self, "module_")
        return RawInputModel(
            self.module_,
            self.x_mean_,
            self.x_std_,
            float(self.y_mean_),
            float(self.y_std_),
            probability=self._probability,
        ).eval()

    def _forward_raw(self, X: Any) -> np.ndarray:
        check_is_fitted(self, "module_")
        X = self._validate_X(X, reset=False)
        model = self.onnx_module()  # cheap wrapper; no cache, so predict leaves __dict__ alone
        prev_threads = torch.get_num_threads()
        if self.n_threads is not None:
            torch.set_num_threads(int(self.n_threads))
        try:
            with torch.inference_mode():
                out = [
                    model(torch.from_numpy(X[s : s + _PREDICT_BATCH])).numpy()[:, 0]
                    for s in range(0, len(X), _PREDICT_BATCH)
                ]
        finally:
            if self.n_threads is not None:
                torch.set_num_threads(prev_threads)
        return np.concatenate(out).astype(np.float64) if out else np.zeros(0)

    # -- persistence ----------------------------------------------------------------------
    def _architecture(self) -> dict[str, Any]:
        arch = {"n_features": int(self.n_features_in_)}
        for name in self._architecture_params:
            value = getattr(self, name)
            arch[name] = [int(v) for v in value] if name in self._tuple_params else value
        return arch

    def state_config(self) -> dict[str, Any]:
        """JSON-serialisable description of the fitted estimator (everything but the weights).

        Keys: ``format``, ``class``, ``params`` (``get_params()``, tuples as
        lists), ``architecture``, ``scaler`` (``x_mean``/``x_std`` lists,
        ``y_mean``/``y_std`` floats, all float32 values), ``n_features_in``,
        ``feature_names_in`` (or None), ``classes`` (classifiers), ``history``,
        ``best_epoch``, ``n_epochs``, ``stopped_early``.
        """
        check_is_fitted(self, "module_")
        params = {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in self.get_params(deep=False).items()
        }
        if not (params["seed"] is None or isinstance(params["seed"], (int, np.integer))):
            params["seed"] = None  # a Generator seed cannot be written; the weights are what matter
        elif params["seed"] is not None:
            params["seed"] = int(params["seed"])
        names = getattr(self, "feature_names_in_", None)
        config: dict[str, Any] = {
            "format": STATE_FORMAT,
            "class": type(self).__name__,
            "params": params,
            "architecture": self._architecture(),
            "scaler": {
                "x_mean": self.x_mean_.tolist(),
                "x_std": self.x_std_.tolist(),
                "y_mean": float(self.y_mean_),
                "y_std": float(self.y_std_),
            },
            "n_features_in": int(self.n_features_in_),
            "feature_names_in": None if names is None else [str(n) for n in names],
            "history": [dict(h) for h in self.history_],
            "best_epoch": int(self.best_epoch_),
            "n_epochs": int(self.n_epochs_),
            "stopped_early": bool(self.stopped_early_),
        }
        if self._probability:
            config["classes"] = self.classes_.tolist()
        return config

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The core module's ``state_dict``: contiguous CPU float32 tensors (safetensors-ready)."""
        check_is_fitted(self, "module_")
        return {
            k: v.detach().to("cpu", torch.float32).contiguous().clone()
            for k, v in self.module_.state_dict().items()
        }

    @classmethod
    def from_state(cls, config: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]):
        """Rebuild a fitted estimator from :meth:`state_config` and :meth:`state_tensors`.

        Called on the base or any of the four classes; ``config["class"]`` picks
        the class, which must be in :data:`TORCH_ESTIMATORS` (and be ``cls`` or a
        subclass of it).  Raises ``ValueError`` on a malformed config or on
        tensors that do not match the architecture.
        """
        if not isinstance(config, Mapping) or config.get("format") != STATE_FORMAT:
            raise InvalidValueError(
                f"not a uwbml torch estimator config (format {config.get('format')!r} "
                f"if a mapping; expected {STATE_FORMAT!r})"
                if isinstance(config, Mapping)
                else f"config must be a mapping from state_config(), got {type(config).__name__}"
            )
        name = config.get("class")
        target = TORCH_ESTIMATORS.get(name)
        if target is None or not issubclass(target, cls):
            raise InvalidValueError(
                f"config names class {name!r}; {cls.__name__}.from_state accepts "
                f"{sorted(k for k, v in TORCH_ESTIMATORS.items() if issubclass(v, cls))}"
            )
        try:
            params = dict(config["params"])
            for p in target._tuple_params:
                params[p] = tuple(params[p])
            est = target(**params)
            arch = config["architecture"]
            for p in target._architecture_params:
                expected = getattr(est, p)
                got = tuple(arch[p]) if p in target._tuple_params else arch[p]
                if got != expected:
                    raise InvalidValueError(
                        f"architecture[{p!r}]={arch[p]!r} disagrees with params {expected!r}"
                    )
            n_features = int(config["n_features_in"])
            scaler = config["scaler"]
            est.n_features_in_ = n_features
            if config.get("feature_names_in") is not None:
                est.feature_names_in_ = np.asarray(config["feature_names_in"], dtype=object)
            est.x_mean_ = np.asarray(scaler["x_mean"], dtype=np.float32)
            est.x_std_ = np.asarray(scaler["x_std"], dtype=np.float32)
            est.y_mean_ = np.float32(scaler["y_mean"])
            est.y_std_ = np.float32(scaler["y_std"])
            est.history_ = [dict(h) for h in config.get("history", [])]
            est.best_epoch_ = int(config.get("best_epoch", 0))
            est.n_epochs_ = int(config.get("n_epochs", len(est.history_)))
            est.stopped_early_ = bool(config.get("stopped_early", False))
            if target._probability:
                est.classes_ = np.asarray(config["classes"])
        except (KeyError, TypeError) as exc:
            raise InvalidValueError(f"malformed {name} state config: missing or bad entry {exc}") from exc
        core = est._build_core(n_features)
        try:
            core.load_state_dict(
                {k: torch.as_tensor(v, dtype=torch.float32) for k, v in tensors.items()},
                strict=True,
            )
        except RuntimeError as exc:
            raise InvalidValueError(f"tensors do not match the {name} architecture {arch}: {exc}") from exc
        est.module_ = core.eval()
        return est


class _RegressorMixin(RegressorMixin):
    _probability = False

    def _encode_y(self, y: Any, *, fitting: bool) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        if y.ndim == 2 and y.shape[1] == 1:
            y = y[:, 0]
        if y.ndim != 1:
            raise InvalidValueError(f"y must be 1-D (range error in metres), got shape {y.shape}")
        if not np.all(np.isfinite(y)):
            bad = int(np.flatnonzero(~np.isfinite(y))[0])
            raise InvalidValueError(f"y contains NaN or inf (first at row {bad}); drop or fill those rows")
        return y.astype(np.float32)

    def _loss_fn(self):
        if self.loss not in REGRESSION_LOSSES:
            raise InvalidValueError(
                f"{type(self).__name__}: loss={self.loss!r}; expected one of {REGRESSION_LOSSES}"
            )
        if self.loss == "mse":
            return nn.MSELoss()
        if self.loss == "huber":
            return nn.HuberLoss(delta=float(self.huber_delta))
        beta, gamma, base = float(self.focal_beta), float(self.focal_gamma), self.focal_base
        if not beta > 0 or not gamma >= 0 or base not in ("l1", "l2"):
            raise InvalidValueError(
                f"{type(self).__name__}: focal_beta={self.focal_beta!r} (> 0), focal_gamma="
                f"{self.focal_gamma!r} (>= 0), focal_base={self.focal_base!r} ('l1' or 'l2')"
            )
        return lambda p, t: focal_r_loss(p, t, beta=beta, gamma=gamma, base=base)

    def predict(self, X: Any) -> np.ndarray:
        """Predicted range error in metres, ndarray of shape (n_samples,)."""
        return self._forward_raw(X)


class _ClassifierMixin(ClassifierMixin):
    _probability = True

    def _encode_y(self, y: Any, *, fitting: bool) -> np.ndarray:
        y = np.asarray(y)
        if y.ndim == 2 and y.shape[1] == 1:
            y = y[:, 0]
        if fitting:
            kind = type_of_target(y, input_name="y", raise_unknown=True)
            classes = np.unique(y)
            if kind != "binary" or len(classes) != 2:
                raise InvalidValueError(
                    f"Only binary classification is supported. The type of the target is {kind}: "
                    f"{type(self).__name__} is a LOS/NLOS classifier and needs y with exactly 2 "
                    f"classes, got {len(classes)}"
                )
            self.classes_ = classes
        unknown = ~np.isin(y, self.classes_)
        if unknown.any():
            raise InvalidValueError(
                f"y holds label {y[np.flatnonzero(unknown)[0]]!r} not among the fitted classes "
                f"{self.classes_.tolist()}"
            )
        return (y == self.classes_[1]).astype(np.float32)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.classifier_tags.multi_class = False  # LOS / NLOS only
        return tags

    def _class_weights(self, y01: np.ndarray) -> tuple[float, float]:
        """Loss weights of classes_[0] and classes_[1] (sklearn's class_weight semantics)."""
        cw = self.class_weight
        if cw is None:
            return 1.0, 1.0
        if isinstance(cw, str) and cw == "balanced":
            n, n_pos = len(y01), float(y01.sum())
            return n / (2.0 * max(n - n_pos, 1.0)), n / (2.0 * max(n_pos, 1.0))
        if isinstance(cw, Mapping):
            return float(cw.get(self.classes_[0], 1.0)), float(cw.get(self.classes_[1], 1.0))
        raise InvalidValueError(
            f"{type(self).__name__}: class_weight={cw!r}; expected None, 'balanced' or a "
            "dict {class label: weight}"
        )

    def _loss_fn(self):
        w0, w1 = self._class_weights_
        if w0 == w1 == 1.0:
            return nn.BCEWithLogitsLoss()
        bce = nn.BCEWithLogitsLoss(reduction="none")

        def weighted(logit: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
            w = w0 + (w1 - w0) * target
            return (bce(logit, target) * w).sum() / w.sum().clamp_min(1e-12)

        return weighted

    def _train(self, X_tr, y_tr, X_val, y_val, device, shuffle_seed) -> None:
        self._class_weights_ = self._class_weights(y_tr)
        super()._train(X_tr, y_tr, X_val, y_val, device, shuffle_seed)

    def predict_proba(self, X: Any) -> np.ndarray:
        """Class probabilities, ndarray of shape (n_samples, 2); column 1 is ``classes_[1]`` (NLOS)."""
        p = self._forward_raw(X)
        return np.column_stack([1.0 - p, p])

    def predict(self, X: Any) -> np.ndarray:
        """Predicted class labels (``classes_[1]`` where its probability >= 0.5)."""
        p = self._forward_raw(X)
        return self.classes_[(p >= 0.5).astype(int)]


# ---------------------------------------------------------------------------------------------
# the four public estimators
# ---------------------------------------------------------------------------------------------
class _MLPBase(_TorchEstimator):
    _architecture_params = ("hidden_sizes", "dropout")
    _tuple_params = ("hidden_sizes",)

    def _build_core(self, n_features: int) -> nn.Module:
        sizes = tuple(self.hidden_sizes)
        if not sizes or any(int(h) < 1 for h in sizes):
            raise InvalidValueError(
                f"{type(self).__name__}: hidden_sizes={self.hidden_sizes!r}; expected a non-empty "
                "sequence of ints >= 1 (P3: (256, 256, 256))"
            )
        return MLPNet(n_features, sizes, float(self.dropout))


class _CNNBase(_TorchEstimator):
    _architecture_params = ("channels", "kernel_size", "pool", "hidden", "dropout")
    _tuple_params = ("channels",)

    def _x_scaler(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # One mean/std for the whole window: per-sample scaling would distort the
        # pulse shape the convolutions look at.
        std = float(X.std())
        return np.array([X.mean()]), np.array([std if std > _STD_FLOOR else 1.0])

    def _build_core(self, n_features: int) -> nn.Module:
        chans = tuple(self.channels)
        if not chans or any(int(c) < 1 for c in chans):
            raise InvalidValueError(
                f"{type(self).__name__}: channels={self.channels!r}; expected ints >= 1"
            )
        if not (
            isinstance(self.kernel_size, (int, np.integer))
            and self.kernel_size >= 1
            and self.kernel_size % 2
        ):
            raise InvalidValueError(
                f"{type(self).__name__}: kernel_size={self.kernel_size!r}; expected an odd int >= 1 "
                "('same' padding keeps the TOA at the same index)"
            )
        if not (isinstance(self.pool, (int, np.integer)) and self.pool >= 1):
            raise InvalidValueError(
                f"{type(self).__name__}: pool={self.pool!r}; expected an int >= 1 (1 = no pooling)"
            )
        if not (isinstance(self.hidden, (int, np.integer)) and self.hidden >= 1):
            raise InvalidValueError(f"{type(self).__name__}: hidden={self.hidden!r}; expected an int >= 1")
        return CIRCNNNet(
            n_features,
            chans,
            int(self.kernel_size),
            int(self.pool),
            int(self.hidden),
            float(self.dropout),
        )


_COMMON_DOC = """
    Training parameters (all estimators)
    ------------------------------------
    lr : float, default 1e-3
        Adam learning rate.
    weight_decay : float, default 0.0
        Adam L2 penalty.
    batch_size : int, default 256
    max_epochs : int, default 200
    patience : int, default 10
        Stop after this many epochs without a better validation loss; the best
        epoch's weights are restored.
    validation_fraction : float, default 0.15
        Random share of the training rows held out for early stopping (0: none,
        train ``max_epochs``).  ``fit(..., eval_set=(X_val, y_val))`` overrides it.
    dropout : float, default 0.0
    seed : int or None, default 0
        Seeds the validation split, the weight initialisation and the batch
        order.  Same seed on CPU -> identical predictions.
    device : str, default "auto"
        "auto" (CUDA when available, else CPU), "cpu", "cuda" or "cuda:i".  The
        fitted module is moved to the CPU after training; prediction runs there.
    n_threads : int or None, default None
        ``torch.set_num_threads`` during fit / predict (restored after); None
        leaves torch's setting alone.
    verbose : bool, default False
        tqdm progress bar over epochs.

    Attributes
    ----------
    module_ : torch.nn.Module
        The trained network (standardised input -> standardised output / logit), CPU, eval mode.
    n_features_in_ : int
    history_ : list of dict
        Per epoch: ``epoch``, ``train_loss``, ``val_loss`` (None without validation).
    best_epoch_, n_epochs_ : int
    stopped_early_ : bool
    x_mean_, x_std_ : ndarray of float32
        Input standardisation (per feature for the MLP; one scalar for the CNN).
    y_mean_, y_std_ : float32
        Target standardisation in metres (regressors; 0 and 1 for classifiers).
"""

_REG_DOC = """
    loss : {"focal_r", "huber", "mse"}, default "focal_r"
        ``"focal_r"``: :func:`focal_r_loss` (Yang et al. 2021), P3's choice for
        the heavy-tailed NLOS error distribution.  All losses act on the
        standardised target.
    focal_beta, focal_gamma : float, default 0.2, 1.0
    focal_base : {"l1", "l2"}, default "l1"
    huber_delta : float, default 1.0
        In standardised target units.
"""

_CLF_DOC = """
    class_weight : None, "balanced" or dict {label: weight}, default None
        Per-class weights of the BCE loss (scikit-learn semantics; "balanced"
        gives n / (2 n_class)).
"""


def _common_init(self, kw: dict[str, Any]) -> None:
    for k, v in kw.items():
        setattr(self, k, v)


class TorchMLPRegressor(_RegressorMixin, _MLPBase):
    """P3's fully connected range-error regressor: 3 dense ReLU layers of 256 + linear output.

    Parameters
    ----------
    hidden_sizes : tuple of int, default (256, 256, 256)
    """

    __doc__ = (__doc__ or "") + _REG_DOC + _COMMON_DOC

    def __init__(
        self,
        *,
        hidden_sizes: tuple[int, ...] = (256, 256, 256),
        loss: str = "focal_r",
        focal_beta: float = 0.2,
        focal_gamma: float = 1.0,
        focal_base: str = "l1",
        huber_delta: float = 1.0,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        max_epochs: int = 200,
        patience: int = 10,
        validation_fraction: float = 0.15,
        dropout: float = 0.0,
        seed: int | None = 0,
        device: str = "auto",
        n_threads: int | None = None,
        verbose: bool = False,
    ) -> None:
        _common_init(self, {k: v for k, v in locals().items() if k not in ("self", "__class__")})


class TorchMLPClassifier(_ClassifierMixin, _MLPBase):
    """P3's fully connected NLOS classifier: 3 dense ReLU layers of 256 + logit, BCE loss.

    Parameters
    ----------
    hidden_sizes : tuple of int, default (256, 256, 256)
    """

    __doc__ = (__doc__ or "") + _CLF_DOC + _COMMON_DOC

    def __init__(
        self,
        *,
        hidden_sizes: tuple[int, ...] = (256, 256, 256),
        class_weight: str | dict | None = None,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        max_epochs: int = 200,
        patience: int = 10,
        validation_fraction: float = 0.15,
        dropout: float = 0.0,
        seed: int | None = 0,
        device: str = "auto",
        n_threads: int | None = None,
        verbose: bool = False,
    ) -> None:
        _common_init(self, {k: v for k, v in locals().items() if k not in ("self", "__class__")})


class CIRCNNRegressor(_RegressorMixin, _CNNBase):
    """1-D CNN range-error regressor over a TOA-aligned CIR window ``(n, L)``.

    ``len(channels)`` blocks of Conv1d (odd ``kernel_size``, 'same' padding) +
    ReLU + MaxPool1d(``pool``, ceil mode), then a dense ReLU layer of
    ``hidden`` units and a linear output.  The window is standardised with one
    scalar mean / std (fitted), preserving its shape.

    Parameters
    ----------
    channels : tuple of int, default (16, 32, 32)
    kernel_size : int, default 5
    pool : int, default 2
    hidden : int, default 64
    """

    __doc__ = (__doc__ or "") + _REG_DOC + _COMMON_DOC

    def __init__(
        self,
        *,
        channels: tuple[int, ...] = (16, 32, 32),
        kernel_size: int = 5,
        pool: int = 2,
        hidden: int = 64,
        loss: str = "focal_r",
        focal_beta: float = 0.2,
        focal_gamma: float = 1.0,
        focal_base: str = "l1",
        huber_delta: float = 1.0,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        max_epochs: int = 200,
        patience: int = 10,
        validation_fraction: float = 0.15,
        dropout: float = 0.0,
        seed: int | None = 0,
        device: str = "auto",
        n_threads: int | None = None,
        verbose: bool = False,
    ) -> None:
        _common_init(self, {k: v for k, v in locals().items() if k not in ("self", "__class__")})


class CIRCNNClassifier(_ClassifierMixin, _CNNBase):
    """1-D CNN NLOS classifier over a TOA-aligned CIR window ``(n, L)`` (BCE loss).

    Same network as :class:`CIRCNNRegressor` with a logit output.

    Parameters
    ----------
    channels : tuple of int, default (16, 32, 32)
    kernel_size : int, default 5
    pool : int, default 2
    hidden : int, default 64
    """

    __doc__ = (__doc__ or "") + _CLF_DOC + _COMMON_DOC

    def __init__(
        self,
        *,
        channels: tuple[int, ...] = (16, 32, 32),
        kernel_size: int = 5,
        pool: int = 2,
        hidden: int = 64,
        class_weight: str | dict | None = None,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        max_epochs: int = 200,
        patience: int = 10,
        validation_fraction: float = 0.15,
        dropout: float = 0.0,
        seed: int | None = 0,
        device: str = "auto",
        n_threads: int | None = None,
        verbose: bool = False,
    ) -> None:
        _common_init(self, {k: v for k, v in locals().items() if k not in ("self", "__class__")})


TORCH_ESTIMATORS: dict[str, type[_TorchEstimator]] = {
    cls.__name__: cls
    for cls in (TorchMLPRegressor, TorchMLPClassifier, CIRCNNRegressor, CIRCNNClassifier)
}


def estimator_from_state(config: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]):
    """Rebuild any torch estimator from its state (dispatches on ``config["class"]``)."""
    return _TorchEstimator.from_state(config, tensors)
