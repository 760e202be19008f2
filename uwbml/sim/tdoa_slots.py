"""Downlink-TDOA slot physics (FlexTDOA, P6; thesis ch. 5): timing, noise and the slot simulator.

Pure functions, vectorised over slots and responses (moved here from
:mod:`uwbml.envs.tdoa_scheduling`, which re-exports them: issue 17):

* :func:`slot_duration_s` -- P6 eq. (20) / Table 1, ``t_TS = 2.5 + 0.85 K`` ms.
* :func:`reply_delay_s` -- a responder's processing time for response index k.
* :func:`table2_noise_model` -- timestamp and CFO-estimation noise calibrated so the
  TDOA error per response index has P6 Table 2's mean and sigma (9.0 cm first,
  13.5 cm ninth).
* :func:`simulate_tdoa_slots` -- clocks (P6 eqs. 9-11), CFO correction (eq. 12),
  TDOA (eq. 8), NLOS excess delay on obstructed tag links; slots of several tags at once
  with per-slot clocks and :func:`slot_noise_draws` made from each tag's own generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError
from ..rng import RNGLike, as_generator

__all__ = [
    "C_M_S",
    "TABLE2_TDOA_CM",
    "TdoaNoiseModel",
    "default_anchor_layout",
    "reply_delay_s",
    "simulate_tdoa_slots",
    "slot_duration_s",
    "slot_noise_draws",
    "table2_noise_model",
]

C_M_S = 299_792_458.0

# P6 eq. (20) terms, seconds
T_GUARD_S = 250e-6
T_REQ_SUBSLOT_S = 2000e-6
T_REQ_PROCESS_S = 250e-6
T_RESP_SUBSLOT_S = 250e-6
T_RESP_PROCESS_PER_RESPONSE_S = 600e-6

#: P6 Table 2, TDOA rows: response index -> (mean cm, sigma cm)
TABLE2_TDOA_CM = {1: (0.7, 9.0), 9: (1.3, 13.5)}


def slot_duration_s(k) -> np.ndarray:
    """Duration of one time slot with ``k`` responses, P6 eq. (20) (= Table 1).

    ``t_TS = t_guard + t_req + t_proc_req + K t_resp + K * 600 us = 2.5 ms + 0.85 ms K``.

    Parameters
    ----------
    k : int or array_like of int
        Number of responses (>= 0).

    Returns
    -------
    ndarray of float, seconds, same shape as ``k``.
    """
    k = np.asarray(k)
    if np.any(k < 0):
        raise InvalidValueError(f"number of responses k must be >= 0, got {k}")
    return (
        T_GUARD_S
        + T_REQ_SUBSLOT_S
        + T_REQ_PROCESS_S
        + k * T_RESP_SUBSLOT_S
        + k * T_RESP_PROCESS_PER_RESPONSE_S
    )


def reply_delay_s(response_index) -> np.ndarray:
    """Processing time ``Delta T_j`` of the responder in subslot ``k`` (1-based), seconds.

    Measured from the responder's reception of the request (start of the request
    subslot) to its response: ``t_req + t_proc_req + (k - 1) t_resp`` (P6 sec. III-D,
    "wait (k - 1) x t_subslot^resp and then answer").  The first response waits
    2.25 ms, the ninth 4.25 ms.
    """
    k = np.asarray(response_index)
    if np.any(k < 1):
        raise InvalidValueError(f"response_index is 1-based, got {k}")
    return T_REQ_SUBSLOT_S + T_REQ_PROCESS_S + (k - 1) * T_RESP_SUBSLOT_S


@dataclass(frozen=True)
class TdoaNoiseModel:
    """Per-message error sources of one DL-TDOA measurement.

    Attributes
    ----------
    timestamp_sigma_m : float
        Std of the tag's RX timestamp of each message (request and responses), metres.
        The request's error is common to all TDOAs of a slot (P6 sec. VI-A).
    timestamp_bias_m : float
        Constant offset of a response timestamp relative to the request's, metres.
    cfo_error_sigma : float
        Std of the CFO estimate ``e_Tj`` (dimensionless, 1e-6 = 1 ppm); it multiplies
        the processing time in eq. (12), hence noise grows with the response index.
    cfo_error_mean : float
        Mean of the CFO estimation error (dimensionless).
    """

    timestamp_sigma_m: float
    timestamp_bias_m: float
    cfo_error_sigma: float
    cfo_error_mean: float

    def tdoa_moments_m(self, response_index) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (mean, sigma) of the TDOA error in metres for response index k."""
        path = C_M_S * reply_delay_s(response_index)
        mean = self.timestamp_bias_m + path * self.cfo_error_mean
        sigma = np.sqrt(2 * self.timestamp_sigma_m**2 + (path * self.cfo_error_sigma) ** 2)
        return mean, sigma


def table2_noise_model(table: dict[int, tuple[float, float]] | None = None) -> TdoaNoiseModel:
    """Calibrate :class:`TdoaNoiseModel` to P6 Table 2 (TDOA, responses 1 and 9).

    With ``D_k = reply_delay_s(k)`` the model gives (ignoring ppm-order factors)
    ``sigma_k^2 = 2 s_ts^2 + (c D_k s_cfo)^2`` and ``mean_k = b_ts + c D_k m_cfo``; two
    table rows fix the four parameters.  P6's values give ``s_ts = 4.6 cm``
    and ``s_cfo = 0.093 ppm``, a plausible DW3000 CFO-estimate precision.
    """
    table = dict(TABLE2_TDOA_CM if table is None else table)
    if len(table) != 2:
        raise InvalidValueError(f"table needs exactly two response indices, got {sorted(table)}")
    (k1, (m1, s1)), (k2, (m2, s2)) = sorted(table.items())
    p1, p2 = C_M_S * reply_delay_s(k1), C_M_S * reply_delay_s(k2)
    s1, s2, m1, m2 = s1 / 100, s2 / 100, m1 / 100, m2 / 100
    cfo_var = (s2**2 - s1**2) / (p2**2 - p1**2)
    ts_var = (s1**2 - cfo_var * p1**2) / 2
    if cfo_var < 0 or ts_var < 0:
        raise InvalidValueError(f"table {table} is not consistent with sigma growing with the reply delay")
    cfo_mean = (m2 - m1) / (p2 - p1)
    return TdoaNoiseModel(
        timestamp_sigma_m=float(np.sqrt(ts_var)),
        timestamp_bias_m=float(m1 - cfo_mean * p1),
        cfo_error_sigma=float(np.sqrt(cfo_var)),
        cfo_error_mean=float(cfo_mean),
    )


def default_anchor_layout(n_anchors: int = 10) -> np.ndarray:
    """P6-like office layout (6.5 m x 5 m x 3 m), metres, shape (n_anchors, 3).

    As in P6 Fig. 6, A0-A3 and A9 are on the ceiling, A4 on the floor, A5-A8 on
    tables; anchors 10-15 add further ceiling/table nodes.  5 <= n_anchors <= 16.
    """
    layout = np.array(
        [
            [0.3, 0.3, 2.9],
            [6.2, 0.4, 2.9],
            [6.1, 4.7, 2.9],
            [0.4, 4.6, 2.9],
            [3.2, 0.2, 0.1],
            [0.6, 2.4, 0.75],
            [5.9, 2.6, 0.75],
            [2.2, 4.7, 0.75],
            [4.4, 0.5, 0.75],
            [3.3, 2.5, 2.9],
            [1.8, 1.2, 2.9],
            [4.8, 3.8, 2.9],
            [1.2, 3.6, 0.75],
            [5.2, 1.4, 0.75],
            [3.2, 4.8, 0.1],
            [0.2, 1.5, 1.5],
        ]
    )
    if not 5 <= int(n_anchors) <= len(layout):
        raise InvalidValueError(
            f"n_anchors must be in [5, {len(layout)}] for the default layout, got {n_anchors}; "
            "pass anchor_positions_m for other sizes"
        )
    return layout[: int(n_anchors)].copy()


def slot_noise_draws(rng: np.random.Generator, n_slots: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The standardised random draws of ``n_slots`` slots of ``k`` responses, in :func:`simulate_tdoa_slots`' order.

    Returns
    -------
    z_timestamp : ndarray (n_slots, k + 1)
        Standard normal, the RX timestamp noise of the request (column 0) and each response.
    z_cfo : ndarray (n_slots, k)
        Standard normal, the CFO estimation error of each response.
    z_excess : ndarray (n_slots, k + 1)
        Standard exponential, the NLOS excess path of each link (used where obstructed).
    """
    return (
        rng.standard_normal((n_slots, k + 1)),
        rng.standard_normal((n_slots, k)),
        rng.exponential(1.0, (n_slots, k + 1)),
    )


def simulate_tdoa_slots(
    anchors_m: np.ndarray,
    tag_m: np.ndarray,
    initiators: np.ndarray,
    responders: np.ndarray,
    *,
    tag_clock_error,
    anchor_clock_error: np.ndarray,
    obstructed: np.ndarray,
    noise: TdoaNoiseModel,
    delta_m: float,
    delta_spread_m: float,
    cfo_correction: bool = True,
    rng: RNGLike = None,
    draws: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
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
    tag_clock_error : float or ndarray (S,)
        Additive clock error ``e_T`` of the tag (dimensionless, 20e-6 = 20 ppm); one per
        slot where the slots belong to different tags (the batched environment).
    anchor_clock_error : ndarray (N,) or (S, N)
        Additive clock errors ``e_j`` of the anchors, shared or per slot.
    obstructed : ndarray of bool (N,)
        Anchors whose link to the tag is obstructed.
    noise : TdoaNoiseModel
    delta_m, delta_spread_m : float
    cfo_correction : bool
    rng : Generator, int or None
    draws : tuple of three ndarrays, optional
        :func:`slot_noise_draws` already made (then ``rng`` is not used): slots of several
        tags, each drawn from its own generator, simulated at once.

    Returns
    -------
    dict with ``tdoa_m`` (S, K) measured distance differences ``d_Tj - d_Ti`` (NaN on
    padding), ``tdoa_true_m`` (S, K), ``valid`` (S, K) bool, ``nlos_delta_m`` (S, K+1)
    excess path of the request (column 0) and each response.
    """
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
    z_ts, z_cfo, z_exc = slot_noise_draws(as_generator(rng), n_slots, k) if draws is None else draws
    n_ts = z_ts * noise.timestamp_sigma_m
    eps = noise.cfo_error_mean + noise.cfo_error_sigma * z_cfo
    excess = delta_m + z_exc * delta_spread_m
    obstructed = np.asarray(obstructed, dtype=bool)
    nodes = np.concatenate([init[:, None], rj], axis=1)
    nlos = np.where(obstructed[nodes], excess, 0.0)

    e_t = np.asarray(tag_clock_error, dtype=float)
    e_t = float(e_t) if e_t.ndim == 0 else e_t[:, None]
    clocks = np.asarray(anchor_clock_error, dtype=float)
    e_j = clocks[rj] if clocks.ndim == 1 else clocks[rows, rj]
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
