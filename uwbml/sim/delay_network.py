"""A network of DW1000 devices with hidden antenna delays, ranged at timestamp level.

The test bench of the antenna-delay calibration methods
(:mod:`uwbml.mitigation.calibration.antenna_delay`, seed 000 = Liu et al. 2024):
4M-AltDS-TWR exchanges (:func:`uwbml.sim.twr.four_msg_alt_ds_twr_tof_s`) between
devices with per-device TX/RX delays, crystal errors, timestamp noise and
quantisation, the APS011 received-level bias and occasional late first paths.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidValueError
from ..rng import RNGLike, as_generator
from .effects.level import load_range_bias_table, rsl_range_bias_m
from .twr import DW1000_TIMESTAMP_LSB_S, SPEED_OF_LIGHT_M_S, four_msg_alt_ds_twr_tof_s

__all__ = ["SimulatedDelayNetwork", "DW_TIME_UNIT_S"]

#: DW1000 time unit (antenna-delay register LSB) = timestamp LSB, 15.65 ps
DW_TIME_UNIT_S = DW1000_TIMESTAMP_LSB_S


class SimulatedDelayNetwork:
    """DW1000 devices with hidden TX/RX delays, ranged by 4M-AltDS-TWR at timestamp level.

    Parameters
    ----------
    tx_delay_s, rx_delay_s : array_like of shape (n_devices,)
        True delays (s), unknown to the calibration methods.
    clock_ppm : array_like of shape (n_devices,)
        Crystal frequency errors (ppm).
    timestamp_noise_std_s : float
        RX timestamp noise (leading-edge jitter).  130 ps gives a range std of
        about ``c * 130 ps / 2 = 2 cm`` (4 RX stamps with weight 1/4 each),
        seed 000's "deviation less than 3 cm".
    rsl_at_ref_dbm, ref_distance_m, path_loss_exponent : float
        Received level ``rsl(d) = rsl_ref - 10 n log10(d / d_ref)``; default
        -77 dBm at 5.01 m (seed 000: -104 dBm/MHz over ~500 MHz).
    rsl_jitter_db : float
        Per-exchange level jitter (dB).
    bias_row : str
        APS011 Table 2 row (ch5 / PRF 64 MHz of seed 000 Table I: ``prf64_bw500``).
    bias_scale : array_like of shape (n_devices,) or float
        Per-device scale of the level bias (1 = homogeneous devices).
    outlier_rate, outlier_mean_m : float
        Share of exchanges with a late first path and its mean extra range
        (exponential), entered as an extra RX delay of the responder.
    reply_s : float
        Reply times ``D_a``, ``D_b`` (true s); ``D_a`` gets up to 8 ns extra
        (seed 000 Fig. 3).
    rng : Generator, int or None
    """

    def __init__(
        self,
        tx_delay_s,
        rx_delay_s,
        clock_ppm,
        *,
        timestamp_noise_std_s: float = 130e-12,
        rsl_at_ref_dbm: float = -77.0,
        ref_distance_m: float = 5.01,
        path_loss_exponent: float = 2.0,
        rsl_jitter_db: float = 1.0,
        bias_row: str = "prf64_bw500",
        bias_scale=1.0,
        outlier_rate: float = 0.02,
        outlier_mean_m: float = 0.2,
        reply_s: float = 400e-6,
        rng: RNGLike = None,
    ):
        self.tx_delay_s = np.asarray(tx_delay_s, dtype=float)
        self.rx_delay_s = np.asarray(rx_delay_s, dtype=float)
        self.clock_drift = np.asarray(clock_ppm, dtype=float) * 1e-6
        n = self.tx_delay_s.size
        if self.rx_delay_s.shape != (n,) or self.clock_drift.shape != (n,):
            raise InvalidValueError("tx_delay_s, rx_delay_s and clock_ppm must be 1-D of equal length")
        self.bias_scale = np.broadcast_to(np.asarray(bias_scale, dtype=float), (n,)).copy()
        self.noise = float(timestamp_noise_std_s)
        self.rsl_ref, self.d_ref, self.n_pl = (
            float(rsl_at_ref_dbm),
            float(ref_distance_m),
            float(path_loss_exponent),
        )
        self.rsl_jitter = float(rsl_jitter_db)
        table = load_range_bias_table()
        self._bias_x, self._bias_y = np.asarray(table.rsl_dbm), table.row_m(bias_row)
        self.outlier_rate, self.outlier_mean = float(outlier_rate), float(outlier_mean_m)
        self.reply_s = float(reply_s)
        self.rng = as_generator(rng)
        self.exchanges = 0

    @classmethod
    def random(
        cls,
        n_devices: int,
        *,
        mean_units: float = 32870.0,
        spread_units: float = 15.0,
        tx_rx_asym_units: float = 10.0,
        max_ppm: float = 20.0,
        rng: RNGLike = None,
        **kw,
    ):
        """Devices with combined delays ~ N(mean, spread) units, unequal TX/RX split, +-max_ppm clocks."""
        g = as_generator(rng)
        t = mean_units + spread_units * g.standard_normal(n_devices)
        return cls.from_combined_units(
            t, tx_rx_asym_units=tx_rx_asym_units, max_ppm=max_ppm, rng=g, **kw
        )

    @classmethod
    def from_combined_units(
        cls,
        combined_units,
        *,
        tx_rx_asym_units: float = 10.0,
        max_ppm: float = 20.0,
        rng: RNGLike = None,
        **kw,
    ):
        g = as_generator(rng)
        t = np.asarray(combined_units, dtype=float)
        u = tx_rx_asym_units * g.standard_normal(t.size)
        ppm = g.uniform(-max_ppm, max_ppm, t.size)
        return cls((0.5 * t + u) * DW_TIME_UNIT_S, (0.5 * t - u) * DW_TIME_UNIT_S, ppm, rng=g, **kw)

    @property
    def n_devices(self) -> int:
        return self.tx_delay_s.size

    @property
    def true_combined_units(self) -> np.ndarray:
        return (self.tx_delay_s + self.rx_delay_s) / DW_TIME_UNIT_S

    def level_bias_m(self, distance_m) -> np.ndarray:
        rsl = self.rsl_ref - 10 * self.n_pl * np.log10(
            np.asarray(distance_m, dtype=float) / self.d_ref
        )
        return rsl_range_bias_m(rsl, self._bias_x, self._bias_y)

    def range_m(self, initiator, responder, distance_m, settings_units, n: int) -> np.ndarray:
        """``n`` 4M-AltDS-TWR ranges per pair in one vectorised call.

        Parameters
        ----------
        initiator, responder : array_like of int, shape (n_pairs,)
        distance_m : array_like, shape (n_pairs,) or scalar
            True distances.
        settings_units : array_like of shape (n_devices,)
            Combined delay settings (split equally into the TX and RX registers).
        n : int
            Exchanges per pair.

        Returns
        -------
        ndarray of shape (n_pairs, n)
            Measured distances (m).
        """
        i = np.atleast_1d(np.asarray(initiator, dtype=int))[:, None]
        j = np.atleast_1d(np.asarray(responder, dtype=int))[:, None]
        s = np.asarray(settings_units, dtype=float) * DW_TIME_UNIT_S
        if s.shape != (self.n_devices,):
            raise InvalidValueError(f"settings_units must have shape ({self.n_devices},), got {s.shape}")
        shape = (i.shape[0], int(n))
        g = self.rng
        dist = np.broadcast_to(np.atleast_1d(np.asarray(distance_m, dtype=float))[:, None], shape)
        rsl = (
            self.rsl_ref
            - 10 * self.n_pl * np.log10(dist / self.d_ref)
            + self.rsl_jitter * g.standard_normal(shape)
        )
        bias_s = rsl_range_bias_m(rsl, self._bias_x, self._bias_y) / SPEED_OF_LIGHT_M_S
        # level bias = late/early RX timestamp at both ends (same level both ways): range += bias
        rx_extra_i = self.bias_scale[i] * bias_s
        rx_extra_j = self.bias_scale[j] * bias_s
        late = g.random(shape) < self.outlier_rate  # late first path at the responder: range += x
        rx_extra_j = (
            rx_extra_j + late * 2.0 * g.exponential(self.outlier_mean, shape) / SPEED_OF_LIGHT_M_S
        )
        tof = four_msg_alt_ds_twr_tof_s(
            dist / SPEED_OF_LIGHT_M_S,
            reply_resp_s=self.reply_s,
            reply_init_s=self.reply_s + g.uniform(0, 8e-9, shape),
            clock_drift_init=self.clock_drift[i],
            clock_drift_resp=self.clock_drift[j],
            tx_delay_init_s=self.tx_delay_s[i] - 0.5 * s[i],
            rx_delay_init_s=self.rx_delay_s[i] - 0.5 * s[i] + rx_extra_i,
            tx_delay_resp_s=self.tx_delay_s[j] - 0.5 * s[j],
            rx_delay_resp_s=self.rx_delay_s[j] - 0.5 * s[j] + rx_extra_j,
            clock_offset_init_s=g.uniform(0, 1e-3, shape),
            clock_offset_resp_s=g.uniform(0, 1e-3, shape),
            timestamp_noise_std_s=self.noise,
            timestamp_lsb_s=DW1000_TIMESTAMP_LSB_S,
            rng=g,
        )
        self.exchanges += shape[0] * shape[1]
        return SPEED_OF_LIGHT_M_S * tof
