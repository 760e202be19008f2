"""``uwbml/TdoaScheduling-v0`` as it was before issue 18 made it fast (tests/test_env_legacy.py).

Verbatim copies (module docstring and ``__all__`` dropped, imports made absolute) of ``uwbml/envs/tdoa_scheduling.py``
and of the slot simulator it called, ``simulate_tdoa_slots`` (``uwbml/sim/tdoa_slots.py``), at
commit 53ca0ac.  Seeded episodes of the package's environment must equal this one bit for bit.
"""

# ruff: noqa
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from uwbml.errors import InvalidValueError
from uwbml.localization.tdoa import tdoa_gauss_newton
from uwbml.rng import RNGLike, as_generator
from uwbml.sim.tdoa_slots import (
    C_M_S,
    TABLE2_TDOA_CM,
    TdoaNoiseModel,
    default_anchor_layout,
    reply_delay_s,
    slot_duration_s,
    table2_noise_model,
)


BASELINE_SCHEMES = ("fi_fr", "fi_cr", "ci_fr", "ci_cr")

#: per-anchor observation block, in order (see TdoaSchedulingEnv)
FEATURES = (
    "resp_residual_m",
    "init_residual_mean_m",
    "init_residual_rms_m",
    "slots_since_initiator",
    "slots_since_responder",
    "distance_to_fix_m",
)
#: trailing global observation entries
GLOBAL_FEATURES = ("slot_duration_ms", "energy_used_mj", "slots_left")
#: every observation entry is clipped to [-OBS_BOUND, OBS_BOUND] (NaN -> 0)
OBS_BOUND = 1.0e6


# --------------------------------------------------------------------------- baselines


def _rr_responders(initiator: int, m: int, n_anchors: int, k: int) -> np.ndarray:
    """Round robin over the other anchors: the m-th slot of ``initiator`` (0-based)."""
    pool = np.delete(np.arange(n_anchors), initiator)
    offset = (m * k) % (n_anchors - 1) if k < n_anchors - 1 else m % (n_anchors - 1)
    return pool[(offset + np.arange(k)) % (n_anchors - 1)]


def baseline_schedule(
    scheme: str, slot: int, n_anchors: int, k: int | None = None, *, initiator: int = 0
) -> tuple[int, np.ndarray]:
    """Initiator and responder order of slot ``slot`` (0-based) in a P6 scheme.

    * ``fi_fr`` (classic TDOA): initiator fixed, responders in ascending index order;
    * ``fi_cr``: initiator fixed, responders round robin (next K each slot);
    * ``ci_fr``: initiator ``slot mod N``, responders ascending;
    * ``ci_cr`` (FlexTDOA): initiator ``slot mod N``, responders round robin over that
      initiator's own slots (with K = N - 1 the order rotates by one).

    Returns
    -------
    initiator : int
    responders : ndarray of int (k,)
    """
    if scheme not in BASELINE_SCHEMES:
        raise InvalidValueError(f"scheme must be one of {BASELINE_SCHEMES}, got {scheme!r}")
    n_anchors = int(n_anchors)
    k = n_anchors - 1 if k is None else int(k)
    if not 1 <= k <= n_anchors - 1:
        raise InvalidValueError(f"k must be in [1, n_anchors - 1 = {n_anchors - 1}], got {k}")
    if not 0 <= initiator < n_anchors:
        raise InvalidValueError(f"initiator must be in [0, {n_anchors - 1}], got {initiator}")
    fixed_init = scheme.startswith("fi")
    init = int(initiator) if fixed_init else int(slot) % n_anchors
    if scheme.endswith("fr"):
        return init, np.delete(np.arange(n_anchors), init)[:k]
    m = int(slot) if fixed_init else int(slot) // n_anchors
    return init, _rr_responders(init, m, n_anchors, k)


def fi_fr(slot: int, n_anchors: int, k: int | None = None, *, initiator: int = 0):
    """Classic TDOA schedule, see :func:`baseline_schedule`."""
    return baseline_schedule("fi_fr", slot, n_anchors, k, initiator=initiator)


def fi_cr(slot: int, n_anchors: int, k: int | None = None, *, initiator: int = 0):
    """Fixed initiator, changing responders, see :func:`baseline_schedule`."""
    return baseline_schedule("fi_cr", slot, n_anchors, k, initiator=initiator)


def ci_fr(slot: int, n_anchors: int, k: int | None = None, *, initiator: int = 0):
    """Changing initiator, fixed responders, see :func:`baseline_schedule`."""
    return baseline_schedule("ci_fr", slot, n_anchors, k, initiator=initiator)


def ci_cr(slot: int, n_anchors: int, k: int | None = None, *, initiator: int = 0):
    """FlexTDOA schedule, see :func:`baseline_schedule`."""
    return baseline_schedule("ci_cr", slot, n_anchors, k, initiator=initiator)


class TdoaBaseline:
    """A P6 scheme as a policy: ``act(obs, info, env) -> action``.

    Uses ``env.unwrapped.slot_index``.  In ``action_mode="schedule"`` the action is the
    full ``[initiator, responders...]``, so FR and CR differ; in ``"initiator"`` mode
    only the initiator is returned and the env's ``responders`` option decides the
    order (so ``fi_fr`` and ``fi_cr`` coincide there).
    """

    def __init__(self, scheme: str, *, initiator: int = 0):
        if scheme not in BASELINE_SCHEMES:
            raise InvalidValueError(f"scheme must be one of {BASELINE_SCHEMES}, got {scheme!r}")
        self.name = scheme
        self.initiator = int(initiator)

    def act(self, obs, info, env):
        e = env.unwrapped
        init, resp = baseline_schedule(
            self.name, e.slot_index, e.n_anchors, e.k, initiator=self.initiator
        )
        if e.action_mode == "schedule":
            return np.concatenate([[init], resp]).astype(np.int64)
        return init

    def __repr__(self) -> str:
        return f"TdoaBaseline({self.name!r}, initiator={self.initiator})"


# --------------------------------------------------------------------------- environment


class TdoaSchedulingEnv(gym.Env):
    """Choose the initiator of each downlink-TDOA time slot (FlexTDOA, P6).

    Description
    -----------
    ``N`` anchors in a P6-like office (:func:`default_anchor_layout`), a tag moving
    at 10 cm/s back and forth on a 1.4 m rail (P6 sec. IV-C) at a random place each
    episode.  Each step is one time slot: the chosen initiator broadcasts, ``K``
    responders answer, the tag forms ``K`` TDOAs (:func:`simulate_tdoa_slots`: clock
    errors uniform in +-crystal ppm per episode, CFO correction P6 eq. 12, noise per
    response index calibrated to P6 Table 2) and solves its position from the TDOAs
    of the last ``window_slots`` slots (P6 AlgMin, eq. 14; start point the anchor
    centroid).  Links from ``obstructed`` anchors to the tag carry an NLOS excess
    path ``delta_m + Exp(delta_spread_m)``; an obstructed initiator biases all the
    TDOAs of its slot by ``-delta`` (thesis sec. 5.2).

    Action Space
    ------------
    ``action_mode="initiator"``: ``Discrete(N)``, the initiator; responders are the
    other anchors, ``responders="rr"`` round robin per initiator (CR) or
    ``"fixed"`` ascending (FR), the first ``K``.
    ``action_mode="schedule"``: ``MultiDiscrete([N] * (K + 1))``, initiator then the
    responder order; entries equal to the initiator or repeated are dropped (fewer
    responses, shorter slot).

    Observation Space
    -----------------
    ``Box(float32, (N * 6 + 3,))``: per anchor (row-major, anchor by anchor) the
    :data:`FEATURES` -- last residual of its response (m), signed mean and RMS
    residual of the last slot it initiated (m), slots since it last initiated and
    since it last responded (capped at ``episode_slots``), distance to the last
    fix (m) -- then :data:`GLOBAL_FEATURES`: last slot duration (ms), energy used
    (mJ), slots left.

    Rewards
    -------
    ``-(3-D position error, m) - lam * (slot energy, mJ)``; the slot energy is the
    tag listening for the whole slot, ``rx_w * t_TS`` (DW1000 mode-14 RX power by
    default: the DW3000 profile publishes none).  A slot whose window cannot be
    solved (or whose fix leaves the anchor box + 2 m) keeps the last fix (its error is scored), ``info["fix_status"]="hold"``.

    Episode End
    -----------
    Never terminates; truncated after ``episode_slots`` slots.

    Arguments
    ---------
    n_anchors : int, default 10
    k : int or None
        Responses per slot, default ``N - 1`` (P6 Table 6).
    obstructed : sequence of int, default (1,)
        Anchors with an obstructed tag link (P6 Fig. 17a: A1).
    delta_m, delta_spread_m : float, default 0.3, 0.3
        NLOS excess path: fixed part and exponential scale, metres.
    lam : float, default 0.0
        Energy weight in the reward, 1/mJ.
    episode_slots : int, default 200
    window_slots : int, default 1
        Slots whose TDOAs enter one fix (1: one fix per slot from its K TDOAs, which
        gives P6-like LOS errors, ~9 cm median for N = 10; N: one CI frame).
    action_mode : {"initiator", "schedule"}
    responders : {"rr", "fixed"}
    cfo_correction : bool, default True
    clock_ppm : float, default 20 (DW3000 crystal)
    rx_power_w : float, default 0.3927 (DW1000 mode 14, thesis Table 3.2)
    anchor_positions_m : array (N, 3) or None
    noise : TdoaNoiseModel or None (:func:`table2_noise_model`)
    render_mode : None
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        n_anchors: int = 10,
        k: int | None = None,
        obstructed=(1,),
        delta_m: float = 0.3,
        delta_spread_m: float = 0.3,
        lam: float = 0.0,
        episode_slots: int = 200,
        window_slots: int = 1,
        action_mode: str = "initiator",
        responders: str = "rr",
        cfo_correction: bool = True,
        clock_ppm: float = 20.0,
        rx_power_w: float = 0.3927,
        anchor_positions_m=None,
        noise: TdoaNoiseModel | None = None,
        render_mode: str | None = None,
    ):
        if anchor_positions_m is None:
            anchors = default_anchor_layout(n_anchors)
        else:
            anchors = np.asarray(anchor_positions_m, dtype=float)
            if anchors.ndim != 2 or anchors.shape != (int(n_anchors), 3):
                raise InvalidValueError(
                    f"anchor_positions_m must have shape (n_anchors, 3) = ({n_anchors}, 3), got {anchors.shape}"
                )
            if int(n_anchors) < 5:
                raise InvalidValueError(f"n_anchors must be >= 5 for 3-D TDOA, got {n_anchors}")
        self.n_anchors = n = int(n_anchors)
        self.k = n - 1 if k is None else int(k)
        if not 1 <= self.k <= n - 1:
            raise InvalidValueError(f"k must be in [1, n_anchors - 1 = {n - 1}], got {k}")
        obst = np.asarray(obstructed, dtype=np.intp).reshape(-1)
        if obst.size and (obst.min() < 0 or obst.max() >= n):
            raise InvalidValueError(
                f"obstructed anchors must be indices in [0, {n - 1}], got {list(obst)}"
            )
        self.obstructed = np.zeros(n, dtype=bool)
        self.obstructed[obst] = True
        for name, val in (("delta_m", delta_m), ("delta_spread_m", delta_spread_m), ("lam", lam)):
            if not (np.isfinite(val) and val >= 0):
                raise InvalidValueError(f"{name} must be a finite number >= 0, got {val}")
        if action_mode not in ("initiator", "schedule"):
            raise InvalidValueError(f"action_mode must be 'initiator' or 'schedule', got {action_mode!r}")
        if responders not in ("rr", "fixed"):
            raise InvalidValueError(
                f"responders must be 'rr' (round robin) or 'fixed', got {responders!r}"
            )
        if int(episode_slots) < 1:
            raise InvalidValueError(f"episode_slots must be >= 1, got {episode_slots}")
        self.window_slots = int(window_slots)
        if self.window_slots < 1:
            raise InvalidValueError(f"window_slots must be >= 1, got {window_slots}")
        if render_mode is not None:
            raise InvalidValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.anchors_m = anchors
        self.delta_m, self.delta_spread_m, self.lam = (
            float(delta_m),
            float(delta_spread_m),
            float(lam),
        )
        self.episode_slots = int(episode_slots)
        self.action_mode, self.responders = action_mode, responders
        self.cfo_correction = bool(cfo_correction)
        self.clock_ppm, self.rx_power_w = float(clock_ppm), float(rx_power_w)
        self.noise = table2_noise_model() if noise is None else noise
        self.render_mode = render_mode
        if action_mode == "initiator":
            self.action_space = spaces.Discrete(n)
        else:
            self.action_space = spaces.MultiDiscrete(np.full(self.k + 1, n))
        n_obs = n * len(FEATURES) + len(GLOBAL_FEATURES)
        # finite bounds (gymnasium's checker and most RL libraries expect them); values are
        # clipped into them, far beyond any physical residual (m), count or duration (ms)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (n_obs,), dtype=np.float32)
        self.slot_index = 0

    # -- episode state ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng, n = self.np_random, self.n_anchors
        ppm = self.clock_ppm * 1e-6
        self._e_tag = float(rng.uniform(-ppm, ppm))
        self._e_anchor = rng.uniform(-ppm, ppm, n)
        lo, hi = self.anchors_m.min(axis=0), self.anchors_m.max(axis=0)
        centre = rng.uniform(lo + [1.5, 1.5, 0.0], hi - [1.5, 1.5, 0.0])
        centre[2] = rng.uniform(0.8, 1.2)
        ang = rng.uniform(0, np.pi)
        self._rail = (centre, np.array([np.cos(ang), np.sin(ang), 0.0]))
        self._rail_phase = float(rng.uniform(0, 2 * 1.4))
        self.slot_index = 0
        self._time_s = 0.0
        self._rr_count = np.zeros(n, dtype=np.int64)
        w, k = self.window_slots, self.k
        self._buf_init = np.zeros((w, k), dtype=np.intp)
        self._buf_resp = np.zeros((w, k), dtype=np.intp)
        self._buf_tdoa = np.zeros((w, k))
        self._buf_valid = np.zeros((w, k), dtype=bool)
        self._fix = self.anchors_m.mean(axis=0)
        self._resp_res = np.zeros(n)
        self._init_mean = np.zeros(n)
        self._init_rms = np.zeros(n)
        self._since_init = np.full(n, float(self.episode_slots))
        self._since_resp = np.full(n, float(self.episode_slots))
        self._energy_mj = 0.0
        self._last_duration_ms = 0.0
        return self._obs(), {
            "true_position_m": self._tag_position(0.0),
            "anchor_positions_m": self.anchors_m.copy(),
        }

    def _tag_position(self, t_s: float) -> np.ndarray:
        centre, direction = self._rail
        s = (self._rail_phase + 0.1 * t_s) % 2.8  # 10 cm/s, back and forth on 1.4 m
        along = np.where(s < 1.4, s, 2.8 - s) - 0.7
        return centre + along * direction

    def _parse_action(self, action) -> tuple[int, np.ndarray]:
        n, k = self.n_anchors, self.k
        if self.action_mode == "initiator":
            # an integer (Python or numpy, or an integral float) in range; not a string, a bool,
            # None or NaN (issue 16: "1" and True used to pass, NaN / None gave numpy errors)
            a = np.asarray(action) if not isinstance(action, (str, bytes, bool, np.bool_)) and action is not None else None
            ok = a is not None and a.ndim == 0 and a.dtype.kind in "iuf"
            if ok:
                v = a.item()
                ok = bool(np.isfinite(v)) and float(v) == int(v) and 0 <= int(v) < n
            if not ok:
                raise InvalidValueError(
                    f"action must be an initiator index, an integer in [0, {n - 1}], got {action!r}"
                    f" ({type(action).__name__})"
                )
            init = int(a.item())
            if self.responders == "fixed":
                resp = np.delete(np.arange(n), init)[:k]
            else:
                resp = _rr_responders(init, int(self._rr_count[init]), n, k)
            return init, resp
        a = np.asarray(action)
        if (
            a.shape != (k + 1,)
            or not np.issubdtype(a.dtype, np.integer)
            or a.min() < 0
            or a.max() >= n
        ):
            raise InvalidValueError(
                f"schedule action must be {k + 1} integers in [0, {n - 1}] "
                f"(initiator, then responders), got {action!r}"
            )
        init = int(a[0])
        cand = a[1:]
        first = np.zeros(k, dtype=bool)
        _, idx = np.unique(cand, return_index=True)
        first[idx] = True
        keep = first & (cand != init)
        resp = np.full(k, -1, dtype=np.intp)
        resp[: keep.sum()] = cand[keep]
        return init, resp

    def step(self, action):
        init, resp = self._parse_action(action)
        n_resp = int((resp >= 0).sum())
        duration_s = float(slot_duration_s(n_resp))
        tag = self._tag_position(self._time_s)
        meas = simulate_tdoa_slots(
            self.anchors_m,
            tag[None, :],
            np.array([init]),
            resp[None, :],
            tag_clock_error=self._e_tag,
            anchor_clock_error=self._e_anchor,
            obstructed=self.obstructed,
            noise=self.noise,
            delta_m=self.delta_m,
            delta_spread_m=self.delta_spread_m,
            cfo_correction=self.cfo_correction,
            rng=self.np_random,
        )
        row = self.slot_index % self.window_slots
        self._buf_init[row] = init
        self._buf_resp[row] = np.where(resp >= 0, resp, 0)
        self._buf_tdoa[row] = np.nan_to_num(meas["tdoa_m"][0])
        self._buf_valid[row] = meas["valid"][0]
        x, ok, _ = tdoa_gauss_newton(
            self.anchors_m,
            self._buf_init.reshape(1, -1),
            self._buf_resp.reshape(1, -1),
            self._buf_tdoa.reshape(1, -1),
            self._buf_valid.reshape(1, -1),
            self.anchors_m.mean(axis=0),
        )
        if ok[0]:
            self._fix = x[0]
            status = "ok"
        else:
            status = "hold"
        # residuals of this slot's TDOAs at the fix
        valid = meas["valid"][0]
        rj = np.where(valid, resp, 0)
        dist = np.linalg.norm(self._fix[None, :] - self.anchors_m, axis=1)
        res = np.where(valid, meas["tdoa_m"][0] - (dist[rj] - dist[init]), 0.0)
        self._since_init += 1
        self._since_resp += 1
        np.minimum(self._since_init, self.episode_slots, out=self._since_init)
        np.minimum(self._since_resp, self.episode_slots, out=self._since_resp)
        self._resp_res[rj[valid]] = res[valid]
        self._since_resp[rj[valid]] = 0
        if n_resp:
            self._init_mean[init] = res[valid].mean()
            self._init_rms[init] = np.sqrt(np.mean(res[valid] ** 2))
        self._since_init[init] = 0
        self._rr_count[init] += 1

        energy_mj = self.rx_power_w * duration_s * 1e3
        self._energy_mj += energy_mj
        self._last_duration_ms = duration_s * 1e3
        self._time_s += duration_s
        self.slot_index += 1
        err = float(np.linalg.norm(self._fix - tag))
        reward = -err - self.lam * energy_mj
        truncated = self.slot_index >= self.episode_slots
        info = {
            "position_error_m": err,
            "slot_duration_ms": duration_s * 1e3,
            "energy_mj": energy_mj,
            "initiator": init,
            "responders": resp[valid].copy(),
            "fix_status": status,
            "true_position_m": tag,
            "estimate_m": self._fix.copy(),
            "anchor_positions_m": self.anchors_m.copy(),
            "tdoa_m": meas["tdoa_m"][0][valid],
            "tdoa_true_m": meas["tdoa_true_m"][0][valid],
            "obstructed": self.obstructed.copy(),
        }
        return self._obs(), float(reward), False, bool(truncated), info

    def _obs(self) -> np.ndarray:
        dist = np.linalg.norm(self._fix[None, :] - self.anchors_m, axis=1)
        per_anchor = np.stack(
            [
                self._resp_res,
                self._init_mean,
                self._init_rms,
                self._since_init,
                self._since_resp,
                dist,
            ],
            axis=1,
        )
        glob = [
            self._last_duration_ms,
            self._energy_mj,
            float(self.episode_slots - self.slot_index),
        ]
        obs = np.concatenate([per_anchor.ravel(), glob])
        return np.clip(np.nan_to_num(obs, nan=0.0), -OBS_BOUND, OBS_BOUND).astype(np.float32)


# ---------------------------------------------------------------- uwbml/sim/tdoa_slots.py at 53ca0ac
def simulate_tdoa_slots(
    anchors_m: np.ndarray,
    tag_m: np.ndarray,
    initiators: np.ndarray,
    responders: np.ndarray,
    *,
    tag_clock_error: float,
    anchor_clock_error: np.ndarray,
    obstructed: np.ndarray,
    noise: TdoaNoiseModel,
    delta_m: float,
    delta_spread_m: float,
    cfo_correction: bool = True,
    rng: RNGLike = None,
) -> dict[str, np.ndarray]:
    """Simulate the tag's TDOA measurements of ``S`` slots, vectorised.

    Timeline of slot s (request sent at true time 0 by initiator i; responder j in
    subslot k with programmed processing time ``D_k`` in its own clock):

    * tag receives the request at ``T_i = (d_Ti + delta_i + n_i) / c``;
    * ``j`` replies after the true time ``Delta T_j = D_k / (1 - e_j)`` (eq. 10: it
      reports ``D_k = (1 - e_j) Delta T_j``); the tag receives it at
      ``T_j = (d_ij + d_Tj + delta_j + n_j) / c + Delta T_j``;
    * the tag measures ``(1 - e_T)(T_j - T_i)`` (eq. 9) and the CFO
      ``e_Tj = 1 - (1 - e_T) / (1 - e_j)`` (eq. 11) with estimation error ``eps``;
    * corrected processing time ``D_k (1 - e_Tj_hat)`` (eq. 12; ``D_k`` without
      correction), TDOA ``c (Delta T_ij - Delta T_j^corr - t_ij)`` (eq. 8).

    ``delta`` is the NLOS excess path of an obstructed tag link,
    ``delta_m + Exponential(delta_spread_m)``, and 0 on LOS links.  All random draws
    are made for every link whatever ``obstructed`` says, so changing the obstruction
    with the same ``rng`` changes only the bias.

    Parameters
    ----------
    anchors_m : ndarray (N, 3)
    tag_m : ndarray (S, 3)
        Tag position in each slot.
    initiators : ndarray of int (S,)
    responders : ndarray of int (S, K)
        Responder order; ``-1`` pads unused subslots.
    tag_clock_error, anchor_clock_error : float, ndarray (N,)
        Additive clock errors ``e_T``, ``e_j`` (dimensionless, 20e-6 = 20 ppm).
    obstructed : ndarray of bool (N,)
        Anchors whose link to the tag is obstructed.
    noise : TdoaNoiseModel
    delta_m, delta_spread_m : float
    cfo_correction : bool
    rng : Generator, int or None

    Returns
    -------
    dict with ``tdoa_m`` (S, K) measured distance differences ``d_Tj - d_Ti`` (NaN on
    padding), ``tdoa_true_m`` (S, K), ``valid`` (S, K) bool, ``nlos_delta_m`` (S, K+1)
    excess path of the request (column 0) and each response.
    """
    rng = as_generator(rng)
    anchors_m = np.asarray(anchors_m, dtype=float)
    tag_m = np.atleast_2d(np.asarray(tag_m, dtype=float))
    init = np.asarray(initiators, dtype=np.intp)
    resp = np.atleast_2d(np.asarray(responders, dtype=np.intp))
    n_slots, k = resp.shape
    valid = resp >= 0
    rj = np.where(valid, resp, 0)
    d_tag = np.linalg.norm(tag_m[:, None, :] - anchors_m[None, :, :], axis=-1)  # (S, N)
    rows = np.arange(n_slots)[:, None]
    d_ti = d_tag[np.arange(n_slots), init]  # (S,)
    d_tj = d_tag[rows, rj]  # (S, K)
    d_ij = np.linalg.norm(anchors_m[init][:, None, :] - anchors_m[rj], axis=-1)  # (S, K)

    # random draws, fixed order and shape whatever the obstruction (see docstring)
    n_ts = rng.standard_normal((n_slots, k + 1)) * noise.timestamp_sigma_m
    eps = noise.cfo_error_mean + noise.cfo_error_sigma * rng.standard_normal((n_slots, k))
    excess = delta_m + rng.exponential(1.0, (n_slots, k + 1)) * delta_spread_m
    obstructed = np.asarray(obstructed, dtype=bool)
    nodes = np.concatenate([init[:, None], rj], axis=1)
    nlos = np.where(obstructed[nodes], excess, 0.0)

    e_t = float(tag_clock_error)
    e_j = np.asarray(anchor_clock_error, dtype=float)[rj]
    d_k = reply_delay_s(np.arange(1, k + 1))[None, :]  # programmed, responder clock
    true_wait = d_k / (1.0 - e_j)  # eq. (10)
    t_i = (d_ti + nlos[:, 0] + n_ts[:, 0]) / C_M_S
    t_j = (d_ij + d_tj + nlos[:, 1:] + n_ts[:, 1:] + noise.timestamp_bias_m) / C_M_S + true_wait
    measured_interval = (1.0 - e_t) * (t_j - t_i[:, None])  # eq. (9)
    if cfo_correction:
        e_tj = 1.0 - (1.0 - e_t) / (1.0 - e_j)  # eq. (11)
        processing = d_k * (1.0 - (e_tj + eps))  # eq. (12) with the estimated CFO
    else:
        processing = np.broadcast_to(d_k, e_j.shape)
    tdoa = C_M_S * (measured_interval - processing) - d_ij  # eq. (8), t_ij = d_ij / c
    return {
        "tdoa_m": np.where(valid, tdoa, np.nan),
        "tdoa_true_m": np.where(valid, d_tj - d_ti[:, None], np.nan),
        "valid": valid,
        "nlos_delta_m": nlos,
    }
