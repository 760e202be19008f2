"""The simulated counterpart of a measurement, and the parameters the CIR-level fit may change.

:class:`CirSetup` bundles what a measured row is simulated with (channel config,
obstacle materials, condition mapping, device profile, default node height);
:func:`simulate_matching` simulates one CIR per measured row for the same device,
geometry and condition; :data:`DEFAULT_PARAMETERS` lists the channel, obstacle,
geometry and device parameters :mod:`uwbml.diagnosis.cir_level` perturbs.  A change
to a setup is a flat mapping of *override keys* to values
(:meth:`CirSetup.with_overrides`), so fitted configurations are plain JSON/YAML.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ..channel.link import ChannelConfig
from ..channel.obstacles import load_materials
from ..devices import DeviceProfile, get_device
from ..errors import InvalidValueError
from ..paths import config_dir
from ..rng import RNGLike, as_generator

__all__ = ["sim_conditions", "DEFAULT_CONDITION_MAP", "DEFAULT_PARAMETERS", "CirParameter", "CirSetup", "simulate_matching"]

#: measured condition label -> simulator condition (``los`` or a material of
#: ``configs/obstacles/materials.yaml``).  ``nlos`` -> ``drywall``: in the
#: Kolakowski 2018 apartment (``kolakowski2018/CARD.md``) the "NLOS" links keep
#: their direct path (the "NDP NLOS" class is the one without) and their mean
#: range error is only ~0.10 m above LOS (+0.38 vs +0.28 m), which fits an
#: interior partition wall (drywall: 0.04 m mean excess delay) better than a
#: load-bearing concrete wall (0.39 m).  ``ndp`` -> ``ndp`` (blocked direct path).
DEFAULT_CONDITION_MAP: Mapping[str, str] = {"los": "los", "nlos": "drywall", "ndp": "ndp"}


# ---------------------------------------------------------------------------
# the simulated counterpart
# ---------------------------------------------------------------------------
def _environment_k0(name: str) -> float:
    envs = yaml.safe_load((config_dir("channel") / "environments.yaml").read_text())
    return float(envs[name]["k0_db"])


def _copy_nested(model, path: Sequence[str], value):
    """``model`` with the (nested pydantic) field ``path`` set to ``value``, validated.

    The copy is re-validated, so a plain mapping becomes the nested model (an
    ``accumulator`` or ``pulse_template`` read back from a fitted YAML file)
    and the model's own consistency checks run on the new value.
    """
    from pydantic import ValidationError

    head, *rest = path
    if model is None:
        raise InvalidValueError(f"cannot set {head!r} inside a section that is not set (None); set the whole section first")
    if head not in type(model).model_fields:
        raise InvalidValueError(f"{type(model).__name__} has no field {head!r}; fields: {sorted(type(model).model_fields)}")
    new = value if not rest else _copy_nested(getattr(model, head), rest, value)
    if not rest and hasattr(getattr(model, head), "mean") and not hasattr(value, "mean"):
        new = getattr(model, head).model_copy(update={"mean": float(value)})  # Normal: set its mean
    try:
        return type(model).model_validate({**dict(model), head: new})
    except ValidationError as exc:
        raise InvalidValueError(f"{type(model).__name__}.{head} = {value!r} is not valid: {exc}") from exc


def _get_nested(model, path: Sequence[str]):
    v = model
    for p in path:
        v = getattr(v, p) if v is not None else None  # a section that is not set reads as None
    return v.mean if hasattr(v, "mean") else v


@dataclass(frozen=True)
class CirSetup:
    """What the simulated counterpart of a measurement is made with.

    Attributes
    ----------
    channel : ChannelConfig
    materials : dict of str -> Material
        Obstacle materials (default: ``configs/obstacles/materials.yaml``).
    condition_map : dict of str -> str
        Measured condition label -> simulator condition; labels not in it are
        used as they are (they must then be ``los`` or a material).
    device : DeviceProfile or None
        None: each row's own ``device`` profile.
    height_m : float
        Node height used where the data have none (2-D datasets), metres.
    """

    channel: ChannelConfig = field(default_factory=ChannelConfig)
    materials: Mapping[str, Any] = field(default_factory=lambda: dict(load_materials()))
    condition_map: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_CONDITION_MAP))
    device: DeviceProfile | None = None
    height_m: float = 1.2

    def _material_name(self, name: str) -> str:
        return self.condition_map.get(name[1:], name[1:]) if name.startswith("@") else name

    def get(self, key: str, frame_device: str | None = None):
        """Current value of an override key (see :meth:`with_overrides`)."""
        kind, _, rest = key.partition(".")
        if kind == "channel":
            v = getattr(self.channel, rest)
            return _environment_k0(self.channel.environment) if rest == "k0_db" and v is None else v
        if kind == "device":
            return _get_nested(self.device or get_device(frame_device or "dw1000"), rest.split("."))
        if kind == "material":
            name, _, attr = rest.partition(".")
            return _get_nested(self.materials[self._material_name(name)], attr.split("."))
        if kind == "condition_map":
            return self.condition_map.get(rest, rest)
        if key == "height_m":
            return self.height_m
        raise InvalidValueError(f"unknown override key {key!r}; expected channel.*, device.*, material.*, condition_map.* or height_m")

    def with_overrides(self, overrides: Mapping[str, Any], frame_device: str | None = None) -> CirSetup:
        """A copy with ``overrides`` applied.

        Keys: ``channel.<field>`` (a :class:`ChannelConfig` field),
        ``device.<field>[.<field>]`` (a device-profile field, e.g.
        ``device.link.processing_gain_db``), ``material.<name>.<field>`` (a
        :class:`~uwbml.channel.obstacles.Material` field; a normally
        distributed one gets its mean set; ``<name>`` may be ``@<label>``, the
        material the condition ``<label>`` maps to), ``condition_map.<label>``
        and ``height_m``.  Applied in order.
        """
        s = self
        for key, value in overrides.items():
            kind, _, rest = key.partition(".")
            if kind == "channel":
                s = replace(s, channel=_copy_nested(s.channel, [rest], value))
            elif kind == "device":
                dev = s.device or get_device(frame_device or "dw1000")
                s = replace(s, device=_copy_nested(dev, rest.split("."), value))
            elif kind == "material":
                name, _, attr = rest.partition(".")
                name = s._material_name(name)
                if name not in s.materials:
                    raise InvalidValueError(f"override {key!r}: unknown material {name!r}; known: {sorted(s.materials)}")
                mats = dict(s.materials)
                mats[name] = _copy_nested(mats[name], attr.split("."), value)
                s = replace(s, materials=mats)
            elif kind == "condition_map":
                s = replace(s, condition_map={**s.condition_map, rest: str(value)})
            elif key == "height_m":
                s = replace(s, height_m=float(value))
            else:
                s.get(key)  # raises the explanatory error
        return s


def sim_conditions(frame: pd.DataFrame) -> np.ndarray:
    """The measured condition of every row: ``condition``, else ``los``/``nlos`` from ``los``, else all ``los``."""
    if "condition" in frame.columns and frame["condition"].notna().all():
        return frame["condition"].astype(str).to_numpy()
    if "los" in frame.columns and frame["los"].notna().all():
        return np.where(frame["los"].to_numpy(dtype=bool), "los", "nlos")
    return np.full(len(frame), "los")


def simulate_matching(
    frame: pd.DataFrame,
    *,
    channel: ChannelConfig | None = None,
    materials: Mapping[str, Any] | None = None,
    condition_map: Mapping[str, str] | None = None,
    device: DeviceProfile | str | None = None,
    repeats: int = 1,
    rng: RNGLike = 0,
    height_m: float = 1.2,
    setup: CirSetup | None = None,
    static_sessions: bool = False,
) -> pd.DataFrame:
    """Simulate a CIR for every measured row: same device, geometry and condition.

    Every row becomes one link with its own channel draw (``repeats`` noise
    realisations of it), so the simulated rows sample the *ensemble* of
    channels of the configured environment; the measured rows of a static
    geometry share one physical channel, which the comparison must keep in
    mind (few geometries: a lumpy measured distribution).  With
    ``static_sessions`` the simulation has that structure too: the rows of a
    session that share geometry, condition and device share one channel draw
    (one link, one frame per measured row) -- what a measurement campaign of
    static geometries looks like, used to tell the sampling floor of the
    comparison (:func:`uwbml.diagnosis.cir_loop.sampling_floor`).

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows (anchor_/tag_ x/y/z_m, device, condition).
    channel, materials, condition_map, device, height_m
        Parts of the :class:`CirSetup` (defaults: :class:`ChannelConfig`, the
        materials file, :data:`DEFAULT_CONDITION_MAP`, each row's device
        profile, 1.2 m for missing heights -- Kolakowski 2018 publishes no
        heights and says to treat both ends as level).  Ignored if ``setup``.
    repeats : int
        Simulated rows per measured row (1 with ``static_sessions``).
    rng : Generator, int or None
    setup : CirSetup, optional
    static_sessions : bool
        One channel draw per session and geometry instead of per row.

    Returns
    -------
    DataFrame
        Simulated data-contract rows; ``condition`` holds the *measured*
        label (so per-condition comparisons line up), ``epoch`` the measured
        row's position in ``frame``.  Links lost at low SNR are not emitted.
    """
    from ..sim.config import SimulationConfig
    from ..sim.links import LinkBatch
    from ..sim.simulator import simulate_links

    if setup is None:
        setup = CirSetup(
            channel=channel or ChannelConfig(),
            materials=dict(materials) if materials is not None else dict(load_materials()),
            condition_map=dict(condition_map) if condition_map is not None else dict(DEFAULT_CONDITION_MAP),
            device=None if device is None else get_device(device),
            height_m=height_m,
        )
    if len(frame) == 0:
        raise InvalidValueError("frame is empty: nothing to simulate")
    if static_sessions:
        return _simulate_static(frame, setup, rng)
    need = ["anchor_x_m", "anchor_y_m", "tag_x_m", "tag_y_m"]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise InvalidValueError(f"simulate_matching needs tag and anchor positions; column(s) {missing} missing")
    gen = as_generator(rng)

    def pos(prefix: str) -> np.ndarray:
        z = frame[f"{prefix}_z_m"].to_numpy(dtype=float) if f"{prefix}_z_m" in frame.columns else np.full(len(frame), np.nan)
        return np.c_[frame[f"{prefix}_x_m"].to_numpy(dtype=float), frame[f"{prefix}_y_m"].to_numpy(dtype=float),
                     np.where(np.isfinite(z), z, setup.height_m)]

    label = sim_conditions(frame)
    sim_cond = pd.Series(label).map(lambda c: setup.condition_map.get(c, c)).to_numpy().astype(str)
    n = len(frame)
    ids = lambda col, default: frame[col].astype(str).to_numpy() if col in frame.columns else np.full(n, default)  # noqa: E731
    links = LinkBatch(
        anchor_pos_m=pos("anchor"), tag_pos_m=pos("tag"), anchor_id=ids("anchor_id", "a"), tag_id=ids("tag_id", "t"),
        condition=sim_cond, session=ids("session", "s"), epoch=np.arange(n, dtype=np.int64),
        time_s=np.zeros(n),
    )
    devices = [setup.device] if setup.device is not None else None
    dev_ids = frame["device"].astype(str).to_numpy() if "device" in frame.columns else np.full(n, "dw1000")
    parts = []
    groups = [(None, np.arange(n))] if devices else list(pd.Series(dev_ids).groupby(dev_ids).indices.items())
    streams = gen.spawn(len(groups))
    for (dev_id, idx), stream in zip(groups, streams, strict=True):
        dev = setup.device if dev_id is None else get_device(dev_id)
        cfg = SimulationConfig(devices=(dev.id,), channel=setup.channel, store_cir=True)
        table = simulate_links(links.take(idx), dev, stream, config=cfg, repeats=repeats, materials=setup.materials).table
        parts.append(table.to_pandas())
    out = pd.concat(parts, ignore_index=True)
    out["condition"] = label[out["epoch"].to_numpy()]
    return out


def _simulate_static(frame: pd.DataFrame, setup: CirSetup, rng: RNGLike) -> pd.DataFrame:
    """:func:`simulate_matching` with one channel per (session, geometry, condition, device)."""
    keys = [c for c in ("session", "anchor_x_m", "anchor_y_m", "anchor_z_m", "tag_x_m", "tag_y_m", "tag_z_m",
                        "condition", "device") if c in frame.columns]
    key_frame = frame[keys].reset_index(drop=True).astype({c: str for c in ("session", "condition", "device")
                                                           if c in keys})
    codes, _ = pd.factorize(pd.MultiIndex.from_frame(key_frame.fillna(-1e9)))
    order = np.argsort(codes, kind="stable")  # measured rows grouped, in frame order within a group
    count = np.bincount(codes)
    start = np.r_[0, np.cumsum(count)[:-1]]
    heads = order[start]
    sim = simulate_matching(frame.iloc[heads], setup=setup, repeats=int(count.max()), rng=rng)
    group = sim["epoch"].to_numpy()
    within = sim.groupby(group).cumcount().to_numpy()
    sim = sim[within < count[group]].reset_index(drop=True)
    group, within = group[within < count[group]], within[within < count[group]]
    sim["epoch"] = order[start[group] + within]  # the measured row each simulated frame stands for
    return sim


# ---------------------------------------------------------------------------
# sensitivity and fitting
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CirParameter:
    """One parameter of the CIR sensitivity analysis.

    Attributes
    ----------
    key : str
        Override key (:meth:`CirSetup.with_overrides`).
    step : float or None
        Numeric parameter: the values tried are ``current -/+ step``
        (``scale="add"``) or ``current / step, current * step`` (``"mul"``).
    choices : tuple
        Categorical parameter: every choice other than the current value.
    scale : {"add", "mul"}
    note : str
        Why the parameter and step.
    """

    key: str
    step: float | None = None
    choices: tuple = ()
    scale: str = "add"
    note: str = ""

    def values(self, current, *, fine: bool = False) -> list:
        if self.choices:
            return [c for c in self.choices if c != current]
        step = self.step / 2 if fine and self.scale == "add" else np.sqrt(self.step) if fine else self.step
        if self.scale == "mul":
            return [float(current) / step, float(current) * step]
        lo = float(current) - step
        return ([lo] if lo >= 0 or self.key.endswith("k0_db") else []) + [float(current) + step]

    def candidates(self, current, *, fine: bool = False) -> list:
        """Values the fit tries: :meth:`values`, plus two steps out for a coarse numeric sweep."""
        vals = self.values(current, fine=fine)
        if self.choices or fine:
            return vals
        far = CirParameter(self.key, step=self.step * 2 if self.scale == "add" else self.step**2, scale=self.scale)
        return sorted(set(vals) | set(far.values(current)))


#: parameters perturbed by :func:`cir_sensitivity` (steps: a plausible mis-setting of each)
DEFAULT_PARAMETERS: tuple[CirParameter, ...] = (
    CirParameter("channel.environment", choices=("office_los", "office_nlos", "residential_los", "residential_nlos", "industrial_los"),
                 note="802.15.4a channel model (CM) of the diffuse multipath"),
    CirParameter("channel.k0_db", step=6.0, note="direct-to-diffuse K-factor at 1 m, dB"),
    CirParameter("channel.dynamic_range_db", step=10.0, note="weakest diffuse ray generated, dB below the strongest"),
    CirParameter("height_m", step=0.6, note="node height of 2-D data (ground reflection delay), m"),
    CirParameter("condition_map.nlos", choices=("drywall", "concrete", "wood", "human", "metal"),
                 note="which obstacle the measured 'nlos' label is"),
    CirParameter("material.@nlos.direct_attenuation_db", step=6.0, note="attenuation of the obstructed direct path, dB"),
    CirParameter("material.@nlos.excess_delay_m", step=0.3, note="excess delay of the obstructed direct path, m"),
    CirParameter("material.ndp.early_attenuation_db", step=6.0, note="NDP: attenuation of the early multipath, dB"),
    CirParameter("device.centre_freq_hz", choices=(6489.6e6, 3993.6e6), note="DW1000 channel 5 / channel 2"),
    CirParameter("device.pulse_bandwidth_hz", step=1.4, scale="mul", note="pulse bandwidth (499.2 / ~900 MHz channels)"),
    CirParameter("device.link.processing_gain_db", step=6.0,
                 note="preamble accumulation gain (x4 preamble length = +6 dB): the CIR's SNR"),
    CirParameter("device.link.noise_figure_db", step=3.0, note="receiver noise figure, dB"),
    CirParameter("device.link.cir_dynamic_range_db", choices=(30.0, 35.0, 40.0, 45.0, 50.0),
                 note="signal-dependent CIR noise floor, dB below the peak (AGC + coarse ADC, code sidelobes); "
                      "the shipped profiles have none"),
)
