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
  measured minus the simulated typical delay profile, :func:`estimate_diffuse_tail`),
  the same with a level that follows the link distance and a per-link level and
  decay (:func:`estimate_link_tail`), the receiver's gain control (the chip's RX
  level per session against the simulated received power,
  :func:`estimate_gain_compression`), fewer 802.15.4a clusters with the link
  tail refitted;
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
from ..errors import InvalidValueError
from .cir_estimators import (
    CHANNEL_CENTRE_HZ,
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
    setup_device,
)
from .cir_setup import CirSetup, sim_conditions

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
    "estimate_link_tail",
    "estimate_gain_compression",
    "fit_gain_compression",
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
    dev = setup_device(ctx.setup, ctx.frame)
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


def _compression_power(setup: CirSetup, device_id: str | None, sim_rows: pd.DataFrame) -> np.ndarray:
    """Per simulated row, the power factor ``1 / (1 + P / P_knee)`` of the gain control
    (:func:`~uwbml.sim.accumulator.gain_compression` squared; ones without one)."""
    from ..sim.accumulator import gain_compression

    knee = setup.get("device.accumulator.agc_knee_dbm", device_id) if setup.get("device.accumulator", device_id) else None
    p = 10.0 ** (sim_rows["truth_rx_power_dbm"].to_numpy(dtype=float) / 10.0)
    return gain_compression(p, knee) ** 2


def _session_of(frame: pd.DataFrame, sim_rows: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Session labels of the measured rows and of their simulated counterparts (``epoch`` is
    the measured row's position)."""
    sess = frame["session"].astype(str).to_numpy() if "session" in frame.columns else np.full(len(frame), "s")
    return sess, sess[sim_rows["epoch"].to_numpy()]


def fit_gain_compression(rx_in_dbm: np.ndarray, rx_out_dbm: np.ndarray, *, step_db: float = 0.25):
    """Knee ``k`` and offset ``c`` of ``out = in + c - 10 log10(1 + 10^((in - k) / 10))``.

    Least squares over a grid of knees (``step_db``) from 30 dB below the
    weakest input to 10 dB above the strongest, the offset in closed form
    (the mean residual).  Returns ``(k, c, rms)``; ``k`` None when the best
    knee lies above the strongest input (no compression in these data).
    """
    x = np.asarray(rx_in_dbm, dtype=float)
    y = np.asarray(rx_out_dbm, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3:
        raise InvalidValueError(f"fit_gain_compression needs >= 3 finite (input, output) pairs, got {x.size}")
    best = (None, float(np.mean(y - x)), float(np.std(y - x)))  # linear: no knee
    for k in np.arange(x.min() - 30.0, x.max() + 10.0 + 1e-9, step_db):
        r = y - x + 10.0 * np.log10(1.0 + 10.0 ** ((x - k) / 10.0))
        rms = float(np.std(r))
        if rms < best[2] - 1e-9:
            best = (float(k), float(np.mean(r)), rms)
    k, c, rms = best
    if k is not None and k >= x.max():
        return None, float(np.mean(y - x)), float(np.std(y - x))
    return k, c, rms


def estimate_gain_compression(ctx: FitContext, *, min_sessions: int = 4) -> dict[str, Any] | None:
    """The receiver gain control's knee (``device.accumulator.agc_knee_dbm``), from the chip's
    own RX level.

    Per fit session, the median measured ``rx_power_dbm`` (the chip's estimate,
    DW1000 UM 4.7.2, computed from the dump: what the gain control left of the
    received power) against the median received power the simulation gives
    the same geometry (``truth_rx_power_dbm``, the current setup without
    compression): :func:`fit_gain_compression`.  One point per session (a
    session's rows share one channel).  The per-symbol gain is re-matched with
    the knee in place.  None without ``rx_power_dbm``, an accumulator, or a
    knee inside the data.
    """
    if ctx.simulate_rows is None or "rx_power_dbm" not in ctx.frame.columns:
        return None
    if ctx.setup.get("device.accumulator", ctx.device_id) is None:
        return None
    base = _with(ctx, _accumulator(ctx, agc_knee_dbm=None))
    sim = ctx.simulate_rows(base.setup)
    sess_m, sess_s = _session_of(ctx.frame, sim)
    y = pd.Series(ctx.frame["rx_power_dbm"].to_numpy(dtype=float)).groupby(sess_m).median()
    x = pd.Series(sim["truth_rx_power_dbm"].to_numpy(dtype=float)).groupby(sess_s).median()
    both = sorted(set(y.index) & set(x.index))
    if len(both) < min_sessions:
        return None
    knee, _, _ = fit_gain_compression(x[both].to_numpy(), y[both].to_numpy())
    if knee is None:
        return None
    out = _accumulator(base, agc_knee_dbm=knee)
    out["device.accumulator"]["gain_db"] = match_gain_db(_with(base, out))
    return out


def _exp_fit(tau: np.ndarray, pm: np.ndarray, ps: np.ndarray, tau_ns: tuple[float, float]):
    """``(slope, intercept)`` of ``log(pm - ps)`` over ``tau_ns`` (weighted by ``sqrt(pm)``, where
    positive), or None (fewer than half the delays positive, or no decay)."""
    sel = (tau >= tau_ns[0]) & (tau <= tau_ns[1])
    diff = (pm - ps)[sel]
    pos = diff > 0
    if pos.sum() < max(3, 0.5 * sel.sum()):
        return None
    slope, icpt = np.polyfit(tau[sel][pos], np.log(diff[pos]), 1, w=np.sqrt(np.maximum(pm[sel][pos], 0.0)))
    return (float(slope), float(icpt)) if slope < 0 else None


def estimate_link_tail(
    ctx: FitContext,
    *,
    distance_exponent: float = 0.0,
    per_link: bool = True,
    extent_decays: float = 12.0,
    tau_ns: tuple[float, float] = (30.0, 120.0),
    min_sessions: int = 4,
    base_rows: pd.DataFrame | None = None,
) -> dict[str, Any] | None:
    """A late response with its own level and decay per link (:class:`~uwbml.channel.reverb.DiffuseTail`
    with ``distance_exponent``, ``gain_spread_db``, ``decay_spread``).

    As :func:`estimate_diffuse_tail`, but refitted from the current setup
    *without* its tail (the whole late response the rest of the channel lacks),
    every row's profile taken to the input of the receiver (divided by its gain
    control's power factor, that of the row's simulated counterpart for a
    measured row) and to 1 m (times ``d^distance_exponent``): the pooled
    measured minus simulated median profile gives the level at 1 m and the
    decay.  With ``per_link`` the same fit per fit session (one static channel
    each) gives a level and decay per session, whose std (dB, and of ``ln
    decay``) and correlation are the link-to-link spread (at least
    ``min_sessions`` sessions with a decaying excess; else no spread).  The
    tail runs to ``extent_decays`` decays (the receiver floor cuts it where it
    matters).  None when the pooled profile has no decaying excess.
    """
    if ctx.simulate_rows is None:
        return None
    if distance_exponent and "true_distance_m" not in ctx.frame.columns:
        return None
    base = ctx.setup.with_overrides({"channel.diffuse_tail": None}, ctx.device_id)
    sim = ctx.simulate_rows(base) if base_rows is None else base_rows
    dev = setup_device(base, ctx.frame)
    gain = 0.0 if dev.accumulator is None else dev.accumulator.gain_db
    g2_sim = _compression_power(base, ctx.device_id, sim)
    g2_meas = np.ones(len(ctx.frame))
    g2_meas[sim["epoch"].to_numpy()] = g2_sim
    d_meas = ctx.frame["true_distance_m"].to_numpy(dtype=float) if distance_exponent else np.ones(len(ctx.frame))
    d_sim = d_meas[sim["epoch"].to_numpy()]
    scale_m = d_meas**distance_exponent / g2_meas
    scale_s = d_sim**distance_exponent / g2_sim
    tau, pm = median_delay_profile(ctx.frame, dev, gain_db=gain, row_scale=scale_m)
    _, ps = median_delay_profile(sim, dev, gain_db=gain, row_scale=scale_s)
    fit = _exp_fit(tau, pm, ps, tau_ns)
    if fit is None:
        return None
    e_pulse = pulse_energy_ns(dev)
    out = {"gain_db_per_ns": float(10.0 * np.log10(np.exp(fit[1]) / e_pulse)), "decay_ns": float(-1.0 / fit[0]),
           "extent_decays": float(extent_decays), "distance_exponent": float(distance_exponent)}
    if per_link:
        sess_m, sess_s = _session_of(ctx.frame, sim)
        levels, decays = [], []
        for name in sorted(set(sess_m)):
            m, k = sess_m == name, sess_s == name
            if m.sum() < 5 or k.sum() < 5:
                continue
            _, pm_s = median_delay_profile(ctx.frame[m], dev, gain_db=gain, row_scale=scale_m[m])
            _, ps_s = median_delay_profile(sim[k], dev, gain_db=gain, row_scale=scale_s[k])
            f = _exp_fit(tau, pm_s, ps_s, tau_ns)
            if f is not None:
                levels.append(10.0 * np.log10(np.exp(f[1]) / e_pulse))
                decays.append(np.log(-1.0 / f[0]))
        if len(levels) >= min_sessions:
            lv, dc = np.asarray(levels), np.asarray(decays)
            r = float(np.corrcoef(lv, dc)[0, 1]) if lv.std() > 0 and dc.std() > 0 else 0.0
            out.update(gain_spread_db=float(lv.std(ddof=1)), decay_spread=float(dc.std(ddof=1)),
                       spread_correlation=float(np.clip(r, -1.0, 1.0)))
    return {"channel.diffuse_tail": out}


def _fit_link_tail(ctx: FitContext) -> dict[str, Any] | None:
    """:func:`estimate_link_tail` with the level independent of the link distance (a reverberant
    room) or following the direct path (``d^-2``), with or without a per-link spread: the one
    with the lowest W/IQR of the tail features."""
    if ctx.simulate_rows is None:
        return None
    base = ctx.setup.with_overrides({"channel.diffuse_tail": None}, ctx.device_id)
    rows = ctx.simulate_rows(base)
    best, best_d = None, np.inf
    for n in (0.0, 2.0):
        for spread in (False, True):
            ov = estimate_link_tail(ctx, distance_exponent=n, per_link=spread, base_rows=rows)
            if ov is None:
                continue
            d = ctx.distance(ctx.simulate(ctx.setup.with_overrides(ov, ctx.device_id)), _TAIL)
            if d < best_d - 1e-12:
                best, best_d = ov, d
    return _refit_dependents(ctx, best)


def _fit_sv_thinning(ctx: FitContext) -> dict[str, Any] | None:
    """Fewer 802.15.4a clusters (``Lmean`` 1, 2 or 3, below the current one), the late response
    they carried left to the link tail, refitted for each (:func:`estimate_link_tail`, with the
    current tail's options; no tail: the clusters alone).  The value with the lowest W/IQR of the
    shape and tail features, if below the current setup's."""
    from ..channel.sv import load_environment

    cur_sv = dict(ctx.setup.get("channel.sv_overrides", ctx.device_id) or {})
    lmean = cur_sv.get("Lmean", load_environment(ctx.setup.channel.environment).Lmean)
    tail = ctx.setup.channel.diffuse_tail
    feats = _SHAPE + _TAIL
    best, best_d = None, ctx.distance(ctx.simulate(ctx.setup), feats)
    for value in (1.0, 2.0, 3.0):
        if value >= lmean:
            continue
        ov: dict[str, Any] = {"channel.sv_overrides": {**cur_sv, "Lmean": value}}
        trial = _with(ctx, ov)
        if tail is not None:
            t = estimate_link_tail(trial, distance_exponent=tail.distance_exponent,
                                   per_link=tail.gain_spread_db > 0 or tail.decay_spread > 0,
                                   extent_decays=max(tail.extent_decays, 12.0))
            if t is None:
                continue
            ov.update(t)
        d = ctx.distance(ctx.simulate(ctx.setup.with_overrides(ov, ctx.device_id)), feats)
        if d < best_d - 1e-12:
            best, best_d = ov, d
    return _refit_dependents(ctx, best)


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


def _fit_gain_compression(ctx):
    return _refit_dependents(ctx, estimate_gain_compression(ctx))


def _fit_centre(ctx):
    f = estimate_centre_frequency(ctx.frame)
    if f is None or f == ctx.setup.get("device.centre_freq_hz", ctx.device_id):
        return None
    return _refit_dependents(ctx, {"device.centre_freq_hz": f})


def _searched(key: str, values: Sequence[Any], features: Sequence[str]):
    def fit(ctx):
        if "@nlos" in key or key == "condition_map.nlos":
            if "nlos" not in set(sim_conditions(ctx.frame)):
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
    CirCandidate("gain_compression", "the receiver's gain control: per-symbol amplitude compressed as "
                 "1 / sqrt(1 + P / P_knee), the knee fitted to the chip's own RX level per fit session against "
                 "the simulated received power; per-symbol gain re-matched", _fit_gain_compression),
    CirCandidate("link_tail", "a late response with its own level and decay per link: level at 1 m and decay "
                 "from the measured minus simulated median profile (the current tail removed), the level "
                 "independent of distance or following the direct path, the link-to-link spread from the same fit "
                 "per fit session (the best of the four by the tail features)", _fit_link_tail),
    CirCandidate("sv_thinning", "fewer 802.15.4a clusters (Lmean 1..3), their late power left to the link tail, "
                 "refitted", _fit_sv_thinning),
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
                 _searched("device.pulse_bandwidth_hz", (250e6, 300e6, 350e6, 420e6, 600e6, 700e6),
                           ("fp_width_ns", "rise_time_ns"))),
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
    "rxpacc": ("accumulator_saturation", "accumulator_symbols", "accumulator_gain", "gain_compression"),
    "saturated_taps": ("accumulator_saturation", "accumulator_gain"),
    "peak_per_rxpacc_db": ("accumulator_gain", "gain_compression", "centre_frequency", "accumulator_saturation"),
    "noise_per_sqrt_rxpacc": ("accumulator_noise", "accumulator_saturation", "accumulator_symbols", "gain_compression"),
    "peak_to_noise_db": ("accumulator_noise", "cir_noise_floor", "accumulator_saturation", "accumulator_gain",
                         "gain_compression"),
    "energy": ("accumulator_noise", "cir_noise_floor", "accumulator_gain", "gain_compression"),
    "dc_offset_db": ("accumulator_dc",),
    "noise_lag1_corr": ("noise_colour", "accumulator_noise"),
    "pre_fp_db": ("lde_threshold", "pulse_template", "lde_noise_multiple", "noise_colour"),
    "fp_index": ("first_path_position", "buffer_alignment"),
    "fp_width_ns": ("pulse_template", "pulse_bandwidth", "ground_reflection", "node_height"),
    "rise_time_ns": ("pulse_template", "lde_threshold", "pulse_bandwidth", "ground_reflection", "node_height"),
    "fp_to_peak_db": ("lde_threshold", "lde_noise_multiple", "nlos_attenuation", "k_factor"),
    "fp_to_peak_ns": ("lde_threshold", "lde_noise_multiple", "nlos_attenuation", "ground_reflection", "node_height",
                      "environment"),
    "peak_count": ("environment", "k_factor", "pulse_template", "ray_dynamic_range", "sv_thinning"),
    "med_ns": ("environment", "nlos_material", "k_factor", "ray_dynamic_range", "sv_thinning"),
    "rms_delay_spread_ns": ("diffuse_tail", "link_tail", "sv_thinning", "environment", "k_factor",
                            "ray_dynamic_range", "nlos_material"),
    "tail_slope_db_per_ns": ("diffuse_tail", "link_tail", "sv_thinning", "environment", "ray_dynamic_range",
                             "k_factor"),
    "tail_level_db": ("diffuse_tail", "link_tail", "sv_thinning", "k_factor", "environment", "ray_dynamic_range",
                      "accumulator_noise"),
}
