"""The fast "empirical" error mode: range errors drawn from fitted distributions.

Instead of simulating CIRs, each link's range error is drawn from the
distribution fitted to measured errors in its condition.  The default table
is P2 TABLE VII (Flueratoru et al., IEEE IoT-J 2021; 3db Access devices),
stored in ``configs/empirical/p2_table_vii.yaml``:

=========  ===============================  =================================
condition  Burr XII / Gaussian (eqs. 11-12)  log-normal (eq. 13)
=========  ===============================  =================================
los        N(0.004, 0.071)                   (Gaussian only)
drywall    N(-0.043, 0.092)                  (Gaussian only)
concrete   c=9.64, d=0.98, mu=-0.46, s=0.72  s=0.17, mu=-0.53, sigma=0.81
human      c=32.84, d=0.24, mu=-1.63, s=1.66 s=0.44, mu=-0.30, sigma=0.50
=========  ===============================  =================================

Mapping to :mod:`scipy.stats`: eq. (12) is ``burr12(c, d, loc=mu,
scale=sigma)`` and eq. (13) is ``lognorm(s, loc=mu, scale=sigma)``.  The
printed eq. (12) omits the Jacobian ``1/sigma`` of the location-scale
transform (it is the density of ``(x - mu) / sigma``); eq. (13) includes it.
``tests/test_empirical.py`` checks both against scipy.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from numpy.typing import ArrayLike
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..config_files import format_validation_error
from ..errors import ConfigError, InvalidValueError, SimulationError
from ..paths import config_dir
from ..rng import RNGLike, as_generator

__all__ = [
    "GaussianFit",
    "BurrFit",
    "LognormalFit",
    "ConditionFits",
    "EmpiricalErrorTable",
    "load_error_table",
    "error_distribution",
    "draw_range_errors",
    "range_errors_from_scores",
    "draw_correlated_range_errors",
    "DEFAULT_TABLE_FILE",
    "FP_ATTENUATION_CAP_DB",
    "MULTIPATH_EXPONENT",
    "MULTIPATH_K0_DB",
    "empirical_link_powers",
]

#: empirical power model: first-path attenuation cap (dB below free space)
FP_ATTENUATION_CAP_DB = 25.0
#: empirical power model: Rician K-factor of the diffuse multipath at 1 m (dB)
MULTIPATH_K0_DB = 3.0
#: empirical power model: path-loss exponent of the total received power
MULTIPATH_EXPONENT = 3.0
#: empirical power model: measurement noise of both reported powers (dB)
POWER_NOISE_DB = 1.0

#: file name of the default table under ``configs/empirical``
DEFAULT_TABLE_FILE = "p2_table_vii.yaml"

Family = Literal["burr", "lognormal"]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class GaussianFit(_Frozen):
    """P2 eq. (11): ``N(mean, std^2)`` (m)."""

    mean: float
    std: float = Field(gt=0)

    def frozen(self):
        from scipy import stats

        return stats.norm(loc=self.mean, scale=self.std)


class BurrFit(_Frozen):
    """P2 eq. (12), Burr type XII (Singh-Maddala): shapes ``c, d``; ``loc`` = mu, ``scale`` = sigma (m)."""

    c: float = Field(gt=0)
    d: float = Field(gt=0)
    loc: float
    scale: float = Field(gt=0)

    def frozen(self):
        from scipy import stats

        return stats.burr12(self.c, self.d, loc=self.loc, scale=self.scale)


class LognormalFit(_Frozen):
    """P2 eq. (13), log-normal: shape ``s``; ``loc`` = mu, ``scale`` = sigma (m)."""

    s: float = Field(gt=0)
    loc: float
    scale: float = Field(gt=0)

    def frozen(self):
        from scipy import stats

        return stats.lognorm(self.s, loc=self.loc, scale=self.scale)


class ConditionFits(_Frozen):
    """The fits available for one condition (a Gaussian, or Burr and/or log-normal)."""

    gaussian: GaussianFit | None = None
    burr: BurrFit | None = None
    lognormal: LognormalFit | None = None

    @model_validator(mode="after")
    def _some(self) -> ConditionFits:
        if self.gaussian is None and self.burr is None and self.lognormal is None:
            raise InvalidValueError("a condition needs at least one of gaussian, burr, lognormal")
        return self

    def pick(self, family: Family):
        """The fit used for ``family``; a Gaussian-only condition uses its Gaussian."""
        fit = getattr(self, family)
        if fit is None and self.burr is None and self.lognormal is None:
            fit = self.gaussian
        return fit


class EmpiricalErrorTable(_Frozen):
    """A table of per-condition error distributions (range error = measured - true, m)."""

    source: str
    device: str | None = None
    units: Literal["m"] = "m"
    conditions: dict[str, ConditionFits]

    @property
    def available(self) -> list[str]:
        return sorted(self.conditions)


def load_error_table(path: str | Path | None = None) -> EmpiricalErrorTable:
    """Load and validate an error table (default ``configs/empirical/p2_table_vii.yaml``)."""
    path = Path(path) if path is not None else config_dir("empirical") / DEFAULT_TABLE_FILE
    return _load_cached(str(path.resolve()))


@lru_cache(maxsize=16)
def _load_cached(path: str) -> EmpiricalErrorTable:
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read empirical error table {path}: {exc}") from exc
    try:
        return EmpiricalErrorTable.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"invalid empirical error table {path}: {format_validation_error(exc)}") from exc


def _check_family(family: str) -> None:
    if family not in ("burr", "lognormal"):
        raise InvalidValueError(f"family must be 'burr' or 'lognormal' (P2 TABLE VII), got {family!r}")


def error_distribution(
    condition: str, *, family: Family = "burr", table: EmpiricalErrorTable | None = None
):
    """The frozen :mod:`scipy.stats` distribution of range errors (m) for one condition.

    Raises
    ------
    SimulationError
        If the table has no fit for ``condition`` (the message lists those it has)
        or none of ``family``.
    """
    _check_family(family)
    condition = str(condition)
    table = table if table is not None else load_error_table()
    fits = table.conditions.get(condition)
    if fits is None:
        raise SimulationError(
            f"no fitted error distribution for condition {condition!r} in table '{table.source}'; "
            f"available conditions: {', '.join(table.available)}. Use a scene whose links have these "
            "conditions, or the physical simulation mode"
        )
    fit = fits.pick(family)
    if fit is None:
        have = [f for f in ("gaussian", "burr", "lognormal") if getattr(fits, f) is not None]
        raise SimulationError(f"condition {condition!r} has no {family!r} fit; it has {have}")
    return _frozen_of(fit)


@lru_cache(maxsize=256)
def _frozen_of(fit: GaussianFit | BurrFit | LognormalFit):
    """``fit.frozen()``, once per fit: a scipy frozen distribution costs ~0.2 ms to build (it
    instantiates its distribution class, docstring formatting included), more than its draws for
    an environment reset.  The fits are frozen models, so equal fits share one; a frozen
    distribution keeps no state between draws (they come from the ``random_state`` given)."""
    return fit.frozen()


def draw_range_errors(
    condition: ArrayLike,
    rng: RNGLike = None,
    *,
    family: Family = "burr",
    table: EmpiricalErrorTable | None = None,
) -> np.ndarray:
    """Draw one range error per link from its condition's fitted distribution.

    Parameters
    ----------
    condition : array_like of str, shape (n,)
        Data-contract condition per link (``los``, ``drywall``, ``concrete``,
        ``human``).
    rng : Generator, int or None
        Random source.
    family : {"burr", "lognormal"}
        Which P2 TABLE VII fit to use for the hard-NLOS conditions;
        Gaussian-only conditions (LOS, drywall) ignore it.
    table : EmpiricalErrorTable or None
        Defaults to :func:`load_error_table` ().

    Returns
    -------
    ndarray of float64, shape (n,)
        Range error (measured - true, m), in the order of ``condition``.

    Raises
    ------
    SimulationError
        For a condition without a fitted distribution (lists those available).

    Examples
    --------
    >>> err = draw_range_errors(["los", "concrete", "los"], rng=0)
    >>> err.shape
    (3,)
    """
    _check_family(family)
    gen = as_generator(rng)
    cond = np.asarray(condition).astype(str).reshape(-1)
    table = table if table is not None else load_error_table()
    out = np.empty(cond.shape, dtype=np.float64)
    # Validate every condition before drawing so a bad row fails without a partial draw.
    labels, inverse = np.unique(cond, return_inverse=True)
    dists = [error_distribution(c, family=family, table=table) for c in labels]
    for k, dist in enumerate(dists):
        mask = inverse == k
        out[mask] = dist.rvs(size=int(mask.sum()), random_state=gen)
    return out


def range_errors_from_scores(
    condition: ArrayLike,
    z: ArrayLike,
    *,
    family: Family = "burr",
    table: EmpiricalErrorTable | None = None,
) -> np.ndarray:
    """Map standard-normal scores to range errors: ``F_c^{-1}(Phi(z))`` per link (Gaussian copula).

    ``F_c`` is the fitted CDF of the link's condition ``c`` (:func:`error_distribution`),
    ``Phi`` the standard-normal CDF.  A ``z ~ N(0, 1)`` gives an error with exactly
    the condition's distribution, whatever the dependence between the scores.  For
    precision in the upper tail ``z > 0`` uses ``F_c^{-1}(1 - q) = isf(q)`` with ``q =
    Phi(-z)`` (``Phi(z)`` rounds to 1 for ``z > 8.3``).

    Parameters
    ----------
    condition : array_like of str
        Condition per link, any shape.
    z : array_like of float, the same shape
        Standard-normal scores.

    Returns
    -------
    ndarray of float64, the shape of ``condition``

    Examples
    --------
    >>> range_errors_from_scores(["los", "los"], [0.0, 1.0]).round(3).tolist()
    [0.004, 0.075]
    """
    from scipy import stats

    _check_family(family)
    cond = np.asarray(condition).astype(str)
    z = np.asarray(z, dtype=np.float64)
    if z.shape != cond.shape:
        raise InvalidValueError(f"z must have the shape of condition {cond.shape}, got {z.shape}")
    table = table if table is not None else load_error_table()
    labels, inverse = np.unique(cond.reshape(-1), return_inverse=True)
    dists = [error_distribution(c, family=family, table=table) for c in labels]
    zf = z.reshape(-1)
    upper = zf > 0
    lo_u = stats.norm.cdf(np.where(upper, 0.0, zf))
    hi_q = stats.norm.sf(np.where(upper, zf, 0.0))
    out = np.empty(zf.shape, dtype=np.float64)
    for k, dist in enumerate(dists):
        m = inverse == k
        mu, ml = m & upper, m & ~upper
        out[mu] = dist.isf(hi_q[mu])
        out[ml] = dist.ppf(lo_u[ml])
    return out.reshape(cond.shape)


def draw_correlated_range_errors(
    condition: ArrayLike,
    rho: ArrayLike,
    rng: RNGLike = None,
    *,
    family: Family = "burr",
    table: EmpiricalErrorTable | None = None,
    white_share: float = 0.0,
) -> np.ndarray:
    """Range errors of links observed over epochs, correlated in time, with exact marginals.

    Gaussian copula with an AR(1) latent per link: ``z_0 ~ N(0, 1)``, ``z_t = rho_t
    z_{t-1} + sqrt(1 - rho_t^2) e_t`` (``e_t`` iid ``N(0, 1)``), so every ``z_t`` is
    ``N(0, 1)`` and ``corr(z_{t-1}, z_t) = rho_t``; the error is
    :func:`range_errors_from_scores` ``(condition[t], z_t)``.  At each epoch each
    link's error therefore has exactly its condition's fitted distribution; when a
    link's condition changes, its latent goes on (the rank of the error within the
    new condition's distribution stays correlated with the old one).  ``rho_t = 0``
    everywhere gives independent errors (but a different random stream from
    :func:`draw_range_errors`).

    With ``white_share`` ``w > 0`` the score is ``sqrt(1 - w) z_t + sqrt(w) u_t`` (``u``
    iid ``N(0, 1)``, new every epoch): still ``N(0, 1)``, with correlation
    ``(1 - w) prod(rho)`` between epochs -- a nugget (receiver noise, fast multipath)
    on top of the slowly varying part, the form
    :func:`uwbml.evaluation.error_correlation.fit_exponential_nugget` measures.

    Parameters
    ----------
    condition : array_like of str, shape (T, N)
        Condition of link ``n`` at epoch ``t``.
    rho : float or array_like of shape (T,)
        Correlation of the latent between epoch ``t - 1`` and ``t``, in [0, 1]
        (``rho[0]`` is unused).
    rng : Generator, int or None
    white_share : float in [0, 1)
        Share of each epoch's score variance that is independent between epochs.

    Returns
    -------
    ndarray of float64, shape (T, N)
    """
    w = float(white_share)
    if not 0.0 <= w < 1.0:
        raise InvalidValueError(f"white_share must be in [0, 1), got {white_share!r}")
    cond = np.asarray(condition).astype(str)
    if cond.ndim != 2:
        raise InvalidValueError(f"condition must have shape (T, N), got {cond.shape}")
    n_t = cond.shape[0]
    r = np.broadcast_to(np.asarray(rho, dtype=np.float64), (n_t,))
    if not np.all((r >= 0) & (r <= 1)):
        raise InvalidValueError("rho must be in [0, 1]")
    gen = as_generator(rng)
    e = gen.standard_normal(cond.shape)
    z = np.empty_like(e)
    z[0] = e[0]
    innov = np.sqrt(1.0 - r * r)
    for t in range(1, n_t):  # AR(1) over epochs, vectorised over links
        z[t] = r[t] * z[t - 1] + innov[t] * e[t]
    if w > 0.0:
        z = np.sqrt(1.0 - w) * z + np.sqrt(w) * gen.standard_normal(cond.shape)
    return range_errors_from_scores(cond, z, family=family, table=table)


def empirical_link_powers(distance_m, wall_crossed, human_crossed, wall_material, device, rng):
    """Received and first-path power (dBm) of links in the empirical mode: a link budget.

    The direct path is free space from the device's TX power and antenna gains, attenuated
    by every wall crossed (its material's direct attenuation, drawn with its spread) and by
    a body, down to at most :data:`FP_ATTENUATION_CAP_DB`; the diffuse multipath is a Rician
    part of K-factor :data:`MULTIPATH_K0_DB` at 1 m decaying with exponent
    :data:`MULTIPATH_EXPONENT` (:func:`uwbml.channel.pathloss.multipath_to_direct_ratio_db`),
    less the walls' multipath attenuation; both reported powers get :data:`POWER_NOISE_DB` of
    noise and the first path never exceeds the total.

    Parameters
    ----------
    distance_m : ndarray of shape S
        True link distances, m.
    wall_crossed : ndarray of shape S + (W,)
        Whether each link crosses each wall (or how often).
    human_crossed : ndarray of shape S
        Whether each link crosses a body.
    wall_material : sequence of str, length W
        Material of each wall (``configs/materials.yaml``).
    device : DeviceProfile
    rng : numpy.random.Generator
        Draws, in this order: the walls' attenuations, the body's, the two power noises.

    Returns
    -------
    rx_dbm, fp_dbm : ndarray of shape S
    """
    from ..channel.obstacles import load_materials
    from ..channel.pathloss import free_space_path_loss_db, multipath_to_direct_ratio_db

    d = np.asarray(distance_m, dtype=float)
    mats = load_materials()
    att_mean = np.array([mats[m].direct_attenuation_db.mean for m in wall_material])
    att_std = np.array([mats[m].direct_attenuation_db.std for m in wall_material])
    mp_att = np.array([mats[m].multipath_attenuation_db.mean for m in wall_material])
    human = mats["human"].direct_attenuation_db
    z_wall = rng.standard_normal(wall_crossed.shape)
    att = (wall_crossed * np.maximum(att_mean + att_std * z_wall, 0.0)).sum(-1)
    att += human_crossed * np.maximum(human.mean + human.std * rng.standard_normal(d.shape), 0.0)
    direct_dbm = device.link.tx_power_dbm + 2 * device.link.antenna_gain_dbi - free_space_path_loss_db(d, device.centre_freq_hz)
    fp = direct_dbm - np.minimum(att, FP_ATTENUATION_CAP_DB)
    mp = direct_dbm + multipath_to_direct_ratio_db(d, MULTIPATH_K0_DB, MULTIPATH_EXPONENT)
    mp = mp - (wall_crossed * mp_att).sum(-1)
    rx = 10 * np.log10(10 ** (fp / 10) + 10 ** (mp / 10))
    rx = rx + POWER_NOISE_DB * rng.standard_normal(d.shape)
    fp = np.minimum(fp + POWER_NOISE_DB * rng.standard_normal(d.shape), rx)
    return rx, fp
