"""Two-way ranging at timestamp level, vectorised over links.

Every scheme here simulates the timestamps the two clocks actually record and
then applies the scheme's own ToF formula to them, so clock drift, antenna
delays, timestamp noise and timestamp quantisation enter the estimate the way
they do on a chip (not through a closed-form error).  Closed-form errors are
provided separately (``*_error_s``) so tests can check one against the other.

Clock model
-----------
Node ``k`` reads local time ``t_local = (1 + e_k) * t_true + offset_k`` where
``e_k`` is the fractional frequency error of its crystal (``ppm * 1e-6``) and
``offset_k`` an arbitrary phase.  A receive timestamp additionally carries
Gaussian noise (leading-edge detection), then every timestamp is quantised to
the counter's LSB by ``floor`` (a counter holds the last completed tick).  The
DW1000 counter runs at 128 * 499.2 MHz, one LSB = 15.65 ps (DW1000 UM 7.2.14).

Antenna delays
--------------
A TX timestamp marks the digital event; the pulse leaves the antenna
``tx_delay`` later.  A pulse reaching the antenna is timestamped ``rx_delay``
later.  Pass the part of the delays that the chip's antenna-delay setting does
*not* compensate.  In every scheme here each round trip contains exactly one
TX and one RX delay of each node, so the ToF estimate grows by
``(tx_i + rx_i + tx_r + rx_r) / 2`` (seed 000 eq. (2) applied to both legs).

Reply times
-----------
Reply (processing) times are given as *true* durations between a node's RX
and TX timestamp events.  With that convention the closed forms below are
exact, not first-order.

Schemes and sources
-------------------
* SS-TWR: thesis eq. (2.2), P1/P2 eq. (2); error P1/P2 eq. (3).
* DS-TWR (symmetric): thesis eq. (2.3).
* Alternative DS-TWR: thesis eq. (2.4) (the "asymmetric" formula).
* 4M-AltDS-TWR: seed 000 eqs. (4a), (4b), (16), (17); error eq. (5)/(20).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InvalidValueError
from ..rng import RNGLike, as_generator

__all__ = [
    "SPEED_OF_LIGHT_M_S",
    "DW1000_TIMESTAMP_LSB_S",
    "TWR_SCHEMES",
    "quantise_timestamps_s",
    "ss_twr_tof_s",
    "ds_twr_tof_s",
    "alt_ds_twr_tof_s",
    "four_msg_alt_ds_twr_tof_s",
    "simulate_twr_tof_s",
    "simulate_twr_range_m",
    "ss_twr_error_s",
    "ds_twr_error_s",
    "alt_ds_twr_error_s",
    "four_msg_alt_ds_twr_error_s",
    "antenna_delay_error_s",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0

#: one tick of the DW1000/DW3000 system counter, 1 / (128 * 499.2 MHz) = 15.65 ps
DW1000_TIMESTAMP_LSB_S = 1.0 / (128 * 499.2e6)

#: scheme ids understood by :func:`simulate_twr_tof_s`
TWR_SCHEMES = ("ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr")

FourMsgForm = Literal["17", "16a", "16b"]


# ---- clock -------------------------------------------------------------------
class _Clock:
    """Local clock of one node (per link): drift, phase, RX noise, quantisation."""

    def __init__(self, drift, offset_s, noise_std_s, lsb_s, gen):
        self.k = 1.0 + drift
        self.offset_s = offset_s
        self.noise_std_s = noise_std_s
        self.lsb_s = lsb_s
        self.gen = gen

    def tx(self, t_true_s: np.ndarray) -> np.ndarray:
        return quantise_timestamps_s(self.k * t_true_s + self.offset_s, self.lsb_s)

    def rx(self, t_true_s: np.ndarray) -> np.ndarray:
        local = self.k * t_true_s + self.offset_s
        if np.any(self.noise_std_s > 0):
            local = local + self.noise_std_s * self.gen.standard_normal(local.shape)
        return quantise_timestamps_s(local, self.lsb_s)


def quantise_timestamps_s(local_time_s: ArrayLike, lsb_s: float) -> np.ndarray:
    """Quantise local timestamps to a counter LSB (floor: last completed tick).

    Parameters
    ----------
    local_time_s : array_like
        Local clock readings (s).
    lsb_s : float
        Counter resolution (s); ``0`` disables quantisation.

    Returns
    -------
    ndarray
        ``floor(t / lsb) * lsb``; the error ``t - q`` is uniform on ``[0, lsb)``
        when the sub-tick phase is uniform.

    Examples
    --------
    >>> float(quantise_timestamps_s(2.7e-11, 1e-11))
    2e-11
    """
    t = np.asarray(local_time_s, dtype=float)
    lsb_s = float(lsb_s)
    if lsb_s < 0 or not np.isfinite(lsb_s):
        raise InvalidValueError(f"timestamp_lsb_s must be a finite value >= 0 (0 = off), got {lsb_s}")
    if lsb_s == 0:
        return t
    return np.floor(t / lsb_s) * lsb_s


def _prepare(tof_s, replies, drifts, delays, offsets, noise_std_s, lsb_s, rng):
    tof = np.asarray(tof_s, dtype=float)
    if np.any(~np.isfinite(tof)) or np.any(tof < 0):
        raise InvalidValueError("tof_s must be finite and >= 0 (seconds of true time of flight)")
    arrays = {"tof_s": tof}
    for name, v in {**replies, **drifts, **delays, **offsets}.items():
        a = np.asarray(v, dtype=float)
        if np.any(~np.isfinite(a)):
            raise InvalidValueError(f"{name} must be finite, got non-finite values")
        arrays[name] = a
    for name in replies:
        if np.any(arrays[name] <= 0):
            raise InvalidValueError(
                f"{name} must be > 0 s (a reply/processing time), got min {arrays[name].min()}"
            )
    for name in drifts:
        if np.any(np.abs(arrays[name]) >= 1e-2):
            raise InvalidValueError(
                f"{name} is a fractional frequency error (ppm * 1e-6); |value| >= 1e-2 "
                f"looks like ppm were passed unscaled (max |value| {np.abs(arrays[name]).max()})"
            )
    noise = np.asarray(noise_std_s, dtype=float)
    if np.any(noise < 0) or np.any(~np.isfinite(noise)):
        raise InvalidValueError(f"timestamp_noise_std_s must be finite and >= 0, got {noise_std_s}")
    shape = np.broadcast_shapes(*(a.shape for a in arrays.values()), noise.shape)
    out = {k: np.broadcast_to(v, shape).astype(float) for k, v in arrays.items()}
    gen = as_generator(rng) if np.any(noise > 0) else None
    return out, noise, float(lsb_s), gen


def _clocks(a, noise, lsb_s, gen):
    ci = _Clock(a["clock_drift_init"], a["clock_offset_init_s"], noise, lsb_s, gen)
    cr = _Clock(a["clock_drift_resp"], a["clock_offset_resp_s"], noise, lsb_s, gen)
    return ci, cr


# ---- schemes -----------------------------------------------------------------
def ss_twr_tof_s(
    tof_s: ArrayLike,
    *,
    reply_resp_s: ArrayLike,
    clock_drift_init: ArrayLike = 0.0,
    clock_drift_resp: ArrayLike = 0.0,
    tx_delay_init_s: ArrayLike = 0.0,
    rx_delay_init_s: ArrayLike = 0.0,
    tx_delay_resp_s: ArrayLike = 0.0,
    rx_delay_resp_s: ArrayLike = 0.0,
    clock_offset_init_s: ArrayLike = 0.0,
    clock_offset_resp_s: ArrayLike = 0.0,
    timestamp_noise_std_s: float = 0.0,
    timestamp_lsb_s: float = 0.0,
    resp_clock_offset_estimate: ArrayLike | None = None,
    rng: RNGLike = None,
) -> np.ndarray:
    """Single-sided TWR ToF estimate from simulated timestamps.

    Message flow: initiator TX ``t1`` -> responder RX ``t2``; responder TX
    ``t3 = t2 + reply`` -> initiator RX ``t4``.  Estimate (thesis eq. (2.2))::

        Tp = ((t4 - t1) - (t3 - t2)) / 2

    Parameters
    ----------
    tof_s : array_like
        True time of flight (s), shape broadcastable with the other arrays.
    reply_resp_s : array_like
        Responder processing time ``T_proc`` (true duration, s).
    clock_drift_init, clock_drift_resp : array_like
        Fractional frequency errors ``e = ppm * 1e-6`` of initiator/responder.
    tx_delay_init_s, rx_delay_init_s, tx_delay_resp_s, rx_delay_resp_s : array_like
        Uncompensated TX/RX antenna delays of each node (s).
    clock_offset_init_s, clock_offset_resp_s : array_like
        Clock phase (s) at true time 0; only matters for quantisation.
    timestamp_noise_std_s : float
        Std of Gaussian noise added to each RX timestamp (s).
    timestamp_lsb_s : float
        Timestamp quantisation step (s); 0 disables.
    resp_clock_offset_estimate : array_like or None
        Initiator's estimate of ``e_resp - e_init`` (e.g. from the DW1000
        carrier integrator).  When given, the reported reply interval is
        multiplied by ``1 - estimate`` before eq. (2.2), as Decawave's SS-TWR
        examples do; ``None`` applies no correction.
    rng : Generator, int or None
        Source of timestamp noise.

    Returns
    -------
    ndarray
        Estimated ToF (s).

    Examples
    --------
    >>> est = ss_twr_tof_s(1e-8, reply_resp_s=1e-3, clock_drift_init=1e-6, clock_drift_resp=-1e-6)
    >>> round(float((est - 1e-8) * 1e12), 3)  # ps; e1*Tp + Tproc*(e1 - e2)/2, P2 eq. (3)
    1000.01
    """
    a, noise, lsb, gen = _prepare(
        tof_s,
        {"reply_resp_s": reply_resp_s},
        {"clock_drift_init": clock_drift_init, "clock_drift_resp": clock_drift_resp},
        {
            "tx_delay_init_s": tx_delay_init_s,
            "rx_delay_init_s": rx_delay_init_s,
            "tx_delay_resp_s": tx_delay_resp_s,
            "rx_delay_resp_s": rx_delay_resp_s,
        },
        {"clock_offset_init_s": clock_offset_init_s, "clock_offset_resp_s": clock_offset_resp_s},
        timestamp_noise_std_s,
        timestamp_lsb_s,
        rng,
    )
    ci, cr = _clocks(a, noise, lsb, gen)
    tof = a["tof_s"]
    leg_ir = a["tx_delay_init_s"] + tof + a["rx_delay_resp_s"]
    leg_ri = a["tx_delay_resp_s"] + tof + a["rx_delay_init_s"]
    tau1 = np.zeros_like(tof)
    tau2 = tau1 + leg_ir
    tau3 = tau2 + a["reply_resp_s"]
    tau4 = tau3 + leg_ri
    t1, t4 = ci.tx(tau1), ci.rx(tau4)
    t2, t3 = cr.rx(tau2), cr.tx(tau3)
    reply = t3 - t2
    if resp_clock_offset_estimate is not None:
        reply = reply * (1.0 - np.asarray(resp_clock_offset_estimate, dtype=float))
    return 0.5 * ((t4 - t1) - reply)  # thesis eq. (2.2)


def _three_message_timestamps(a, noise, lsb, gen):
    """POLL (i->r), RESP (r->i), FINAL (i->r): timestamps t1..t6 (thesis Fig. 2.4b)."""
    ci, cr = _clocks(a, noise, lsb, gen)
    tof = a["tof_s"]
    leg_ir = a["tx_delay_init_s"] + tof + a["rx_delay_resp_s"]
    leg_ri = a["tx_delay_resp_s"] + tof + a["rx_delay_init_s"]
    tau1 = np.zeros_like(tof)
    tau2 = tau1 + leg_ir
    tau3 = tau2 + a["reply_resp_s"]
    tau4 = tau3 + leg_ri
    tau5 = tau4 + a["reply_init_s"]
    tau6 = tau5 + leg_ir
    t1, t4, t5 = ci.tx(tau1), ci.rx(tau4), ci.tx(tau5)
    t2, t3, t6 = cr.rx(tau2), cr.tx(tau3), cr.rx(tau6)
    round1, reply1 = t4 - t1, t3 - t2  # initiator round, responder reply
    round2, reply2 = t6 - t3, t5 - t4  # responder round, initiator reply
    return round1, reply1, round2, reply2


def _three_message_intervals(
    tof_s,
    reply_resp_s,
    reply_init_s,
    drift_i,
    drift_r,
    tx_i,
    rx_i,
    tx_r,
    rx_r,
    off_i,
    off_r,
    noise,
    lsb,
    rng,
):
    a, noise, lsb, gen = _prepare(
        tof_s,
        {"reply_resp_s": reply_resp_s, "reply_init_s": reply_init_s},
        {"clock_drift_init": drift_i, "clock_drift_resp": drift_r},
        {
            "tx_delay_init_s": tx_i,
            "rx_delay_init_s": rx_i,
            "tx_delay_resp_s": tx_r,
            "rx_delay_resp_s": rx_r,
        },
        {"clock_offset_init_s": off_i, "clock_offset_resp_s": off_r},
        noise,
        lsb,
        rng,
    )
    return _three_message_timestamps(a, noise, lsb, gen)


def ds_twr_tof_s(
    tof_s: ArrayLike,
    *,
    reply_resp_s: ArrayLike,
    reply_init_s: ArrayLike,
    clock_drift_init: ArrayLike = 0.0,
    clock_drift_resp: ArrayLike = 0.0,
    tx_delay_init_s: ArrayLike = 0.0,
    rx_delay_init_s: ArrayLike = 0.0,
    tx_delay_resp_s: ArrayLike = 0.0,
    rx_delay_resp_s: ArrayLike = 0.0,
    clock_offset_init_s: ArrayLike = 0.0,
    clock_offset_resp_s: ArrayLike = 0.0,
    timestamp_noise_std_s: float = 0.0,
    timestamp_lsb_s: float = 0.0,
    rng: RNGLike = None,
) -> np.ndarray:
    """Symmetric double-sided TWR ToF estimate from simulated timestamps.

    Three messages POLL, RESP, FINAL (thesis Fig. 2.4b); estimate
    (thesis eq. (2.3))::

        Tp = (Tround1 - Tproc1 + Tround2 - Tproc2) / 4

    with ``Tround1``/``Tproc2`` measured by the initiator and
    ``Tproc1``/``Tround2`` by the responder.

    Parameters
    ----------
    tof_s : array_like
        True time of flight (s).
    reply_resp_s : array_like
        ``Tproc1``: responder's POLL-RX to RESP-TX time (true, s).
    reply_init_s : array_like
        ``Tproc2``: initiator's RESP-RX to FINAL-TX time (true, s).
    clock_drift_init, clock_drift_resp, tx_delay_init_s, rx_delay_init_s, \
tx_delay_resp_s, rx_delay_resp_s, clock_offset_init_s, clock_offset_resp_s, \
timestamp_noise_std_s, timestamp_lsb_s, rng
        As in :func:`ss_twr_tof_s`.

    Returns
    -------
    ndarray
        Estimated ToF (s).  Drift error: :func:`ds_twr_error_s`.
    """
    round1, reply1, round2, reply2 = _three_message_intervals(
        tof_s,
        reply_resp_s,
        reply_init_s,
        clock_drift_init,
        clock_drift_resp,
        tx_delay_init_s,
        rx_delay_init_s,
        tx_delay_resp_s,
        rx_delay_resp_s,
        clock_offset_init_s,
        clock_offset_resp_s,
        timestamp_noise_std_s,
        timestamp_lsb_s,
        rng,
    )
    return (round1 - reply1 + round2 - reply2) / 4.0  # thesis eq. (2.3)


def alt_ds_twr_tof_s(
    tof_s: ArrayLike,
    *,
    reply_resp_s: ArrayLike,
    reply_init_s: ArrayLike,
    clock_drift_init: ArrayLike = 0.0,
    clock_drift_resp: ArrayLike = 0.0,
    tx_delay_init_s: ArrayLike = 0.0,
    rx_delay_init_s: ArrayLike = 0.0,
    tx_delay_resp_s: ArrayLike = 0.0,
    rx_delay_resp_s: ArrayLike = 0.0,
    clock_offset_init_s: ArrayLike = 0.0,
    clock_offset_resp_s: ArrayLike = 0.0,
    timestamp_noise_std_s: float = 0.0,
    timestamp_lsb_s: float = 0.0,
    rng: RNGLike = None,
) -> np.ndarray:
    """Alternative (asymmetric) DS-TWR ToF estimate from simulated timestamps.

    Same three messages as :func:`ds_twr_tof_s`; estimate (thesis eq. (2.4))::

        Tp = (Tround1 * Tround2 - Tproc1 * Tproc2)
             / (Tround1 + Tround2 + Tproc1 + Tproc2)

    Parameters and return value as in :func:`ds_twr_tof_s`.  Drift error:
    :func:`alt_ds_twr_error_s` (independent of the reply times).
    """
    round1, reply1, round2, reply2 = _three_message_intervals(
        tof_s,
        reply_resp_s,
        reply_init_s,
        clock_drift_init,
        clock_drift_resp,
        tx_delay_init_s,
        rx_delay_init_s,
        tx_delay_resp_s,
        rx_delay_resp_s,
        clock_offset_init_s,
        clock_offset_resp_s,
        timestamp_noise_std_s,
        timestamp_lsb_s,
        rng,
    )
    # thesis eq. (2.4)
    return (round1 * round2 - reply1 * reply2) / (round1 + round2 + reply1 + reply2)


def four_msg_alt_ds_twr_tof_s(
    tof_s: ArrayLike,
    *,
    reply_resp_s: ArrayLike,
    reply_init_s: ArrayLike,
    gap_resp_s: ArrayLike | None = None,
    clock_drift_init: ArrayLike = 0.0,
    clock_drift_resp: ArrayLike = 0.0,
    tx_delay_init_s: ArrayLike = 0.0,
    rx_delay_init_s: ArrayLike = 0.0,
    tx_delay_resp_s: ArrayLike = 0.0,
    rx_delay_resp_s: ArrayLike = 0.0,
    clock_offset_init_s: ArrayLike = 0.0,
    clock_offset_resp_s: ArrayLike = 0.0,
    timestamp_noise_std_s: float = 0.0,
    timestamp_lsb_s: float = 0.0,
    form: FourMsgForm = "17",
    rng: RNGLike = None,
) -> np.ndarray:
    """4M-AltDS-TWR (Liu et al., seed 000) ToF estimate from simulated timestamps.

    Four messages; node *a* (initiator) stamps ``t1, t4, t6, t7``, node *b*
    (responder) stamps ``t2, t3, t5, t8`` -- the only assignment for which
    seed 000 eqs. (12) and (18) hold (``R_a, D_a`` on one clock, ``R_b, D_b``
    on the other)::

        msg 1  a TX t1 -> b RX t2      D_b = t3 - t2   (responder reply)
        msg 2  b TX t3 -> a RX t4      R_a = t4 - t1   (eq. 4b)
        msg 3  b TX t5 -> a RX t6      D_a = t7 - t6   (initiator reply)
        msg 4  a TX t7 -> b RX t8      R_b = t8 - t5

    Estimate, seed 000 eq. (4a) = (17)::

        T_f = (R_a R_b - D_a D_b) / (R_a + D_a + R_b + D_b)

    or the two halves of eq. (16) with ``form="16a"`` (denominator
    ``2 (R_a + D_a)``) / ``form="16b"`` (``2 (R_b + D_b)``).

    Parameters
    ----------
    tof_s : array_like
        True time of flight (s).
    reply_resp_s : array_like
        ``D_b``: responder's RX(t2)-to-TX(t3) time (true, s).
    reply_init_s : array_like
        ``D_a``: initiator's RX(t6)-to-TX(t7) time (true, s).
    gap_resp_s : array_like or None
        Responder's time from ``t3`` to ``t5`` (true, s); ``None`` uses
        ``reply_resp_s``.  With a constant crystal error it does not change
        the estimate (only differences on one clock enter eq. (4b)).
    form : {"17", "16a", "16b"}
        Which ToF formula of seed 000 to apply.
    clock_drift_init, clock_drift_resp, tx_delay_init_s, rx_delay_init_s, \
tx_delay_resp_s, rx_delay_resp_s, clock_offset_init_s, clock_offset_resp_s, \
timestamp_noise_std_s, timestamp_lsb_s, rng
        As in :func:`ss_twr_tof_s` (initiator = node *a*).

    Returns
    -------
    ndarray
        Estimated ToF (s).  Drift error: :func:`four_msg_alt_ds_twr_error_s`.
    """
    if form not in ("17", "16a", "16b"):
        raise InvalidValueError(f"form must be '17', '16a' or '16b' (seed 000 eq. numbers), got {form!r}")
    gap = reply_resp_s if gap_resp_s is None else gap_resp_s
    a, noise, lsb, gen = _prepare(
        tof_s,
        {"reply_resp_s": reply_resp_s, "reply_init_s": reply_init_s, "gap_resp_s": gap},
        {"clock_drift_init": clock_drift_init, "clock_drift_resp": clock_drift_resp},
        {
            "tx_delay_init_s": tx_delay_init_s,
            "rx_delay_init_s": rx_delay_init_s,
            "tx_delay_resp_s": tx_delay_resp_s,
            "rx_delay_resp_s": rx_delay_resp_s,
        },
        {"clock_offset_init_s": clock_offset_init_s, "clock_offset_resp_s": clock_offset_resp_s},
        timestamp_noise_std_s,
        timestamp_lsb_s,
        rng,
    )
    ca, cb = _clocks(a, noise, lsb, gen)
    tof = a["tof_s"]
    leg_ab = a["tx_delay_init_s"] + tof + a["rx_delay_resp_s"]
    leg_ba = a["tx_delay_resp_s"] + tof + a["rx_delay_init_s"]
    tau1 = np.zeros_like(tof)
    tau2 = tau1 + leg_ab
    tau3 = tau2 + a["reply_resp_s"]
    tau4 = tau3 + leg_ba
    tau5 = tau3 + a["gap_resp_s"]
    tau6 = tau5 + leg_ba
    tau7 = tau6 + a["reply_init_s"]
    tau8 = tau7 + leg_ab
    t1, t4, t6, t7 = ca.tx(tau1), ca.rx(tau4), ca.rx(tau6), ca.tx(tau7)
    t2, t3, t5, t8 = cb.rx(tau2), cb.tx(tau3), cb.tx(tau5), cb.rx(tau8)
    r_a, d_a = t4 - t1, t7 - t6  # seed 000 eq. (4b)
    r_b, d_b = t8 - t5, t3 - t2
    num = r_a * r_b - d_a * d_b
    if form == "16a":
        return num / (2.0 * (r_a + d_a))  # seed 000 eq. (16), first form
    if form == "16b":
        return num / (2.0 * (r_b + d_b))  # seed 000 eq. (16), second form
    return num / (r_a + d_a + r_b + d_b)  # seed 000 eq. (4a) = (17)


_SCHEME_FUNCS = {
    "ss_twr": ss_twr_tof_s,
    "ds_twr": ds_twr_tof_s,
    "alt_ds_twr": alt_ds_twr_tof_s,
    "4m_alt_ds_twr": four_msg_alt_ds_twr_tof_s,
}


def simulate_twr_tof_s(
    scheme: str,
    tof_s: ArrayLike,
    *,
    reply_resp_s: ArrayLike,
    reply_init_s: ArrayLike | None = None,
    **kwargs,
) -> np.ndarray:
    """Dispatch to one scheme's timestamp simulator by id.

    Parameters
    ----------
    scheme : {"ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr"}
    tof_s : array_like
        True time of flight (s).
    reply_resp_s : array_like
        Responder reply time (true, s).
    reply_init_s : array_like or None
        Initiator reply time (true, s) for the double-sided schemes; ``None``
        uses ``reply_resp_s`` (symmetric).  Ignored by SS-TWR.
    **kwargs
        Passed to the scheme function (clock drifts, antenna delays, noise,
        quantisation, ``rng``).

    Returns
    -------
    ndarray
        Estimated ToF (s).
    """
    try:
        func = _SCHEME_FUNCS[scheme]
    except KeyError:
        raise InvalidValueError(f"unknown TWR scheme {scheme!r}; expected one of {TWR_SCHEMES}") from None
    if scheme == "ss_twr":
        return func(tof_s, reply_resp_s=reply_resp_s, **kwargs)
    if reply_init_s is None:
        reply_init_s = reply_resp_s
    return func(tof_s, reply_resp_s=reply_resp_s, reply_init_s=reply_init_s, **kwargs)


def simulate_twr_range_m(scheme: str, distance_m: ArrayLike, **kwargs) -> np.ndarray:
    """Like :func:`simulate_twr_tof_s` but from/to distances in metres."""
    tof = np.asarray(distance_m, dtype=float) / SPEED_OF_LIGHT_M_S
    return SPEED_OF_LIGHT_M_S * simulate_twr_tof_s(scheme, tof, **kwargs)


# ---- closed forms --------------------------------------------------------------
def ss_twr_error_s(
    tof_s: ArrayLike,
    reply_resp_s: ArrayLike,
    clock_drift_init: ArrayLike,
    clock_drift_resp: ArrayLike,
) -> np.ndarray:
    """SS-TWR ToF error from clock drift (estimate - true, s).

    P1 eq. (3) = P2 eq. (3) (thesis appendix, citing Decawave APS011)::

        e_Tp = e1 * Tp + 0.5 * Tproc * (e1 - e2)

    with ``e1``/``e2`` the fractional clock errors of the initiator/responder,
    ``Tp`` the true ToF and ``Tproc`` the responder's (true) processing time.
    Exact under the clock model of this module.
    """
    e1 = np.asarray(clock_drift_init, dtype=float)
    e2 = np.asarray(clock_drift_resp, dtype=float)
    return e1 * np.asarray(tof_s, dtype=float) + 0.5 * np.asarray(reply_resp_s, dtype=float) * (
        e1 - e2
    )


def ds_twr_error_s(
    tof_s: ArrayLike,
    reply_resp_s: ArrayLike,
    reply_init_s: ArrayLike,
    clock_drift_init: ArrayLike,
    clock_drift_resp: ArrayLike,
) -> np.ndarray:
    """Symmetric DS-TWR (thesis eq. (2.3)) ToF error from clock drift (s).

    From eq. (2.3) with ``Tround1 = k1 (2 Tp + Tproc1)``, ``Tproc1 = k2 Tproc1``,
    ``Tround2 = k2 (2 Tp + Tproc2)``, ``Tproc2 = k1 Tproc2`` (``k = 1 + e``)::

        e_Tp = Tp (e1 + e2) / 2 + (e1 - e2) (Tproc1 - Tproc2) / 4

    The reply-time term -- SS-TWR's dominant error -- cancels when the two
    processing times are equal (thesis sec. 2.2.1).
    """
    e1 = np.asarray(clock_drift_init, dtype=float)
    e2 = np.asarray(clock_drift_resp, dtype=float)
    tp = np.asarray(tof_s, dtype=float)
    d = np.asarray(reply_resp_s, dtype=float) - np.asarray(reply_init_s, dtype=float)
    return 0.5 * tp * (e1 + e2) + 0.25 * (e1 - e2) * d


def alt_ds_twr_error_s(
    tof_s: ArrayLike, clock_drift_init: ArrayLike, clock_drift_resp: ArrayLike
) -> np.ndarray:
    """Alternative DS-TWR (thesis eq. (2.4)) ToF error from clock drift (s).

    Substituting the drifted intervals into eq. (2.4), the numerator is
    ``k1 k2 * 2 Tp (2 Tp + Tproc1 + Tproc2)`` (seed 000 eq. (14)) and the
    denominator ``(k1 + k2)(2 Tp + Tproc1 + Tproc2)``, so exactly::

        Tp_est = 2 k1 k2 / (k1 + k2) * Tp
        e_Tp   = Tp (e1 + e2 + 2 e1 e2) / (2 + e1 + e2)  ~  Tp (e1 + e2) / 2

    independent of the (possibly asymmetric) reply times.
    """
    e1 = np.asarray(clock_drift_init, dtype=float)
    e2 = np.asarray(clock_drift_resp, dtype=float)
    return np.asarray(tof_s, dtype=float) * (e1 + e2 + 2.0 * e1 * e2) / (2.0 + e1 + e2)


def four_msg_alt_ds_twr_error_s(
    tof_s: ArrayLike,
    clock_drift_init: ArrayLike,
    clock_drift_resp: ArrayLike,
    *,
    form: FourMsgForm = "17",
) -> np.ndarray:
    """4M-AltDS-TWR ToF error from clock drift, estimate - true (s).

    Seed 000 eqs. (19)-(20): with eq. (16) the estimate is ``k_b T_f``
    (first form, denominator on clock *a*) or ``k_a T_f`` (second form), i.e.
    the paper's ``T_f - T~_f = -e T_f``; this function returns the opposite
    sign convention (estimate - true = ``+e T_f``).  ``e_a`` is the initiator
    (``t1``), ``e_b`` the responder.  Eq. (17), the average of the two
    denominators, gives exactly ``2 k_a k_b / (k_a + k_b) T_f`` (same algebra
    as :func:`alt_ds_twr_error_s`), i.e. ``~ T_f (e_a + e_b) / 2``.

    Parameters
    ----------
    tof_s : array_like
        True ToF ``T_f`` (s).
    clock_drift_init, clock_drift_resp : array_like
        ``e_a`` and ``e_b`` (fractional).
    form : {"17", "16a", "16b"}
    """
    ea = np.asarray(clock_drift_init, dtype=float)
    eb = np.asarray(clock_drift_resp, dtype=float)
    tf = np.asarray(tof_s, dtype=float)
    if form == "16a":
        return eb * tf  # seed 000 eq. (20), first line: T~_f = k_b T_f
    if form == "16b":
        return ea * tf  # seed 000 eq. (20), second line: T~_f = k_a T_f
    if form == "17":
        return alt_ds_twr_error_s(tf, ea, eb)
    raise InvalidValueError(f"form must be '17', '16a' or '16b' (seed 000 eq. numbers), got {form!r}")


def antenna_delay_error_s(
    tx_delay_init_s: ArrayLike,
    rx_delay_init_s: ArrayLike,
    tx_delay_resp_s: ArrayLike,
    rx_delay_resp_s: ArrayLike,
) -> np.ndarray:
    """ToF error from uncompensated antenna delays, every scheme here (s).

    Each round trip holds one TX and one RX delay of each node (seed 000
    eq. (2) on both legs), and every scheme divides a round trip by two::

        e_Tp = (tx_i + rx_i + tx_r + rx_r) / 2

    This holds without clock drift; with drift the delays are scaled like
    the ToF itself (a second-order effect).
    """
    total = (
        np.asarray(tx_delay_init_s, dtype=float)
        + np.asarray(rx_delay_init_s, dtype=float)
        + np.asarray(tx_delay_resp_s, dtype=float)
        + np.asarray(rx_delay_resp_s, dtype=float)
    )
    return 0.5 * total
