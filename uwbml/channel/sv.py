"""IEEE 802.15.4a modified Saleh-Valenzuela multipath, vectorised over realisations.

Reference: A. F. Molisch et al., "IEEE 802.15.4a channel model - final
report", IEEE 802.15-04-0662 (2004), and the TAP 2006 paper.  Parameters for
CM1-CM9 are in ``configs/channel/ieee802154a.yaml`` (copied from the report's
reference MATLAB code, see ``../shared/reference/ieee802154a_sv_params.yaml``).

The model, per realisation (report sec. III):

* number of clusters ``L ~ max(1, Poisson(Lmean))``; inter-cluster gaps
  ``~ Exp(Lam)``; first cluster at the direct-path arrival for LOS (nlos 0/2),
  at an Exp(Lam) delay for nlos 1;
* cluster energy ``Omega_l = exp(-T_l / Gam) * 10^(N(0, sigma_cluster)/10)``;
* rays: mixed Poisson gaps (``beta`` from rate ``lambda_1`` else ``lambda_2``),
  single Poisson (``lambda``) or a tapped delay line (CM7/8, spacing 1/fs);
* ray mean power ``Omega_l / gamma_l * exp(-tau / gamma_l)`` with
  ``gamma_l = Kgamma * T_l + gamma_0`` (nlos 2: the rising first cluster with
  ``chi``, ``gamma_rise``, ``gamma_1``);
* Nakagami-m small-scale fading, ``m ~ LogNormal(m0, sigma_m0)`` (natural-log
  parameters, as the reference code calls ``lognrnd``; the report's "dB" label
  is a known doubt, see the reference file), clipped at 0.5; ``m0_sp`` for the
  first ray (sfading 1) or each cluster's first ray (sfading 2);
* unit total energy (path loss is applied separately).

Vectorisation: clusters are drawn on padded ``(realisations, max_clusters)``
arrays; rays are ragged, one contiguous segment per cluster (no padding), only
as far as a dynamic-range floor, and per-cluster values reach their rays by
``np.repeat``.  Rays more than ``dynamic_range_db`` below the strongest ray of
their realisation are not generated: at the SNRs of the modelled chips they are
far below the noise (documented approximation; it removes ~80 % of the rays).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict

from ..errors import ConfigError, InvalidValueError
from ..paths import config_dir
from ..rng import RNGLike, as_generator, gaussian_fill

__all__ = ["SVParams", "Multipath", "SVRays", "load_environment", "list_environments", "generate_sv", "sv_rays"]


class SVParams(BaseModel):
    """Saleh-Valenzuela parameters of one 802.15.4a environment (units: ns, 1/ns, dB)."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    name: str
    cm: int
    Lam: float
    Lmean: float
    lambda_mode: int
    Gam: float
    gamma_0: float
    Kgamma: float
    sigma_cluster: float
    nlos: int
    m0: float
    Km: float = 0.0
    sigma_m0: float
    sigma_Km: float = 0.0
    sfading_mode: int
    n_pl: float | None = None
    sigma_S_dB: float | None = None
    PL0_dB: float | None = None
    # optional by mode
    lambda_: float | None = None
    lambda_1: float | None = None
    lambda_2: float | None = None
    beta: float | None = None
    gamma_rise: float | None = None
    gamma_1: float | None = None
    chi: float | None = None
    m0_sp: float | None = None
    std_shdw: float | None = None

    def mean_ray_gap_ns(self) -> float:
        if self.lambda_mode == 0:
            return 1.0 / self.lambda_
        if self.lambda_mode == 1:
            return self.beta / self.lambda_1 + (1.0 - self.beta) / self.lambda_2
        return 1.0 / TDL_RATE_PER_NS


#: tapped-delay-line spacing for lambda_mode 2 (reference code: ts = 1/fs with fs = 8 GHz)
TDL_RATE_PER_NS = 8.0


@lru_cache(maxsize=1)
def _environment_table() -> dict[str, dict]:
    path = config_dir("channel") / "ieee802154a.yaml"
    raw = yaml.safe_load(path.read_text())
    return raw["environments"]


def list_environments() -> list[str]:
    """Names of the 802.15.4a environments (``office_los``, ``residential_nlos``...)."""
    return sorted(_environment_table())


def load_environment(name: str) -> SVParams:
    """Parameters of a named environment; ``CM3`` style names are accepted too."""
    table = _environment_table()
    if name.upper().startswith("CM") and name[2:].isdigit():
        by_cm = {v["cm"]: k for k, v in table.items()}
        if int(name[2:]) not in by_cm:
            raise ConfigError(f"unknown channel model {name!r}; known: CM1..CM{max(by_cm)}")
        name = by_cm[int(name[2:])]
    if name not in table:
        raise ConfigError(f"unknown channel environment {name!r}; known: {', '.join(sorted(table))}")
    raw = dict(table[name])
    raw["lambda_"] = raw.pop("lambda", None)
    return SVParams(name=name, **raw)


@dataclass(frozen=True)
class Multipath:
    """A batch of multipath realisations in ragged (CSR) layout.

    Ray ``j`` belongs to realisation ``row[j]``; rays of one realisation are
    contiguous, ``offsets[i]:offsets[i+1]``, and the first ray of every
    realisation is the first ray of its first cluster (the direct path in LOS
    environments, at zero excess delay).

    Attributes
    ----------
    n : int
        Number of realisations.
    row : ndarray of int64, shape (n_rays,)
    offsets : ndarray of int64, shape (n + 1,)
    excess_delay_s : ndarray of shape (n_rays,)
        Delay after the direct-path arrival (s).
    amplitude : ndarray of shape (n_rays,)
        Ray amplitude, ``sum(amplitude**2) == 1`` per realisation.
    phase_rad : ndarray of shape (n_rays,)
        Random scattering phase (the device adds ``-2 pi f_c tau``).
    """

    n: int
    row: np.ndarray
    offsets: np.ndarray
    excess_delay_s: np.ndarray
    amplitude: np.ndarray
    phase_rad: np.ndarray

    def __len__(self) -> int:
        return self.n

    @property
    def n_rays(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def first(self) -> np.ndarray:
        """Index (into the ray arrays) of each realisation's first ray."""
        return self.offsets[:-1]

    def total_power(self) -> np.ndarray:
        return np.bincount(self.row, weights=self.amplitude**2, minlength=self.n)


class SVRays(NamedTuple):
    """Rays of a batch of S-V realisations, realisation after realisation (see :func:`sv_rays`)."""

    n_rays: np.ndarray  # (n,) int64
    excess_delay_s: np.ndarray  # (n_rays_total,)
    power: np.ndarray  # (n_rays_total,), not normalised
    phase_rad: np.ndarray  # (n_rays_total,)


def generate_sv(
    params: SVParams,
    n: int,
    rng: RNGLike = None,
    *,
    max_clusters: int = 8,
    ray_window_gamma: float = 7.0,
    dynamic_range_db: float = 35.0,
    max_excess_delay_ns: float = 300.0,
    min_relative_power=None,
) -> Multipath:
    """Draw ``n`` channel realisations of an 802.15.4a environment.

    Rays are generated per cluster only while their mean power is within
    ``dynamic_range_db`` of the strongest mean ray power of the realisation
    (ragged generation: no padded ray arrays).

    Parameters
    ----------
    params : SVParams
    n : int
        Number of realisations.
    rng : Generator, int or None
    max_clusters : int
        Cap on the Poisson cluster count (clusters beyond ~8 carry < -40 dB
        of energy in every indoor CM).
    ray_window_gamma : float
        Rays are generated while ``tau < ray_window_gamma * gamma_l``
        (the reference code uses 10; 7 keeps everything above -30 dB of the
        cluster's first ray).
    dynamic_range_db : float
        Rays whose *mean* power is more than this below the strongest mean ray
        power of their realisation are not generated.
    max_excess_delay_ns : float
        Nothing later than this after the direct path is generated (longer
        than the post-first-path span of every modelled CIR buffer).
    min_relative_power : array_like of shape (n,), optional
        Rays whose mean power is below this fraction of the realisation's
        expected total energy are not generated (the caller knows which
        power is under its receiver's noise floor).

    Returns
    -------
    Multipath
    """
    rng = as_generator(rng)
    rays = sv_rays(
        params,
        n,
        rng,
        max_clusters=max_clusters,
        ray_window_gamma=ray_window_gamma,
        dynamic_range_db=dynamic_range_db,
        max_excess_delay_ns=max_excess_delay_ns,
        min_relative_power=min_relative_power,
    )
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(rays.n_rays, out=offsets[1:])
    tot = np.add.reduceat(rays.power, offsets[:-1])  # every realisation has >= 1 ray
    return Multipath(
        n=n,
        row=np.repeat(np.arange(n, dtype=np.int64), rays.n_rays),
        offsets=offsets,
        excess_delay_s=rays.excess_delay_s,
        amplitude=np.sqrt(rays.power / np.repeat(tot, rays.n_rays)),
        phase_rad=rays.phase_rad,
    )


def sv_rays(
    params: SVParams,
    n: int,
    rng: np.random.Generator,
    *,
    max_clusters: int = 8,
    ray_window_gamma: float = 7.0,
    dynamic_range_db: float = 35.0,
    max_excess_delay_ns: float = 300.0,
    min_relative_power=None,
    drop_first: bool = False,
) -> SVRays:
    """The rays behind :func:`generate_sv`, with powers not yet normalised.

    Same parameters as :func:`generate_sv`, plus ``drop_first``: leave out
    every realisation's first ray (the first ray of its first cluster), for
    callers that put a deterministic direct path in its place and scale the
    diffuse energy themselves (:func:`uwbml.channel.link.propagate`); it is
    then never drawn.  A realisation may then have no rays.

    Returns
    -------
    SVRays
        ``n_rays`` per realisation and, ray after ray, the excess delay (s),
        the power (Nakagami fading times the model's mean ray power; any
        common scale) and the scattering phase (rad, uniform).
    """
    if n <= 0:
        raise InvalidValueError(f"n must be positive, got {n}")
    p = params
    L = int(max_clusters)
    n_cl = np.clip(rng.poisson(p.Lmean, size=n), 1, L)
    if p.nlos == 2 and p.lambda_mode == 2:
        n_cl[:] = 1  # reference code: single cluster for CM8
    gaps = rng.exponential(1.0 / p.Lam, size=(n, L))
    T = np.cumsum(gaps, axis=1)
    if p.nlos != 1:
        T -= gaps[:, :1]  # first cluster arrives with the direct path
    gamma_l = p.Kgamma * T + p.gamma_0  # (n, L)
    omega = np.exp(-T / p.Gam) * 10.0 ** (rng.normal(0.0, p.sigma_cluster, size=(n, L)) / 10.0)
    rising = p.nlos == 2 and p.chi is not None
    if rising:
        gamma_l[:, 0] = p.gamma_1
    cl_valid = (np.arange(L)[None, :] < n_cl[:, None]) & (T < max_excess_delay_ns)
    cl_valid[:, 0] = True
    omega_per_gamma = omega / gamma_l  # the mean power of a cluster's first ray
    peak = np.where(cl_valid, omega_per_gamma, 0.0)
    floor = peak.max(axis=1, keepdims=True) * 10.0 ** (-dynamic_range_db / 10.0)
    if min_relative_power is not None:
        # expected total energy of a realisation: sum over clusters of Omega_l / mean gap
        expected_total = np.where(cl_valid, omega, 0.0).sum(axis=1, keepdims=True) / p.mean_ray_gap_ns()
        rel = np.asarray(min_relative_power, dtype=float).reshape(n, 1)
        floor = np.maximum(floor, rel * expected_total)
    with np.errstate(divide="ignore"):
        span = gamma_l * np.log(np.maximum(peak, 1e-300) / floor)
    span = np.clip(span, 0.0, ray_window_gamma * gamma_l)
    span = np.where(cl_valid, np.minimum(span, max_excess_delay_ns - T), -1.0)
    span[:, 0] = np.maximum(span[:, 0], 0.0)
    use = span >= 0.0  # (n, L) clusters that get rays

    gap_ns = p.mean_ray_gap_ns()
    # rays to draw per cluster: enough to cover the span with high probability
    # (mean + 4 sd of a Poisson count, +1 for the ray at the cluster arrival)
    mu = np.where(use, span / gap_ns, 0.0)
    count = np.where(use, np.ceil(mu + 4.0 * np.sqrt(mu) + 2.0), 0).astype(np.int64)
    if p.lambda_mode == 2:
        count = np.where(use, np.floor(span * TDL_RATE_PER_NS) + 1, 0).astype(np.int64)
    # a segment is one cluster that gets rays; segments are in (realisation, cluster) order
    # and every realisation's first segment is its cluster 0 (always used)
    seg = np.flatnonzero(count.ravel())  # segment id = realisation * L + cluster
    first_cluster = seg % L == 0
    seg_count = count.ravel()[seg]
    seg_start = _starts(seg_count)
    tau = _ray_delays_ns(p, rng, seg_start, seg_count)
    # delays grow within a segment, so the rays inside its span are a prefix of it
    # (never empty: the first ray sits at 0 and spans are >= 0)
    inside = tau <= np.repeat(span.ravel()[seg], seg_count)
    if drop_first:
        inside[seg_start[first_cluster]] = False
    kept = np.add.reduceat(inside, seg_start, dtype=np.int64)
    tau = tau[inside]
    first_ray = _starts(kept)  # index of each kept cluster's first ray

    # per-cluster quantities expanded to rays by repetition (segments are contiguous);
    # mean power Omega_l / gamma_l * exp(-tau / gamma_l), evaluated in place
    g_k = np.repeat(gamma_l.ravel()[seg], kept)
    mean_pow = np.divide(tau, g_k)
    np.negative(mean_pow, out=mean_pow)  # -(tau / g) is (-tau) / g exactly
    np.exp(mean_pow, out=mean_pow)
    mean_pow *= np.repeat(omega_per_gamma.ravel()[seg], kept)  # commutes exactly
    if rising:
        # rising first cluster (reference model, nlos 2), with gamma := gamma_1
        om_k = np.repeat(omega.ravel()[seg], kept)
        g1, gr, chi = p.gamma_1, p.gamma_rise, p.chi
        first = om_k * (1 - chi * np.exp(-tau / gr)) * np.exp(-tau / g1) * (g1 + gr) / g1 / (g1 + gr * (1 - chi))
        l_idx = np.repeat(seg % L, kept)
        mean_pow = np.where(l_idx == 0, first, mean_pow)
    # m ~ LogNormal(m0, sigma_m0) as exp(m0 + sigma_m0 z) in single precision (a shape
    # parameter): torch's float32 normals are ~5x cheaper than numpy's lognormal
    m = gaussian_fill(np.empty(len(tau), dtype=np.float32), 1.0, rng)
    m *= np.float32(p.sigma_m0)
    m += np.float32(p.m0)
    np.exp(m, out=m)
    if p.m0_sp is not None and p.sfading_mode in (1, 2):
        # m0_sp for the first ray (sfading 1) or every cluster's first ray (sfading 2);
        # a dropped first ray is not there to get it
        sp = first_cluster if p.sfading_mode == 1 else np.ones(len(seg), dtype=bool)
        if drop_first:
            sp = sp & ~first_cluster
        m[first_ray[sp]] = p.m0_sp
    np.maximum(m, 0.5, out=m)
    m64 = m.astype(np.float64)  # standard_gamma reads its shape as float64 anyway
    power = rng.standard_gamma(m64)
    power *= mean_pow
    power /= m64
    delay = np.repeat(T.ravel()[seg], kept)
    delay += tau
    delay *= 1e-9
    return SVRays(
        n_rays=np.bincount(seg // L, weights=kept, minlength=n).astype(np.int64),
        excess_delay_s=delay,
        power=power,
        phase_rad=rng.uniform(0.0, 2 * np.pi, size=len(tau)),
    )


def _starts(counts: np.ndarray) -> np.ndarray:
    """Start index of each of the consecutive segments of length ``counts``."""
    starts = np.zeros(len(counts), dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    return starts


def _ray_delays_ns(p: SVParams, rng: np.random.Generator, seg_start: np.ndarray, seg_count: np.ndarray) -> np.ndarray:
    """Ray delays (ns) after their cluster's arrival, ``seg_count[i]`` rays per segment.

    The first ray of every segment is at 0; the gaps follow the environment's
    arrival model (single or mixed Poisson, or the tapped delay line).
    """
    total = int(seg_count.sum())
    if p.lambda_mode == 2:
        return (np.arange(total) - np.repeat(seg_start, seg_count)) / TDL_RATE_PER_NS
    e = rng.standard_exponential(total)
    if p.lambda_mode == 1:
        e /= np.where(rng.random(total) < p.beta, p.lambda_1, p.lambda_2)
    else:
        e /= p.lambda_
    e[seg_start] = 0.0  # first ray at the cluster arrival
    cs = np.cumsum(e, out=e)
    cs -= np.repeat(cs[seg_start], seg_count)
    return cs
