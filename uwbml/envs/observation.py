"""What the anchor-selection policies read from an environment: shared observation helpers.

Public so that every policy family (the baselines in :mod:`.policies`, the imitation
policy in :mod:`.imitation`, the subset-value policy in :mod:`.subset_value`) reads the
observation one way: the per-anchor feature block, the last fix, the K constraint and
the fewest anchors a fix needs.  Also the :class:`Policy` base class.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InvalidValueError

__all__ = [
    "DEFAULT_K",
    "Policy",
    "anchor_features",
    "feature",
    "last_fix",
    "min_anchors",
    "n_anchors",
    "resolve_k",
    "top_k_mask",
]

#: K used by the K-policies when neither the environment nor the policy fixes one
DEFAULT_K = 6


class Policy:
    """Base class: ``name``, ``reset()``, ``act(obs, info, env)``."""

    name = "policy"

    def reset(self) -> None:
        """Forget episode state (called after ``env.reset``)."""

    def act(self, obs: np.ndarray, info: dict[str, Any], env) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def n_anchors(env) -> int:
    """Anchors of the (unwrapped) environment."""
    return int(env.unwrapped.n_anchors)


def min_anchors(env) -> int:
    """Fewest anchors a fix needs (the environment's ``min_anchors``, else 3)."""
    return int(getattr(env.unwrapped, "min_anchors", 3))


def resolve_k(env, k: int | None) -> int | None:
    """The exactly-K constraint: the environment's ``k`` wins over the policy's."""
    env_k = getattr(env.unwrapped, "k", None)
    if env_k is not None:
        return int(env_k)
    return None if k is None else int(k)


def top_k_mask(scores: np.ndarray, k: int) -> np.ndarray:
    """Boolean mask of the ``k`` highest scores along the last axis (ties: lower index).

    Parameters
    ----------
    scores : ndarray of shape (..., N)
    k : int
        0 to N.

    Returns
    -------
    ndarray of shape (..., N), bool, exactly ``k`` True per row.

    Examples
    --------
    >>> top_k_mask(np.array([0.1, 0.9, 0.5, 0.9]), 2).astype(int).tolist()
    [0, 1, 0, 1]
    """
    scores = np.asarray(scores, dtype=float)
    n = scores.shape[-1]
    if not 0 <= k <= n:
        raise InvalidValueError(f"k must be in [0, N={n}], got {k}")
    s = np.where(np.isfinite(scores), scores, -np.inf)
    # stable descending order: lower index first among equal scores
    order = np.argsort(-s, axis=-1, kind="stable")[..., :k]
    mask = np.zeros(scores.shape, dtype=bool)
    np.put_along_axis(mask, order, True, axis=-1)
    return mask


def anchor_features(obs: np.ndarray, env) -> dict[str, np.ndarray]:
    """Split a flat observation into the per-anchor feature columns by name.

    Parameters
    ----------
    obs : ndarray of shape (N * F + G,)
        Observation of ``uwbml/AnchorSelection-v0``; the first ``N * F`` values are
        the anchor-major feature block in the order ``env.unwrapped.FEATURES``.
    env : AnchorSelectionEnv (or a wrapper)

    Returns
    -------
    dict
        ``{feature name: ndarray of shape (N,)}`` plus ``"_global"`` (the trailing values).
    """
    names = tuple(env.unwrapped.FEATURES)
    n, f = n_anchors(env), len(names)
    obs = np.asarray(obs, dtype=float).ravel()
    if obs.size < n * f:
        raise InvalidValueError(
            f"observation has {obs.size} values, fewer than N * F = {n} * {f}; "
            "is this an AnchorSelection-v0 observation?"
        )
    block = obs[: n * f].reshape(n, f)
    out = {name: block[:, i] for i, name in enumerate(names)}
    out["_global"] = obs[n * f :]
    return out


def feature(feats: dict[str, np.ndarray], *candidates: str) -> np.ndarray:
    """First feature whose name contains one of ``candidates`` (the env's naming may vary)."""
    for c in candidates:
        if c in feats:
            return feats[c]
    for c in candidates:
        for name, col in feats.items():
            if c in name and name != "_global":
                return col
    raise KeyError(
        f"observation has no feature matching {candidates}; FEATURES = "
        f"{[k for k in feats if k != '_global']}"
    )


def last_fix(info: dict[str, Any], env) -> np.ndarray | None:
    """The environment's last position estimate (``info["estimate_m"]``), None if absent or not finite."""
    est = info.get("estimate_m")
    if est is None:
        return None
    est = np.asarray(est, dtype=float)
    return est if np.all(np.isfinite(est)) else None
