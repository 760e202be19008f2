"""Learned anchor selection by regressing the error of candidate subsets (``learned_value``).

Why a second learned policy: imitating the hindsight oracle (:mod:`.imitation`)
copies an *argmax over noisy outcomes* -- in the empirical mode the range
errors are independent between epochs, so the oracle's subset is largely the
one whose noise happened to cancel, which no causal policy can know.  The
right causal target is the *expected* error of a subset given what the tag
knows.  Regressing the realised error of many subsets on causal subset
features (squared loss) estimates exactly that expectation, noise and all.

Subset features (:func:`subset_features`, vectorised over candidates): size,
log GDOP^2 at the last fix, mean / max NLOS probability, mean / max
received-minus-first-path power gap, mean / max |last residual|, mean / max age
of the anchors' last measurement, minimum received power, number of anchors
with NLOS probability > 0.5.

Decision: among a fixed family of candidate subsets (:func:`candidate_family`:
the prefixes of four anchor orderings -- received power, NLOS probability,
greedy GDOP, |residual| -- from the fix minimum to N), the one of highest
predicted ``-error - lam * energy``.  Choosing the size per epoch is how the
policy trades error against energy for the environment's lambda.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidValueError
from ..localization.smallmat import sym_trace_inv
from .observation import Policy, anchor_features, last_fix, min_anchors, n_anchors, resolve_k
from .policies import (
    greedy_gdop_sequence,
)

__all__ = ["SUBSET_FEATURES", "SubsetValuePolicy", "candidate_family", "collect_subset_values", "subset_features"]

SUBSET_FEATURES = (
    "size",
    "log_gdop2",
    "nlos_mean",
    "nlos_max",
    "gap_mean_db",
    "gap_max_db",
    "abs_res_mean_m",
    "abs_res_max_m",
    "age_mean",
    "age_max",
    "rx_min_dbm",
    "n_nlos",
)
FORMAT_VERSION = 1


def _context(obs, info, env):
    f = anchor_features(obs, env)
    anchors = np.asarray(info.get("anchor_positions_m", env.unwrapped.anchor_positions_m), dtype=float)
    pos = last_fix(info, env)
    if pos is None:
        pos = anchors.mean(axis=0)
    return f, anchors, pos


def candidate_family(obs, info, env) -> np.ndarray:
    """Candidate subsets, ndarray of shape (C, N) bool (exactly K ones each under exactly-K)."""
    f, anchors, pos = _context(obs, info, env)
    n = n_anchors(env)
    orders = np.stack(
        [
            np.argsort(-f["rx_power_dbm"], kind="stable"),
            np.argsort(f["nlos_prob"], kind="stable"),
            greedy_gdop_sequence(anchors, pos, n),
            np.argsort(np.abs(np.nan_to_num(f["residual_m"])), kind="stable"),
        ]
    )  # (4, N)
    k = resolve_k(env, None)
    sizes = np.array([k]) if k is not None else np.arange(min(min_anchors(env), n), n + 1)
    rank = np.empty_like(orders)
    np.put_along_axis(rank, orders, np.arange(n)[None].repeat(len(orders), 0), axis=1)
    masks = rank[:, None, :] < sizes[None, :, None]  # (4, sizes, N)
    return np.unique(masks.reshape(-1, n), axis=0)


def subset_features(obs, info, env, subsets: np.ndarray) -> np.ndarray:
    """Causal features of each subset, ndarray of shape (C, len(SUBSET_FEATURES))."""
    f, anchors, pos = _context(obs, info, env)
    m = np.asarray(subsets, dtype=bool)
    mf = m.astype(float)
    size = mf.sum(axis=1)
    safe = np.maximum(size, 1.0)
    diff = anchors - pos
    u = diff / np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-9)
    outer = (u[:, :, None] * u[:, None, :]).reshape(len(u), -1)
    fim = (mf @ outer).reshape(-1, 3, 3) + 1e-3 * np.eye(3)
    gdop2 = np.nan_to_num(sym_trace_inv(fim), nan=1e6, posinf=1e6)

    def agg(col):
        v = np.broadcast_to(col, m.shape)
        mean = (mf * v).sum(axis=1) / safe
        mx = np.where(m, v, -np.inf).max(axis=1)
        return mean, mx

    nl_mean, nl_max = agg(f["nlos_prob"])
    gap_mean, gap_max = agg(f["rx_power_dbm"] - f["fp_power_dbm"])
    res_mean, res_max = agg(np.abs(np.nan_to_num(f["residual_m"])))
    age_mean, age_max = agg(f["age_steps"])
    rx_min = -agg(-f["rx_power_dbm"])[1]
    n_nlos = mf @ (f["nlos_prob"] > 0.5).astype(float)
    return np.stack(
        [size, np.log(gdop2), nl_mean, nl_max, gap_mean, gap_max, res_mean, res_max, age_mean, age_max,
         rx_min, n_nlos],
        axis=1,
    )


class SubsetValuePolicy(Policy):
    """Pick the candidate subset of best predicted reward (error regressor + the env's lambda).

    Parameters
    ----------
    max_iter, learning_rate : HistGradientBoostingRegressor settings.
    lam : float, optional
        Energy weight; default the environment's ``lam``.
    random_state : int, default 0
    """

    name = "learned_value"

    def __init__(self, *, max_iter: int = 300, learning_rate: float = 0.1, lam: float | None = None,
                 random_state: int = 0):
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.lam = lam
        self.random_state = random_state
        self.history_: list[dict[str, Any]] = []

    def fit(self, x: np.ndarray, err_m: np.ndarray) -> SubsetValuePolicy:
        """Fit the error regressor on subset features ``x`` (M, 12) and realised errors (M,), metres."""
        from sklearn.ensemble import HistGradientBoostingRegressor

        x = np.asarray(x, float)
        if x.ndim != 2 or x.shape[1] != len(SUBSET_FEATURES):
            raise InvalidValueError(f"x must have shape (M, {len(SUBSET_FEATURES)}), got {x.shape}")
        self.model_ = HistGradientBoostingRegressor(
            max_iter=self.max_iter, learning_rate=self.learning_rate, early_stopping=True,
            validation_fraction=0.15, n_iter_no_change=15, random_state=self.random_state,
        ).fit(x, np.clip(np.asarray(err_m, float), 0.0, 10.0))
        return self

    def predicted_reward(self, obs, info, env) -> tuple[np.ndarray, np.ndarray]:
        """``(candidates (C, N), predicted reward (C,))``."""
        if not hasattr(self, "model_"):
            raise InvalidValueError("SubsetValuePolicy is not fitted; call fit() or load() first")
        cand = candidate_family(obs, info, env)
        err = self.model_.predict(subset_features(obs, info, env, cand))
        lam = float(env.unwrapped.lam if self.lam is None else self.lam)
        energy = cand.sum(axis=1) * float(env.unwrapped.energy_per_anchor_mj)
        return cand, -err - lam * energy

    def act(self, obs, info, env):
        cand, r = self.predicted_reward(obs, info, env)
        return cand[int(np.argmax(r))].astype(np.int8)

    def save(self, path_dir: str | Path) -> Path:
        """Write ``policy.json`` + ``value.skops`` (no pickle)."""
        from ..models.persistence import save_estimator

        d = Path(path_dir)
        meta = save_estimator(self.model_, d, "value")
        cfg = {"format_version": FORMAT_VERSION, "class": "SubsetValuePolicy",
               "params": {"max_iter": self.max_iter, "learning_rate": self.learning_rate, "lam": self.lam,
                          "random_state": self.random_state},
               "features": list(SUBSET_FEATURES), "scorer": meta, "history": self.history_}
        (d / "policy.json").write_text(json.dumps(cfg, indent=2, default=float) + "\n")
        return d / "policy.json"

    @classmethod
    def load(cls, path_dir: str | Path) -> SubsetValuePolicy:
        """Read a policy written by :meth:`save`; refuses changed or untrusted files."""
        from ..models.persistence import load_estimator
        from .imitation import read_policy_config

        d = Path(path_dir)
        cfg = read_policy_config(d, "SubsetValuePolicy", FORMAT_VERSION)
        pol = cls(**cfg["params"])
        pol.model_ = load_estimator(d, "value")
        pol.history_ = list(cfg.get("history", []))
        return pol


def collect_subset_values(env, driver: Policy, *, seeds, steps: int, options_for_seed=None, n_random: int = 32,
                          rng: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Subset features and realised errors of the candidate family plus random subsets, per visited epoch."""
    gen = np.random.default_rng(rng)
    xs, ys = [], []
    n = n_anchors(env)
    for seed in seeds:
        obs, info = env.reset(seed=int(seed), options=options_for_seed(seed) if options_for_seed else None)
        driver.reset()
        for _ in range(steps):
            cand = candidate_family(obs, info, env)
            size = gen.integers(min(min_anchors(env), n), n + 1, size=n_random)
            rnd = np.argsort(gen.random((n_random, n)), axis=1) < size[:, None]
            k = resolve_k(env, None)
            subsets = cand if k is not None else np.concatenate([cand, rnd])
            err, _ = env.unwrapped.evaluate_subsets(subsets)
            xs.append(subset_features(obs, info, env, subsets))
            ys.append(err)
            obs, _, term, trunc, info = env.step(driver.act(obs, info, env))
            if term or trunc:
                break
    return np.concatenate(xs), np.concatenate(ys)
