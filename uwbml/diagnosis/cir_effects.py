"""Candidate simulator effects of the CIR-level loop: how each is fitted, and the trace table.

The CIR-level loop (:mod:`uwbml.diagnosis.cir_loop`) finds the CIR feature that
best tells measured from simulated CIRs and looks up, in :data:`TRACE_TABLE`,
which simulator effects could move that feature.  Every effect is a real,
switchable part of the simulator -- a device-profile field
(:class:`~uwbml.devices.profile.AccumulatorModel`,
:class:`~uwbml.devices.profile.PulseTemplate`,
``toa.first_path_index_quantiles``, link budget), a channel or material
parameter -- set through :meth:`CirSetup.with_overrides` keys, so a fitted
setup is plain JSON/YAML.  Every effect is *fitted* before it is tried:

* **data-driven** from the measured CIRs of the fit sessions alone, where the
  dump shows the quantity directly (:mod:`uwbml.diagnosis.cir_estimators`): the pulse shape (LOS first paths aligned
  on their peak at sub-tap resolution, :func:`estimate_pulse_template`), the
  first-path buffer position (:func:`estimate_first_path_quantiles`), the
  symbols the preamble offers (:func:`estimate_symbols_available`), the
  accumulator's saturation level (:func:`estimate_saturation_level`), the
  noise level against RXPACC (:func:`estimate_noise_model`), the DC offset
  (:func:`estimate_dc_offset`), the noise colour
  (:func:`estimate_noise_filter`), the RF channel from the recorded channel
  number (:func:`estimate_centre_frequency`);
* **matched** (one simulation): the amplitude scale, whose feature
  (``peak_per_rxpacc_db``) is linear in it (:func:`match_gain_db`);
* **fitted against the simulation**: the room tail the simulation lacks (the
  measured minus the simulated typical delay profile, :func:`estimate_diffuse_tail`);
* **searched**: a parameter without a direct estimator (802.15.4a environment and
  cluster parameters, K-factor, ray dynamic range, pulse bandwidth, CIR noise
  floor, leading-edge threshold, buffer alignment, NLOS material) takes the
  value of a short grid that minimises the Wasserstein/IQR distance of the
  features it was traced from (:func:`search_parameter`).

:data:`CANDIDATES` lists them by name; :data:`TRACE_TABLE` is the documented
feature -> candidates table (``docs/diagnosis.md``, "CIR level").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ..devices import get_device
from .cir_estimators import (
    CHANNEL_CENTRE_HZ,
    _device,
    coloured_share,
    estimate_centre_frequency,
    estimate_dc_offset,
    estimate_first_path_quantiles,
    estimate_noise_filter,
    estimate_noise_model,
    estimate_pulse_template,
    estimate_saturation_level,
    estimate_symbols_available,
    median_delay_profile,
    pulse_energy_ns,
)
from .cir_setup import CirSetup, _sim_conditions

__all__ = [
    "CirCandidate",
    "CANDIDATES",
    "TRACE_TABLE",
    "CHANNEL_CENTRE_HZ",
    "estimate_pulse_template",
    "estimate_first_path_quantiles",
    "estimate_symbols_available",
    "estimate_saturation_level",
    "estimate_noise_model",
    "estimate_dc_offset",
    "estimate_noise_filter",
    "coloured_share",
    "estimate_centre_frequency",
    "estimate_diffuse_tail",
    "median_delay_profile",
    "match_gain_db",
    "search_parameter",
]


# ---------------------------------------------------------------------------
# fits that need the simulator
# ---------------------------------------------------------------------------
@dataclass
class FitContext:
    """What a candidate's fit may use: the fit-half measured rows and their features,
    the current setup, a seed for common random numbers and the simulate+features hook."""

    frame: pd.DataFrame
    features: pd.DataFrame
    setup: CirSetup
    seed: int
    device_id: str | None
    simulate: Callable[[CirSetup], pd.DataFrame]  # setup -> simulated features of `frame`
    distance: Callable[[pd.DataFrame, Sequence[str]], float]  # sim features, features -> mean W/IQR
    simulate_rows: Callable[[CirSetup], pd.DataFrame] | None = None  # setup -> simulated rows of `frame`


def match_gain_db(ctx: FitContext) -> float:
    """Accumulator gain (dB) that makes the median simulated ``peak_per_rxpacc_db`` the
    measured one (the feature is ``20 log10`` of the per-symbol peak: linear in the gain)."""
    sim = ctx.simulate(ctx.setup)
    cur = ctx.setup.get("device.accumulator.gain_db", ctx.device_id) or 0.0
    d = np.nanmedian(ctx.features["peak_per_rxpacc_db"]) - np.nanmedian(sim["peak_per_rxpacc_db"])
    return float(cur + d)


def _as_plain(v):
    return v.model_dump(mode="json") if hasattr(v, "model_dump") else v


def _same_setting(ctx: FitContext, key: str, a, b) -> bool:
    """Whether ``key = a`` and ``key = b`` give the same setup (a mapping and the model it
    validates to, a partial mapping and the full one, compare equal)."""
    get = lambda v: _as_plain(ctx.setup.with_overrides({key: v}, ctx.device_id).get(key, ctx.device_id))  # noqa: E731
    return get(a) == get(b)


def search_parameter(ctx: FitContext, key: str, values: Sequence[Any], features: Sequence[str]) -> tuple[Any, float]:
    """The value of ``key`` among ``values`` (the current one included) with the lowest mean
    W/IQR of ``features``, and that distance (common random numbers: one seed)."""
    best_v, best_d = None, np.inf
    cur = ctx.setup.get(key, ctx.device_id)
    for v in [cur, *[x for x in values if not _same_setting(ctx, key, x, cur)]]:
        d = ctx.distance(ctx.simulate(ctx.setup.with_overrides({key: v}, ctx.device_id)), features)
        if d < best_d - 1e-12:
            best_v, best_d = v, d
    return best_v, float(best_d)


def estimate_diffuse_tail(ctx: FitContext, *, tau_ns: tuple[float, float] = (30.0, 120.0)) -> dict[str, Any] | None:
    """The reverberant tail the simulation lacks (:class:`~uwbml.channel.reverb.DiffuseTail`).

    The typical delay profile (:func:`median_delay_profile`) of the measured
    rows minus that of their simulation under the current setup is what is
    missing; over ``tau_ns`` after the first path (past the specular part)
    its logarithm is fitted by a straight line (weighted by the measured
    profile, delays where the difference is positive): the slope gives the
    decay time, the intercept at the first path the onset level, turned into
    a power-gain density by the pulse energy (a dense field of density ``G``
    per ns puts ``G int|p|^2`` on a tap).  None if the simulation already has
    as much tail as the measurement (fewer than half the delays positive) or
    the profile does not decay.
    """
    if ctx.simulate_rows is None:
        return None
    dev = _device(ctx.setup, ctx.frame)
    acc = dev.accumulator
    gain = 0.0 if acc is None else acc.gain_db
    tau, pm = median_delay_profile(ctx.frame, dev, gain_db=gain)
    _, ps = median_delay_profile(ctx.simulate_rows(ctx.setup), dev, gain_db=gain)
    sel = (tau >= tau_ns[0]) & (tau <= tau_ns[1])
    diff = (pm - ps)[sel]
    pos = diff > 0
    if pos.sum() < 0.5 * sel.sum():
        return None
    slope, icpt = np.polyfit(tau[sel][pos], np.log(diff[pos]), 1, w=np.sqrt(np.maximum(pm[sel][pos], 0.0)))
    if not slope < 0:
        return None
    g0 = np.exp(icpt) / pulse_energy_ns(dev)
    return {"channel.diffuse_tail": {"gain_db_per_ns": float(10.0 * np.log10(g0)), "decay_ns": float(-1.0 / slope)}}


# ---------------------------------------------------------------------------
# the candidates and the trace table
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CirCandidate:
    """One candidate simulator effect.

    Attributes
    ----------
    name : str
    description : str
        The physical effect, and how it is fitted.
    fit : callable
        ``fit(ctx) -> overrides`` (a flat mapping of override keys, JSON-able),
        or None when the effect does not apply to these data.
    """

    name: str
    description: str
    fit: Callable[[FitContext], dict[str, Any] | None]


def _accumulator(ctx: FitContext, **fields) -> dict[str, Any]:
    """``device.accumulator`` with ``fields`` set on top of the current section (whole
    section: one override key, independent of the order the loop adds the parts)."""
    dev = ctx.setup.device or get_device(ctx.device_id or "dw1000")
    if dev.power_formula is None or dev.cir_kind != "complex_baseband":
        return {}
    cur = dev.accumulator.model_dump(mode="json") if dev.accumulator is not None else {}
    return {"device.accumulator": {**cur, **fields}}


def _with(ctx: FitContext, overrides: Mapping[str, Any]) -> FitContext:
    return FitContext(**{**ctx.__dict__, "setup": ctx.setup.with_overrides(overrides, ctx.device_id)})


def _refit_dependents(ctx: FitContext, out: dict[str, Any] | None) -> dict[str, Any] | None:
    """``out`` plus the calibrations that depend on it, re-fitted with it in place: the
    per-symbol gain (when the accumulator saturates, the gain sets where each row stops;
    any change to the pulse, the frequency or the channel moves the per-symbol peak) and the
    noise colours (fitted against the shares of the noise parts)."""
    if not out:
        return out
    trial = _with(ctx, out)
    acc = trial.setup.get("device.accumulator", ctx.device_id)
    if acc is None:
        return out
    extra: dict[str, Any] = {}
    if acc.saturation_level is not None and "gain_db" not in (out.get("device.accumulator") or {}):
        extra["gain_db"] = match_gain_db(trial)
    if acc.noise_filter_re:
        fit = estimate_noise_filter(ctx.frame, shares=coloured_share(ctx.frame, trial.setup, ctx.device_id))
        extra.update({"self_noise_filter_re": [], "self_noise_filter_im": [], **fit})
    if not extra:
        return out
    return {**out, **_accumulator(trial, **extra)}


def _fit_symbols(ctx):
    sat = ctx.setup.get("device.accumulator.saturation_level", ctx.device_id)
    return _accumulator(ctx, symbols_quantiles=estimate_symbols_available(ctx.frame, saturation_level=sat))


def _fit_saturation(ctx):
    level = estimate_saturation_level(ctx.frame)
    if level is None:
        return None
    # the symbols offered are those of the rows that did not saturate, and the gain sets when
    # the others stop: both go with the level
    out = _accumulator(ctx, saturation_level=level,
                       symbols_quantiles=estimate_symbols_available(ctx.frame, saturation_level=level))
    if not out:
        return None
    out["device.accumulator"]["gain_db"] = match_gain_db(_with(ctx, out))
    return out


def _fit_gain(ctx):
    base = _accumulator(ctx)
    if not base:
        return None
    return _accumulator(_with(ctx, base), gain_db=match_gain_db(_with(ctx, base)))


def _fit_noise(ctx):
    est = estimate_noise_model(ctx.frame)
    out = _accumulator(ctx, **est["accumulator"])
    if not out:
        return None
    out["device.link.cir_dynamic_range_db"] = est["cir_dynamic_range_db"]
    return _refit_dependents(ctx, out)


def _fit_dc(ctx):
    return _accumulator(ctx, **estimate_dc_offset(ctx.frame)) or None


def _fit_colour(ctx):
    shares = coloured_share(ctx.frame, ctx.setup, ctx.device_id)
    fit = {"self_noise_filter_re": [], "self_noise_filter_im": [], **estimate_noise_filter(ctx.frame, shares=shares)}
    return _accumulator(ctx, **fit) or None


def _fit_quantise(ctx):
    return _accumulator(ctx, quantise=True) or None


def _fit_template(ctx):
    return _refit_dependents(ctx, estimate_pulse_template(ctx.frame, setup=ctx.setup))


def _fit_fp_position(ctx):
    return estimate_first_path_quantiles(ctx.frame, setup=ctx.setup)


def _fit_tail(ctx):
    return _refit_dependents(ctx, estimate_diffuse_tail(ctx))


def _fit_centre(ctx):
    f = estimate_centre_frequency(ctx.frame)
    if f is None or f == ctx.setup.get("device.centre_freq_hz", ctx.device_id):
        return None
    return _refit_dependents(ctx, {"device.centre_freq_hz": f})


def _searched(key: str, values: Sequence[Any], features: Sequence[str]):
    def fit(ctx):
        if "@nlos" in key or key == "condition_map.nlos":
            if "nlos" not in set(_sim_conditions(ctx.frame)):
                return None  # no measured 'nlos' rows: nothing to fit
        cur = ctx.setup.get(key, ctx.device_id)
        v, _ = search_parameter(ctx, key, values, features)
        return None if _same_setting(ctx, key, v, cur) else _refit_dependents(ctx, {key: _as_plain(v)})

    return fit


def _sv_searched(param: str, factors: Sequence[float], features: Sequence[str]):
    """Search one Saleh-Valenzuela parameter of the current environment (``channel.sv_overrides``)
    over ``factors`` times its current value."""
    def fit(ctx):
        from ..channel.sv import load_environment

        cur = dict(ctx.setup.get("channel.sv_overrides", ctx.device_id) or {})
        base = cur.get(param, getattr(load_environment(ctx.setup.channel.environment), param))
        if base is None:
            return None
        values = [{**cur, param: float(base * f)} for f in factors]
        v, _ = search_parameter(ctx, "channel.sv_overrides", values, features)
        return None if v == (cur or None) else _refit_dependents(ctx, {"channel.sv_overrides": v})

    return fit


_SHAPE = ("peak_count", "rms_delay_spread_ns", "med_ns", "fp_to_peak_ns", "fp_to_peak_db")
_TAIL = ("tail_slope_db_per_ns", "tail_level_db", "rms_delay_spread_ns")

#: the candidate effects by name
CANDIDATES: Mapping[str, CirCandidate] = {c.name: c for c in (
    CirCandidate("accumulator_saturation", "accumulation stops when the largest component reaches the level seen "
                 "as a spike in the measured largest components; symbols offered from the unsaturated rows; "
                 "per-symbol gain matched", _fit_saturation),
    CirCandidate("accumulator_symbols", "symbols the preamble offers: quantiles of the measured RXPACC of rows "
                 "that did not saturate", _fit_symbols),
    CirCandidate("accumulator_gain", "amplitude per accumulated symbol: gain matching the median measured "
                 "peak_per_rxpacc_db", _fit_gain),
    CirCandidate("accumulator_noise", "native noise std against RXPACC (log-log least squares on the measured "
                 "noise taps) with its row-to-row spread, replacing the link-budget noise", _fit_noise),
    CirCandidate("accumulator_dc", "DC offset per accumulated symbol (median and spread of the measured "
                 "noise-tap mean over RXPACC)", _fit_dc),
    CirCandidate("noise_colour", "receiver-filtered (coloured) noise: FIR from the measured noise "
                 "autocorrelation", _fit_colour),
    CirCandidate("quantisation", "integer accumulator samples (ACC_MEM, DW1000 UM 7.2.38)", _fit_quantise),
    CirCandidate("pulse_template", "the chip's pulse from measured LOS first paths (equivalent-time "
                 "average aligned on the first-path peak)", _fit_template),
    CirCandidate("first_path_position", "first-path buffer index distribution from the measured LOS "
                 "fp_index quantiles", _fit_fp_position),
    CirCandidate("buffer_alignment", "acquisition aligns the buffer partly on the strongest ray "
                 "(toa.peak_alignment, searched)", _searched("device.toa.peak_alignment", (0.0, 0.2, 0.4, 0.6, 0.8, 1.0),
                                                             ("fp_index",))),
    CirCandidate("lde_threshold", "leading-edge threshold as a fraction of the peak (toa.min_peak_ratio, "
                 "DW1000 UM 7.2.47 PMULT; searched)",
                 _searched("device.toa.min_peak_ratio", (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4),
                           ("fp_to_peak_ns", "fp_to_peak_db", "pre_fp_db", "rise_time_ns"))),
    CirCandidate("lde_noise_multiple", "leading-edge threshold in noise std (toa.noise_threshold_multiple, "
                 "DW1000 UM 7.2.47 NTM; searched)",
                 _searched("device.toa.noise_threshold_multiple", (6.0, 9.0, 13.0, 18.0, 26.0, 36.0),
                           ("fp_to_peak_ns", "fp_to_peak_db", "pre_fp_db", "rise_time_ns"))),
    CirCandidate("nlos_material", "which obstacle the measured 'nlos' label is (searched)",
                 _searched("condition_map.nlos", ("drywall", "concrete", "wood", "human", "metal"), _SHAPE)),
    CirCandidate("nlos_attenuation", "attenuation of the obstructed direct path, dB (searched)",
                 _searched("material.@nlos.direct_attenuation_db", (3.0, 6.0, 10.0, 15.0, 20.0, 25.0, 30.0), _SHAPE)),
    CirCandidate("centre_frequency", "RF channel of the recording (diag Chan, DW1000 UM Table 59)", _fit_centre),
    CirCandidate("diffuse_tail", "the room's reverberant tail (uwbml.channel.reverb): the measured mean delay "
                 "profile minus the simulated one, fitted as an exponential after 30 ns", _fit_tail),
    CirCandidate("sv_cluster_rate", "802.15.4a cluster arrival rate Lam (searched, x 0.5 .. 8)",
                 _sv_searched("Lam", (0.5, 2.0, 4.0, 8.0), _SHAPE + _TAIL)),
    CirCandidate("sv_ray_decay", "802.15.4a intra-cluster decay gamma_0 (searched, x 0.5 .. 3)",
                 _sv_searched("gamma_0", (0.5, 1.5, 2.0, 3.0), _SHAPE + _TAIL)),
    CirCandidate("sv_cluster_decay", "802.15.4a inter-cluster decay Gam (searched, x 0.5 .. 2)",
                 _sv_searched("Gam", (0.5, 0.7, 1.4, 2.0), _SHAPE + _TAIL)),
    CirCandidate("sv_cluster_spread", "802.15.4a cluster shadowing sigma_cluster (searched, x 0 .. 1.5)",
                 _sv_searched("sigma_cluster", (0.0, 0.33, 0.67, 1.5), _SHAPE + _TAIL)),
    CirCandidate("ground_reflection", "the floor's specular two-ray reflection on or off (searched)",
                 _searched("channel.ground", ({"enabled": True}, {"enabled": False}),
                           ("rise_time_ns", "fp_to_peak_ns", "fp_width_ns", "peak_count"))),
    CirCandidate("node_height", "node height of 2-D data, which sets the ground reflection's delay (searched, m)",
                 _searched("height_m", (0.5, 0.8, 1.6, 2.0), ("rise_time_ns", "fp_to_peak_ns", "fp_width_ns",
                                                             "peak_count"))),
    CirCandidate("pulse_bandwidth", "Gaussian pulse bandwidth (searched)",
                 _searched("device.pulse_bandwidth_hz", (350e6, 420e6, 600e6, 700e6), ("fp_width_ns", "rise_time_ns"))),
    CirCandidate("cir_noise_floor", "signal-dependent CIR noise floor, dB below the peak (searched; None: off)",
                 _searched("device.link.cir_dynamic_range_db", (None, 35.0, 40.0, 45.0, 50.0),
                           ("peak_to_noise_db", "energy"))),
    CirCandidate("environment", "802.15.4a environment of the diffuse multipath (searched)",
                 _searched("channel.environment", ("office_los", "office_nlos", "residential_los", "residential_nlos",
                                                   "industrial_los"), _SHAPE + _TAIL)),
    CirCandidate("k_factor", "direct-to-diffuse K-factor at 1 m (searched, dB)",
                 _searched("channel.k0_db", (-6.0, -3.0, 0.0, 3.0, 6.0, 9.0), _SHAPE + _TAIL)),
    CirCandidate("ray_dynamic_range", "weakest diffuse ray generated, dB below the strongest (searched)",
                 _searched("channel.dynamic_range_db", (25.0, 35.0, 45.0, 55.0), _TAIL)),
)}

#: feature -> candidate effects that can move it, most direct first (docs/diagnosis.md, "CIR level")
TRACE_TABLE: Mapping[str, tuple[str, ...]] = {
    "rxpacc": ("accumulator_saturation", "accumulator_symbols", "accumulator_gain"),
    "saturated_taps": ("accumulator_saturation", "accumulator_gain"),
    "peak_per_rxpacc_db": ("accumulator_gain", "centre_frequency", "accumulator_saturation"),
    "noise_per_sqrt_rxpacc": ("accumulator_noise", "accumulator_saturation", "accumulator_symbols"),
    "peak_to_noise_db": ("accumulator_noise", "cir_noise_floor", "accumulator_saturation", "accumulator_gain"),
    "energy": ("accumulator_noise", "cir_noise_floor", "accumulator_gain"),
    "dc_offset_db": ("accumulator_dc",),
    "noise_lag1_corr": ("noise_colour", "accumulator_noise"),
    "pre_fp_db": ("lde_threshold", "pulse_template", "lde_noise_multiple", "noise_colour"),
    "fp_index": ("first_path_position", "buffer_alignment"),
    "fp_width_ns": ("pulse_template", "pulse_bandwidth", "ground_reflection", "node_height"),
    "rise_time_ns": ("pulse_template", "lde_threshold", "pulse_bandwidth", "ground_reflection", "node_height"),
    "fp_to_peak_db": ("lde_threshold", "lde_noise_multiple", "nlos_attenuation", "k_factor"),
    "fp_to_peak_ns": ("lde_threshold", "lde_noise_multiple", "nlos_attenuation", "ground_reflection", "node_height",
                      "environment"),
    "peak_count": ("environment", "k_factor", "pulse_template", "ray_dynamic_range"),
    "med_ns": ("environment", "nlos_material", "k_factor", "ray_dynamic_range"),
    "rms_delay_spread_ns": ("diffuse_tail", "environment", "k_factor", "ray_dynamic_range", "nlos_material"),
    "tail_slope_db_per_ns": ("diffuse_tail", "environment", "ray_dynamic_range", "k_factor"),
    "tail_level_db": ("diffuse_tail", "k_factor", "environment", "ray_dynamic_range", "accumulator_noise"),
}
