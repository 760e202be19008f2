"""Learned anchor selection by imitating the hindsight oracle (DAgger), the ``learned`` policy.

Why imitation and not (only) PPO: the environment can score every anchor subset
of the coming epoch (``evaluate_subsets``), so the best subset in hindsight is a
dense, per-anchor supervised label at every step -- thousands of labels per
rollout where PPO gets one scalar reward for a ``2^N`` action.  A per-anchor
scorer trained on ``observation -> anchor in the oracle's subset`` learns in a
few thousand epochs what PPO needs ~10^5-10^6 steps for, and needs no new
dependency (scikit-learn's histogram gradient boosting, saved with skops via
:mod:`uwbml.models.persistence`, never pickled).  DAgger (Ross et al., 2011)
re-labels the states the learner itself visits so ages/residuals of its own
choices are in the training distribution.

Deployment is causal: the scorer sees only the observation and the ``info`` of
the last step (anchor positions, last fix); the oracle is used for labels only.

Decision rule: with exactly-K the K highest scores; free-size the anchors whose
score is above a threshold ``tau`` (at least the environment's minimum for a
fix), ``tau`` chosen on *training* floor plans (validation split), never on the
evaluation ones.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidValueError
from .observation import (
    DEFAULT_K,
    Policy,
    anchor_features,
    feature,
    last_fix,
    min_anchors,
    n_anchors,
    resolve_k,
    top_k_mask,
)
from .policies import (
    HindsightOracle,
    greedy_gdop_sequence,
)

__all__ = ["ImitationPolicy", "ResidualTracker", "design_matrix", "leave_one_out_residuals", "DESIGN_COLUMNS_EXTRA"]

#: per-anchor columns appended to the observation features (context within the epoch)
DESIGN_COLUMNS_EXTRA = (
    "power_minus_max_db",
    "power_rank",
    "nlos_rank",
    "gdop_order",
    "dist_to_fix_rank",
    "n_low_nlos",
    "loo_residual_m",
    "abs_loo_residual_rank",
    "loo_residual_ewma_fast_m",
    "loo_residual_ewma_slow_m",
)

#: 2: leave-one-out residual columns added (policies saved with version 1 have fewer columns)
FORMAT_VERSION = 2


class ResidualTracker:
    """Per-anchor exponentially weighted means of the leave-one-out residual, one episode long.

    Updated once per observation with the residuals of the anchors ranged in that
    epoch (:func:`leave_one_out_residuals`); an anchor not ranged keeps its value.
    Averaging over the epochs an anchor was ranged removes part of the error that is
    new every epoch (the white share of the error model) and keeps the part that
    persists along the path.  ``ALPHAS``: weight of the newest value (fast, slow).
    """

    ALPHAS = (0.5, 0.15)

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._m: np.ndarray | None = None

    def update(self, loo: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        """Fold in one epoch; returns the means, shape (N, len(ALPHAS)) (NaN: never ranged)."""
        loo = np.asarray(loo, dtype=float)
        fresh = np.asarray(fresh, dtype=bool) & np.isfinite(loo)
        if self._m is None or self._m.shape[0] != loo.size:
            self._m = np.full((loo.size, len(self.ALPHAS)), np.nan)
        for j, a in enumerate(self.ALPHAS):
            m = self._m[:, j]
            new = np.where(np.isnan(m), loo, (1.0 - a) * m + a * loo)
            self._m[:, j] = np.where(fresh, new, m)
        return self._m.copy()


def leave_one_out_residuals(feats: dict[str, np.ndarray], anchors: np.ndarray, last_fix: np.ndarray | None) -> np.ndarray:
    """Each anchor's last range minus its distance to a fix made *without* it, (N,) metres.

    The fix of anchor ``i`` uses the anchors ranged in the last epoch (age 0) other than
    ``i`` (one batched :func:`uwbml.localization.localize`, P4's regularised Gauss-Newton);
    anchors not ranged last epoch, and rows whose fix fails (fewer than 4 others), use
    the last fix, which did not include them either.  Unlike the observation's residual,
    which the anchor's own error partly pulls towards zero, this is a direct estimate of
    the anchor's range error at the last epoch -- informative about the next epoch when
    errors are correlated along the path (P4 sec. III-B uses the same idea over subsets).
    """
    from ..localization import localize

    rng_m = feature(feats, "range")
    age = feature(feats, "age")
    n = rng_m.size
    fresh = (age == 0) & np.isfinite(rng_m) & (rng_m > 0)
    ref = np.repeat((anchors.mean(axis=0) if last_fix is None else np.asarray(last_fix, float))[None], n, axis=0)
    if fresh.sum() >= 5:  # 4 others for a 3-D fix
        mask = np.repeat(fresh[None], n, axis=0)
        mask[np.arange(n), np.arange(n)] = False
        rows = np.flatnonzero(fresh)
        sol = localize(anchors, np.repeat(np.where(fresh, rng_m, np.nan)[None], rows.size, axis=0), mask[rows])
        ok = np.all(np.isfinite(sol.position), axis=1)
        ref[rows[ok]] = sol.position[ok]
    return rng_m - np.linalg.norm(anchors - ref, axis=1)


def _rank(x: np.ndarray) -> np.ndarray:
    """0 = largest, per row (last axis)."""
    order = np.argsort(-x, kind="stable")
    r = np.empty(x.size)
    r[order] = np.arange(x.size)
    return r


def _gdop_order(anchors: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Position of each anchor in the greedy GDOP sequence (0 = picked first), (N,)."""
    seq = greedy_gdop_sequence(anchors, pos, anchors.shape[0])
    r = np.empty(seq.size)
    r[seq] = np.arange(seq.size)
    return r


def design_matrix(obs: np.ndarray, info: dict[str, Any], env, tracker: ResidualTracker | None = None) -> np.ndarray:
    """Per-anchor design matrix, ndarray of shape (N, F + len(DESIGN_COLUMNS_EXTRA) + G).

    The observation's per-anchor features (``env.unwrapped.FEATURES``), context
    columns :data:`DESIGN_COLUMNS_EXTRA` (ranks within the epoch, the anchor's
    place in the greedy-GDOP order at the last fix, the leave-one-out residual and
    its running means), and the observation's global values (energy used, budget
    left) repeated on every row.  ``tracker``: the episode's
    :class:`ResidualTracker`, updated here (call once per observation); without one
    the running means are those of a new episode (= the last residual).
    """
    feats = anchor_features(obs, env)
    names = tuple(env.unwrapped.FEATURES)
    n = n_anchors(env)
    base = np.stack([feats[k] for k in names], axis=1)
    power = feature(feats, "rx_power_dbm", "rx_power", "power")
    p = feature(feats, "nlos_prob", "nlos")
    anchors = info.get("anchor_positions_m")
    if anchors is None:
        anchors = getattr(env.unwrapped, "anchor_positions_m", None)
    anchors = np.asarray(anchors, dtype=float)
    pos = last_fix(info, env)
    if pos is None:
        pos = anchors.mean(axis=0)
    dist = np.linalg.norm(anchors - pos, axis=1)
    loo = leave_one_out_residuals(feats, anchors, last_fix(info, env))
    fresh = feature(feats, "age") == 0
    ewma = (tracker if tracker is not None else ResidualTracker()).update(loo, fresh)
    extra = np.stack(
        [
            power - power.max(),
            _rank(power).astype(float),
            _rank(-p).astype(float),
            _gdop_order(anchors, pos),
            _rank(-dist).astype(float),
            np.full(n, float((p <= 0.5).sum())),
            loo,
            _rank(np.abs(loo)).astype(float),
            *ewma.T,
        ],
        axis=1,
    )
    g = np.repeat(feats["_global"][None], n, axis=0)
    return np.concatenate([base, extra, g], axis=1)



def read_policy_config(d: Path, class_name: str, format_version: int = FORMAT_VERSION) -> dict:
    """``d/policy.json`` of a saved learned policy, after checking its class, format and the
    SHA-256 of every model file it lists (a changed file is refused, nothing is unpickled)."""
    from ..models.persistence import ModelFileError, file_sha256

    path = Path(d) / "policy.json"
    try:
        cfg = json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelFileError(f"{path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ModelFileError(f"{path} is not valid JSON: {e}") from None
    if cfg.get("class") != class_name or cfg.get("format_version") != format_version:
        raise ModelFileError(f"{path}: not a {class_name} file of format {format_version}")
    for fname, digest in cfg["scorer"]["files"].items():
        if file_sha256(Path(d) / fname) != digest:
            raise ModelFileError(f"{Path(d) / fname}: SHA-256 differs from policy.json; the file was changed")
    return cfg

class ImitationPolicy(Policy):
    """Per-anchor scorer imitating :class:`~uwbml.envs.policies.HindsightOracle`.

    Parameters
    ----------
    k : int, optional
        Exactly-K size when the environment has none (free-size otherwise).
    threshold : float, default 0.5
        Free-size rule: anchors with score above it (tuned by the trainer).

    max_iter, learning_rate, max_leaf_nodes : HistGradientBoostingClassifier settings.
    random_state : int, default 0

    Attributes
    ----------
    model_ : HistGradientBoostingClassifier
        Fitted scorer (after :meth:`fit`).
    history_ : list of dict
        Training curve entries appended by the trainer (free form, JSON-able).
    """

    name = "learned"

    def __init__(
        self,
        *,
        k: int | None = None,
        threshold: float = 0.5,
        max_iter: int = 200,
        learning_rate: float = 0.1,
        max_leaf_nodes: int = 31,
        random_state: int = 0,
    ):
        self.k = k
        self.threshold = threshold
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.max_leaf_nodes = max_leaf_nodes
        self.random_state = random_state
        self.history_: list[dict[str, Any]] = []
        self._tracker = ResidualTracker()

    def reset(self) -> None:
        """New episode: forget the running residual means."""
        self._tracker = ResidualTracker()

    # ------------------------------------------------------------------ training
    def fit(self, x: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None = None) -> ImitationPolicy:
        """Fit the scorer on per-anchor rows ``x`` (M, P) and labels ``y`` (M,) in {0, 1}."""
        from sklearn.ensemble import HistGradientBoostingClassifier

        x = np.asarray(x, dtype=float)
        y = np.asarray(y).astype(int)
        if x.ndim != 2 or y.shape != (x.shape[0],):
            raise InvalidValueError(f"x must be (M, P) and y (M,), got {x.shape} and {y.shape}")
        if np.unique(y).size < 2:
            raise InvalidValueError("y holds a single class; collect more epochs (the oracle always or never picks every anchor)")
        self.model_ = HistGradientBoostingClassifier(
            max_iter=self.max_iter,
            learning_rate=self.learning_rate,
            max_leaf_nodes=self.max_leaf_nodes,
            early_stopping=True,
            validation_fraction=0.15,
            n_iter_no_change=15,
            random_state=self.random_state,
        ).fit(x, y, sample_weight=sample_weight)
        self.n_features_in_ = x.shape[1]
        return self

    def scores(self, obs, info, env) -> np.ndarray:
        """Probability that each anchor is in the oracle's subset, ndarray of shape (N,).

        Updates the episode's :class:`ResidualTracker`: call once per observation
        (``act`` does), and :meth:`reset` at the start of every episode.
        """
        if not hasattr(self, "model_"):
            raise InvalidValueError("ImitationPolicy is not fitted; call fit() or load() first")
        x = design_matrix(obs, info, env, self._tracker)
        if x.shape[1] != self.n_features_in_:
            raise InvalidValueError(
                f"design matrix has {x.shape[1]} columns, the model was fitted on {self.n_features_in_}; "
                "was it trained on an environment with other features or N?"
            )
        return self.model_.predict_proba(x)[:, 1]

    def act(self, obs, info, env):
        s = self.scores(obs, info, env)
        k = resolve_k(env, self.k)
        if k is not None:
            return top_k_mask(s, k).astype(np.int8)
        keep = s > self.threshold
        need = min(min_anchors(env), s.size)
        if keep.sum() < need:
            keep = top_k_mask(s, need)
        return keep.astype(np.int8)

    # ------------------------------------------------------------------ persistence
    def save(self, path_dir: str | Path) -> Path:
        """Write ``policy.json`` + ``scorer.skops`` (no pickle) to ``path_dir``."""
        from ..models.persistence import save_estimator

        d = Path(path_dir)
        meta = save_estimator(self.model_, d, "scorer")
        cfg = {
            "format_version": FORMAT_VERSION,
            "class": "ImitationPolicy",
            "params": {
                "k": self.k,
                "threshold": float(self.threshold),
                "max_iter": self.max_iter,
                "learning_rate": self.learning_rate,
                "max_leaf_nodes": self.max_leaf_nodes,
                "random_state": self.random_state,
            },
            "n_features_in": int(self.n_features_in_),
            "scorer": meta,
            "history": self.history_,
        }
        (d / "policy.json").write_text(json.dumps(cfg, indent=2, default=float) + "\n")
        return d / "policy.json"

    @classmethod
    def load(cls, path_dir: str | Path) -> ImitationPolicy:
        """Read a policy written by :meth:`save`; refuses changed or untrusted files."""
        from ..models.persistence import load_estimator

        d = Path(path_dir)
        cfg = read_policy_config(d, "ImitationPolicy")
        pol = cls(**cfg["params"])
        pol.model_ = load_estimator(d, "scorer")
        pol.n_features_in_ = int(cfg["n_features_in"])
        pol.history_ = list(cfg.get("history", []))
        return pol


def collect(
    env,
    driver: Policy,
    oracle: HindsightOracle,
    *,
    seeds: list[int],
    steps: int,
    options_for_seed=None,
    top: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll out ``driver`` and label every visited state with the oracle's subset.

    ``top > 1``: an anchor's label is 1 when it is in at least half of the
    ``top`` best subsets (less sensitive to which subset's noise happened to
    cancel than the single best one).

    Returns
    -------
    x : ndarray (M, P), y : ndarray (M,) -- per-anchor rows and "in the best subset" labels;
    w : ndarray (M,) -- per-row weight: the epoch's reward spread (best minus median
        subset reward), so epochs where the choice matters count more.
    """
    xs, ys, ws = [], [], []
    for seed in seeds:
        opts = options_for_seed(seed) if options_for_seed else None
        obs, info = env.reset(seed=seed, options=opts)
        driver.reset()
        tracker = ResidualTracker()
        for _ in range(steps):
            subsets, reward, _, _ = oracle.subset_rewards(env)
            r = np.nan_to_num(reward, nan=-np.inf)
            best = int(np.argmax(r))
            finite = r[np.isfinite(r)]
            spread = float(r[best] - np.median(finite)) if finite.size else 0.0
            x = design_matrix(obs, info, env, tracker)
            xs.append(x)
            if top > 1:
                idx = np.argsort(-r, kind="stable")[:top]
                ys.append((subsets[idx].mean(axis=0) >= 0.5).astype(int))
            else:
                ys.append(subsets[best].astype(int))
            ws.append(np.full(x.shape[0], max(spread, 1e-3)))
            action = subsets[best].astype(np.int8) if driver is oracle else driver.act(obs, info, env)
            obs, _, term, trunc, info = env.step(action)
            if term or trunc:
                break
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ws)


__all__ += ["collect", "DEFAULT_K"]


# ============================================================================= TDOA

#: TDOA per-anchor columns the initiator classifier reads (of tdoa_scheduling.FEATURES)
TDOA_CLASSIFIER_COLUMNS = ("init_residual_mean_m", "init_residual_rms_m", "resp_residual_m")


def _tdoa_features(env) -> tuple[str, ...]:
    from .tdoa_scheduling import FEATURES

    return tuple(getattr(env.unwrapped, "FEATURES", FEATURES))


def tdoa_design_matrix(obs: np.ndarray, env) -> tuple[np.ndarray, np.ndarray]:
    """Per-anchor rows for the obstructed-initiator classifier and which anchors have initiated.

    Returns
    -------
    x : ndarray of shape (N, 2 * len(TDOA_CLASSIFIER_COLUMNS))
        The columns :data:`TDOA_CLASSIFIER_COLUMNS` and the same minus their median
        over the anchors that have initiated (an obstructed initiator stands out
        against the others of the same window).
    initiated : ndarray of shape (N,), bool
    """
    e = env.unwrapped
    names = _tdoa_features(env)
    n = int(e.n_anchors)
    block = np.asarray(obs, dtype=float)[: n * len(names)].reshape(n, len(names))
    cols = block[:, [names.index(c) for c in TDOA_CLASSIFIER_COLUMNS]]
    initiated = block[:, names.index("slots_since_initiator")] < float(e.episode_slots)
    ref = np.median(cols[initiated], axis=0) if initiated.any() else np.zeros(cols.shape[1])
    return np.concatenate([cols, cols - ref], axis=1), initiated


class LearnedInitiatorPolicy(Policy):
    """Changing initiators that skip the ones a classifier flags as obstructed.

    A gradient-boosted classifier, trained on training episodes (seeds and
    obstructed-anchor sets disjoint from the evaluation ones) with the
    simulator's obstruction truth as label, scores each anchor that has
    initiated from the residual statistics of its slots.  The policy first lets
    every anchor initiate once (a CI round, exploration), then keeps the
    initiator least likely obstructed (ties: smaller residual RMS) -- a fixed
    initiator chosen from data, re-scored every slot so a wrong pick is left.
    Thesis sec. 5.2: an obstructed initiator biases every TDOA of its slot;
    avoiding it removes that bias, and a fixed clean initiator keeps P6's
    FI accuracy where FI's anchor 0 happens to be clean.
    """

    name = "learned"

    def __init__(self, *, threshold: float = 0.5, max_iter: int = 100, random_state: int = 0):
        self.threshold = threshold
        self.max_iter = max_iter
        self.random_state = random_state
        self.history_: list[dict[str, Any]] = []

    def fit(self, x: np.ndarray, y: np.ndarray) -> LearnedInitiatorPolicy:
        from sklearn.ensemble import HistGradientBoostingClassifier

        y = np.asarray(y).astype(int)
        if np.unique(y).size < 2:
            raise InvalidValueError("y holds a single class; train on episodes with and without obstructed initiators")
        self.model_ = HistGradientBoostingClassifier(
            max_iter=self.max_iter, random_state=self.random_state
        ).fit(np.asarray(x, float), y)
        self.n_features_in_ = int(np.shape(x)[1])
        return self

    def act(self, obs, info, env):
        if not hasattr(self, "model_"):
            raise InvalidValueError("LearnedInitiatorPolicy is not fitted; call fit() or load() first")
        e = env.unwrapped
        x, initiated = tdoa_design_matrix(obs, env)
        p = np.where(initiated, self.model_.predict_proba(x)[:, 1], 0.0)
        names = _tdoa_features(env)
        since = np.asarray(obs, float)[: e.n_anchors * len(names)].reshape(e.n_anchors, -1)[
            :, names.index("slots_since_initiator")
        ]
        if not initiated.all():  # exploration: one CI round first, least recently initiated
            return int(np.argmax(np.where(initiated, -np.inf, since)))
        # then stay with the anchor least likely obstructed (a fixed, clean initiator);
        # its score is refreshed every slot, so a wrong choice is left once it shows
        return int(np.argmin(p + 1e-3 * x[:, 1]))

    def save(self, path_dir: str | Path) -> Path:
        """Write ``policy.json`` + ``initiator.skops`` (no pickle)."""
        from ..models.persistence import save_estimator

        d = Path(path_dir)
        meta = save_estimator(self.model_, d, "initiator")
        cfg = {
            "format_version": FORMAT_VERSION,
            "class": "LearnedInitiatorPolicy",
            "params": {"threshold": self.threshold, "max_iter": self.max_iter, "random_state": self.random_state},
            "n_features_in": self.n_features_in_,
            "scorer": meta,
            "history": self.history_,
        }
        (d / "policy.json").write_text(json.dumps(cfg, indent=2, default=float) + "\n")
        return d / "policy.json"

    @classmethod
    def load(cls, path_dir: str | Path) -> LearnedInitiatorPolicy:
        """Read a policy written by :meth:`save`; refuses changed or untrusted files."""
        from ..models.persistence import load_estimator

        d = Path(path_dir)
        cfg = read_policy_config(d, "LearnedInitiatorPolicy")
        pol = cls(**cfg["params"])
        pol.model_ = load_estimator(d, "initiator")
        pol.n_features_in_ = int(cfg["n_features_in"])
        pol.history_ = list(cfg.get("history", []))
        return pol


__all__ += ["LearnedInitiatorPolicy", "TDOA_CLASSIFIER_COLUMNS", "tdoa_design_matrix"]
