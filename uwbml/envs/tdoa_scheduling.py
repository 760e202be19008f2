"""Downlink-TDOA initiator scheduling (FlexTDOA, P6; thesis ch. 5) as a Gymnasium environment.

One *time slot* (P6 sec. III-D) = one request broadcast by an **initiator** anchor and
``K`` responses by other anchors in a given order.  A passive tag timestamps all
``K + 1`` messages and forms one TDOA per response, always relative to the
initiator (P6 eq. 8).  Which anchor initiates matters most: an obstructed
initiator delays the request at the tag by ``delta`` and so biases *every* TDOA of
its slot by ``-delta`` (thesis sec. 5.2).

The environment only coordinates (issue 17): the slot physics (timing, P6 eq. 20; the
Table 2 noise model; the slot simulator, eqs. 8-12) is :mod:`uwbml.sim.tdoa_slots`, the
solver (eq. 14) :func:`uwbml.localization.tdoa.tdoa_gauss_newton` on the shared solver core,
the P6 Table 6 harness :func:`uwbml.evaluation.tdoa_table6.tdoa_schedule_table`.  The physics
and the solver are re-exported here.  The episode state and the slot step are ``_Slots``,
vectorised over tags (the environment is one row; :class:`uwbml.envs.vector.TdoaSchedulingVecEnv`
steps B); a lone slot is solved by :func:`uwbml.localization.solve.tdoa_fix_one` (the same fix
as ``tdoa_gauss_newton``, bit for bit, without the batch overhead).

Baselines (P6 sec. III-D): :func:`baseline_schedule` for ``fi_fr``, ``fi_cr``,
``ci_fr``, ``ci_cr``; :class:`TdoaBaseline` policy objects.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..errors import InvalidValueError
from ..localization.solve import _row_dot, scalar_tdoa_exact, tdoa_fix_one
from ..localization.tdoa import tdoa_gauss_newton
from ..sim.tdoa_slots import (
    C_M_S,
    TABLE2_TDOA_CM,
    TdoaNoiseModel,
    default_anchor_layout,
    reply_delay_s,
    simulate_tdoa_slots,
    slot_duration_s,
    slot_noise_draws,
    table2_noise_model,
)

__all__ = [
    "BASELINE_SCHEMES",
    "C_M_S",
    "FEATURES",
    "GLOBAL_FEATURES",
    "TABLE2_TDOA_CM",
    "TdoaBaseline",
    "TdoaNoiseModel",
    "TdoaSchedulingEnv",
    "baseline_schedule",
    "ci_cr",
    "ci_fr",
    "default_anchor_layout",
    "fi_cr",
    "fi_fr",
    "reply_delay_s",
    "simulate_tdoa_slots",
    "slot_duration_s",
    "table2_noise_model",
    "tdoa_gauss_newton",
]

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
        self._slots = _Slots(self, 1)

    # -- episode state ------------------------------------------------------------------
    @property
    def slot_index(self) -> int:
        """Slots stepped in this episode (0 after ``reset``)."""
        return int(self._slots.slot_index[0])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        info = self._slots.reset_row(0, self.np_random)
        return self._slots.observation(np.zeros(1, dtype=np.intp))[0], info

    @property
    def _e_tag(self) -> float:
        """The episode's tag clock error (dimensionless; :func:`uwbml.evaluation.tdoa_table6` reads it)."""
        return float(self._slots.e_tag[0])

    @property
    def _e_anchor(self) -> np.ndarray:
        """The episode's anchor clock errors, (N,)."""
        return self._slots.e_anchor[0]

    def _tag_position(self, t_s: float) -> np.ndarray:
        return self._slots.tag_position(np.zeros(1, dtype=np.intp), np.array([t_s]))[0]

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
                resp = _rr_responders(init, int(self._slots.rr_count[0, init]), n, k)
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
        rows = np.zeros(1, dtype=np.intp)
        out = self._slots.step(rows, np.array([init]), resp[None, :], [self.np_random])
        return out["obs"][0], float(out["reward"][0]), False, bool(out["truncated"][0]), self._slots.info(out, 0)


_FMAX = np.finfo(float).max


def _nan_to_num(x: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(x)`` (NaN -> 0, +-inf -> +-max float) in three ufunc calls instead of ten."""
    return np.clip(np.where(np.isnan(x), 0.0, x), -_FMAX, _FMAX)


class _Slots:
    """The state of ``B`` TdoaScheduling episodes and their slot step, vectorised over them.

    :class:`TdoaSchedulingEnv` is ``B = 1``; :class:`uwbml.envs.vector.TdoaSchedulingVecEnv`
    steps ``B`` tags at once.  Every per-row operation is the one the environment always did
    on its own arrays (elementwise, or the same reduction over the same elements), so a row
    gives what a lone environment with that generator gives, bit for bit.
    """

    def __init__(self, env: TdoaSchedulingEnv, n_rows: int):
        self.env = env  # the configuration; its own episode is row 0 of its own _Slots
        n, k, w = env.n_anchors, env.k, env.window_slots
        b = int(n_rows)
        self.e_tag = np.zeros(b)
        self.e_anchor = np.zeros((b, n))
        self.centre = np.zeros((b, 3))
        self.direction = np.zeros((b, 3))
        self.phase = np.zeros(b)
        self.slot_index = np.zeros(b, dtype=np.int64)
        self.time_s = np.zeros(b)
        self.rr_count = np.zeros((b, n), dtype=np.int64)
        self.buf_init = np.zeros((b, w, k), dtype=np.intp)
        self.buf_resp = np.zeros((b, w, k), dtype=np.intp)
        self.buf_tdoa = np.zeros((b, w, k))
        self.buf_valid = np.zeros((b, w, k), dtype=bool)
        self.fix = np.zeros((b, 3))
        self.resp_res = np.zeros((b, n))
        self.init_mean = np.zeros((b, n))
        self.init_rms = np.zeros((b, n))
        self.since_init = np.zeros((b, n))
        self.since_resp = np.zeros((b, n))
        self.energy_mj = np.zeros(b)
        self.last_duration_ms = np.zeros(b)
        self.centroid = env.anchors_m.mean(axis=0)
        self.box = (env.anchors_m.min(axis=0), env.anchors_m.max(axis=0))
        self.durations_s = slot_duration_s(np.arange(k + 1))  # by number of responses
        self.fast_fix = b == 1 and scalar_tdoa_exact()

    def reset_row(self, b: int, rng: np.random.Generator) -> dict:
        """Start row ``b``'s episode from ``rng`` (the draws of the environment's ``reset``)."""
        env, n = self.env, self.env.n_anchors
        ppm = env.clock_ppm * 1e-6
        self.e_tag[b] = float(rng.uniform(-ppm, ppm))
        self.e_anchor[b] = rng.uniform(-ppm, ppm, n)
        lo, hi = self.box
        centre = rng.uniform(lo + [1.5, 1.5, 0.0], hi - [1.5, 1.5, 0.0])
        centre[2] = rng.uniform(0.8, 1.2)
        ang = rng.uniform(0, np.pi)
        self.centre[b] = centre
        self.direction[b] = np.array([np.cos(ang), np.sin(ang), 0.0])
        self.phase[b] = float(rng.uniform(0, 2 * 1.4))
        self.slot_index[b] = 0
        self.time_s[b] = 0.0
        self.rr_count[b] = 0
        self.buf_init[b] = 0
        self.buf_resp[b] = 0
        self.buf_tdoa[b] = 0.0
        self.buf_valid[b] = False
        self.fix[b] = self.centroid
        self.resp_res[b] = 0.0
        self.init_mean[b] = 0.0
        self.init_rms[b] = 0.0
        self.since_init[b] = float(env.episode_slots)
        self.since_resp[b] = float(env.episode_slots)
        self.energy_mj[b] = 0.0
        self.last_duration_ms[b] = 0.0
        rows = np.array([b])
        return {
            "true_position_m": self.tag_position(rows, self.time_s[rows])[0],
            "anchor_positions_m": env.anchors_m.copy(),
        }

    def tag_position(self, rows: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """True tag positions (R, 3) at times ``t_s`` (R,): 10 cm/s back and forth on 1.4 m."""
        s = (self.phase[rows] + 0.1 * t_s) % 2.8
        along = np.where(s < 1.4, s, 2.8 - s) - 0.7
        return self.centre[rows] + along[:, None] * self.direction[rows]

    def step(self, rows: np.ndarray, init: np.ndarray, resp: np.ndarray, rngs) -> dict:
        """One slot of the rows ``rows`` (R,): initiators (R,), responders (R, K) (-1 = none)."""
        env = self.env
        anchors = env.anchors_m
        n_rows, k = resp.shape
        r_idx = np.arange(n_rows)
        n_resp = np.count_nonzero(resp >= 0, axis=1)
        duration_s = self.durations_s[n_resp]
        tag = self.tag_position(rows, self.time_s[rows])
        draws = [slot_noise_draws(g, 1, k) for g in rngs]  # each tag's own generator, in its order
        meas = simulate_tdoa_slots(
            anchors,
            tag,
            init,
            resp,
            tag_clock_error=self.e_tag[rows] if n_rows > 1 else float(self.e_tag[rows[0]]),
            anchor_clock_error=self.e_anchor[rows] if n_rows > 1 else self.e_anchor[rows[0]],
            obstructed=env.obstructed,
            noise=env.noise,
            delta_m=env.delta_m,
            delta_spread_m=env.delta_spread_m,
            cfo_correction=env.cfo_correction,
            draws=tuple(np.concatenate(z) for z in zip(*draws, strict=True)),
        )
        valid, tdoa = meas["valid"], meas["tdoa_m"]
        slot = self.slot_index[rows] % env.window_slots
        self.buf_init[rows, slot] = init[:, None]
        self.buf_resp[rows, slot] = np.where(resp >= 0, resp, 0)
        self.buf_tdoa[rows, slot] = _nan_to_num(tdoa)
        self.buf_valid[rows, slot] = valid
        bi, br = self.buf_init[rows].reshape(n_rows, -1), self.buf_resp[rows].reshape(n_rows, -1)
        bt, bv = self.buf_tdoa[rows].reshape(n_rows, -1), self.buf_valid[rows].reshape(n_rows, -1)
        if self.fast_fix:
            x = tdoa_fix_one(anchors, bi[0], br[0], bt[0], bv[0], self.centroid)
            ok = np.array([x is not None])
            if x is not None:
                self.fix[rows[0]] = x
        else:
            x, ok, _ = tdoa_gauss_newton(anchors, bi, br, bt, bv, self.centroid)
            self.fix[rows[ok]] = x[ok]
        fix = self.fix[rows]
        # residuals of this slot's TDOAs at the fix
        rj = np.where(valid, resp, 0)
        dist = np.linalg.norm(fix[:, None, :] - anchors, axis=2)
        res = np.where(valid, tdoa - (dist[r_idx[:, None], rj] - dist[r_idx, init][:, None]), 0.0)
        since_init = np.minimum(self.since_init[rows] + 1, env.episode_slots)
        since_resp = np.minimum(self.since_resp[rows] + 1, env.episode_slots)
        vr, vc = np.nonzero(valid)
        resp_res = self.resp_res[rows]
        resp_res[vr, rj[vr, vc]] = res[vr, vc]
        since_resp[vr, rj[vr, vc]] = 0
        init_mean, init_rms = self.init_mean[rows], self.init_rms[rows]
        # the valid responses are a prefix of each row: per count, the mean over exactly them
        for m in np.unique(n_resp[n_resp > 0]).tolist():
            g = np.flatnonzero(n_resp == m)
            init_mean[g, init[g]] = np.add.reduce(res[g, :m], axis=1) / m
            init_rms[g, init[g]] = np.sqrt(np.add.reduce(res[g, :m] ** 2, axis=1) / m)
        since_init[r_idx, init] = 0
        self.resp_res[rows], self.init_mean[rows], self.init_rms[rows] = resp_res, init_mean, init_rms
        self.since_init[rows], self.since_resp[rows] = since_init, since_resp
        self.rr_count[rows, init] += 1
        energy_mj = env.rx_power_w * duration_s * 1e3
        self.energy_mj[rows] += energy_mj
        self.last_duration_ms[rows] = duration_s * 1e3
        self.time_s[rows] += duration_s
        self.slot_index[rows] += 1
        err = np.sqrt(_row_dot(fix - tag))
        return {
            "rows": rows,
            "obs": self.observation(rows, dist),
            "reward": -err - env.lam * energy_mj,
            "truncated": self.slot_index[rows] >= env.episode_slots,
            "position_error_m": err,
            "slot_duration_ms": duration_s * 1e3,
            "energy_mj": energy_mj,
            "initiator": init,
            "responders": resp,
            "valid": valid,
            "fix_ok": ok,
            "true_position_m": tag,
            "estimate_m": fix,
            "tdoa_m": tdoa,
            "tdoa_true_m": meas["tdoa_true_m"],
        }

    def info(self, out: dict, i: int) -> dict:
        """The environment's ``info`` of row ``i`` of a :meth:`step` result."""
        valid = out["valid"][i]
        return {
            "position_error_m": float(out["position_error_m"][i]),
            "slot_duration_ms": float(out["slot_duration_ms"][i]),
            "energy_mj": float(out["energy_mj"][i]),
            "initiator": int(out["initiator"][i]),
            "responders": out["responders"][i][valid],
            "fix_status": "ok" if out["fix_ok"][i] else "hold",
            "true_position_m": out["true_position_m"][i].copy(),
            "estimate_m": out["estimate_m"][i].copy(),
            "anchor_positions_m": self.env.anchors_m.copy(),
            "tdoa_m": out["tdoa_m"][i][valid],
            "tdoa_true_m": out["tdoa_true_m"][i][valid],
            "obstructed": self.env.obstructed.copy(),
        }

    def observation(self, rows: np.ndarray, dist: np.ndarray | None = None) -> np.ndarray:
        """Observations (R, N * 6 + 3) of the rows (``dist``: their distances to the fix, if known)."""
        env = self.env
        if dist is None:
            dist = np.linalg.norm(self.fix[rows][:, None, :] - env.anchors_m, axis=2)
        per_anchor = np.stack(
            [
                self.resp_res[rows],
                self.init_mean[rows],
                self.init_rms[rows],
                self.since_init[rows],
                self.since_resp[rows],
                dist,
            ],
            axis=2,
        )
        glob = np.stack(
            [self.last_duration_ms[rows], self.energy_mj[rows], (env.episode_slots - self.slot_index[rows]).astype(float)],
            axis=1,
        )
        obs = np.concatenate([per_anchor.reshape(len(rows), -1), glob], axis=1)
        # nan_to_num(nan=0) then clip: +-inf went to +-max float, then to the bound
        return np.clip(np.where(np.isnan(obs), 0.0, obs), -OBS_BOUND, OBS_BOUND).astype(np.float32)
