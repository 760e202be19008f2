"""Timing effects: per-unit antenna delay, clock drift per TWR scheme, timestamp quantisation."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field

from ...devices.profile import DeviceProfile
from ...errors import ConfigError
from ...rng import as_generator
from ..twr import SPEED_OF_LIGHT_M_S, TWR_SCHEMES, simulate_twr_tof_s
from .base import (
    EffectParams,
    RangeEffect,
    _unit_seed,
    per_unit_values,
    register_effect,
)

__all__ = ["AntennaDelay", "ClockDrift", "TimestampQuantisation"]

C = SPEED_OF_LIGHT_M_S
Scheme = Literal["ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr"]


# ---- antenna delay ----------------------------------------------------------
@register_effect
class AntennaDelay(RangeEffect):
    """Per-unit antenna-delay calibration error.

    Each node (anchor or tag, by id) has a residual delay error ``delta``,
    the part of its TX + RX antenna delay that the programmed value does not
    remove, drawn once per unit from ``N(0, spread_s)`` (default
    ``device.antenna_delay_spread_s``, the std of the combined TX+RX delay
    across units).  Every round trip of SS-, DS- and AltDS-TWR holds one TX and
    one RX delay of each node (seed 000 eq. (2) on both legs; see
    :func:`uwbml.sim.twr.antenna_delay_error_s`), so::

        offset_m = c * (delta_anchor + delta_tag) / 2

    Truth columns: ``truth_antenna_delay_m``, ``..._anchor_s``, ``..._tag_s``.
    """

    name = "antenna_delay"

    class Params(EffectParams):
        spread_s: float | None = Field(
            default=None, ge=0, description="None: device.antenna_delay_spread_s"
        )
        unit_seed: int | None = Field(
            default=None, ge=0, description="None: state['unit_seed'] or 0"
        )

    def unit_delays_s(
        self, node_ids, device: DeviceProfile, *, state: dict | None = None
    ) -> np.ndarray:
        """Residual TX+RX delay (s) of each node id."""
        spread = (
            device.antenna_delay_spread_s if self.params.spread_s is None else self.params.spread_s
        )
        z = per_unit_values(
            node_ids,
            lambda g: g.standard_normal(),
            seed=_unit_seed(self.params.unit_seed, state),
            keys=(self.name, device.id),
        )
        return spread * z

    def apply(self, links, device, rng=None, *, state=None):
        d_a = self.unit_delays_s(links.anchor_id, device, state=state)
        d_t = self.unit_delays_s(links.tag_id, device, state=state)
        return self.result(0.5 * C * (d_a + d_t), anchor_s=d_a, tag_s=d_t)


# ---- clock drift and timestamp quantisation -----------------------------------
def _resolve_scheme(scheme: str | None, device: DeviceProfile, effect: str) -> str:
    s = device.default_twr if scheme is None else scheme
    if s not in TWR_SCHEMES:
        raise ConfigError(
            f"{effect}: TWR scheme {s!r} (device {device.id!r}) is not one of {TWR_SCHEMES}"
        )
    return s


class _TwrParams(EffectParams):
    scheme: Scheme | None = Field(default=None, description="None: device.default_twr")
    reply_resp_s: float = Field(default=500e-6, gt=0, description="responder reply time (true, s)")
    reply_init_s: float | None = Field(
        default=None, gt=0, description="initiator reply; None: = reply_resp_s"
    )
    initiator: Literal["tag", "anchor"] = "tag"


@register_effect
class ClockDrift(RangeEffect):
    """Crystal frequency error per unit, propagated through the TWR timestamps.

    Each node gets ``e ~ U(-ppm, +ppm) * 1e-6`` once (default
    ``device.crystal_ppm``).  The range error is ``c * (Tp_est - Tp)`` from the
    timestamp simulator of :mod:`uwbml.sim.twr` for the scheme, so SS-TWR
    shows P2 eq. (3), ``e1 Tp + Tproc (e1 - e2) / 2`` (metres for an
    uncorrected 20 ppm pair), while DS/AltDS-TWR cancel the reply term.
    ``cfo_correction`` (SS-TWR only) scales the responder's reply by the
    initiator's estimate of ``e_resp - e_init`` (DW1000 carrier integrator),
    with estimation noise ``cfo_error_std_ppm`` per measurement.
    """

    name = "clock_drift"

    class Params(_TwrParams):
        ppm: float | None = Field(default=None, ge=0, description="None: device.crystal_ppm")
        unit_seed: int | None = Field(
            default=None, ge=0, description="None: state['unit_seed'] or 0"
        )
        form: Literal["17", "16a", "16b"] = "17"
        cfo_correction: bool = False
        cfo_error_std_ppm: float = Field(default=0.0, ge=0)

    def unit_drift(
        self, node_ids, device: DeviceProfile, *, state: dict | None = None
    ) -> np.ndarray:
        """Fractional frequency error (ppm * 1e-6) of each node id."""
        ppm = device.crystal_ppm if self.params.ppm is None else self.params.ppm
        u = per_unit_values(
            node_ids,
            lambda g: g.uniform(-1.0, 1.0),
            seed=_unit_seed(self.params.unit_seed, state),
            keys=(self.name, device.id),
        )
        return ppm * 1e-6 * u

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        scheme = _resolve_scheme(p.scheme, device, self.name)
        e_a = self.unit_drift(links.anchor_id, device, state=state)
        e_t = self.unit_drift(links.tag_id, device, state=state)
        e_i, e_r = (e_t, e_a) if p.initiator == "tag" else (e_a, e_t)
        tof = links.true_distance_m / C
        kw: dict[str, Any] = {"clock_drift_init": e_i, "clock_drift_resp": e_r}
        if scheme == "4m_alt_ds_twr":
            kw["form"] = p.form
        if p.cfo_correction:
            if scheme != "ss_twr":
                raise ConfigError(
                    f"clock_drift: cfo_correction applies to ss_twr only, scheme is {scheme!r}"
                )
            noise = as_generator(rng).normal(0.0, p.cfo_error_std_ppm * 1e-6, len(links))
            kw["resp_clock_offset_estimate"] = (e_r - e_i) + noise
        est = simulate_twr_tof_s(
            scheme, tof, reply_resp_s=p.reply_resp_s, reply_init_s=p.reply_init_s, **kw
        )
        return self.result(C * (est - tof), anchor_ppm=e_a * 1e6, tag_ppm=e_t * 1e6)


@register_effect
class TimestampQuantisation(RangeEffect):
    """Quantisation (and optional RX noise) of every TWR timestamp.

    Each timestamp is floored to ``lsb_s`` (default ``device.timestamp_lsb_s``,
    15.65 ps on the DW1000) after a random clock phase per measurement, and the
    scheme's formula is applied (:mod:`uwbml.sim.twr`).  For SS-TWR the range
    error has std ``c * lsb / sqrt(12)`` (about 1.4 mm on the DW1000).
    ``noise_std_s`` adds Gaussian noise to each RX timestamp.
    """

    name = "timestamp_quantisation"

    class Params(_TwrParams):
        lsb_s: float | None = Field(default=None, gt=0, description="None: device.timestamp_lsb_s")
        noise_std_s: float = Field(default=0.0, ge=0)

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        gen = as_generator(rng)
        scheme = _resolve_scheme(p.scheme, device, self.name)
        n = len(links)
        tof = links.true_distance_m / C
        lsb = device.timestamp_lsb_s if p.lsb_s is None else p.lsb_s
        reply_init = p.reply_resp_s if p.reply_init_s is None else p.reply_init_s
        # A configured reply is often an exact number of ticks (500 us = 31 948 800 DW
        # ticks), which would give the RX and TX stamps of a node the same sub-tick
        # phase and cancel their errors; real replies are not tick-exact on the other
        # clock, so jitter each by U(0, lsb) (negligible for anything but quantisation).
        kw: dict[str, Any] = {}
        if scheme == "4m_alt_ds_twr":
            kw["gap_resp_s"] = p.reply_resp_s + gen.uniform(0.0, lsb, n)
        est = simulate_twr_tof_s(
            scheme,
            tof,
            reply_resp_s=p.reply_resp_s + gen.uniform(0.0, lsb, n),
            reply_init_s=reply_init + gen.uniform(0.0, lsb, n),
            clock_offset_init_s=gen.uniform(0.0, 1e-3, n),
            clock_offset_resp_s=gen.uniform(0.0, 1e-3, n),
            timestamp_noise_std_s=p.noise_std_s,
            timestamp_lsb_s=lsb,
            rng=gen,
            **kw,
        )
        return self.result(C * (est - tof))
