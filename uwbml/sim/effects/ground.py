"""Ground reflection (two-ray) shift of the leading edge."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from ...channel.ground import fresnel_reflection, ground_excess_delay_s
from ...errors import DataValidationError, InvalidValueError
from ..twr import SPEED_OF_LIGHT_M_S
from .base import (
    EffectParams,
    RangeEffect,
    register_effect,
)

__all__ = ["GroundTwoRay", "gaussian_pulse_sigma_s", "leading_edge_shift_s"]

C = SPEED_OF_LIGHT_M_S
Scheme = Literal["ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr"]


# ---- ground two-ray -----------------------------------------------------------
# the ground geometry and Fresnel coefficient live in the channel layer
fresnel_reflection_coefficient = fresnel_reflection


def gaussian_pulse_sigma_s(bandwidth_hz: float, bandwidth_definition_db: float = 3.0) -> float:
    """Time std ``sigma`` of a Gaussian envelope ``exp(-t^2 / (2 sigma^2))`` whose
    power spectrum is ``X`` dB down at ``+-B/2``.

    ``|P(f)|^2 ~ exp(-4 pi^2 sigma^2 f^2)``, so ``sigma = sqrt(X ln 10 / 10) / (pi B)``
    (0.53 ns for the DW1000's 499.2 MHz at -3 dB).
    """
    if bandwidth_hz <= 0 or bandwidth_definition_db <= 0:
        raise InvalidValueError("bandwidth_hz and bandwidth_definition_db must be > 0")
    return float(np.sqrt(bandwidth_definition_db * np.log(10.0) / 10.0) / (np.pi * bandwidth_hz))


def leading_edge_shift_s(
    excess_delay_s,
    reflection,
    *,
    centre_freq_hz: float,
    pulse_sigma_s: float,
    threshold_fraction: float = 0.3,
    samples_per_sigma: int = 25,
    chunk: int = 2048,
) -> tuple[np.ndarray, np.ndarray]:
    """Leading-edge shift caused by a delayed echo of a Gaussian pulse.

    The complex baseband of direct path plus echo is
    ``s(t) = p(t) + g p(t - D) exp(-j 2 pi fc D)`` with ``g = reflection``; the
    detector reports the first time ``|s|`` reaches ``threshold_fraction`` of
    its peak.  The shift is that time minus the same crossing of ``p`` alone,
    found on the same grid (linear interpolation between samples).

    Parameters
    ----------
    excess_delay_s : array_like, shape (n,)
        Echo delay ``D`` (s, >= 0).
    reflection : array_like, shape (n,)
        Echo amplitude relative to the direct path (reflection coefficient
        times spreading ratio), real or complex.
    centre_freq_hz, pulse_sigma_s : float
        Carrier frequency and Gaussian envelope std.
    threshold_fraction : float
        Detection threshold as a fraction of the peak, in (0, 1).

    Returns
    -------
    shift_s : ndarray, shape (n,)
        Leading-edge shift (s); positive = later (range too long).
    peak_gain : ndarray, shape (n,)
        Composite peak amplitude over the direct one (signal-strength dips).
    """
    delay = np.asarray(excess_delay_s, dtype=float).reshape(-1)
    g = np.broadcast_to(np.asarray(reflection, dtype=complex), delay.shape)
    if not 0 < threshold_fraction < 1:
        raise InvalidValueError(f"threshold_fraction must be in (0, 1), got {threshold_fraction}")
    if np.any(delay < 0) or np.any(~np.isfinite(delay)):
        raise InvalidValueError("excess_delay_s must be finite and >= 0")
    sig = float(pulse_sigma_s)
    dt = sig / samples_per_sigma
    t = np.arange(-6.0 * sig, 18.0 * sig + dt, dt)

    def crossing(mag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        peak = mag.max(axis=1)
        level = threshold_fraction * peak
        i = np.argmax(mag >= level[:, None], axis=1)
        i = np.maximum(i, 1)
        rows = np.arange(len(mag))
        m0, m1 = mag[rows, i - 1], mag[rows, i]
        frac = np.clip((level - m0) / np.where(m1 > m0, m1 - m0, 1.0), 0.0, 1.0)
        return t[i - 1] + frac * dt, peak

    def pulse(x):
        return np.exp(-0.5 * (x / sig) ** 2)

    t_direct, _ = crossing(pulse(t)[None, :])
    shift = np.zeros(delay.shape)
    gain = np.maximum(1.0, np.abs(g)).astype(float)
    # Echoes later than 12 sigma do not overlap the direct pulse (p(6 sigma) ~ 1e-8).
    todo = np.flatnonzero(delay <= 12.0 * sig)
    for start in range(0, len(todo), chunk):
        idx = todo[start : start + chunk]
        d = delay[idx, None]
        echo = g[idx, None] * np.exp(-2j * np.pi * centre_freq_hz * d)
        mag = np.abs(pulse(t)[None, :] + echo * pulse(t[None, :] - d))
        t_cross, peak = crossing(mag)
        ok = peak > 1e-9  # total cancellation: no detectable pulse, leave the shift at 0
        shift[idx] = np.where(ok, t_cross - t_direct[0], 0.0)
        gain[idx] = peak
    return shift, gain


@register_effect
class GroundTwoRay(RangeEffect):
    """Ground reflection interfering with the direct path (seed 001 figs. 4-6).

    De Preter et al. observe dips in the range bias together with drops in
    signal strength at the distances where the ground-reflected ray interferes
    destructively with the direct one (their Fig. 6 Fresnel zones).  Here the
    echo delay is :func:`ground_excess_delay_s` from the node heights above
    ``ground_z_m`` and the horizontal distance, its amplitude is the
    reflection coefficient times the spreading ratio ``r_dir / r_refl``, and
    the range offset is ``c`` times the leading-edge shift of the composite
    Gaussian pulse (:func:`leading_edge_shift_s`), with the device's centre
    frequency and pulse bandwidth.  The channel is reciprocal, so each TWR
    direction is shifted alike and the range grows by ``c * shift``.

    Reflection coefficient: the constant ``reflection_coefficient`` (default
    -0.7, a moderately lossy ground near grazing incidence) unless ``eps_r``
    is set, in which case the Fresnel coefficient of a dielectric ground at
    the actual grazing angle is used (``polarisation``; vertical suits the
    upright dipole/monopole antennas of typical UWB modules).
    """

    name = "ground_two_ray"

    class Params(EffectParams):
        reflection_coefficient: float = Field(default=-0.7, ge=-1.0, le=1.0)
        eps_r: float | None = Field(default=None, gt=1.0)
        polarisation: Literal["vertical", "horizontal"] = "vertical"
        threshold_fraction: float = Field(default=0.3, gt=0.0, lt=1.0)
        ground_z_m: float = 0.0
        spreading_loss: bool = True
        samples_per_sigma: int = Field(default=25, ge=4)
        scale: float = Field(default=1.0, description="multiplies the range offset (a fitted amplitude)")
        missing_heights: Literal["error", "zero"] = Field(
            default="error", description="links without heights above ground: raise, or offset 0"
        )

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        ha = links.anchor_height_m - p.ground_z_m
        ht = links.tag_height_m - p.ground_z_m
        bad = ~(np.isfinite(ha) & np.isfinite(ht) & (ha > 0) & (ht > 0))
        if np.any(bad) and p.missing_heights == "error":
            first = int(np.flatnonzero(bad)[0])
            raise DataValidationError(
                f"ground_two_ray needs anchor and tag heights above ground_z_m={p.ground_z_m} m; "
                f"{int(bad.sum())} links are not (first row {first}: anchor z {links.anchor_height_m[first]}, "
                f"tag z {links.tag_height_m[first]}). Give 3-D positions, set missing_heights: zero, "
                "or disable the effect"
            )
        ha, ht = np.where(bad, 1.0, ha), np.where(bad, 1.0, ht)
        dh = links.horizontal_distance_m
        delay = ground_excess_delay_s(dh, ha, ht)
        if p.eps_r is None:
            gamma = np.full(len(links), p.reflection_coefficient)
        else:
            gamma = fresnel_reflection_coefficient(np.arctan2(ha + ht, dh), p.eps_r, p.polarisation)
        amp = gamma * (np.hypot(dh, ha - ht) / np.hypot(dh, ha + ht) if p.spreading_loss else 1.0)
        sigma = gaussian_pulse_sigma_s(device.pulse_bandwidth_hz, device.bandwidth_definition_db)
        shift, gain = leading_edge_shift_s(
            delay,
            amp,
            centre_freq_hz=device.centre_freq_hz,
            pulse_sigma_s=sigma,
            threshold_fraction=p.threshold_fraction,
            samples_per_sigma=p.samples_per_sigma,
        )
        with np.errstate(divide="ignore"):
            gain_db = 20.0 * np.log10(gain)
        shift = np.where(bad, 0.0, shift)
        return self.result(p.scale * C * shift, excess_delay_s=delay, gamma=gamma, peak_gain_db=gain_db)
