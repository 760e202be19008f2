"""Baseline and learned policies for the anchor-selection and TDOA-scheduling environments.

Every policy has a ``name`` and ``act(obs, info, env) -> action``; ``info`` is the
dictionary the environment returned with ``obs`` (``reset`` or the last ``step``),
``env`` the (possibly wrapped) environment -- policies only read
``env.unwrapped`` attributes of the documented interface (``n_anchors``, ``k``,
``lam``, ``FEATURES``, ``evaluate_subsets``).  ``reset()`` clears any episode state.

Anchor selection (``uwbml/AnchorSelection-v0``, action ``MultiBinary(N)``)

* :class:`AllAnchors` (``all``) -- range with every anchor.
* :class:`RandomK` (``random_k``) -- K anchors uniformly at random.
* :class:`StrongestK` (``strongest_k``) -- the K anchors of highest last received power.
* :class:`GdopK` (``gdop_k``) -- greedy geometry: add anchors one at a time, each
  minimising the GDOP at the last fix (:func:`greedy_gdop_masks`, batched).
* :class:`NlosFilter` (``nlos_filter``) -- drop anchors whose NLOS probability is
  above 0.5 (the Predictor's when the environment has one, else its proxy).
* :class:`HindsightOracle` (``oracle``) -- the best subset in hindsight of the
  epoch about to be localised (``env.unwrapped.evaluate_subsets``), enumerating
  at most :data:`MAX_ORACLE_SUBSETS` subsets (N <= 12 free-size; any N whose
  ``C(N, K)`` fits with exactly-K).  Not causal: an upper bound for every policy.
* :class:`ImitationPolicy` (``learned``) -- per-anchor scorer trained to imitate
  the oracle (:mod:`uwbml.envs.imitation`).

With exactly-K (``env.unwrapped.k`` set, or the policy's own ``k``) every policy
returns exactly K ones.

TDOA scheduling (``uwbml/TdoaScheduling-v0``, action ``Discrete(N)``: the
initiator of the next slot) -- :class:`TdoaScheme` wraps the P6 schemes
``fi_fr``, ``fi_cr``, ``ci_fr``, ``ci_cr`` of :mod:`uwbml.envs.tdoa_scheduling`.
"""

from __future__ import annotations

from itertools import combinations
from math import comb

import numpy as np

from ..errors import InvalidValueError
from ..localization.smallmat import sym_trace_inv
from ..rng import RNGLike, as_generator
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

__all__ = [
    "MAX_ORACLE_SUBSETS",
    "AllAnchors",
    "GdopK",
    "HindsightOracle",
    "LaggedOracle",
    "NlosFilter",
    "Policy",
    "RandomK",
    "StrongestK",
    "TdoaScheme",
    "anchor_features",
    "candidate_subsets",
    "greedy_gdop_masks",
    "greedy_gdop_sequence",
    "top_k_mask",
]

#: most subsets the oracle enumerates per epoch (N = 12 free-size: 3,797 with >= 4 anchors)
MAX_ORACLE_SUBSETS = 5000

# ----------------------------------------------------------------------------- geometry


def greedy_gdop_sequence(
    anchors_m: np.ndarray,
    position_m: np.ndarray,
    k: int,
    *,
    allowed: np.ndarray | None = None,
    regulariser: float = 1e-3,
) -> np.ndarray:
    """Greedy minimum-GDOP anchor sequence of length ``k``, batched over rows.

    Adds anchors one at a time; each addition is the anchor that minimises
    ``trace((H^T H + eps I)^-1)`` at ``position_m``, ``H`` the stacked unit
    vectors from the anchors to the position (GDOP^2 for unit range noise).  The
    small ``eps`` makes the first additions well defined (the FIM of fewer
    than D anchors is singular).  Every step is vectorised over rows and
    candidate anchors; only the ``k`` additions are sequential.

    Parameters
    ----------
    anchors_m : ndarray of shape (N, D) or (B, N, D)
        Anchor positions, metres; D in {2, 3}.
    position_m : ndarray of shape (D,) or (B, D)
        Where the geometry is evaluated (the last fix), metres.
    k : int
        Sequence length, 1 to N.
    allowed : ndarray of shape (N,) or (B, N), bool, optional
        Anchors to prefer; disallowed ones are taken only once no allowed one is left.
    regulariser : float, default 1e-3
        ``eps`` added to the unit-vector Fisher information (dimensionless).

    Returns
    -------
    ndarray of shape (k,) or (B, k), int -- anchor indices in the order added.
    """
    a = np.asarray(anchors_m, dtype=float)
    p = np.asarray(position_m, dtype=float)
    single = a.ndim == 2
    if single:
        a, p = a[None], p[None]
    b, n, d = a.shape
    if p.shape != (b, d):
        raise InvalidValueError(f"position_m must have shape ({d},) or ({b}, {d}), got {np.shape(position_m)}")
    if not 1 <= k <= n:
        raise InvalidValueError(f"k must be in [1, N={n}], got {k}")
    ok = np.ones((b, n), bool) if allowed is None else np.broadcast_to(np.asarray(allowed, bool), (b, n))
    diff = a - p[:, None, :]
    u = diff / np.maximum(np.linalg.norm(diff, axis=-1, keepdims=True), 1e-9)
    outer = u[..., :, None] * u[..., None, :]  # (B, N, D, D)
    fim = np.broadcast_to(regulariser * np.eye(d), (b, d, d)).copy()
    chosen = np.zeros((b, n), bool)
    seq = np.empty((b, k), dtype=int)
    rows = np.arange(b)
    penalty = np.where(ok, 0.0, 1e12)
    for step in range(k):
        gdop2 = sym_trace_inv(fim[:, None] + outer)  # (B, N)
        cost = np.where(chosen, np.inf, np.nan_to_num(gdop2, nan=1e15, posinf=1e15) + penalty)
        j = np.argmin(cost, axis=1)
        seq[:, step] = j
        chosen[rows, j] = True
        fim += outer[rows, j]
    return seq[0] if single else seq


def greedy_gdop_masks(anchors_m, position_m, k: int, **kw) -> np.ndarray:
    """Greedy minimum-GDOP subsets as masks, ndarray of shape (N,) or (B, N), exactly ``k`` True.

    See :func:`greedy_gdop_sequence` for the arguments.
    """
    seq = greedy_gdop_sequence(anchors_m, position_m, k, **kw)
    n = np.shape(anchors_m)[-2]
    s2 = np.atleast_2d(seq)
    mask = np.zeros((s2.shape[0], n), bool)
    np.put_along_axis(mask, s2, True, axis=1)
    return mask[0] if seq.ndim == 1 else mask


# ----------------------------------------------------------------------------- anchor policies


class AllAnchors(Policy):
    """Range with every anchor (with exactly-K: the first K -- see :class:`StrongestK`)."""

    name = "all"

    def act(self, obs, info, env):
        n = n_anchors(env)
        k = resolve_k(env, None)
        mask = np.ones(n, bool) if k is None else np.arange(n) < k
        return mask.astype(np.int8)


class RandomK(Policy):
    """K anchors uniformly at random (own generator, seeded at construction)."""

    name = "random_k"

    def __init__(self, k: int | None = None, rng: RNGLike = 0):
        self.k = k
        self._seed = rng
        self.rng = as_generator(rng)

    def act(self, obs, info, env):
        n = n_anchors(env)
        k = resolve_k(env, self.k) or min(DEFAULT_K, n)
        return top_k_mask(self.rng.random(n), k).astype(np.int8)


class StrongestK(Policy):
    """The K anchors with the highest last received power (dBm)."""

    name = "strongest_k"

    def __init__(self, k: int | None = None):
        self.k = k

    def act(self, obs, info, env):
        n = n_anchors(env)
        k = resolve_k(env, self.k) or min(DEFAULT_K, n)
        power = feature(anchor_features(obs, env), "rx_power_dbm", "rx_power", "power")
        return top_k_mask(power, k).astype(np.int8)


class GdopK(Policy):
    """Greedy GDOP: K anchors, each added to minimise the GDOP at the last fix.

    Before the first fix (``reset``'s ``info`` has no estimate) the centroid of
    the anchors stands in for it.
    """

    name = "gdop_k"

    def __init__(self, k: int | None = None, regulariser: float = 1e-3):
        self.k = k
        self.regulariser = regulariser

    def act(self, obs, info, env):
        n = n_anchors(env)
        k = resolve_k(env, self.k) or min(DEFAULT_K, n)
        anchors = info.get("anchor_positions_m")
        if anchors is None:
            anchors = env.unwrapped.anchor_positions_m
        anchors = np.asarray(anchors, dtype=float)
        pos = last_fix(info, env)
        if pos is None:
            pos = anchors.mean(axis=0)
        return greedy_gdop_masks(anchors, pos, k, regulariser=self.regulariser).astype(np.int8)


class NlosFilter(Policy):
    """Drop anchors whose NLOS probability exceeds ``threshold`` (0.5).

    Free-size: every anchor at or below the threshold, topped up with the
    least-likely-NLOS ones to the environment's minimum for a fix.  Exactly-K:
    the K anchors of lowest NLOS probability (ties: higher received power).
    """

    name = "nlos_filter"

    def __init__(self, threshold: float = 0.5, k: int | None = None):
        self.threshold = threshold
        self.k = k

    def act(self, obs, info, env):
        feats = anchor_features(obs, env)
        p = feature(feats, "nlos_prob", "nlos")
        power = feature(feats, "rx_power_dbm", "rx_power", "power")
        # tie-break by power (scaled far below one probability step)
        score = -p + 1e-6 * (power - np.max(power))
        k = resolve_k(env, self.k)
        if k is not None:
            return top_k_mask(score, k).astype(np.int8)
        keep = p <= self.threshold
        need = min(min_anchors(env), p.size)
        if keep.sum() < need:
            keep = top_k_mask(score, need)
        return keep.astype(np.int8)


def candidate_subsets(n_anchors: int, k: int | None, min_size: int = 3) -> np.ndarray:
    """Every subset the oracle compares: all ``C(N, k)`` or all of size >= ``min_size``.

    Returns
    -------
    ndarray of shape (S, N), bool

    Raises
    ------
    ValueError
        If S would exceed :data:`MAX_ORACLE_SUBSETS` (the oracle is for small N).
    """
    n = int(n_anchors)
    if k is not None:
        s = comb(n, int(k))
    else:
        s = sum(comb(n, m) for m in range(int(min_size), n + 1))
    if s > MAX_ORACLE_SUBSETS:
        raise InvalidValueError(
            f"the hindsight oracle would enumerate {s} subsets for N={n}, k={k}; at most "
            f"{MAX_ORACLE_SUBSETS} are supported (N <= 12 free-size, or an exactly-K with small C(N, K))"
        )
    if k is not None:
        idx = np.array(list(combinations(range(n), int(k))), dtype=int).reshape(-1, int(k))
        out = np.zeros((idx.shape[0], n), bool)
        np.put_along_axis(out, idx, True, axis=1)
        return out
    from ..localization.subsets import anchor_subsets

    return anchor_subsets(n, int(min_size))


class HindsightOracle(Policy):
    """Best subset in hindsight of the coming epoch: maximises ``-error - lam * energy``.

    Calls ``env.unwrapped.evaluate_subsets`` on every candidate subset
    (:func:`candidate_subsets`, cached per (N, K)); uses the measurements the
    environment has already drawn for the epoch the action applies to, so it is
    not causal -- it bounds what any policy can reach.  ``lam`` defaults to the
    environment's.
    """

    name = "oracle"

    def __init__(self, k: int | None = None, lam: float | None = None):
        self.k = k
        self.lam = lam
        self._cache: dict[tuple[int, int | None, int], np.ndarray] = {}

    def subsets(self, env) -> np.ndarray:
        key = (n_anchors(env), resolve_k(env, self.k), min_anchors(env))
        if key not in self._cache:
            self._cache[key] = candidate_subsets(*key)
        return self._cache[key]

    def range_errors(self, env) -> np.ndarray | None:
        """Range errors to score the subsets with (None: the coming epoch's own measurements)."""
        return None

    def subset_rewards(self, env) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(subsets, rewards, errors_m, energy_mj)`` of every candidate subset."""
        subsets = self.subsets(env)
        err, energy = env.unwrapped.evaluate_subsets(subsets, errors_m=self.range_errors(env))
        lam = float(env.unwrapped.lam if self.lam is None else self.lam)
        reward = -np.asarray(err, float) - lam * np.asarray(energy, float)
        return subsets, reward, np.asarray(err, float), np.asarray(energy, float)

    def act(self, obs, info, env):
        subsets, reward, _, _ = self.subset_rewards(env)
        return subsets[int(np.argmax(np.nan_to_num(reward, nan=-np.inf)))].astype(np.int8)


class LaggedOracle(HindsightOracle):
    """Best subset for the coming epoch's geometry *if its range errors were the last epoch's*.

    A reference, not a deployable policy: it reads every anchor's true range error of
    the epoch just localised (``env.unwrapped.last_range_errors()``, ranged or not) and
    scores all candidate subsets on the coming tag position with those errors
    (``evaluate_subsets(..., errors_m=...)``).  It knows the past perfectly but not the
    coming epoch's new error, so the part of the hindsight oracle's advantage it keeps is
    the part a causal policy could at best learn from history (when errors are
    correlated along the path); what it loses needs the future.
    """

    name = "oracle_lagged"

    def range_errors(self, env) -> np.ndarray:
        return env.unwrapped.last_range_errors()


# ----------------------------------------------------------------------------- TDOA


class TdoaScheme(Policy):
    """P6 initiator scheme as a policy for ``uwbml/TdoaScheduling-v0``.

    Delegates to :func:`uwbml.envs.tdoa_scheduling.baseline_schedule` at the
    environment's ``slot_index``: ``fi_*`` a fixed initiator (``initiator``,
    default anchor 0), ``ci_*`` the initiator ``slot mod N``; ``*_fr`` fixed and
    ``*_cr`` round-robin responders.  In the environment's ``"initiator"`` action
    mode only the initiator is returned (its ``responders`` option orders the
    responders); in ``"schedule"`` mode the full ``[initiator, responders...]``.
    """

    SCHEMES = ("fi_fr", "fi_cr", "ci_fr", "ci_cr")

    def __init__(self, scheme: str, initiator: int = 0):
        if scheme not in self.SCHEMES:
            raise InvalidValueError(f"scheme must be one of {self.SCHEMES}, got {scheme!r}")
        self.name = scheme
        self.scheme = scheme
        self.initiator = int(initiator)

    def act(self, obs, info, env):
        from .tdoa_scheduling import baseline_schedule

        e = env.unwrapped
        init, resp = baseline_schedule(self.scheme, e.slot_index, e.n_anchors, e.k, initiator=self.initiator)
        if getattr(e, "action_mode", "initiator") == "schedule":
            return np.concatenate([[init], resp]).astype(np.int64)
        return int(init)
