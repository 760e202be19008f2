"""``uwbml/AnchorSelection-v0``: choose which anchors a tag ranges with, epoch by epoch.

Description
-----------
A tag walks through a random multi-room building (:mod:`uwbml.envs.floorplan`:
concrete and drywall walls with doorways, 8-16 anchors on the room walls, people
walking around and the person carrying the tag, whose bodies shadow the links
they stand in).  Each step is one localisation epoch: the agent picks the
anchors to range with (SS-TWR, one exchange per anchor, paid in energy), the
tag localises itself in 3-D with the ranges it got (:func:`uwbml.localization.localize`:
closed-form start + regularised Gauss-Newton, P4 eqs. (4)-(5)) and the reward
trades the position error against the energy spent.

Every epoch *all* anchors are measured internally, so any subset can be scored
in hindsight for the epoch about to be localised (:meth:`AnchorSelectionEnv.evaluate_subsets`,
batched over subsets); the action only decides which measurements are used
and paid for, and only those reach the observation.  The per-step state and the epoch are
``_Epochs``, vectorised over tags: the environment is one row,
:class:`uwbml.envs.vector.AnchorSelectionVecEnv` steps B at once.

Measurements (``mode``):

* ``"empirical"`` (fast): the range error of each link is drawn from the
  distribution fitted to measurements in its condition (P2 TABLE VII,
  :func:`uwbml.sim.empirical.draw_range_errors`); received and first-path
  power follow a simple link budget: Friis at the device's centre frequency
  and transmit power, each crossed obstruction attenuating the first path by
  its material's ``direct_attenuation_db`` (``configs/obstacles/materials.yaml``,
  drawn with its spread) down to at most :data:`FP_ATTENUATION_CAP_DB` below
  the free-space level (diffracted paths around the obstruction bound how weak
  the first detected path gets -- a modelling choice), plus diffuse multipath
  of Rician K-factor :data:`MULTIPATH_K0_DB` at 1 m decaying with exponent
  :data:`MULTIPATH_EXPONENT` (:func:`uwbml.channel.pathloss.multipath_to_direct_ratio_db`),
  and 1 dB reporting noise.  By default errors are independent between
  epochs; with ``error_correlation_m`` they are correlated along the tag's
  path (:func:`uwbml.sim.empirical.draw_correlated_range_errors`: Gaussian
  copula, per link an AR(1) latent with ``rho_t = exp(-|x_t - x_{t-1}| /
  error_correlation_m)``, ``x`` the tag's true position, each condition's
  error distribution kept exactly).  The whole episode's measurements are
  drawn at ``reset``.
* ``"cir"`` (slow, realistic): each epoch's links go through
  :func:`uwbml.sim.simulator.simulate_links` (channel -> CIR -> leading-edge
  TOA); the powers are the chip's diagnostics (the simulator's physical
  received power for chips that report none, e.g. ``3db``).  A link the chip
  loses gives no range that epoch (it is still paid for).

NLOS probability feature: with a ``predictor`` (``mode="cir"`` only: it reads
CIRs) ``predictor.correct(rows)["pred_nlos_prob"]``; otherwise the proxy
:func:`nlos_proxy`, computed only from what a real tag has -- the gap between
received and first-path power (large under NLOS: the direct path is
attenuated, the multipath is not) and the anchor's residual in the epoch's fix.
The ground truth never enters the observation (it is in ``info["los"]``).

Action Space
------------
``MultiBinary(N)``: 1 = range with anchor i this epoch.  With ``k`` set the
epoch uses exactly ``k`` anchors: :meth:`AnchorSelectionEnv.project_action`
keeps the selected anchors, drops the surplus and fills up to ``k`` by
preference for (1) selected, (2) lower NLOS-probability feature, (3) lower
index; ``info["ranged"]`` is the selection actually used and
``info["action_repaired"]`` tells whether it differs from the action.
``info["action_mask"]`` (int8, (N,)) marks the anchors that may be chosen (all
of them: every anchor can always be ranged; mask-aware agents may use it with
the K constraint).

Observation Space
-----------------
``Box(float32)`` of shape ``(N * F + 2,)``: the anchor-major block of ``F =
len(FEATURES)`` features per anchor (``obs[i * F + j]`` is feature ``j`` of
anchor ``i``), then the energy used so far (mJ) and, with an
``energy_budget_mj``, the budget left (mJ), else the steps left.  Per anchor
(:attr:`AnchorSelectionEnv.FEATURES`): last measured range (m), its age
(steps since it was measured; 0 = this epoch), residual of the anchor in the
last fix that used it (m, P4 eq. (6)), NLOS probability, received and
first-path power of the last measurement (dBm), distance from the anchor to
the last fix (m) and the anchor's offset from the last fix (dx, dy, dz, m).
Values are clipped into the space's bounds.  ``reset`` starts with one
acquisition epoch using every anchor (not charged), so the first observation
is informative.

Rewards
-------
``-(3-D position error, m) - lam * (energy of the epoch's exchanges, mJ)``,
the energy being ``n_ranged`` times the device's SS-TWR initiator energy
(:meth:`uwbml.devices.DeviceProfile.energy_per_exchange_j`: DW1000 ~0.18 mJ,
3db ~0.025 mJ).  An epoch without a fix (fewer than D + 1 = 4 anchors with a
range, or a degenerate geometry) keeps the last fix as its estimate and is
scored by its error; ``info["fix_status"]`` says why
(:data:`uwbml.localization.STATUS`).

Episode End
-----------
Truncated after ``episode_steps`` steps; terminated when ``energy_budget_mj``
is given and the energy used exceeds it.

Arguments
---------
See :class:`AnchorSelectionEnv`.  ``reset(seed=..., options=...)`` options:
``floor_plan_seed`` (int: that building for this episode), ``oracle`` (bool:
add ``info["oracle_subset"]``, the best subset in hindsight of every epoch,
N <= 12).
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..devices import DeviceProfile, get_device
from ..errors import InvalidTypeError, InvalidValueError
from ..features.nlos_proxy import nlos_proxy
from ..localization import DEGENERATE_RTOL, localize
from ..localization.solve import P4, _row_dot, solve_ranges_one, solve_ranges_rows
from ..localization.subsets import anchor_subsets
from ..models.ood import OutOfDistributionWarning
from ..models.predictor import Predictor
from ..rng import as_generator
from ..sim.empirical import (
    FP_ATTENUATION_CAP_DB,
    MULTIPATH_EXPONENT,
    MULTIPATH_K0_DB,
    draw_correlated_range_errors,
    draw_range_errors,
    empirical_link_powers,
)
from .floorplan import (
    FLOOR_PLAN_SEEDS,
    FloorPlan,
    carrier_positions,
    floor_plan_from_seed,
    link_obstructions,
    walk,
)

__all__ = [
    "AnchorSelectionEnv",
    "FEATURES",
    "FP_ATTENUATION_CAP_DB",
    "MULTIPATH_K0_DB",
    "MULTIPATH_EXPONENT",
    "nlos_proxy",
]

#: Per-anchor features, in observation order.
FEATURES: tuple[str, ...] = (
    "range_m",
    "age_steps",
    "residual_m",
    "nlos_prob",
    "rx_power_dbm",
    "fp_power_dbm",
    "dist_to_fix_m",
    "dx_to_fix_m",
    "dy_to_fix_m",
    "dz_to_fix_m",
)
_F = {name: i for i, name in enumerate(FEATURES)}
_LOW = np.array([0.0, 0.0, -50.0, 0.0, -160.0, -160.0, 0.0, -100.0, -100.0, -100.0])
_HIGH = np.array([100.0, np.nan, 50.0, 1.0, 0.0, 0.0, 100.0, 100.0, 100.0, 100.0])  # age: episode_steps


_DIM = 3  # the environment localises in 3-D (P4 settings: uwbml.localization.solve.P4)
_MAX_ORACLE_ANCHORS = 12


def _fix_single(anchors: np.ndarray, ranges: np.ndarray, used: np.ndarray, x_r: np.ndarray, n_nan: int):
    """One epoch of :func:`uwbml.localization.gauss_newton`: the mask's status, then
    :func:`uwbml.localization.solve.solve_ranges_one` (P4 defaults) on the used anchors."""
    n = int(used.sum())
    if n < _DIM + 1:
        return None, ("nan_range" if n + n_nan >= _DIM + 1 else "too_few_anchors")
    return solve_ranges_one(anchors[used], ranges[used], x_r, settings=P4, degenerate_rtol=DEGENERATE_RTOL)


class AnchorSelectionEnv(gym.Env):
    """Adaptive anchor selection for UWB TWR localisation (see the module docstring).

    Parameters
    ----------
    n_anchors : int, default 12
        Anchors in the building, 4 to 16 (the issue's range is 8-16).
    device : str or DeviceProfile, default "dw1000"
        Any device whose profile has TX/RX power (energy per exchange): ``dw1000``, ``3db``.
    mode : {"empirical", "cir"}
        Measurement model (module docstring).
    k : int, optional
        Exactly-K: every epoch ranges with exactly ``k`` anchors (1..N).
    lam : float, default 0.05
        Energy weight in the reward, per mJ (>= 0).
    episode_steps : int, default 200
    floor_plan : "random", "train", "eval", int or FloorPlan
        ``"random"`` = ``"train"``: a new building every episode, its seed drawn
        from ``FLOOR_PLAN_SEEDS["train"]``; ``"eval"``: from the disjoint
        evaluation range; an int: that building every episode; a FloorPlan: that one.
    predictor : uwbml.models.predictor.Predictor, optional
        NLOS probability source (``mode="cir"`` only).
    energy_budget_mj : float, optional
        Episode energy budget; exceeding it terminates the episode.
    render_mode : None or "ansi"
    n_rooms : int, optional
        Rooms per building (default: drawn, 2-6).
    n_people : (int, int), default (1, 4)
        People walking around, drawn uniformly in ``[low, high]`` per episode.
    carrier_body : bool, default True
        Model the body of the person carrying the tag (0.3 m behind it).
    rate_hz : float, default 10
        Epoch rate.
    tag_height_m : float, default 1.1
    empirical_family : {"burr", "lognormal"}
        P2 TABLE VII family for the NLOS conditions in empirical mode.
    error_correlation_m : float, optional
        Empirical mode only: decorrelation distance (m, > 0, ``inf`` allowed) of
        each link's range error along the tag's path.  ``None`` (default): errors
        independent between epochs (the original behaviour, same random stream).
        Otherwise the error of link ``n`` at epoch ``t`` is ``F_c^{-1}(Phi(z_tn))``,
        ``F_c`` the fitted CDF of the link's condition at ``t``, with the latent
        ``z_tn = rho_t z_(t-1)n + sqrt(1 - rho_t^2) e_tn``, ``e`` iid ``N(0, 1)``,
        ``rho_t = exp(-|x_t - x_(t-1)| / error_correlation_m)`` (Gudmundson's
        exponential model of shadowing correlation in distance): the marginal
        of every link and epoch is exactly the condition's distribution, and the
        latent goes on through a change of condition.  A distance rather than a
        per-epoch coefficient because the NLOS error is set by the geometry (which
        obstacle, at which angle, which reflection is detected first), so its
        correlation depends on how far the tag moved, not on ``rate_hz`` or the
        walking speed.  E.g. 1 m at 10 Hz and the walk's 0.6-1.4 m/s: ``rho``
        about 0.87-0.94 per epoch.
    error_white_share : float, default 0
        With ``error_correlation_m``: share ``w`` in [0, 1) of each epoch's latent
        variance drawn afresh every epoch (receiver noise, fast multipath), so the
        correlation between epochs is ``(1 - w) exp(-path / error_correlation_m)``.
        Measured on moving-tag data (Hanyang 2025 dynamic, median of six runs:
        ``error_correlation_m`` 3.7 m, ``w`` 0.27; ``python
        experiments/measure_error_correlation.py``, ``configs/fitted/error_correlation.yaml``).

    Examples
    --------
    >>> env = AnchorSelectionEnv(n_anchors=8, episode_steps=5)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, sorted(info)[:3]
    ((82,), ['action_mask', 'action_repaired', 'anchor_positions_m'])
    >>> obs, reward, terminated, truncated, info = env.step(np.ones(8, dtype=np.int8))
    >>> info["n_ranged"], info["fix_status"]
    (8, 'ok')
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 10}
    FEATURES = FEATURES

    def __init__(
        self,
        n_anchors: int = 12,
        device: str | DeviceProfile = "dw1000",
        mode: str = "empirical",
        k: int | None = None,
        lam: float = 0.05,
        episode_steps: int = 200,
        floor_plan: str | int | FloorPlan = "random",
        predictor: Any = None,
        energy_budget_mj: float | None = None,
        render_mode: str | None = None,
        *,
        n_rooms: int | None = None,
        n_people: tuple[int, int] = (1, 4),
        carrier_body: bool = True,
        rate_hz: float = 10.0,
        tag_height_m: float = 1.1,
        empirical_family: str = "burr",
        error_correlation_m: float | None = None,
        error_white_share: float = 0.0,
    ) -> None:
        if isinstance(n_anchors, bool) or int(n_anchors) != n_anchors or not 4 <= n_anchors <= 16:
            raise InvalidValueError(f"n_anchors must be an integer in 4..16 (the issue uses 8-16), got {n_anchors!r}")
        self.n_anchors = int(n_anchors)
        self.device = get_device(device)
        try:
            self.energy_per_anchor_mj = self.device.energy_per_exchange_j("ss_twr") * 1e3
        except ValueError as exc:
            raise InvalidValueError(
                f"device {self.device.id!r} cannot be used: {exc}; pick a device with published "
                "TX/RX power (dw1000, 3db)"
            ) from exc
        if mode not in ("empirical", "cir"):
            raise InvalidValueError(f"mode must be 'empirical' (fast) or 'cir' (simulated CIRs), got {mode!r}")
        self.mode = mode
        if k is not None and (isinstance(k, bool) or int(k) != k or not 1 <= k <= self.n_anchors):
            raise InvalidValueError(f"k must be None or an integer in 1..n_anchors={self.n_anchors}, got {k!r}")
        self.k = None if k is None else int(k)
        if not (np.isfinite(lam) and lam >= 0):
            raise InvalidValueError(f"lam must be a finite number >= 0 (reward weight per mJ), got {lam!r}")
        self.lam = float(lam)
        if isinstance(episode_steps, bool) or int(episode_steps) != episode_steps or episode_steps < 1:
            raise InvalidValueError(f"episode_steps must be a positive integer, got {episode_steps!r}")
        self.episode_steps = int(episode_steps)
        if not (
            isinstance(floor_plan, FloorPlan)
            or floor_plan in ("random", "train", "eval")
            or (isinstance(floor_plan, (int, np.integer)) and not isinstance(floor_plan, bool))
        ):
            raise InvalidValueError(
                f"floor_plan must be 'random', 'train', 'eval', an int seed or a FloorPlan, got {floor_plan!r}"
            )
        if isinstance(floor_plan, FloorPlan) and floor_plan.n_anchors != self.n_anchors:
            raise InvalidValueError(
                f"floor_plan has {floor_plan.n_anchors} anchors but n_anchors={self.n_anchors}; make them agree"
            )
        self.floor_plan = floor_plan
        if predictor is not None:
            if mode != "cir":
                raise InvalidValueError(
                    "predictor needs CIRs: use mode='cir' with a predictor (empirical mode uses the NLOS proxy)"
                )
            if not hasattr(predictor, "correct"):
                raise InvalidTypeError(f"predictor must be a uwbml Predictor (with .correct), got {type(predictor).__name__}")
        self.predictor = predictor
        if energy_budget_mj is not None and not (np.isfinite(energy_budget_mj) and energy_budget_mj > 0):
            raise InvalidValueError(f"energy_budget_mj must be None or a positive number of mJ, got {energy_budget_mj!r}")
        self.energy_budget_mj = None if energy_budget_mj is None else float(energy_budget_mj)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        lo, hi = (int(v) for v in n_people)
        if not 0 <= lo <= hi <= 20:
            raise InvalidValueError(f"n_people must be (low, high) with 0 <= low <= high <= 20, got {n_people!r}")
        self.n_people = (lo, hi)
        self.n_rooms = n_rooms
        self.carrier_body = bool(carrier_body)
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise InvalidValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.tag_height_m = float(tag_height_m)
        if empirical_family not in ("burr", "lognormal"):
            raise InvalidValueError(f"empirical_family must be 'burr' or 'lognormal', got {empirical_family!r}")
        self.empirical_family = empirical_family
        if error_correlation_m is not None:
            if mode != "empirical":
                raise InvalidValueError("error_correlation_m applies to mode='empirical' only (cir mode simulates each epoch)")
            if isinstance(error_correlation_m, bool) or not (
                isinstance(error_correlation_m, (int, float, np.integer, np.floating))
                and error_correlation_m > 0
            ):
                raise InvalidValueError(
                    f"error_correlation_m must be None or a decorrelation distance > 0 m (inf allowed), "
                    f"got {error_correlation_m!r}"
                )
            error_correlation_m = float(error_correlation_m)
        self.error_correlation_m = error_correlation_m
        if isinstance(error_white_share, bool) or not (
            isinstance(error_white_share, (int, float, np.integer, np.floating)) and 0.0 <= error_white_share < 1.0
        ):
            raise InvalidValueError(f"error_white_share must be a share in [0, 1), got {error_white_share!r}")
        if error_white_share > 0.0 and error_correlation_m is None:
            raise InvalidValueError("error_white_share needs error_correlation_m (with independent errors every epoch is white)")
        self.error_white_share = float(error_white_share)
        self.min_anchors = _DIM + 1

        n = self.n_anchors
        high = _HIGH.copy()
        high[_F["age_steps"]] = self.episode_steps + 1
        e_max = self.energy_per_anchor_mj * n * self.episode_steps
        g_low = np.array([0.0, 0.0])
        g_high = np.array([e_max, self.energy_budget_mj if self.energy_budget_mj else self.episode_steps])
        self.observation_space = spaces.Box(
            low=np.concatenate([np.tile(_LOW, n), g_low]).astype(np.float32),
            high=np.concatenate([np.tile(high, n), g_high]).astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.MultiBinary(n)
        self._obs_low = self.observation_space.low.astype(float)
        self._obs_high = self.observation_space.high.astype(float)
        self._plan: FloorPlan | None = None
        self._state = _Epochs(self, 1)
        self._t = -1  # epoch the next step localises; -1 before reset

    # ------------------------------------------------------------------ episode set-up
    @property
    def plan(self) -> FloorPlan:
        """The current episode's floor plan."""
        self._require_reset()
        return self._plan

    @property
    def anchor_positions_m(self) -> np.ndarray:
        """Anchor positions of the current episode, (N, 3), metres."""
        return self.plan.anchor_positions_m

    def _require_reset(self) -> None:
        if self._plan is None:
            raise RuntimeError("call reset() before using the environment")

    def _plan_for_episode(self, options: dict) -> FloorPlan:
        seed = options.get("floor_plan_seed")
        if seed is None:
            if isinstance(self.floor_plan, FloorPlan):
                return self.floor_plan
            if isinstance(self.floor_plan, (int, np.integer)):
                seed = int(self.floor_plan)
            else:
                lo, hi = FLOOR_PLAN_SEEDS["eval" if self.floor_plan == "eval" else "train"]
                seed = int(self.np_random.integers(lo, hi))
        elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InvalidValueError(f"options['floor_plan_seed'] must be a non-negative int, got {seed!r}")
        if self._plan is not None and self._plan.seed == int(seed) and self._plan.n_anchors == self.n_anchors:
            return self._plan
        return floor_plan_from_seed(int(seed), self.n_anchors, self.n_rooms)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"floor_plan_seed", "oracle"}
        if unknown:
            raise InvalidValueError(f"unknown reset options {sorted(unknown)}; known: 'floor_plan_seed', 'oracle'")
        self._oracle = bool(options.get("oracle", False))
        if self._oracle and self.n_anchors > _MAX_ORACLE_ANCHORS:
            raise InvalidValueError(f"options['oracle'] enumerates subsets: needs n_anchors <= {_MAX_ORACLE_ANCHORS}")
        rng = self.np_random
        plan = self._plan_for_episode(options)
        self._plan = plan
        n_t = self.episode_steps + 1  # epoch 0 is the acquisition epoch of reset
        tag_xy = walk(plan, rng, n_t, rate_hz=self.rate_hz)
        n_people = int(rng.integers(self.n_people[0], self.n_people[1] + 1))
        people = [walk(plan, rng, n_t, rate_hz=self.rate_hz, speed_m_s=(0.4, 1.2)) for _ in range(n_people)]
        if self.carrier_body:
            people.append(carrier_positions(tag_xy))
        people_xy = np.stack(people, axis=1) if people else np.zeros((n_t, 0, 2))
        self._true = np.column_stack([tag_xy, np.full(n_t, self.tag_height_m)])
        self._people_xy = people_xy
        self._geom = link_obstructions(plan, self._true, people_xy)
        self._x_r = np.median(plan.anchor_positions_m, axis=0)  # localize's default prior location
        if self.mode == "empirical":
            self._draw_empirical(rng)
        else:
            self._epoch_seeds = rng.integers(0, 2**63 - 1, size=n_t)
            self._cir_cache: dict[int, tuple] = {}

        self._los = self._geom.los
        self._state.start_episode(0, self)
        info = self._epoch(np.ones(self.n_anchors, dtype=bool), charge=False)
        info["action_repaired"] = False
        return self._observation(), info

    def _draw_empirical(self, rng: np.random.Generator) -> None:
        """All measurements of the episode: ranges and powers, (T+1, N) each."""

        g = self._geom
        d = g.true_distance_m
        if self.error_correlation_m is None:
            err = draw_range_errors(g.condition.ravel(), rng, family=self.empirical_family).reshape(d.shape)
        else:
            err = draw_correlated_range_errors(
                g.condition, self.error_rho(), rng, family=self.empirical_family, white_share=self.error_white_share
            )
        self._ranges = np.maximum(d + err, 0.0)
        self._finite = np.isfinite(self._ranges)
        self._rx, self._fp = empirical_link_powers(
            d, g.wall_crossed, g.human_crossed, self._plan.wall_material, self.device, rng
        )

    def error_rho(self) -> np.ndarray:
        """Per-epoch latent correlation of the episode's range errors, (T + 1,) (``rho[0]`` unused).

        ``exp(-|x_t - x_(t-1)| / error_correlation_m)``, ``x`` the tag's true
        position; zeros when ``error_correlation_m`` is None (independent errors).
        """
        self._require_reset()
        rho = np.zeros(len(self._true))
        if self.error_correlation_m is not None:
            step = np.linalg.norm(np.diff(self._true, axis=0), axis=1)
            rho[1:] = np.exp(-step / self.error_correlation_m)
        return rho

    # ------------------------------------------------------------------ measurements
    def _measurement(self, t: int):
        """Ranges, rx power, fp power (N,) and the predictor's NLOS probability (or None)."""
        if self.mode == "empirical":
            return self._ranges[t], self._rx[t], self._fp[t], None
        if t not in self._cir_cache:
            self._cir_cache = {t: self._simulate_cir(t)}  # only the pending epoch is kept
        return self._cir_cache[t]

    def _simulate_cir(self, t: int):
        import pandas as pd

        from ..sim.config import SimulationConfig
        from ..sim.links import LinkBatch
        from ..sim.simulator import simulate_links

        n = self.n_anchors
        links = LinkBatch.from_positions(
            self._plan.anchor_positions_m,
            self._true[t],
            condition=self._geom.condition[t],
            anchor_id=np.array([f"A{i}" for i in range(n)]),
            epoch=np.full(n, t),
            time_s=np.full(n, t / self.rate_hz),
            session="anchor_selection",
        )
        links = links.with_(extra={"obstacle_thickness_m": self._geom.thickness_m[t]})
        cfg = SimulationConfig(mode="cir", devices=(self.device.id,), store_cir=self.predictor is not None)
        res = simulate_links(links, self.device, as_generator(int(self._epoch_seeds[t])), config=cfg, n_threads=1)
        tab = res.table
        idx = np.array([int(a[1:]) for a in tab.column("anchor_id").to_pylist()], dtype=np.int64)
        names = tab.column_names

        def col(*candidates):
            out = np.full(n, np.nan)
            for c in candidates:
                if c in names:
                    out[idx] = tab.column(c).to_numpy(zero_copy_only=False).astype(float)
                    return out
            return out

        ranges = col("measured_distance_m")
        rx = col("rx_power_dbm", "truth_rx_power_dbm")
        fp = col("fp_power_dbm", "truth_fp_power_dbm")
        prob = None
        if self.predictor is not None:
            df: pd.DataFrame = tab.to_pandas()
            prob = np.full(n, np.nan)
            # every step would warn about the few rows outside the model's training range; the
            # observation keeps the model's probability for them (on_ood="predict")
            kw = {"on_ood": "predict"} if isinstance(self.predictor, Predictor) else {}  # duck-typed ones: correct(df)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", OutOfDistributionWarning)
                prob[idx] = self.predictor.correct(df, **kw)["pred_nlos_prob"].to_numpy(float)
        return ranges, rx, fp, prob

    # ------------------------------------------------------------------ actions
    def project_action(self, action) -> np.ndarray:
        """The anchors an action ranges with: (N,) bool (exactly ``k`` with ``k`` set).

        Raises
        ------
        ValueError
            If the action is not N values of 0/1.
        """
        a = np.asarray(action)
        if a.shape != (self.n_anchors,):
            raise InvalidValueError(
                f"action must have shape ({self.n_anchors},) (MultiBinary(N): 1 = range with that anchor), "
                f"got shape {a.shape}"
            )
        if a.dtype != bool and not np.all((a == 0) | (a == 1)):
            raise InvalidValueError(f"action values must be 0 or 1, got {np.unique(a).tolist()}")
        sel = a.astype(bool)
        if self.k is None or int(np.count_nonzero(sel)) == self.k:
            return sel
        # exactly-K repair: selected first, then lower NLOS probability, then lower index
        return project_rows(sel[None], self._feat[None, :, _F["nlos_prob"]], self.k)[0]

    # ------------------------------------------------------------------ epoch
    # the episode's per-step state is row 0 of an _Epochs (the vector env holds B rows)
    @property
    def _t(self) -> int:
        return int(self._state.t[0])

    @_t.setter
    def _t(self, value: int) -> None:
        self._state.t[0] = value

    @property
    def _feat(self) -> np.ndarray:
        return self._state.feat[0]

    @property
    def _last_fix(self) -> np.ndarray:
        return self._state.last_fix[0]

    @property
    def _energy_used(self) -> float:
        return float(self._state.energy_used[0])

    def _epoch(self, used: np.ndarray, *, charge: bool) -> dict:
        rows = np.zeros(1, dtype=np.intp)
        ranges, rx, fp, prob = self._measurement(self._t)
        self._last_ranges = np.array(ranges, dtype=float)
        finite = self._finite[self._t] if self.mode == "empirical" else np.isfinite(ranges)
        self._state.anchors = self._plan.anchor_positions_m[None]  # the plan is the source (a view)
        out = self._state.epoch(
            rows, used[None], ranges[None], rx[None], fp[None], None if prob is None else prob[None],
            finite[None], charge=charge,
        )
        return self._state.info(out, 0)

    def _observation(self) -> np.ndarray:
        return self._state.observation(np.zeros(1, dtype=np.intp))[0]

    def step(self, action):
        self._require_reset()
        if self._t > self.episode_steps or self._t < 0:
            raise RuntimeError("the episode is over (truncated/terminated); call reset()")
        used = self.project_action(action)
        oracle = self.best_subset() if self._oracle else None
        info = self._epoch(used, charge=True)
        info["action_repaired"] = self._repaired(used, action)
        if oracle is not None:
            info["oracle_subset"] = oracle
        reward = -info["position_error_m"] - self.lam * info["energy_mj"]
        terminated = self.energy_budget_mj is not None and self._energy_used > self.energy_budget_mj
        truncated = self._t > self.episode_steps
        if terminated:
            self._t = self.episode_steps + 1
        return self._observation(), float(reward), bool(terminated), bool(truncated and not terminated), info

    def _repaired(self, used: np.ndarray, action) -> bool:
        """Whether the exactly-K projection changed the action (never without ``k``)."""
        if self.k is None:
            return False
        return bool(np.any(used != np.asarray(action).astype(bool)))

    # ------------------------------------------------------------------ hindsight
    def evaluate_subsets(self, subsets, errors_m=None) -> tuple[np.ndarray, np.ndarray]:
        """Score anchor subsets on the measurements of the epoch the next ``step`` localises.

        Batched over subsets with :func:`uwbml.localization.localize`; a subset
        without a fix keeps the last fix, exactly as :meth:`step` does.  The
        subsets are used as given (no exactly-K projection).  Consumes no
        randomness: the environment's future is unchanged.

        Parameters
        ----------
        subsets : array_like of bool, shape (S, N) or (N,)
        errors_m : array_like of shape (N,), optional
            Hypothetical range errors: score the subsets on ``true distance +
            errors_m`` of the coming epoch instead of its drawn measurements (e.g.
            :meth:`last_range_errors` for a lagged oracle).  NaN = no range.

        Returns
        -------
        errors_m : ndarray of shape (S,)
            3-D position error of each subset's estimate, metres.
        energy_mj : ndarray of shape (S,)
            Energy of ranging with each subset, mJ.
        """
        self._require_reset()
        if self._t > self.episode_steps:
            raise RuntimeError("the episode is over; call reset() before evaluate_subsets")
        s = np.asarray(subsets)
        if s.ndim == 1:
            s = s[None]
        if s.ndim != 2 or s.shape[1] != self.n_anchors:
            raise InvalidValueError(f"subsets must have shape (S, {self.n_anchors}), got {np.shape(subsets)}")
        if s.dtype != bool:
            if not np.all((s == 0) | (s == 1)):
                raise InvalidValueError("subsets must be boolean (or 0/1)")
            s = s.astype(bool)
        if errors_m is None:
            ranges = self._measurement(self._t)[0]
        else:
            e = np.asarray(errors_m, dtype=float)
            if e.shape != (self.n_anchors,):
                raise InvalidValueError(f"errors_m must have shape ({self.n_anchors},), got {e.shape}")
            true_d = np.linalg.norm(self._plan.anchor_positions_m - self._true[self._t], axis=1)
            ranges = np.maximum(true_d + e, 0.0)
        if len(s) == 0:
            return np.zeros(0), np.zeros(0)
        sol = localize(
            self._plan.anchor_positions_m,
            np.broadcast_to(ranges, s.shape),
            s,
            c=P4.c,
            tol_m=P4.tol_m,
            max_iter=P4.max_iter,
            reg_point=self._x_r,
        )
        has = np.isin(sol.status, P4.has_fix)
        est = np.where(has[:, None], sol.position, self._last_fix)
        err = np.linalg.norm(est - self._true[self._t], axis=1)
        return err, s.sum(axis=1) * self.energy_per_anchor_mj

    def last_range_errors(self) -> np.ndarray:
        """True range errors (m) of every anchor at the epoch the last ``step`` (or ``reset``) localised, (N,).

        Privileged: measured minus true distance of *all* anchors, ranged or not
        (NaN where that epoch had no range).  For reference policies only
        (:class:`uwbml.envs.policies.LaggedOracle`); no causal policy may read it.
        """
        self._require_reset()
        true_d = np.linalg.norm(self._plan.anchor_positions_m - self._true[self._t - 1], axis=1)
        return self._last_ranges - true_d

    def best_subset(self) -> np.ndarray:
        """The subset with the best reward in hindsight for the next epoch, (N,) bool (N <= 12).

        Enumerates every subset of at least D + 1 anchors (exactly ``k`` with ``k`` set).
        """
        if self.n_anchors > _MAX_ORACLE_ANCHORS:
            raise InvalidValueError(f"best_subset enumerates subsets: needs n_anchors <= {_MAX_ORACLE_ANCHORS}")
        cand = anchor_subsets(self.n_anchors, min(self.min_anchors, self.n_anchors))
        if self.k is not None:
            cand = anchor_subsets(self.n_anchors, self.k)
            cand = cand[cand.sum(axis=1) == self.k]
        err, energy = self.evaluate_subsets(cand)
        return cand[int(np.argmin(err + self.lam * energy))].copy()

    # ------------------------------------------------------------------ render
    def render(self):
        if self.render_mode != "ansi" or self._plan is None:
            return None
        t = max(self._t - 1, 0)
        cond = " ".join(c[:2] for c in self._geom.condition[t])
        return (
            f"epoch {t}: tag {np.round(self._true[t], 2).tolist()} fix {np.round(self._last_fix, 2).tolist()} "
            f"energy {self._energy_used:.2f} mJ | links: {cond}"
        )


def project_rows(sel: np.ndarray, nlos_prob: np.ndarray, k: int | None) -> np.ndarray:
    """Exactly-K projection of B selections at once, (B, N) bool (see :meth:`AnchorSelectionEnv.project_action`).

    Rows with ``k`` selected anchors (or ``k`` None) are kept; the others keep their selected
    anchors first, then those of lower NLOS-probability feature, then lower index, up to ``k``.
    """
    if k is None:
        return sel
    need = np.count_nonzero(sel, axis=1) != k
    if not need.any():
        return sel
    n_rows, n = sel.shape
    order = np.lexsort((np.broadcast_to(np.arange(n), sel.shape), nlos_prob, ~sel), axis=-1)
    out = np.zeros_like(sel)
    out[np.arange(n_rows)[:, None], order[:, :k]] = True
    return np.where(need[:, None], out, sel)


class _Epochs:
    """The per-step state of ``B`` AnchorSelection episodes and their epoch, vectorised over them.

    :class:`AnchorSelectionEnv` keeps its episode in row 0 of one (``B = 1``);
    :class:`uwbml.envs.vector.AnchorSelectionVecEnv` steps ``B`` tags at once.  Each row's
    operations are those the environment always did on its own arrays (elementwise, the same
    reductions over the same elements, :func:`~uwbml.localization.solve.solve_ranges_rows`
    for the fixes), so a row gives what a lone environment gives, bit for bit.

    Episode arrays (``anchors``, ``x_r``, ``true``) are views of the environment's own for
    ``B = 1`` and copies in rows of preallocated arrays otherwise.
    """

    def __init__(self, env: AnchorSelectionEnv, n_rows: int):
        self.env = env  # the configuration
        b, n, n_t = int(n_rows), env.n_anchors, env.episode_steps + 1
        self.n_rows = b
        self.feat = np.zeros((b, n, len(FEATURES)))
        self.last_fix = np.zeros((b, _DIM))
        self.energy_used = np.zeros(b)
        self.t = np.full(b, -1, dtype=np.int64)
        self.anchors = np.zeros((b, n, _DIM))
        self.x_r = np.zeros((b, _DIM))
        self.true = np.zeros((b, n_t, _DIM))
        self.los = np.zeros((b, n_t, n), dtype=bool)

    def start_episode(self, b: int, env: AnchorSelectionEnv) -> None:
        """Row ``b`` takes the new episode of ``env`` (just drawn by its ``reset``), before its acquisition epoch."""
        anchors = env._plan.anchor_positions_m
        if self.n_rows == 1 and env._state is self:  # the environment's own state: views, no copies
            self.anchors, self.x_r, self.true, self.los = anchors[None], env._x_r[None], env._true[None], env._los[None]
        else:
            self.anchors[b], self.x_r[b], self.true[b], self.los[b] = anchors, env._x_r, env._true, env._los
        self.feat[b] = 0.0
        self.feat[b, :, _F["nlos_prob"]] = 0.5
        self.energy_used[b] = 0.0
        self.last_fix[b] = anchors.mean(axis=0)
        self.t[b] = 0

    def copy_row(self, b: int, src: _Epochs) -> None:
        """Row ``b`` takes row 0 of ``src`` (an environment's state after its acquisition epoch)."""
        self.feat[b], self.last_fix[b], self.energy_used[b], self.t[b] = src.feat[0], src.last_fix[0], src.energy_used[0], src.t[0]
        self.anchors[b], self.x_r[b], self.true[b], self.los[b] = src.anchors[0], src.x_r[0], src.true[0], src.los[0]

    def epoch(self, rows, used, ranges, rx, fp, prob, finite, *, charge: bool) -> dict:
        """Localise the epoch ``t`` of each row of ``rows`` (R,) with the anchors ``used`` (R, N).

        ``ranges``, ``rx``, ``fp`` (R, N) are the epoch's measurements, ``prob`` (R, N) the
        predictor's NLOS probabilities or None, ``finite`` = ``isfinite(ranges)``.  Updates
        the rows' state and returns per-row arrays (:meth:`info` makes one row's ``info``).
        """
        env = self.env
        t = self.t[rows]
        anchors = self.anchors[rows] if self.n_rows > 1 else self.anchors
        got = used & finite
        n_got = np.count_nonzero(got, axis=1)
        if len(rows) == 1:  # one epoch: the one-row fast path (row for row the same as the batch one)
            n_nan = int(np.count_nonzero(used & ~finite)) if n_got[0] < _DIM + 1 else 0  # read only then
            pos, st = _fix_single(anchors[0], ranges[0], got[0], self.x_r[rows[0]], n_nan)
            status = np.array([st], dtype=object)
            x = np.full((1, _DIM), np.nan) if pos is None else pos[None]
        else:
            x, status = solve_ranges_rows(anchors, ranges, got, self.x_r[rows], settings=P4, degenerate_rtol=DEGENERATE_RTOL)
            status = status.astype(object)  # room for the caller's statuses
            few = n_got < _DIM + 1
            if few.any():
                n_nan = np.count_nonzero(used & ~finite, axis=1)
                status[few] = np.where(n_got[few] + n_nan[few] >= _DIM + 1, "nan_range", "too_few_anchors")
        has = np.array([st in P4.has_fix for st in status.tolist()])  # (a few rows; np.isin costs 10 us)
        if has.all():
            self.last_fix[rows] = x
        else:
            self.last_fix[rows[has]] = x[has]
        # P4 eq. (6); NaN where not ranged or no fix (x is NaN there)
        residual = np.where(got, ranges - np.linalg.norm(anchors - x[:, None, :], axis=2), np.nan)
        estimate = self.last_fix[rows]
        true_t = self.true[rows, t]
        err = np.sqrt(_row_dot(estimate - true_t))
        n_ranged = np.count_nonzero(used, axis=1)
        energy = n_ranged * env.energy_per_anchor_mj if charge else np.zeros(len(rows))
        self.energy_used[rows] += energy

        f = self.feat[rows] if self.n_rows > 1 else self.feat
        age = f[..., _F["age_steps"]]
        f[..., _F["age_steps"]] = np.where(got, 0.0, age + 1)
        for name, v in (("range_m", ranges), ("rx_power_dbm", rx), ("fp_power_dbm", fp)):
            f[..., _F[name]] = np.where(got, v, f[..., _F[name]])
        has_res = np.isfinite(residual)
        f[..., _F["residual_m"]] = np.where(has_res, residual, f[..., _F["residual_m"]])
        p = nlos_proxy(rx, fp, residual)
        if prob is not None:
            p = np.where(np.isfinite(prob), prob, p)
        f[..., _F["nlos_prob"]] = np.where(got, p, f[..., _F["nlos_prob"]])
        off = anchors - estimate[:, None, :]
        f[..., _F["dx_to_fix_m"] : _F["dz_to_fix_m"] + 1] = off
        f[..., _F["dist_to_fix_m"]] = np.linalg.norm(off, axis=2)
        if self.n_rows > 1:
            self.feat[rows] = f
        self.t[rows] = t + 1
        return {"rows": rows, "t": t, "error_m": err, "energy_mj": energy, "n_ranged": n_ranged, "status": status,
                "estimate_m": estimate, "used": used}

    def info(self, out: dict, i: int) -> dict:
        """The environment's ``info`` of row ``i`` of an :meth:`epoch` result."""
        b, t = int(out["rows"][i]), int(out["t"][i])
        return {
            "position_error_m": float(out["error_m"][i]),
            "energy_mj": float(out["energy_mj"][i]),
            "n_ranged": int(out["n_ranged"][i]),
            "fix_status": str(out["status"][i]),
            "true_position_m": self.true[b, t].copy(),
            "estimate_m": out["estimate_m"][i].copy(),
            "anchor_positions_m": self.anchors[b].copy(),
            "los": self.los[b, t].copy(),
            "rx_power_dbm": self.feat[b, :, _F["rx_power_dbm"]].copy(),
            "ranged": out["used"][i].copy(),
            "action_mask": np.ones(self.env.n_anchors, dtype=np.int8),
            "epoch": t,
            "energy_used_mj": float(self.energy_used[b]),
        }

    def observation(self, rows: np.ndarray) -> np.ndarray:
        """Observations (R, N * F + 2) of the rows."""
        env = self.env
        used = self.energy_used[rows]
        left = env.energy_budget_mj - used if env.energy_budget_mj is not None else env.episode_steps - (self.t[rows] - 1)
        feat = self.feat[rows] if self.n_rows > 1 else self.feat
        obs = np.concatenate([feat.reshape(len(rows), -1), used[:, None], left[:, None]], axis=1)
        return np.clip(obs, env._obs_low, env._obs_high).astype(np.float32)
