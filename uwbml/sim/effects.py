"""A declared, seeded, switchable registry of range-domain effects.

An effect reads a :class:`~uwbml.sim.links.LinkBatch` and the device profile
and returns a range offset per link (metres, added to the measured distance)
plus ``truth_<effect>_*`` columns recording what it applied.  A new effect is
one class::

    @register_effect
    class MyEffect(RangeEffect):
        name = "my_effect"

        class Params(EffectParams):
            amplitude_m: float = 0.01

        def apply(self, links, device, rng=None, *, state=None):
            offset = np.full(len(links), self.params.amplitude_m)
            return self.result(offset)

Configuration is a list of mappings (from YAML)::

    effects:
      - {name: antenna_delay, params: {unit_seed: 7}}
      - {name: rsl_bias, enabled: false}
      - name: clock_drift
        params: {scheme: ds_twr, reply_resp_s: 3.0e-4}

Offsets are additive and every effect sees the true geometry (no chaining).
Per-unit quantities (antenna delay, crystal error) are drawn from
``(unit_seed, effect, device id, node id)`` with :func:`uwbml.rng.child_seed`,
so the same node id always gets the same value, in any batch, in any order.
Per-measurement randomness comes from the ``rng`` argument;
:func:`apply_effects` gives each effect its own stream keyed by the effect's
name, so switching one effect off does not change the draws of the others.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..channel.ground import fresnel_reflection, ground_excess_delay_s
from ..devices.profile import DeviceProfile
from ..errors import ConfigError, DataValidationError, SimulationError
from ..paths import config_dir
from ..rng import RNGLike, as_generator, child_seed
from .empirical import draw_range_errors, load_error_table
from .links import LinkBatch
from .twr import SPEED_OF_LIGHT_M_S, TWR_SCHEMES, simulate_twr_tof_s

__all__ = [
    "EffectResult",
    "EffectParams",
    "RangeEffect",
    "EFFECTS",
    "register_effect",
    "EffectSpec",
    "build_effects",
    "load_effects_config",
    "apply_effects",
    "per_unit_values",
    "AntennaDelay",
    "RslBias",
    "RangeBiasTable",
    "load_range_bias_table",
    "rsl_range_bias_m",
    "ClockDrift",
    "TimestampQuantisation",
    "GroundTwoRay",
    "ground_excess_delay_s",
    "fresnel_reflection_coefficient",
    "gaussian_pulse_sigma_s",
    "leading_edge_shift_s",
    "ConstantOffset",
    "ScaleError",
    "EmpiricalError",
]

C = SPEED_OF_LIGHT_M_S
Scheme = Literal["ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr"]


# ---- base classes --------------------------------------------------------------
@dataclass(frozen=True)
class EffectResult:
    """What one effect did to a batch.

    Attributes
    ----------
    offset_m : ndarray of shape (n,)
        Range offset (m) added to the measured distance.
    truth : dict of str -> ndarray of shape (n,)
        ``truth_<effect>_...`` columns (simulator-only truth).
    """

    offset_m: np.ndarray
    truth: dict[str, np.ndarray]


def _format_errors(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(x) for x in err["loc"]) or "(root)"
        msg = "unknown parameter" if err["type"] == "extra_forbidden" else err["msg"]
        parts.append(f"{loc!r}: {msg}")
    return "; ".join(parts)


class EffectParams(BaseModel):
    """Base of every effect's parameter model (frozen, unknown keys rejected)."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class RangeEffect:
    """Base class of range-domain effects.

    Subclasses set the class attribute ``name``, define a nested ``Params``
    (an :class:`EffectParams`) and implement :meth:`apply`.

    Parameters
    ----------
    params : EffectParams, mapping or None
        Validated into ``Params``; unknown keys raise :class:`ConfigError`.
    enabled : bool
        Disabled effects are skipped by :func:`apply_effects`.
    **kwargs
        Parameter values, merged over ``params``.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type[EffectParams]] = EffectParams

    def __init__(
        self,
        params: EffectParams | Mapping[str, Any] | None = None,
        *,
        enabled: bool = True,
        **kwargs,
    ):
        if isinstance(params, EffectParams):
            params = params.model_dump()
        values = {**dict(params or {}), **kwargs}
        try:
            self.params = self.Params.model_validate(values)
        except ValidationError as exc:
            allowed = ", ".join(self.Params.model_fields) or "(none)"
            raise ConfigError(
                f"invalid parameters for effect {self.name!r}: {_format_errors(exc)}; "
                f"allowed parameters: {allowed}"
            ) from None
        self.enabled = bool(enabled)

    def apply(
        self,
        links: LinkBatch,
        device: DeviceProfile,
        rng: RNGLike = None,
        *,
        state: dict | None = None,
    ) -> EffectResult:
        """Offsets for ``links`` (see the class docstring).

        Parameters
        ----------
        links : LinkBatch
        device : DeviceProfile
        rng : Generator, int or None
            Per-measurement randomness.
        state : dict or None
            Session state shared by the effects of one session.  Read key:
            ``unit_seed`` (int), the default seed of per-unit draws when an
            effect's own ``unit_seed`` parameter is None.
        """
        raise NotImplementedError

    def result(self, offset_m: np.ndarray, **extra: np.ndarray) -> EffectResult:
        """Build an :class:`EffectResult` with ``truth_<name>_m`` and ``truth_<name>_<key>`` columns."""
        offset = np.asarray(offset_m, dtype=np.float64)
        truth = {f"truth_{self.name}_m": offset}
        truth.update({f"truth_{self.name}_{k}": np.asarray(v) for k, v in extra.items()})
        return EffectResult(offset_m=offset, truth=truth)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(enabled={self.enabled}, params={self.params!r})"


_REGISTRY: dict[str, type[RangeEffect]] = {}
#: read-only view of the registered effects, name -> class
EFFECTS: Mapping[str, type[RangeEffect]] = MappingProxyType(_REGISTRY)


def register_effect(cls: type[RangeEffect]) -> type[RangeEffect]:
    """Class decorator adding an effect to :data:`EFFECTS` under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, RangeEffect)):
        raise TypeError(f"register_effect expects a RangeEffect subclass, got {cls!r}")
    if not cls.name or not cls.name.isidentifier():
        raise ValueError(f"{cls.__name__}.name must be a non-empty identifier, got {cls.name!r}")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, EffectParams)):
        raise TypeError(f"{cls.__name__}.Params must subclass EffectParams")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(
            f"an effect named {cls.name!r} is already registered ({_REGISTRY[cls.name].__name__}); "
            "choose another name"
        )
    _REGISTRY[cls.name] = cls
    return cls


class EffectSpec(BaseModel):
    """One entry of an effects config: ``{name, enabled, params}``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    enabled: bool = True
    params: dict[str, Any] = Field(default_factory=dict)


def build_effects(config: Sequence[Mapping[str, Any] | EffectSpec]) -> list[RangeEffect]:
    """Instantiate effects from a list of ``{name, enabled, params}`` mappings.

    Disabled entries are built too (so a typo in their parameters is caught)
    and skipped at :func:`apply_effects`.

    Raises
    ------
    ConfigError
        Unknown effect name (the message lists the registered ones), unknown
        or invalid parameter, malformed entry, or a name given twice.
    """
    if isinstance(config, (str, bytes, Mapping)):
        raise ConfigError("effects config must be a list of {name, enabled, params} mappings")
    effects: list[RangeEffect] = []
    seen: set[str] = set()
    for i, entry in enumerate(config):
        try:
            spec = entry if isinstance(entry, EffectSpec) else EffectSpec.model_validate(entry)
        except ValidationError as exc:
            raise ConfigError(
                f"effects[{i}] is malformed ({_format_errors(exc)}); "
                "expected {name: str, enabled: bool (optional), params: mapping (optional)}"
            ) from None
        if spec.name not in _REGISTRY:
            raise ConfigError(
                f"effects[{i}]: unknown effect {spec.name!r}; registered effects: {', '.join(sorted(_REGISTRY))}"
            )
        if spec.name in seen:
            raise ConfigError(
                f"effects[{i}]: effect {spec.name!r} is listed twice; merge the entries"
            )
        seen.add(spec.name)
        effects.append(_REGISTRY[spec.name](spec.params, enabled=spec.enabled))
    return effects


def load_effects_config(path: str | Path) -> list[RangeEffect]:
    """Read a YAML file with a top-level ``effects:`` list and build it."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read effects config {path}: {exc}") from exc
    if not isinstance(raw, dict) or "effects" not in raw:
        raise ConfigError(f"effects config {path} must be a mapping with an 'effects' list")
    return build_effects(raw["effects"])


def apply_effects(
    effects: Sequence[RangeEffect],
    links: LinkBatch,
    device: DeviceProfile,
    rng: RNGLike = None,
    *,
    state: dict | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Apply the enabled effects and sum their offsets.

    Returns
    -------
    total_offset_m : ndarray of shape (n,)
        Sum of the effects' offsets (m).
    truth : dict of str -> ndarray of shape (n,)
        All effects' truth columns plus ``truth_effects``, the comma-separated
        names of the applied effects (same string on every row).
    """
    if any(not isinstance(e, RangeEffect) for e in effects):
        raise TypeError(
            "apply_effects expects RangeEffect instances; build dict configs with build_effects()"
        )
    n = len(links)
    gen = as_generator(rng)
    base_seed = int(gen.integers(2**63 - 1))
    total = np.zeros(n, dtype=np.float64)
    truth: dict[str, np.ndarray] = {}
    applied: list[str] = []
    for effect in effects:
        if not effect.enabled:
            continue
        sub = as_generator(child_seed(base_seed, "effect", effect.name))
        res = effect.apply(links, device, sub, state=state)
        offset = np.asarray(res.offset_m, dtype=np.float64)
        if offset.shape != (n,):
            raise SimulationError(
                f"effect {effect.name!r} returned offset_m of shape {offset.shape}, expected ({n},)"
            )
        for key, col in res.truth.items():
            if not key.startswith("truth_") or key in truth:
                raise SimulationError(
                    f"effect {effect.name!r} truth column {key!r} is not truth_* or collides"
                )
            truth[key] = col
        total += offset
        applied.append(effect.name)
    truth["truth_effects"] = np.full(n, ",".join(applied), dtype=object)
    return total, truth


# ---- per-unit draws -----------------------------------------------------------
def per_unit_values(
    node_ids: np.ndarray, draw, *, seed: int, keys: Sequence[str | int] = ()
) -> np.ndarray:
    """One value per distinct node id, reproducible from ``(seed, *keys, node_id)``.

    Parameters
    ----------
    node_ids : array_like of str, shape (n,)
    draw : callable
        ``draw(generator) -> float`` for one unit.
    seed : int
        Population ("hardware lot") seed.
    keys : sequence of str or int
        Extra keys, e.g. effect name and device id.

    Returns
    -------
    ndarray of shape (n,)
        The value of each row's node; equal ids get equal values.
    """
    ids = np.asarray(node_ids).astype(str)
    uniq, inverse = np.unique(ids, return_inverse=True)
    vals = np.array(
        [draw(as_generator(child_seed(seed, *keys, u))) for u in uniq], dtype=np.float64
    )
    return vals[inverse.reshape(ids.shape)]


def _unit_seed(param: int | None, state: dict | None) -> int:
    if param is not None:
        return int(param)
    return int((state or {}).get("unit_seed", 0))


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


# ---- received-level bias ------------------------------------------------------
class RangeBiasTable(BaseModel):
    """Range bias vs RSL rows (APS011 Table 2 layout), keyed ``prf<16|64>_bw<500|900>``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    source: str
    units: dict[str, str]
    rsl_dbm: tuple[float, ...]
    bias_cm: dict[str, tuple[float, ...]]

    @model_validator(mode="after")
    def _consistent(self) -> RangeBiasTable:
        if self.units != {"rsl": "dBm", "bias": "cm"}:
            raise ValueError(f"units must be {{rsl: dBm, bias: cm}}, got {self.units}")
        r = np.asarray(self.rsl_dbm)
        if len(r) < 2 or not (np.all(np.diff(r) > 0) or np.all(np.diff(r) < 0)):
            raise ValueError("rsl_dbm must be strictly monotonic with at least 2 points")
        for key, row in self.bias_cm.items():
            if len(row) != len(r):
                raise ValueError(f"bias_cm.{key} has {len(row)} values, rsl_dbm has {len(r)}")
        return self

    def row_m(self, key: str) -> np.ndarray:
        if key not in self.bias_cm:
            raise ConfigError(f"range-bias table has no row {key!r}; rows: {sorted(self.bias_cm)}")
        return np.asarray(self.bias_cm[key], dtype=float) / 100.0


def load_range_bias_table(path: str | Path | None = None) -> RangeBiasTable:
    """Load ``configs/effects/aps011_range_bias.yaml`` (or ``path``)."""
    path = Path(path) if path is not None else config_dir("effects") / "aps011_range_bias.yaml"
    return _load_bias_table(str(Path(path).resolve()))


@lru_cache(maxsize=8)
def _load_bias_table(path: str) -> RangeBiasTable:
    try:
        raw = yaml.safe_load(Path(path).read_text())
        return RangeBiasTable.model_validate(raw)
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read range-bias table {path}: {exc}") from exc
    except ValidationError as exc:
        raise ConfigError(f"invalid range-bias table {path}:\n{exc}") from exc


def rsl_range_bias_m(rsl_dbm, rsl_points_dbm, bias_points_m) -> np.ndarray:
    """Linear interpolation of a bias table, clamped at its ends (m).

    The three open-source DW1000 drivers that carry APS011 Table 2 interpolate
    this way (reference ``dw1000_range_bias.yaml``, notes).
    """
    x = np.asarray(rsl_points_dbm, dtype=float)
    y = np.asarray(bias_points_m, dtype=float)
    order = np.argsort(x)
    return np.interp(np.asarray(rsl_dbm, dtype=float), x[order], y[order])


@register_effect
class RslBias(RangeEffect):
    """Received-level-dependent range bias of the DW1000 (APS011 Table 2).

    Sign: APS011 p.12 states ``actual = reported - bias``, so this effect adds
    ``offset_m = scale * bias(RSL)``: negative (too short) at strong signal,
    positive (too long) at weak signal.  The table is a *range* bias: an RX
    timestamp bias ``b`` enters SS-TWR as ``(b_init + b_resp) / 2`` and the
    symmetric DS-TWR eq. (2.3) as ``(b_2 + 2 b_4 + b_6) / 4``; when both
    directions see the same level both equal ``b``, so no factor 1/2 applies
    for either scheme (correcting each RX timestamp by the full table value,
    as thotro/arduino-dw1000 does, is the same thing).  Decawave's mynewt
    driver subtracts ``2 * bias`` (factor unexplained); ``scale=2`` mimics it.

    The row is chosen by PRF (default: the device's default mode) and
    bandwidth group (500 MHz for channels 1/2/3/5, 900 MHz for 4/7; default:
    900 when ``device.pulse_bandwidth_hz > 700 MHz``).  Needs
    ``links.rx_power_dbm``.  Do not combine with the CIR leading-edge
    simulation, which produces its own level-dependent bias.
    """

    name = "rsl_bias"

    class Params(EffectParams):
        table: str | None = Field(
            default=None, description="YAML path; None: configs/effects/aps011_range_bias.yaml"
        )
        prf_mhz: Literal[16, 64] | None = None
        bandwidth_mhz: Literal[500, 900] | None = None
        scale: float = 1.0

    def row_key(self, device: DeviceProfile) -> str:
        prf = self.params.prf_mhz
        if prf is None:
            prf = device.modes[device.default_mode].prf_mhz
            if prf not in (16, 64):
                raise ConfigError(
                    f"rsl_bias: device {device.id!r} mode {device.default_mode!r} has prf_mhz={prf}; "
                    "APS011 Table 2 covers 16 and 64 MHz -- set params.prf_mhz explicitly"
                )
        bw = self.params.bandwidth_mhz
        if bw is None:
            bw = 900 if device.pulse_bandwidth_hz > 700e6 else 500
        return f"prf{int(prf)}_bw{bw}"

    def apply(self, links, device, rng=None, *, state=None):
        if links.rx_power_dbm is None:
            raise SimulationError(
                "rsl_bias needs links.rx_power_dbm (received power per link) but it is None; "
                "run the channel/link-budget stage first or disable the effect"
            )
        rsl = np.asarray(links.rx_power_dbm, dtype=float)
        if np.any(~np.isfinite(rsl)):
            raise DataValidationError(
                f"rsl_bias: rx_power_dbm has {int(np.sum(~np.isfinite(rsl)))} non-finite rows"
            )
        table = load_range_bias_table(self.params.table)
        key = self.row_key(device)
        bias = rsl_range_bias_m(rsl, table.rsl_dbm, table.row_m(key))
        return self.result(self.params.scale * bias, row=np.full(len(links), key, dtype=object))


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
        raise ValueError("bandwidth_hz and bandwidth_definition_db must be > 0")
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
        raise ValueError(f"threshold_fraction must be in (0, 1), got {threshold_fraction}")
    if np.any(delay < 0) or np.any(~np.isfinite(delay)):
        raise ValueError("excess_delay_s must be finite and >= 0")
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

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        ha = links.anchor_height_m - p.ground_z_m
        ht = links.tag_height_m - p.ground_z_m
        bad = ~(np.isfinite(ha) & np.isfinite(ht) & (ha > 0) & (ht > 0))
        if np.any(bad):
            first = int(np.flatnonzero(bad)[0])
            raise DataValidationError(
                f"ground_two_ray needs anchor and tag heights above ground_z_m={p.ground_z_m} m; "
                f"{int(bad.sum())} links are not (first row {first}: anchor z {links.anchor_height_m[first]}, "
                f"tag z {links.tag_height_m[first]}). Give 3-D positions or disable the effect"
            )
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
        return self.result(C * shift, excess_delay_s=delay, gamma=gamma, peak_gain_db=gain_db)


# ---- simple offsets -------------------------------------------------------------
@register_effect
class ConstantOffset(RangeEffect):
    """Constant range offsets (m): global + per device id + per anchor id + per tag id."""

    name = "constant_offset"

    class Params(EffectParams):
        offset_m: float = 0.0
        per_device_m: dict[str, float] = Field(default_factory=dict)
        per_anchor_m: dict[str, float] = Field(default_factory=dict)
        per_tag_m: dict[str, float] = Field(default_factory=dict)

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        off = np.full(len(links), p.offset_m + p.per_device_m.get(device.id, 0.0))
        off += np.array(
            [p.per_anchor_m.get(a, 0.0) for a in np.asarray(links.anchor_id).astype(str)]
        )
        off += np.array([p.per_tag_m.get(t, 0.0) for t in np.asarray(links.tag_id).astype(str)])
        return self.result(off)


@register_effect
class ScaleError(RangeEffect):
    """Range scale error: ``measured = factor * true``, i.e. ``offset = (factor - 1) * d``."""

    name = "scale_error"

    class Params(EffectParams):
        factor: float = Field(default=1.0, gt=0)

    def apply(self, links, device, rng=None, *, state=None):
        return self.result((self.params.factor - 1.0) * links.true_distance_m)


@register_effect
class EmpiricalError(RangeEffect):
    """Range error drawn per link from P2 TABLE VII by ``links.condition``
    (:func:`uwbml.sim.empirical.draw_range_errors`).  This *is* the fast
    empirical mode: do not combine it with the physical channel simulation."""

    name = "empirical_error"

    class Params(EffectParams):
        family: Literal["burr", "lognormal"] = "burr"
        table: str | None = Field(
            default=None, description="YAML path; None: configs/empirical/p2_table_vii.yaml"
        )

    def apply(self, links, device, rng=None, *, state=None):
        table = load_error_table(self.params.table)
        err = draw_range_errors(
            links.condition, as_generator(rng), family=self.params.family, table=table
        )
        return self.result(err)
