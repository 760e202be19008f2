"""Batched environments: ``B`` tags stepped at once through numpy (gymnasium's vector API).

:class:`AnchorSelectionVecEnv` and :class:`TdoaSchedulingVecEnv` are
:class:`gymnasium.vector.VectorEnv` s of ``num_envs`` independent episodes of
``uwbml/AnchorSelection-v0`` / ``uwbml/TdoaScheduling-v0``, registered as their
``vector_entry_point``::

    >>> import gymnasium as gym
    >>> import uwbml.envs
    >>> envs = gym.make_vec("uwbml/AnchorSelection-v0", num_envs=4, n_anchors=8, episode_steps=5)
    >>> obs, infos = envs.reset(seed=0)
    >>> obs.shape
    (4, 82)

A step localises every tag in one batch: the per-row epoch of the single environment (its
``_Epochs`` / ``_Slots`` state core, which the single environment uses with ``B = 1``) runs
on ``(B, ...)`` arrays, and the fixes through the batched solvers
(:func:`uwbml.localization.solve.solve_ranges_rows`,
:func:`uwbml.localization.tdoa.tdoa_gauss_newton`).  Sub-environment ``i`` reset with
``seed + i`` gives, step for step, exactly what a single environment reset with that seed
gives for the same actions (tests/test_env_vector.py): the same draws from its own
generator, the same floating-point operations per row.

Episodes are drawn one by one (a floor plan, a walk, its measurements: each from the
sub-environment's own generator), at ``reset`` and when a sub-environment autoresets.
Autoreset is gymnasium's default ``next-step`` mode: the step after a sub-environment
terminated or truncated resets it (its action is ignored, reward 0, not done) and returns
its first observation.  :class:`AnchorSelectionVecEnv` also offers ``same-step``
(``autoreset_mode="same_step"``: a finished sub-environment is reset in the step that ended
it, whose last observation and info go to ``infos["final_obs"]`` / ``infos["final_info"]``),
the convention of stable-baselines3's vectorised environments.

``infos`` are arrays over the sub-environments (``infos[key][i]``, with gymnasium's
``infos["_" + key]`` masks, all true): the scalar entries of the single environment's
``info`` and its per-anchor arrays stacked (``responders``, ``tdoa_m`` and ``tdoa_true_m``
of TdoaScheduling padded with -1 / NaN to K).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space

from ..errors import InvalidValueError
from ..extras import MissingExtraError
from .anchor_selection import _F, AnchorSelectionEnv, _Epochs, project_rows
from .tdoa_scheduling import TdoaSchedulingEnv, _Slots

__all__ = ["AnchorSelectionVecEnv", "TdoaSchedulingVecEnv"]

if not hasattr(gym.vector, "AutoresetMode"):  # pragma: no cover - gymnasium < 1.1
    raise MissingExtraError(f"uwbml.envs.vector (the batched environments) needs gymnasium >= 1.1, found "
                            f"{gym.__version__}: pip install -U 'gymnasium>=1.1'")
AutoresetMode = gym.vector.AutoresetMode


def _check_num_envs(num_envs) -> int:
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise InvalidValueError(f"num_envs must be a positive int, got {num_envs!r}")
    return int(num_envs)


def _seeds(seed, num_envs: int) -> list:
    """Per sub-environment seeds: None, ``seed + i`` for an int, or a list of ``num_envs``."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise InvalidValueError(f"seed must be an int, None or {num_envs} seeds (one per sub-environment), got {len(seeds)}")
    return seeds


def _autoreset_mode(mode) -> AutoresetMode:
    names = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}
    m = mode if isinstance(mode, AutoresetMode) else names.get(str(mode).lower())
    if m not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
        raise InvalidValueError(f"autoreset_mode must be 'next_step' or 'same_step', got {mode!r}")
    return m


def _with_masks(infos: dict[str, Any], num_envs: int) -> dict[str, Any]:
    mask = np.ones(num_envs, dtype=bool)
    return {**infos, **{f"_{k}": mask for k in list(infos)}}


class AnchorSelectionVecEnv(VectorEnv):
    """``num_envs`` AnchorSelection episodes stepped at once (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Number of tags (sub-environments), ``B``.
    **kwargs
        :class:`~uwbml.envs.anchor_selection.AnchorSelectionEnv` arguments, the same for all.

    Notes
    -----
    ``reset(options=...)`` takes the single environment's options (the same for every
    sub-environment) except ``oracle``.  ``infos`` holds, per sub-environment, the single
    environment's scalar info values and ``estimate_m`` / ``true_position_m`` (B, 3),
    ``ranged`` / ``los`` / ``rx_power_dbm`` (B, N).  The sub-environments themselves are
    ``envs`` (their ``reset`` draws each episode).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 8, *, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, **kwargs):
        self.num_envs = _check_num_envs(num_envs)
        self.metadata = {**self.metadata, "autoreset_mode": _autoreset_mode(autoreset_mode)}
        self.envs = [AnchorSelectionEnv(**kwargs) for _ in range(self.num_envs)]
        env = self.envs[0]
        self.n_anchors, self.k, self.lam = env.n_anchors, env.k, env.lam
        self.single_observation_space = env.observation_space
        self.single_action_space = env.action_space
        self.observation_space = batch_space(env.observation_space, self.num_envs)
        self.action_space = batch_space(env.action_space, self.num_envs)
        self._state = _Epochs(env, self.num_envs)
        n_t, n, b = env.episode_steps + 1, env.n_anchors, self.num_envs
        self._empirical = env.mode == "empirical"
        if self._empirical:  # the episodes' measurements, drawn at reset (cir: simulated per step)
            self._ranges, self._rx, self._fp = (np.zeros((b, n_t, n)) for _ in range(3))
            self._finite = np.zeros((b, n_t, n), dtype=bool)
        self._autoreset = np.zeros(b, dtype=bool)
        self._options: dict = {}

    def _load(self, b: int) -> None:
        env = self.envs[b]
        self._state.copy_row(b, env._state)
        if self._empirical:
            self._ranges[b], self._rx[b], self._fp[b], self._finite[b] = env._ranges, env._rx, env._fp, env._finite

    def reset(self, *, seed=None, options: dict | None = None):
        options = dict(options or {})
        if options.get("oracle"):
            raise InvalidValueError("AnchorSelectionVecEnv does not support options['oracle'] (use the single environment)")
        self._options = options
        infos = []
        for b, s in enumerate(_seeds(seed, self.num_envs)):
            infos.append(self.envs[b].reset(seed=s, options=options)[1])
            self._load(b)
        self._autoreset[:] = False
        return self._state.observation(np.arange(self.num_envs)), self._stack_infos(infos)

    def step(self, actions):
        b, n = self.num_envs, self.n_anchors
        a = np.asarray(actions)
        if a.shape != (b, n):
            raise InvalidValueError(f"actions must have shape (num_envs, n_anchors) = ({b}, {n}), got {a.shape}")
        if a.dtype != bool and not np.all((a == 0) | (a == 1)):
            raise InvalidValueError(f"action values must be 0 or 1, got {np.unique(a).tolist()}")
        rewards = np.zeros(b)
        terminated = np.zeros(b, dtype=bool)
        truncated = np.zeros(b, dtype=bool)
        reset_rows = np.flatnonzero(self._autoreset)
        reset_infos = {}
        for i in reset_rows.tolist():
            reset_infos[i] = self.envs[i].reset(options=self._options)[1]
            self._load(i)
        rows = np.flatnonzero(~self._autoreset)
        infos: dict[str, Any] = {}
        if rows.size:
            st = self._state
            sel = a[rows].astype(bool)
            used = project_rows(sel, st.feat[rows, :, _F["nlos_prob"]], self.k)
            t = st.t[rows]
            if self._empirical:
                ranges, rx, fp, finite = self._ranges[rows, t], self._rx[rows, t], self._fp[rows, t], self._finite[rows, t]
                prob = None
            else:
                meas = [self.envs[i]._measurement(int(ti)) for i, ti in zip(rows.tolist(), t.tolist(), strict=True)]
                ranges, rx, fp = (np.stack([m[j] for m in meas]) for j in range(3))
                prob = None if meas[0][3] is None else np.stack([m[3] for m in meas])
                finite = np.isfinite(ranges)
            out = st.epoch(rows, used, ranges, rx, fp, prob, finite, charge=True)
            env = self.envs[0]
            rewards[rows] = -out["error_m"] - self.lam * out["energy_mj"]
            if env.energy_budget_mj is not None:
                terminated[rows] = st.energy_used[rows] > env.energy_budget_mj
            truncated[rows] = (st.t[rows] > env.episode_steps) & ~terminated[rows]
            st.t[rows[terminated[rows]]] = env.episode_steps + 1
            infos = self._step_infos(out, used, sel)
        obs = self._state.observation(np.arange(b))
        merged = self._merge(infos, rows, reset_infos)
        done = terminated | truncated
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP and done.any():
            # reset the finished ones now; their last observation and info go to final_obs / final_info
            ended = np.flatnonzero(done)
            final_obs = np.full(b, None, dtype=object)
            final_info = np.full(b, None, dtype=object)
            for i in ended.tolist():
                final_obs[i] = obs[i].copy()
                final_info[i] = {k: merged[k][i] for k in self._KEYS}
                self.envs[i].reset(options=self._options)
                self._load(i)
            obs[ended] = self._state.observation(ended)
            merged.update({"final_obs": final_obs, "_final_obs": done.copy(), "final_info": final_info,
                           "_final_info": done.copy()})
        else:
            self._autoreset = done
        return obs, rewards, terminated, truncated, merged

    # ------------------------------------------------------------------ infos
    def _step_infos(self, out: dict, used: np.ndarray, sel: np.ndarray) -> dict:
        st, rows = self._state, out["rows"]
        return {
            "position_error_m": out["error_m"],
            "energy_mj": out["energy_mj"],
            "n_ranged": out["n_ranged"],
            "fix_status": out["status"].astype(object),
            "true_position_m": st.true[rows, out["t"]],
            "estimate_m": out["estimate_m"],
            "los": st.los[rows, out["t"]],
            "rx_power_dbm": st.feat[rows, :, _F["rx_power_dbm"]],
            "ranged": used,
            "epoch": out["t"],
            "energy_used_mj": st.energy_used[rows],
            "action_repaired": np.any(used != sel, axis=1),
        }

    _KEYS = ("position_error_m", "energy_mj", "n_ranged", "fix_status", "true_position_m", "estimate_m", "los",
             "rx_power_dbm", "ranged", "epoch", "energy_used_mj", "action_repaired")

    def _stack_infos(self, infos: list[dict]) -> dict:
        return _with_masks({k: self._column(k, [inf[k] for inf in infos]) for k in self._KEYS}, self.num_envs)

    @staticmethod
    def _column(key: str, values: list):
        if key == "fix_status":
            return np.array(values, dtype=object)
        return np.stack([np.asarray(v) for v in values])

    def _merge(self, infos: dict, rows: np.ndarray, reset_infos: dict[int, dict]) -> dict:
        if not reset_infos:
            return _with_masks(infos, self.num_envs)
        out = {}
        for k in self._KEYS:
            parts = [None] * self.num_envs
            for j, i in enumerate(rows.tolist()):
                parts[i] = infos[k][j]
            for i, inf in reset_infos.items():
                parts[i] = inf[k]
            out[k] = self._column(k, parts)
        return _with_masks(out, self.num_envs)

    def close_extras(self, **kwargs) -> None:
        for env in self.envs:
            env.close()


class TdoaSchedulingVecEnv(VectorEnv):
    """``num_envs`` TdoaScheduling episodes stepped at once (see the module docstring).

    Parameters
    ----------
    num_envs : int
        Number of tags (sub-environments), ``B``.
    **kwargs
        :class:`~uwbml.envs.tdoa_scheduling.TdoaSchedulingEnv` arguments, the same for all.

    Notes
    -----
    Actions: ``(B,)`` initiators (``action_mode="initiator"``) or ``(B, K + 1)`` schedules.
    ``slot_index`` (B,) is each sub-environment's slot counter (what the P6 baseline
    policies read).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 8, **kwargs):
        self.num_envs = _check_num_envs(num_envs)
        self.env = TdoaSchedulingEnv(**kwargs)  # the configuration (and the spaces)
        e = self.env
        self.n_anchors, self.k, self.action_mode, self.responders = e.n_anchors, e.k, e.action_mode, e.responders
        self.episode_slots = e.episode_slots
        self.single_observation_space = e.observation_space
        self.single_action_space = e.action_space
        self.observation_space = batch_space(e.observation_space, self.num_envs)
        self.action_space = batch_space(e.action_space, self.num_envs)
        self._slots = _Slots(e, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    @property
    def slot_index(self) -> np.ndarray:
        return self._slots.slot_index.copy()

    def _reset_row(self, i: int, seed=None) -> dict:
        # the single environment's reset: super().reset(seed) -> gymnasium's seeding
        if seed is not None or self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random(seed)
        return self._slots.reset_row(i, self._rngs[i])

    def reset(self, *, seed=None, options: dict | None = None):
        infos = [self._reset_row(i, s) for i, s in enumerate(_seeds(seed, self.num_envs))]
        self._autoreset[:] = False
        obs = self._slots.observation(np.arange(self.num_envs))
        return obs, _with_masks({k: np.stack([inf[k] for inf in infos]) for k in infos[0]}, self.num_envs)

    def _parse(self, rows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initiators (R,) and responder orders (R, K) of the rows' actions (the single env's ``_parse_action``)."""
        n, k = self.n_anchors, self.k
        b = self.num_envs
        a = np.asarray(actions)
        if self.action_mode == "initiator":
            ok = a.shape == (b,) and a.dtype.kind in "iuf" and a.dtype != bool
            if ok:
                ok = bool(np.all(np.isfinite(a)) and np.all(a == np.floor(a)) and a.min() >= 0 and a.max() < n)
            if not ok:
                raise InvalidValueError(
                    f"actions must be {b} initiator indices, integers in [0, {n - 1}], got {actions!r}")
            init = a[rows].astype(np.intp)
            kk = np.arange(k)[None, :]
            if self.responders == "fixed":
                pos = np.broadcast_to(kk, (len(rows), k))
            else:  # round robin over the others (_rr_responders), per initiator's own slot count
                m = self._slots.rr_count[rows, init]
                offset = (m * k) % (n - 1) if k < n - 1 else m % (n - 1)
                pos = (offset[:, None] + kk) % (n - 1)
            return init, (pos + (pos >= init[:, None])).astype(np.intp)
        if a.shape != (b, k + 1) or not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() >= n:
            raise InvalidValueError(
                f"schedule actions must be ({b}, {k + 1}) integers in [0, {n - 1}] (initiator, then responders), "
                f"got shape {a.shape}")
        init = a[rows, 0].astype(np.intp)
        cand = a[rows, 1:].astype(np.intp)
        dup = np.any((cand[:, :, None] == cand[:, None, :]) & np.tri(k, k, -1, dtype=bool), axis=2)
        keep = ~dup & (cand != init[:, None])
        order = np.argsort(~keep, axis=1, kind="stable")
        return init, np.where(np.take_along_axis(keep, order, 1), np.take_along_axis(cand, order, 1), -1)

    def step(self, actions):
        b = self.num_envs
        rewards = np.zeros(b)
        terminated = np.zeros(b, dtype=bool)
        truncated = np.zeros(b, dtype=bool)
        reset_rows = np.flatnonzero(self._autoreset)
        rows = np.flatnonzero(~self._autoreset)
        init, resp = self._parse(rows, actions)
        reset_infos = {i: self._reset_row(i) for i in reset_rows.tolist()}
        k = self.k
        infos = {
            "position_error_m": np.zeros(b), "slot_duration_ms": np.zeros(b), "energy_mj": np.zeros(b),
            "initiator": np.full(b, -1), "responders": np.full((b, k), -1), "fix_status": np.full(b, "", dtype=object),
            "true_position_m": np.zeros((b, 3)), "estimate_m": np.zeros((b, 3)),
            "tdoa_m": np.full((b, k), np.nan), "tdoa_true_m": np.full((b, k), np.nan),
        }
        if rows.size:
            out = self._slots.step(rows, init, resp, [self._rngs[i] for i in rows.tolist()])
            rewards[rows] = out["reward"]
            truncated[rows] = out["truncated"]
            for key in ("position_error_m", "slot_duration_ms", "energy_mj", "initiator", "true_position_m",
                        "estimate_m", "tdoa_m", "tdoa_true_m"):
                infos[key][rows] = out[key]
            infos["responders"][rows] = np.where(out["valid"], out["responders"], -1)
            infos["fix_status"][rows] = np.where(out["fix_ok"], "ok", "hold")
        for i, inf in reset_infos.items():
            infos["true_position_m"][i] = inf["true_position_m"]
            infos["estimate_m"][i] = self._slots.fix[i]
        obs = self._slots.observation(np.arange(b))
        self._autoreset = truncated.copy()
        return obs, rewards, terminated, truncated, _with_masks(infos, b)

