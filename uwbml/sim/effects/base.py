"""Effect base classes, the registry, configuration and per-unit draws."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ...config_files import read_yaml_mapping
from ...devices.profile import DeviceProfile
from ...errors import ConfigError, InvalidTypeError, InvalidValueError, SimulationError
from ...rng import RNGLike, as_generator, child_seed
from ..links import LinkBatch
from ..twr import SPEED_OF_LIGHT_M_S

__all__ = ["EffectParams", "EffectResult", "EffectSpec", "RangeEffect", "apply_effects", "build_effects", "load_effects_config", "per_unit_values", "register_effect", "unregister_effect"]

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
    label : str or None
        Instance name (an identifier) replacing the class ``name`` in truth
        columns, the per-effect random stream and duplicate checks, so one
        effect class can appear twice in a config (e.g. two fitted
        ``tabulated_bias`` terms of different covariates).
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
        label: str | None = None,
        **kwargs,
    ):
        if label is not None:
            if not (isinstance(label, str) and label.isidentifier()):
                raise ConfigError(f"effect label must be an identifier, got {label!r}")
            self.name = label  # instance attribute shadows the class name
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
        raise InvalidTypeError(f"register_effect expects a RangeEffect subclass, got {cls!r}")
    if not cls.name or not cls.name.isidentifier():
        raise InvalidValueError(f"{cls.__name__}.name must be a non-empty identifier, got {cls.name!r}")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, EffectParams)):
        raise InvalidTypeError(f"{cls.__name__}.Params must subclass EffectParams")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise InvalidValueError(
            f"an effect named {cls.name!r} is already registered ({_REGISTRY[cls.name].__name__}); "
            "choose another name"
        )
    _REGISTRY[cls.name] = cls
    return cls


def unregister_effect(name: str) -> None:
    """Remove a registered effect (for plug-ins and tests); unknown names raise KeyError."""
    del _REGISTRY[name]


class EffectSpec(BaseModel):
    """One entry of an effects config: ``{name, enabled, params, label}``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    label: str | None = None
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
        key = spec.label or spec.name
        if key in seen:
            raise ConfigError(
                f"effects[{i}]: effect {key!r} is listed twice; merge the entries or give each a distinct label"
            )
        seen.add(key)
        cls = _REGISTRY[spec.name]
        if spec.label is not None and spec.label != spec.name and spec.label in _REGISTRY:
            raise ConfigError(f"effects[{i}]: label {spec.label!r} is the name of another registered effect")
        effects.append(cls(spec.params, enabled=spec.enabled, label=spec.label))
    return effects


def load_effects_config(path: str | Path) -> list[RangeEffect]:
    """Read a YAML file with a top-level ``effects:`` list and build it."""
    path = Path(path)
    raw = read_yaml_mapping(path, "effects config", expect="a mapping with an 'effects' list")
    if "effects" not in raw:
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
        raise InvalidTypeError(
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
