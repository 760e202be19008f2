"""Assemble the propagation channel of a batch of links.

Direct path (Friis + shadowing) + diffuse 802.15.4a multipath (energy relative
to the direct path from a K-factor and the environment's path-loss exponent) +
obstacles (excess delay, attenuation, early blocking, diffraction) + ground
reflection.  The output is a ragged set of rays with absolute delays and
complex power-gain amplitudes; devices turn it into a CIR
(:mod:`uwbml.sim.cir`).  This layer knows nothing about devices beyond the
centre frequency it is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

from ..errors import ConfigError, InvalidValueError
from ..paths import config_dir
from ..rng import RNGLike, as_generator
from .ground import ground_reflection, roughness_factor
from .obstacles import Material, load_materials
from .pathloss import SPEED_OF_LIGHT_M_S, free_space_path_loss_db, multipath_to_direct_ratio_db
from .reverb import DiffuseTail, diffuse_tail_rays
from .sv import load_environment, sv_rays

__all__ = [
    "GroundConfig",
    "ChannelConfig",
    "LinkChannel",
    "RAY_DIRECT",
    "RAY_DIFFUSE",
    "RAY_GROUND",
    "RAY_DIFFRACTED",
    "propagate",
    "check_distances",
]

RAY_DIRECT, RAY_DIFFUSE, RAY_GROUND, RAY_DIFFRACTED = 0, 1, 2, 3


class GroundConfig(BaseModel):
    """Specular ground reflection (two-ray model)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    enabled: bool = True
    eps_r: float = Field(default=5.0, gt=1.0, description="relative permittivity of the floor (concrete ~5)")
    polarisation: str = "vertical"
    roughness_m: float | None = Field(
        default=None, ge=0.0, le=1.0,
        description="rms height of the ground's irregularities (m); the coherent reflection is scaled by the "
                    "roughness factor exp(-8 (pi h sin psi / lambda)^2).  None: the environment's "
                    "ground_roughness_m (environments.yaml; 0, a smooth floor, where it sets none)")


class ChannelConfig(BaseModel):
    """Which environment and which propagation mechanisms to simulate."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    environment: str = "office_los"
    ground: GroundConfig = GroundConfig()
    dynamic_range_db: float = Field(default=35.0, gt=10, description="diffuse rays weaker than this below the strongest diffuse ray are not generated")
    max_excess_delay_ns: float = Field(default=300.0, gt=10)
    materials_file: str | None = None
    k0_db: float | None = Field(default=None, description="override the environment's K-factor at 1 m")
    diffuse_tail: DiffuseTail | None = Field(
        default=None, description="a room's reverberant tail added to every link (uwbml.channel.reverb); None: off"
    )
    sv_overrides: dict[str, float] | None = Field(
        default=None,
        description="replace some of the environment's Saleh-Valenzuela parameters (SVParams fields, e.g. "
        "Lam, Gam, gamma_0, sigma_cluster); None: the 802.15.4a values",
    )


@lru_cache(maxsize=1)
def _environments() -> dict[str, dict]:
    return yaml.safe_load((config_dir("channel") / "environments.yaml").read_text())


@lru_cache(maxsize=16)
def _environment(name: str) -> tuple[dict, object]:
    envs = _environments()
    if name not in envs:
        raise ConfigError(f"unknown environment {name!r}; known: {', '.join(sorted(envs))}")
    e = envs[name]
    return e, load_environment(e["sv"])


@dataclass(frozen=True)
class LinkChannel:
    """Rays of ``n`` links (ragged: ray ``j`` belongs to link ``row[j]``).

    Attributes
    ----------
    n : int
    row : ndarray of int64, shape (n_rays,)
    delay_s : ndarray, shape (n_rays,)
        Absolute propagation delay (s), geometric time of flight included.
    gain : ndarray of complex128, shape (n_rays,)
        Complex amplitude gain (power gain ``|gain|^2`` relative to the
        transmitted power); its phase is the scattering/reflection phase
        *before* the carrier rotation ``exp(-j 2 pi f tau)`` the device adds.
    kind : ndarray of int8, shape (n_rays,)
        RAY_DIRECT, RAY_DIFFUSE, RAY_GROUND or RAY_DIFFRACTED.
    distance_m, tof_s : ndarray, shape (n,)
        Geometric distance and time of flight.
    direct_excess_delay_s, direct_attenuation_db : ndarray, shape (n,)
        What the obstruction did to the direct path (truth).
    direct_present : ndarray of bool, shape (n,)
    """

    n: int
    row: np.ndarray
    delay_s: np.ndarray
    gain: np.ndarray
    kind: np.ndarray
    distance_m: np.ndarray
    tof_s: np.ndarray
    direct_excess_delay_s: np.ndarray
    direct_attenuation_db: np.ndarray
    direct_present: np.ndarray

    def power_gain(self) -> np.ndarray:
        """Total power gain per link (linear)."""
        return np.bincount(self.row, weights=np.abs(self.gain) ** 2, minlength=self.n)


def check_distances(distance_m: np.ndarray) -> None:
    """Raise ``ValueError`` naming the first row whose distance is not finite and > 0."""
    d = np.asarray(distance_m, dtype=float)
    bad = ~np.isfinite(d) | (d <= 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InvalidValueError(f"distance_m must be finite and > 0; row {i} is {d[i]}")


def propagate(
    distance_m,
    condition,
    centre_freq_hz: float,
    rng: RNGLike = None,
    *,
    config: ChannelConfig | None = None,
    horizontal_distance_m=None,
    height_a_m=None,
    height_b_m=None,
    thickness_m=None,
    materials: dict[str, Material] | None = None,
    ray_floor_gain=None,
) -> LinkChannel:
    """Rays of each link from geometry and obstruction condition.

    Parameters
    ----------
    distance_m : array_like of shape (n,)
        Geometric anchor-tag distance (m).
    condition : array_like of str, shape (n,)
        Material obstructing the direct path (``los`` for none).
    centre_freq_hz : float
        For the Friis loss of the direct path.
    rng : Generator, int or None
    config : ChannelConfig
    horizontal_distance_m, height_a_m, height_b_m : array_like, optional
        Needed for the ground reflection (skipped when absent).
    thickness_m : array_like, optional
        Obstacle thickness actually crossed; scales excess delay and
        attenuation relative to the material's reference thickness.
    ray_floor_gain : float or array_like of shape (n,), optional
        Diffuse rays with a mean power gain below this are not generated
        (the receiver passes ~13 dB under its noise floor).
    """
    rng = as_generator(rng)
    cfg = config or ChannelConfig()
    d = np.asarray(distance_m, dtype=float)
    n = d.shape[0]
    cond = np.asarray(condition).astype(str)
    if cond.shape != (n,):
        raise InvalidValueError(f"condition must have shape ({n},), got {cond.shape}")
    check_distances(d)
    mats = materials or load_materials(cfg.materials_file)
    groups = np.unique(cond)
    unknown = sorted(set(groups) - set(mats))
    if unknown:
        raise ConfigError(f"unknown condition(s) {unknown}; known materials: {', '.join(sorted(mats))}")
    env, sv = _environment(cfg.environment)
    if cfg.sv_overrides:
        unknown = sorted(set(cfg.sv_overrides) - set(type(sv).model_fields))
        if unknown:
            raise ConfigError(f"channel.sv_overrides: unknown S-V parameter(s) {unknown}; known: {sorted(type(sv).model_fields)}")
        sv = type(sv).model_validate({**sv.model_dump(), **cfg.sv_overrides})
    tof = d / SPEED_OF_LIGHT_M_S

    # direct path: Friis + log-normal shadowing of the whole link
    shadow_db = rng.normal(0.0, env.get("shadowing_db", 0.0), size=n)
    dp_pow = 10.0 ** (-(free_space_path_loss_db(d, centre_freq_hz) + shadow_db) / 10.0)

    # diffuse multipath (without the S-V's first ray: the direct path takes its place)
    k0 = env["k0_db"] if cfg.k0_db is None else cfg.k0_db
    ratio = 10.0 ** (multipath_to_direct_ratio_db(d, k0, sv.n_pl or 2.0) / 10.0)
    min_rel = None
    if ray_floor_gain is not None:
        min_rel = np.broadcast_to(np.asarray(ray_floor_gain, dtype=float), (n,)) / (dp_pow * ratio)
    # the diffuse rays of link i are contiguous, in link order, so per-link values reach
    # them by np.repeat(., counts) (no gathers)
    rays = sv_rays(
        sv,
        n,
        rng,
        dynamic_range_db=cfg.dynamic_range_db,
        max_excess_delay_ns=cfg.max_excess_delay_ns,
        min_relative_power=min_rel,
        drop_first=True,
    )
    counts = rays.n_rays
    m_row = np.repeat(np.arange(n), counts)
    m_tau = rays.excess_delay_s
    m_pow = rays.power
    m_ph = rays.phase_rad
    # The S-V power-delay profile does not depend on distance, but a ray delayed by tau
    # travelled c*tau further than the direct path and so spread more: relative to the
    # distance at which the PDP is representative (pdp_reference_distance_m), a ray at
    # link distance d is weighted by [d/(d + c tau) * (d_ref + c tau)/d_ref]^2 (Friis on the
    # excess path).  Without it, at 1 m a reflection 15 m longer can match the direct path,
    # which no room allows.
    d_ref = float(env.get("pdp_reference_distance_m", 5.0))
    ctau = m_tau * SPEED_OF_LIGHT_M_S
    dm = np.repeat(d, counts)
    w = dm + ctau  # [dm / (dm + ctau) * (d_ref + ctau) / d_ref]^2, evaluated in place
    np.divide(dm, w, out=w)
    ctau += d_ref
    w *= ctau
    w /= d_ref
    m_pow *= np.square(w, out=w)
    tot = np.bincount(m_row, weights=m_pow, minlength=n)
    scale = np.divide(dp_pow * ratio, tot, out=np.zeros(n), where=tot > 0)
    m_pow *= np.repeat(scale, counts)

    # obstacles, per material (a handful of groups, never a loop over links); a per-link
    # value that is 0 dB / 0 s outside the group leaves the other links' rays unchanged
    dp_delay = np.zeros(n)
    dp_att = np.zeros(n)
    present = np.ones(n, dtype=bool)
    thick = None if thickness_m is None else np.asarray(thickness_m, dtype=float)
    extra_rows, extra_tau, extra_pow = [], [], []
    for name in groups:
        mat = mats[name]
        idx = np.flatnonzero(cond == name)
        k = len(idx)
        s = np.ones(k)
        if mat.reference_thickness_m and thick is not None:
            t = thick[idx]
            s = np.where(np.isfinite(t) & (t > 0), t / mat.reference_thickness_m, 1.0)
        ex = mat.excess_delay_m.draw(rng, k, positive=True) * s / SPEED_OF_LIGHT_M_S
        att = mat.direct_attenuation_db.draw(rng, k, positive=True) * s
        dp_delay[idx] = ex
        dp_att[idx] = att
        if mat.blocks_direct:
            present[idx] = False
        if mat.multipath_delayed:
            ex_full = np.zeros(n)
            ex_full[idx] = ex
            at_full = np.zeros(n)
            at_full[idx] = mat.multipath_attenuation_db.draw(rng, k, positive=True) * s
            m_tau += np.repeat(ex_full, counts)
            m_pow *= np.repeat(10.0 ** (-at_full / 10.0), counts)
        if mat.early_block_ns > 0:
            ea = np.zeros(n)
            ea[idx] = mat.early_attenuation_db.draw(rng, k, positive=True)
            in_grp = np.zeros(n, dtype=bool)
            in_grp[idx] = True
            early = np.flatnonzero(np.repeat(in_grp, counts) & (m_tau < mat.early_block_ns * 1e-9))
            m_pow[early] *= 10.0 ** (-ea[m_row[early]] / 10.0)
        if mat.diffraction is not None:
            dfr = mat.diffraction
            for _ in range(dfr.n_paths):
                extra_rows.append(idx)
                extra_tau.append(dfr.excess_delay_m.draw(rng, k, positive=True) / SPEED_OF_LIGHT_M_S)
                extra_pow.append(dp_pow[idx] * 10.0 ** (dfr.relative_gain_db.draw(rng, k) / 10.0))

    dp_gain = np.sqrt(dp_pow * 10.0 ** (-dp_att / 10.0)) * present
    m_delay = np.repeat(tof, counts)
    m_delay += m_tau
    rows = [np.arange(n), m_row]
    taus = [tof + dp_delay, m_delay]
    # the diffuse gains are written into the output array at the end (``None`` here)
    gains = [dp_gain.astype(complex), None]
    kinds = [np.full(n, RAY_DIRECT, np.int8), np.full(len(m_row), RAY_DIFFUSE, np.int8)]
    for r, t, p in zip(extra_rows, extra_tau, extra_pow, strict=True):
        rows.append(r)
        taus.append(tof[r] + t)
        gains.append(_phasor(np.sqrt(p), rng.uniform(0, 2 * np.pi, len(r))))
        kinds.append(np.full(len(r), RAY_DIFFRACTED, np.int8))
    if cfg.diffuse_tail is not None:  # the room's steady reverberant tail (uwbml.channel.reverb)
        t_row, t_tau, t_gain = diffuse_tail_rays(
            cfg.diffuse_tail, tof, rng, max_excess_delay_ns=cfg.max_excess_delay_ns, min_gain=ray_floor_gain
        )
        rows.append(t_row)
        taus.append(t_tau)
        gains.append(t_gain)
        kinds.append(np.full(len(t_row), RAY_DIFFUSE, np.int8))
    if cfg.ground.enabled and horizontal_distance_m is not None and height_a_m is not None and height_b_m is not None:
        gd, gg, psi = ground_reflection(
            horizontal_distance_m, height_a_m, height_b_m, eps_r=cfg.ground.eps_r, polarisation=cfg.ground.polarisation
        )
        rough = cfg.ground.roughness_m if cfg.ground.roughness_m is not None else float(env.get("ground_roughness_m", 0.0))
        if rough > 0:
            gg = gg * roughness_factor(psi, rough, centre_freq_hz)
        # the reflected ray crosses the same obstruction as the direct one
        rows.append(np.arange(n))
        taus.append(tof + gd + dp_delay)
        gains.append(np.sqrt(dp_pow * 10.0 ** (-dp_att / 10.0)) * gg * present)
        kinds.append(np.full(n, RAY_GROUND, np.int8))
    gain = np.empty(sum(len(r) for r in rows), dtype=np.complex128)
    at = 0
    for r, g in zip(rows, gains, strict=True):
        if g is None:
            _phasor(np.sqrt(m_pow), m_ph, out=gain[at : at + len(r)])
        else:
            gain[at : at + len(r)] = g
        at += len(r)
    return LinkChannel(
        n=n,
        row=np.concatenate(rows).astype(np.int64, copy=False),
        delay_s=np.concatenate(taus),
        gain=gain,
        kind=np.concatenate(kinds),
        distance_m=d,
        tof_s=tof,
        direct_excess_delay_s=dp_delay,
        direct_attenuation_db=np.where(present, dp_att, np.inf),
        direct_present=present,
    )


def _phasor(amplitude: np.ndarray, phase_rad: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
    """``amplitude * exp(1j * phase_rad)`` as complex128 (into ``out`` when given).

    Sine and cosine are evaluated in single precision (phase error < 1e-6 rad,
    far below what a CIR resolves): a complex128 ``exp`` costs ~25x more and
    was the largest cost of building a channel.
    """
    ph = np.asarray(phase_rad, dtype=np.float32)
    if out is None:
        out = np.empty(len(ph), dtype=np.complex128)
    trig = np.cos(ph)
    np.multiply(amplitude, trig, out=out.real)
    np.sin(ph, out=trig)
    np.multiply(amplitude, trig, out=out.imag)
    return out
