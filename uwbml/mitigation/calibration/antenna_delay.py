"""Antenna-delay calibration: Decawave APS014 baseline and Liu et al.'s TWS-IFE (seed 000).

Model (seed 000 eq. (2), Sec. III-A)
------------------------------------
Each device ``k`` has a TX and an RX antenna delay; only their sum, the
*combined* delay ``T_k`` (DW time units of 15.65 ps), is observable from
distances.  With the chip's delay setting ``S_k`` (split equally into its TX and
RX registers) every 4M-AltDS-TWR round trip carries one TX and one RX delay of
each node, so the measured range between ``i`` and ``j`` is::

    d_ij = d + c * LSB * ((T_i - S_i) + (T_j - S_j)) / 2 + bias(RSL) + noise

(:func:`uwbml.sim.twr.antenna_delay_error_s`).  With zero settings and equal
delays the offset is ``c * T`` -- seed 000 Fig. 2(b): 153.98 m for ``T`` about
32 870 units.  A calibration estimates ``T_k``; its error absorbs the level
bias at the calibration distance, which is why the calibration distance is
chosen where the APS011 bias crosses zero (seed 000: 5.01 m at -104 dBm/MHz,
i.e. about -77 dBm over 500 MHz, the zero crossing of the ch5 / PRF64 curve).

Methods
-------
* :func:`calibrate_aps014` -- Decawave APS014: mean range per pair, then an
  iterative random candidate search (1000 candidates, best 25 % kept and
  perturbed, perturbation halved every 20 iterations) minimising
  ``||EDM_actual - EDM_candidate||``.
* :func:`calibrate_tws_ife` -- seed 000: Algorithm 1 (DS, median filter),
  eq. (6) initial bounds, Algorithm 2 (TWS: binary search with the direction
  score of eq. (7), slow-down of eq. (8)), Algorithm 3 (IFE, eq. (9)).
* :func:`extend_calibration` -- seed 000 Sec. III: device ``N`` gets the mean
  of the delays implied by its distances to the three calibrated devices.
* :func:`calibrate_from_frame` -- data-contract rows at known true distances:
  Algorithm 1's filter per ordered pair, then least squares over the pair
  graph (the closed form the TWS/IFE search approximates on live hardware).

Ranging is simulated at timestamp level by :class:`SimulatedDelayNetwork`
(many exchanges per numpy call through :func:`uwbml.sim.twr.four_msg_alt_ds_twr_tof_s`).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ...errors import (
    CalibrationWarning,
    ConfigError,
    DataValidationError,
    InvalidValueError,
    SchemaError,
)
from ...paths import config_dir
from ...reporting import jsonable
from ...rng import RNGLike, as_generator
from ...sim.delay_network import SimulatedDelayNetwork
from ...sim.twr import DW1000_TIMESTAMP_LSB_S, SPEED_OF_LIGHT_M_S
from ._common import SCHEMA_VERSION, check_dict
from .liu_algorithms import (
    METRES_PER_DW_UNIT,
    direction_score,
    distance_sampling,
    ife_errors,
    ife_step_set,
    median_filter,
    slow_down_factor,
    tws_initial_bounds,
    tws_update,
)

__all__ = [
    "DW_TIME_UNIT_S",
    "METRES_PER_DW_UNIT",
    "CalibrationWarning",
    "AntennaDelayOptions",
    "load_antenna_delay_options",
    "AntennaDelayCalibration",
    "SimulatedDelayNetwork",
    "median_filter",
    "distance_sampling",
    "tws_initial_bounds",
    "direction_score",
    "slow_down_factor",
    "tws_update",
    "ife_step_set",
    "ife_errors",
    "calibrate_aps014",
    "calibrate_tws_ife",
    "extend_calibration",
    "calibrate_from_frame",
]

#: DW1000 time unit (antenna-delay register LSB) = timestamp LSB, 15.65 ps
DW_TIME_UNIT_S = DW1000_TIMESTAMP_LSB_S
#: seed 000 Sec. IV: DS of 6 pairs x 10 samples takes about 0.1 s -> one exchange ~1.67 ms
EXCHANGE_TIME_S = 0.1 / 60


# ---- options -------------------------------------------------------------------
@dataclass(frozen=True)
class AntennaDelayOptions:
    """Options of all methods; defaults = ``configs/calibration/antenna_delay.yaml``."""

    ds_n_effective: int = 10
    ds_bound_m: float = 0.05
    ds_max_draws: int = 200
    tws_delta_t_units: float = 500.0
    tws_alpha: float = 0.2
    tws_tolerance_units: float = 1.0
    tws_max_iterations: int = 64
    ife_max_step_units: int = 12
    ife_repeats: int = 2
    aps014_n_per_pair: int = 200
    aps014_initial_delay_s: float = 513.0e-9
    aps014_initial_range_s: float = 6.0e-9
    aps014_perturbation_s: float = 0.2e-9
    aps014_iterations: int = 100
    aps014_candidates: int = 1000
    frame_min_samples: int = 10
    frame_warn_residual_m: float = 0.05
    frame_error_residual_m: float = 0.25
    frame_max_rejected_fraction: float = 0.3
    frame_max_delay_spread_units: float = 1000.0

    def __post_init__(self) -> None:
        for name in (
            "ds_n_effective",
            "ds_max_draws",
            "tws_max_iterations",
            "aps014_n_per_pair",
            "aps014_iterations",
            "aps014_candidates",
            "frame_min_samples",
        ):
            if int(getattr(self, name)) < 1:
                raise ConfigError(
                    f"antenna-delay option {name} must be >= 1, got {getattr(self, name)}"
                )
        if self.ds_max_draws < self.ds_n_effective:
            raise ConfigError("ds_max_draws must be >= ds_n_effective")
        if not 0 < self.tws_alpha < 0.5:
            raise ConfigError(
                f"tws_alpha must be in (0, 0.5) so the TWS bounds shrink, got {self.tws_alpha}"
            )
        for name in ("ds_bound_m", "tws_delta_t_units", "tws_tolerance_units"):
            if not getattr(self, name) > 0:
                raise ConfigError(
                    f"antenna-delay option {name} must be > 0, got {getattr(self, name)}"
                )

    def replace(self, **changes: Any) -> AntennaDelayOptions:
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ConfigError(
                f"unknown antenna-delay options {sorted(unknown)}; known: "
                f"{[f.name for f in dataclasses.fields(self)]}"
            )
        return dataclasses.replace(self, **changes)


def load_antenna_delay_options(
    path: str | Path | None = None, **overrides: Any
) -> AntennaDelayOptions:
    """Read options from YAML (default ``configs/calibration/antenna_delay.yaml``), then ``overrides``."""
    path = Path(path) if path is not None else config_dir("calibration") / "antenna_delay.yaml"
    try:
        raw = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read antenna-delay options {path}: {exc}") from exc
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of options, got {type(raw).__name__}")
    return AntennaDelayOptions().replace(**{**raw, **overrides})


# ---- calibration object -------------------------------------------------------------
@dataclass
class AntennaDelayCalibration:
    """Per-device combined antenna delays and how to correct ranges with them.

    Attributes
    ----------
    device_ids : list of str
        Node ids (matched against ``tag_id`` = initiator and ``anchor_id`` =
        responder of data-contract rows, compared as strings).
    combined_delay_units : list of float
        Estimated combined (TX + RX) delay ``T_k`` (DW time units).
    reference_delay_units : list of float
        Delay setting ``S_k`` that was active when the ranges to be corrected
        were measured (0 = raw timestamps).  :meth:`apply` subtracts
        ``c * LSB * ((T_i - S_i) + (T_j - S_j)) / 2``.
    method : str
        ``"tws_ife"``, ``"tws"``, ``"aps014"``, ``"frame_lstsq"``, ...
    info : dict
        JSON-safe diagnostics (exchanges, residuals, calibration distance).
    """

    device_ids: list[str]
    combined_delay_units: list[float]
    reference_delay_units: list[float] | None = None
    method: str = "tws_ife"
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.device_ids = [str(d) for d in self.device_ids]
        self.combined_delay_units = [float(v) for v in self.combined_delay_units]
        if self.reference_delay_units is None:
            self.reference_delay_units = [0.0] * len(self.device_ids)
        self.reference_delay_units = [float(v) for v in self.reference_delay_units]
        n = len(self.device_ids)
        if len(set(self.device_ids)) != n:
            raise DataValidationError(f"device_ids must be unique, got {self.device_ids}")
        if len(self.combined_delay_units) != n or len(self.reference_delay_units) != n:
            raise DataValidationError(
                f"{n} device_ids but {len(self.combined_delay_units)} combined delays and "
                f"{len(self.reference_delay_units)} reference delays"
            )
        if not np.all(np.isfinite(self.combined_delay_units + self.reference_delay_units)):
            raise DataValidationError("antenna delays must be finite")

    # -- views
    @property
    def combined_delay_s(self) -> np.ndarray:
        return np.asarray(self.combined_delay_units) * DW_TIME_UNIT_S

    @property
    def tx_delay_units(self) -> np.ndarray:
        """Half of the combined delay (seed 000's equal TX/RX split; TX and RX are not separable)."""
        return 0.5 * np.asarray(self.combined_delay_units)

    rx_delay_units = tx_delay_units

    def delay_units(self, device_id: str | int) -> float:
        try:
            return self.combined_delay_units[self.device_ids.index(str(device_id))]
        except ValueError:
            raise KeyError(
                f"device {device_id!r} is not calibrated; calibrated: {self.device_ids}"
            ) from None

    def range_offset_m(self, initiator_ids: Sequence, responder_ids: Sequence) -> np.ndarray:
        """Range offset ``c LSB ((T_i - S_i) + (T_j - S_j)) / 2`` per pair (m); NaN if unknown."""
        excess = pd.Series(
            np.asarray(self.combined_delay_units) - np.asarray(self.reference_delay_units),
            index=self.device_ids,
        )
        a = pd.Index(pd.Series(initiator_ids).astype(str)).map(excess).to_numpy(dtype=float)
        b = pd.Index(pd.Series(responder_ids).astype(str)).map(excess).to_numpy(dtype=float)
        return 0.5 * METRES_PER_DW_UNIT * (a + b)

    def apply(self, df: pd.DataFrame, *, on_missing: str = "error") -> pd.DataFrame:
        """Correct ``measured_distance_m`` of rows whose ``tag_id`` and ``anchor_id`` are calibrated.

        Parameters
        ----------
        df : DataFrame
            Data-contract rows (``tag_id`` initiator, ``anchor_id`` responder,
            ``measured_distance_m``).
        on_missing : {"error", "flag"}
            Rows with an uncalibrated node or a NaN range: raise naming them, or
            keep them unchanged and say so in ``calibration_status``.

        Returns
        -------
        DataFrame
            Copy with corrected ``measured_distance_m``, the input in
            ``uncalibrated_distance_m`` and ``calibration_status``
            (``"calibrated"``, ``"unknown_device"``, ``"nan_distance"``).
        """
        from .zscore import refuse_calibrated

        refuse_calibrated(df, "AntennaDelayCalibration")
        if on_missing not in ("error", "flag"):
            raise InvalidValueError(f"on_missing must be 'error' or 'flag', got {on_missing!r}")
        missing_cols = [
            c for c in ("tag_id", "anchor_id", "measured_distance_m") if c not in df.columns
        ]
        if missing_cols:
            raise SchemaError(
                f"apply() needs columns {missing_cols} (data contract); got {list(df.columns)}"
            )
        out = df.copy()
        d = out["measured_distance_m"].to_numpy(dtype=float)
        offset = self.range_offset_m(out["tag_id"].to_numpy(), out["anchor_id"].to_numpy())
        unknown = ~np.isfinite(offset)
        nan_d = ~np.isfinite(d)
        if on_missing == "error" and (unknown.any() or nan_d.any()):
            ids = set(out["tag_id"].astype(str)) | set(out["anchor_id"].astype(str))
            raise DataValidationError(
                f"{int(unknown.sum())} rows involve uncalibrated nodes {sorted(ids - set(self.device_ids))} "
                f"and {int(nan_d.sum())} rows have NaN measured_distance_m; calibrated nodes: "
                f"{self.device_ids}. Pass on_missing='flag' to keep them with calibration_status"
            )
        ok = ~unknown & ~nan_d
        out["uncalibrated_distance_m"] = d
        out["measured_distance_m"] = np.where(ok, d - np.where(ok, offset, 0.0), d)
        out["calibration_status"] = np.where(
            unknown, "unknown_device", np.where(nan_d, "nan_distance", "calibrated")
        )
        return out

    # -- persistence
    def to_dict(self) -> dict:
        return {
            "kind": "antenna_delay",
            "schema_version": SCHEMA_VERSION,
            "method": self.method,
            "dw_time_unit_s": DW_TIME_UNIT_S,
            "devices": [
                {
                    "device_id": d,
                    "combined_delay_units": t,
                    "combined_delay_s": t * DW_TIME_UNIT_S,
                    "tx_delay_units": 0.5 * t,
                    "rx_delay_units": 0.5 * t,
                    "reference_delay_units": s,
                }
                for d, t, s in zip(
                    self.device_ids,
                    self.combined_delay_units,
                    self.reference_delay_units,
                    strict=True,
                )
            ],
            "info": jsonable(self.info),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> AntennaDelayCalibration:
        check_dict(dict(d), "antenna_delay")
        devs = d["devices"]
        return cls(
            device_ids=[x["device_id"] for x in devs],
            combined_delay_units=[x["combined_delay_units"] for x in devs],
            reference_delay_units=[x.get("reference_delay_units", 0.0) for x in devs],
            method=d.get("method", "unknown"),
            info=dict(d.get("info", {})),
        )


# ---- methods on a (simulated or live) network ------------------------------------------
def _ordered_pairs(devices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    dev = np.asarray(devices, dtype=int)
    a, b = np.meshgrid(dev, dev, indexing="ij")
    off = a != b
    return a[off], b[off]


def _ds(network, ini, res, distance_m, settings, opt: AntennaDelayOptions):
    d, _ = distance_sampling(
        lambda idx, n: network.range_m(ini[idx], res[idx], distance_m, settings, n),
        ini.size,
        n_effective=opt.ds_n_effective,
        bound_m=opt.ds_bound_m,
        max_draws=opt.ds_max_draws,
    )
    if np.any(~np.isfinite(d)):
        raise DataValidationError(
            f"distance sampling: pairs {list(zip(ini[~np.isfinite(d)], res[~np.isfinite(d)], strict=True))} gave fewer "
            f"than {opt.ds_n_effective} ranges within +-{opt.ds_bound_m} m of their median in "
            f"{opt.ds_max_draws} exchanges (NLOS or broken link during calibration)"
        )
    return d


def calibrate_tws_ife(
    network: SimulatedDelayNetwork,
    devices: Sequence[int] = (0, 1, 2),
    *,
    distance_m: float = 5.01,
    options: AntennaDelayOptions | None = None,
    fine: bool = True,
) -> AntennaDelayCalibration:
    """Seed 000 Sec. III-B: initialisation, TWS coarse estimation, IFE fine tuning.

    Parameters
    ----------
    network : SimulatedDelayNetwork
        Anything with ``range_m(initiator, responder, distance_m, settings_units, n)``,
        ``n_devices`` and an ``exchanges`` counter.
    devices : three device indices at ``distance_m`` from each other.
    distance_m : float
        Side of the equilateral triangle (seed 000: 5.01 m).
    fine : bool
        Run IFE after TWS (False: the TWS result only).

    Returns
    -------
    AntennaDelayCalibration
        ``info`` holds the TWS trace, the coarse delay, exchanges and
        simulated air time per stage.
    """
    opt = options or load_antenna_delay_options()
    dev = np.asarray(devices, dtype=int)
    if dev.size != 3 or len(set(dev.tolist())) != 3:
        raise InvalidValueError(
            f"TWS-IFE calibrates three distinct devices at equal distances, got {list(devices)}; "
            "add more devices afterwards with extend_calibration()"
        )
    ini, res = _ordered_pairs(dev)
    settings = np.zeros(network.n_devices)
    t0, x0, cpu0 = time.perf_counter(), network.exchanges, time.process_time()
    # initialisation: all delays zero, eq. (6)
    d0 = _ds(network, ini, res, distance_m, settings, opt)
    t_down, t_up = tws_initial_bounds(d0 - distance_m, opt.tws_delta_t_units)
    trace = []
    it = 0
    while t_up - t_down > opt.tws_tolerance_units and it < opt.tws_max_iterations:  # Algorithm 2
        t = float(np.round(0.5 * (t_up + t_down)))  # the register holds integers
        settings[dev] = t
        d = _ds(network, ini, res, distance_m, settings, opt)
        score = direction_score(d, distance_m)
        t_down, t_up = tws_update(t_down, t_up, t, score, opt.tws_alpha)
        trace.append({"T_units": t, "score": score, "T_down": t_down, "T_up": t_up})
        it += 1
    coarse = float(np.round(0.5 * (t_up + t_down)))
    x_tws = network.exchanges - x0
    best = np.full(3, coarse)
    info: dict = {
        "coarse_units": coarse,
        "tws_iterations": it,
        "tws_trace": trace,
        "calibration_distance_m": distance_m,
        "exchanges_tws": x_tws,
    }
    if fine:  # Algorithm 3
        settings[dev] = best
        s1, s2 = ife_errors(_ds(network, ini, res, distance_m, settings, opt), distance_m)
        best_score = s1 + s2  # eq. (10) read as the minimum of sigma1 + sigma2
        for step in ife_step_set(coarse, opt.ife_max_step_units, opt.ife_repeats):
            for k in range(3):
                for sign in (1.0, -1.0):
                    cand = best.copy()
                    cand[k] += sign * step
                    settings[dev] = cand
                    s1, s2 = ife_errors(
                        _ds(network, ini, res, distance_m, settings, opt), distance_m
                    )
                    if s1 + s2 < best_score:
                        best, best_score = cand, s1 + s2
        info["ife_best_score_m"] = best_score
    x_all = network.exchanges - x0
    info.update(
        exchanges=x_all,
        exchanges_ife=x_all - x_tws,
        air_time_s=x_all * EXCHANGE_TIME_S,
        cpu_time_s=time.process_time() - cpu0,
        wall_time_s=time.perf_counter() - t0,
    )
    return AntennaDelayCalibration(
        [str(k) for k in dev], best.tolist(), method="tws_ife" if fine else "tws", info=info
    )


def calibrate_aps014(
    network: SimulatedDelayNetwork,
    devices: Sequence[int] = (0, 1, 2),
    *,
    distance_m: float | np.ndarray = 5.01,
    options: AntennaDelayOptions | None = None,
    rng: RNGLike = None,
) -> AntennaDelayCalibration:
    """Decawave APS014 iterative calibration (the seed 000 baseline).

    Ranges with zero delay settings, averaged (mean) per ordered pair, give
    ``EDM_measured``; candidate delay vectors (s) start uniform within
    ``initial_delay +- initial_range``; each iteration keeps the best 25 % by
    ``||EDM_actual - EDM_candidate||`` (``EDM_candidate = EDM_measured - c (T_i + T_j) / 2``)
    and refills the set with copies perturbed uniformly within the
    perturbation limit, which is halved every 20 iterations.  All candidates
    are evaluated in one numpy call per iteration.
    """
    opt = options or load_antenna_delay_options()
    g = as_generator(rng)
    dev = np.asarray(devices, dtype=int)
    if dev.size < 3:
        raise InvalidValueError(
            f"APS014 needs three or more devices at known distances, got {list(devices)}"
        )
    t0, x0, cpu0 = time.perf_counter(), network.exchanges, time.process_time()
    ini, res = _ordered_pairs(dev)
    dist = np.broadcast_to(np.asarray(distance_m, dtype=float), ini.shape)
    meas = network.range_m(ini, res, dist, np.zeros(network.n_devices), opt.aps014_n_per_pair).mean(
        axis=1
    )
    pos = {k: n for n, k in enumerate(dev)}
    a = np.array([pos[k] for k in ini])
    b = np.array([pos[k] for k in res])
    n_c, n_keep = opt.aps014_candidates, max(1, opt.aps014_candidates // 4)
    cand = (
        opt.aps014_initial_delay_s + g.uniform(-1, 1, (n_c, dev.size)) * opt.aps014_initial_range_s
    )
    pert = opt.aps014_perturbation_s
    for it in range(opt.aps014_iterations):
        edm_c = meas[None, :] - 0.5 * SPEED_OF_LIGHT_M_S * (cand[:, a] + cand[:, b])
        quality = np.linalg.norm(dist[None, :] - edm_c, axis=1)
        keep = cand[np.argsort(quality)[:n_keep]]
        if it == opt.aps014_iterations - 1:
            cand = keep
            break
        if it > 0 and it % 20 == 0:
            pert /= 2
        children = np.repeat(keep, int(np.ceil(n_c / n_keep)) - 1, axis=0)
        children = children + g.uniform(-1, 1, children.shape) * pert
        cand = np.vstack([keep, children])[:n_c]
    best = cand[0] / DW_TIME_UNIT_S
    x_all = network.exchanges - x0
    info = {
        "exchanges": x_all,
        "air_time_s": x_all * EXCHANGE_TIME_S,
        "cpu_time_s": time.process_time() - cpu0,
        "wall_time_s": time.perf_counter() - t0,
        "calibration_distance_m": float(np.mean(dist)),
    }
    return AntennaDelayCalibration([str(k) for k in dev], best.tolist(), method="aps014", info=info)


def extend_calibration(
    network: SimulatedDelayNetwork,
    calibration: AntennaDelayCalibration,
    new_devices: Sequence[int],
    *,
    distance_m: float = 5.01,
    options: AntennaDelayOptions | None = None,
) -> AntennaDelayCalibration:
    """Seed 000 Sec. III: calibrate more devices against the three calibrated ones.

    Every new device ``n`` starts at the mean calibrated delay ``S``; DS to
    each reference ``k`` (both directions) at ``distance_m`` gives
    ``T_n^(k) = S + 2 (d_nk - d) / (c LSB)`` (the reference's own delay is
    already compensated); the new delay is the mean over references and
    directions.  All new devices are ranged in the same vectorised DS call.
    """
    opt = options or load_antenna_delay_options()
    ref = np.array([int(k) for k in calibration.device_ids])
    new = np.asarray(new_devices, dtype=int)
    if np.intersect1d(ref, new).size:
        raise InvalidValueError(f"devices {np.intersect1d(ref, new).tolist()} are already calibrated")
    if new.size == 0:
        return calibration
    start = float(np.mean(calibration.combined_delay_units))
    settings = np.zeros(network.n_devices)
    settings[ref] = calibration.combined_delay_units
    settings[new] = start
    nn, rr = np.meshgrid(new, ref, indexing="ij")
    ini = np.concatenate([nn.ravel(), rr.ravel()])
    res = np.concatenate([rr.ravel(), nn.ravel()])
    x0 = network.exchanges
    d = _ds(network, ini, res, distance_m, settings, opt)
    est = start + 2.0 * (d - distance_m) / METRES_PER_DW_UNIT
    per_new = est.reshape(2, new.size, ref.size).mean(axis=(0, 2))
    info = dict(calibration.info)
    info["exchanges_extension"] = network.exchanges - x0
    return AntennaDelayCalibration(
        calibration.device_ids + [str(k) for k in new],
        calibration.combined_delay_units + per_new.tolist(),
        calibration.reference_delay_units + [0.0] * new.size,
        method=calibration.method + "+extension",
        info=info,
    )


# ---- offline: data-contract rows --------------------------------------------------------
_FRAME_COLS = ("tag_id", "anchor_id", "measured_distance_m", "true_distance_m")


def calibrate_from_frame(
    df: pd.DataFrame,
    *,
    applied_delay_units: float | Mapping[str, float] = 0.0,
    options: AntennaDelayOptions | None = None,
    **overrides: Any,
) -> AntennaDelayCalibration:
    """Per-device combined delays from pairwise ranges at known true distances.

    Rows are grouped by (``tag_id`` = initiator, ``anchor_id`` = responder,
    ``true_distance_m``); each group goes through Algorithm 1's filter
    (median, +-``ds_bound_m``) and gives ``e_g = median(kept) - true``.  Then
    ``e_g = c LSB (D_i + D_j) / 2`` is solved for the delay corrections
    ``D`` by least squares; ``T_k = applied_k + D_k``.

    Parameters
    ----------
    df : DataFrame
        Data-contract rows with ``tag_id``, ``anchor_id``,
        ``measured_distance_m``, ``true_distance_m`` (optionally ``device``).
    applied_delay_units : float or mapping node -> float
        Delay setting active while the rows were measured (0: raw).
    options : AntennaDelayOptions, optional
    **overrides
        Option overrides (``frame_min_samples=...``).

    Raises
    ------
    SchemaError
        Missing columns.
    DataValidationError
        Fewer than 3 nodes, too few samples in a group, a pair graph that does
        not determine every delay (disconnected or bipartite, e.g. only
        tag-anchor ranges), residuals above ``frame_error_residual_m``, or an
        node whose delay differs from the others' median by more than
        ``frame_max_delay_spread_units``.

    Warns
    -----
    CalibrationWarning
        Residuals above ``frame_warn_residual_m`` (NLOS or heterogeneous
        devices), many samples outside the median bounds (NLOS), several
        device types in ``device``, or only three nodes (no redundancy, so
        inconsistency cannot be detected).
    """
    opt = (
        (options or load_antenna_delay_options()).replace(**overrides)
        if overrides
        else (options or load_antenna_delay_options())
    )
    missing = [c for c in _FRAME_COLS if c not in df.columns]
    if missing:
        raise SchemaError(f"calibrate_from_frame needs columns {missing}; got {list(df.columns)}")
    x = df.loc[:, list(_FRAME_COLS)].copy()
    x["tag_id"], x["anchor_id"] = x["tag_id"].astype(str), x["anchor_id"].astype(str)
    x = x[
        np.isfinite(x["measured_distance_m"].astype(float))
        & np.isfinite(x["true_distance_m"].astype(float))
    ]
    if (x["tag_id"] == x["anchor_id"]).any():
        raise DataValidationError(
            "rows with tag_id == anchor_id cannot be antenna-delay calibration ranges"
        )
    nodes = sorted(set(x["tag_id"]) | set(x["anchor_id"]))
    if len(nodes) < 3:
        raise DataValidationError(
            f"antenna-delay calibration needs ranges among >= 3 nodes (a triangle) to separate the "
            f"per-device delays; got nodes {nodes} ({len(x)} finite rows)"
        )
    if "device" in df.columns and df["device"].nunique() > 1:
        warnings.warn(
            f"heterogeneous devices {sorted(df['device'].astype(str).unique())}: seed 000 calibrates "
            "devices with the same hardware; their level biases differ, so delays absorb "
            "device-dependent biases",
            CalibrationWarning,
            stacklevel=2,
        )
    groups = x.groupby(["tag_id", "anchor_id", "true_distance_m"], sort=True)["measured_distance_m"]
    rows, errs, rejected = [], [], []
    for (ti, ai, dt), s in groups:
        v = s.to_numpy(dtype=float)
        med, keep = median_filter(v[None, :], opt.ds_bound_m)
        n_keep = int(keep.sum())
        if n_keep < opt.frame_min_samples:
            raise DataValidationError(
                f"pair ({ti} -> {ai}) at {dt} m has {n_keep} samples within +-{opt.ds_bound_m} m of its median "
                f"({v.size} in all); need frame_min_samples={opt.frame_min_samples}"
            )
        rows.append((ti, ai, dt))
        errs.append(float(np.median(v[keep[0]])) - dt)
        rejected.append(1.0 - n_keep / v.size)
    idx = {n: k for k, n in enumerate(nodes)}
    A = np.zeros((len(rows), len(nodes)))
    for r, (ti, ai, _) in enumerate(rows):
        A[r, idx[ti]] += 0.5 * METRES_PER_DW_UNIT
        A[r, idx[ai]] += 0.5 * METRES_PER_DW_UNIT
    if np.linalg.matrix_rank(A) < len(nodes):
        raise DataValidationError(
            "the ranged pairs do not determine every node's delay: ranges only give sums T_i + T_j, so the pair "
            "graph must be connected and contain an odd cycle (e.g. a triangle); tag-anchor ranges alone are "
            "bipartite. Add anchor-anchor ranges or a third node ranged by both"
        )
    e = np.asarray(errs)
    corr, *_ = np.linalg.lstsq(A, e, rcond=None)
    resid = e - A @ corr
    worst = int(np.argmax(np.abs(resid)))
    if np.abs(resid[worst]) > opt.frame_error_residual_m:
        raise DataValidationError(
            f"residual {resid[worst]:+.3f} m on pair {rows[worst][0]} -> {rows[worst][1]} at {rows[worst][2]} m "
            f"exceeds frame_error_residual_m={opt.frame_error_residual_m}: NLOS or inconsistent devices during "
            "calibration; the delays would be wrong"
        )
    if np.abs(resid[worst]) > opt.frame_warn_residual_m:
        warnings.warn(
            f"residual {resid[worst]:+.3f} m on pair {rows[worst][0]} -> {rows[worst][1]}: ranges are not "
            "consistent with per-device delays (NLOS, heterogeneous devices, or a distance-dependent "
            "bias across calibration distances)",
            CalibrationWarning,
            stacklevel=2,
        )
    rej = np.asarray(rejected)
    if rej.max() > opt.frame_max_rejected_fraction:
        warnings.warn(
            f"{rej.max():.0%} of the samples of pair {rows[int(rej.argmax())][:2]} lie outside the "
            f"+-{opt.ds_bound_m} m median bounds: outliers or NLOS during calibration",
            CalibrationWarning,
            stacklevel=2,
        )
    n_distinct = np.unique(A, axis=0).shape[
        0
    ]  # i->j and j->i at one distance give the same equation
    if n_distinct <= len(nodes):
        warnings.warn(
            f"{n_distinct} distinct pair equations for {len(nodes)} nodes: no redundant equations, so NLOS or "
            "heterogeneous devices cannot be detected from residuals",
            CalibrationWarning,
            stacklevel=2,
        )
    spread = np.abs(corr - np.median(corr))
    if spread.max() > opt.frame_max_delay_spread_units:
        raise DataValidationError(
            f"node {nodes[int(spread.argmax())]} differs from the median delay by {spread.max():.0f} units "
            f"({spread.max() * METRES_PER_DW_UNIT:.2f} m) > frame_max_delay_spread_units: check true_distance_m, "
            "units, applied_delay_units, or whether this node is the same kind of device"
        )
    if isinstance(applied_delay_units, Mapping):
        applied_map = {str(k): float(v) for k, v in applied_delay_units.items()}
        lack = [n for n in nodes if n not in applied_map]
        if lack:
            raise DataValidationError(f"applied_delay_units has no value for nodes {lack}")
        applied = np.array([applied_map[n] for n in nodes])
    else:
        applied = np.full(len(nodes), float(applied_delay_units))
    info = {
        "n_rows": int(len(x)),
        "n_groups": len(rows),
        "max_abs_residual_m": float(np.abs(resid).max()),
        "rms_residual_m": float(np.sqrt(np.mean(resid**2))),
        "max_rejected_fraction": float(rej.max()),
        "correction_units": corr.tolist(),
    }
    return AntennaDelayCalibration(
        nodes, (applied + corr).tolist(), applied.tolist(), method="frame_lstsq", info=info
    )
