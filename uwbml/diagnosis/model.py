"""The range model ``uwbml diagnose`` starts from and writes back (issue 3, section 2).

A range model is an effects config: ``predicted = true distance + sum of the
effects' offsets``, each effect a registered simulator effect
(:mod:`uwbml.sim.effects`).  The file is either a simulation config (any
:class:`uwbml.sim.config.SimulationConfig` YAML; its ``effects`` list is the model
and every other key is kept when the updated config is written, so ``uwbml
simulate`` runs it) or a bare mapping ``{effects: [...], device: ID}``.  The
default model is geometry only (no effects: predicted = true distance).

By default only the range-domain effects predict; a config's channel (and CIR
mode) is not simulated.  With a ``simulate:`` section the simulator itself is the
model: each distinct measured geometry (anchor and tag positions, condition,
device) is simulated ``draws`` times through the channel and the chip
(:func:`uwbml.diagnosis.cir_level.simulate_matching`, with the CIR-level setup
``setup`` -- a file written by the CIR-level fit or an inline ``{device,
condition_map, overrides}``), and the median simulated range error is added to
the effects' offsets (``statistic``: ``median``, the default, or ``mean``)::

    simulate: {setup: configs/fitted/kolakowski2018_channel.yaml, draws: 32, seed: 0}
    effects: []

Effects with per-measurement randomness (``empirical_error``,
``timestamp_quantisation`` noise, ...) add one seeded draw, not their mean: keep
them out of a model meant to predict ranges.

:func:`uwbml.diagnosis.hypotheses.hypothesis_spec` turns a diagnosis step into the
registered effect that reproduces it, so the loop's residual after each step is
computed from the written config itself, and :func:`resimulate` re-runs a model
through the simulator at measured geometries and conditions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from uwbml.config_files import read_yaml_mapping
from uwbml.errors import ConfigError
from uwbml.io.derived import derived_columns
from uwbml.io.labels import as_labels
from uwbml.sim.effects import apply_effects, build_effects
from uwbml.sim.effects.fitted import WALL_CLOCK_S, time_anchors
from uwbml.sim.links import LinkBatch

from ..errors import InvalidValueError
from .structure import expand_diag, is_scalar_column

__all__ = ["RangeModel", "load_range_model", "model_covariates", "predict_offsets", "resimulate"]

#: device profile used for rows whose device id is not registered (only ground_two_ray reads it)
FALLBACK_DEVICE = "dw1000"


@dataclass(frozen=True)
class RangeModel:
    """An effects list (registry specs) plus the config it came from.

    Attributes
    ----------
    effects : list of dict
        ``{name, params[, label, enabled]}`` entries, validated by
        :func:`uwbml.sim.effects.build_effects` on construction.
    device : str or None
        Profile for rows without a registered ``device`` value.
    base : dict
        The rest of the source config (kept when written back).
    source : str or None
        Where it was read from.
    """

    effects: list[dict[str, Any]] = field(default_factory=list)
    device: str | None = None
    base: dict[str, Any] = field(default_factory=dict)
    source: str | None = None
    simulate: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        build_effects(list(self.effects))  # validate names and parameters now
        if self.simulate is not None:
            unknown = set(self.simulate) - {"setup", "draws", "seed", "statistic"}
            if unknown:
                raise ConfigError(f"simulate: unknown key(s) {sorted(unknown)}; allowed: setup, draws, seed, statistic")
            if self.simulate.get("statistic", "median") not in ("median", "mean"):
                raise ConfigError(f"simulate.statistic must be 'median' or 'mean', got {self.simulate['statistic']!r}")

    @property
    def labels(self) -> list[str]:
        return [e.get("label") or e["name"] for e in self.effects]

    def with_effect(self, spec: Mapping[str, Any]) -> RangeModel:
        """A copy with ``spec`` appended."""
        return RangeModel([*self.effects, dict(spec)], self.device, self.base, self.source, self.simulate)

    def to_config(self) -> dict[str, Any]:
        """The config mapping to write (source keys kept, ``effects`` replaced)."""
        out = dict(self.base)
        if self.device is not None and "devices" not in out:
            out["device"] = self.device
        if self.simulate is not None:
            out["simulate"] = dict(self.simulate)
        out["effects"] = [dict(e) for e in self.effects]
        return out

    def wall_clock_effects(self) -> list[str]:
        """Labels of the effects that are functions of wall-clock (Unix) ``time_s``: they replay on
        the recording they were fitted to, and the simulator refuses them on relative time
        (:func:`uwbml.sim.effects.fitted.check_time_base`)."""
        out = []
        for e in self.effects:
            p = e.get("params") or {}
            if p.get("covariate") != "time_s":
                continue
            if np.any(time_anchors(p) > WALL_CLOCK_S):
                out.append(str(e.get("label") or e["name"]))
        return out

    def write(self, path: str | Path, *, header: str = "") -> Path:
        """Write :meth:`to_config` as YAML (plain floats, strings, lists and maps); effects on
        wall-clock time get a header line saying they describe this recording only."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        clock = self.wall_clock_effects()
        if clock:
            header = (header.rstrip("\n") + "\n" if header else "") + (
                f"# {', '.join(clock)}: functions of this recording's wall-clock time_s (Unix s). They replay on it; "
                "the simulator refuses them on simulated (relative) time.\n")
        text = yaml.safe_dump(_plain(self.to_config()), sort_keys=False, default_flow_style=None, width=110)
        path.write_text((header if header.endswith("\n") or not header else header + "\n") + text)
        return path


def _plain(x):
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def load_range_model(path: str | Path) -> RangeModel:
    """Read a model config (simulation config or ``{effects: [...]}``).

    Raises
    ------
    ConfigError
        Not a mapping, no ``effects`` list, or an invalid effect (the message names it).
    """
    path = Path(path)
    raw = read_yaml_mapping(path, "model config", expect="a mapping with an 'effects' list")
    effects = raw.get("effects", [])
    if not isinstance(effects, list):
        raise ConfigError(f"model config {path}: 'effects' must be a list of {{name, params}} mappings")
    device = raw.get("device")
    if device is None and isinstance(raw.get("devices"), list) and len(raw["devices"]) == 1:
        device = raw["devices"][0]
    base = {k: v for k, v in raw.items() if k not in ("effects", "device", "simulate")}
    sim = raw.get("simulate")
    if sim is not None and not isinstance(sim, Mapping):
        raise ConfigError(f"model config {path}: 'simulate' must be a mapping {{setup, draws, seed}}")
    if sim is not None and isinstance(sim.get("setup"), str) and not Path(sim["setup"]).is_absolute():
        cand = path.parent / sim["setup"]
        sim = {**sim, "setup": str(cand if cand.exists() else Path(sim["setup"]))}
    try:
        return RangeModel([dict(e) for e in effects], device, base, str(path), None if sim is None else dict(sim))
    except ConfigError as exc:
        raise ConfigError(f"model config {path}: {exc}") from None


def model_covariates(df: pd.DataFrame) -> pd.DataFrame:
    """The covariates fitted effects may read: scalar columns, derived geometry, ``diag.*``,
    ``time_in_session_s``; indexed 0..n-1."""
    scalar = [c for c in df.columns if c != "diag" and is_scalar_column(df[c])]
    parts = [df[scalar].reset_index(drop=True), derived_columns(df).reset_index(drop=True)]
    if "diag" in df.columns:
        parts.append(expand_diag(df["diag"]).reset_index(drop=True))
    out = pd.concat(parts, axis=1)
    out = out.loc[:, ~out.columns.duplicated(keep="last")]
    if "time_s" in out.columns:
        t = pd.to_numeric(out["time_s"], errors="coerce")
        sess = out["session"].astype(str) if "session" in out.columns else pd.Series("", index=out.index)
        out["time_in_session_s"] = t - t.groupby(sess).transform("min")
    return out


def _plain_index(frame: pd.DataFrame) -> bool:
    idx = frame.index
    return isinstance(idx, pd.RangeIndex) and idx.start == 0 and idx.step == 1


def _links(df: pd.DataFrame, cov: pd.DataFrame) -> LinkBatch:
    n = len(df)

    def num(name):
        return pd.to_numeric(df[name], errors="coerce").to_numpy(float) if name in df.columns else np.full(n, np.nan)

    def txt(name, default):
        return as_labels(df[name]) if name in df.columns else np.full(n, default)  # shared strings (issue 16)

    a = np.stack([num("anchor_x_m"), num("anchor_y_m"), num("anchor_z_m")], 1)
    t = np.stack([num("tag_x_m"), num("tag_y_m"), num("tag_z_m")], 1)
    d = cov["true_distance_m"].to_numpy(float)
    no_xy = ~(np.isfinite(a[:, :2]).all(1) & np.isfinite(t[:, :2]).all(1))
    # rows known only by their distance: anchor at the origin, tag at (d, 0, 0)
    a[no_xy] = 0.0
    t[no_xy] = np.stack([np.nan_to_num(d[no_xy]), np.zeros(no_xy.sum()), np.zeros(no_xy.sum())], 1)
    no_z = ~(np.isfinite(a[:, 2]) & np.isfinite(t[:, 2]))
    a[no_z, 2] = 0.0
    t[no_z, 2] = 0.0
    epoch = pd.to_numeric(df["epoch"], errors="coerce").fillna(0).to_numpy(np.int64) if "epoch" in df.columns else np.arange(n)
    return LinkBatch(
        anchor_pos_m=a, tag_pos_m=t, anchor_id=txt("anchor_id", ""), tag_id=txt("tag_id", ""),
        condition=txt("condition", "unknown"), session=txt("session", ""), epoch=epoch,
        time_s=num("time_s"), rx_power_dbm=num("rx_power_dbm"), fp_power_dbm=num("fp_power_dbm"),
        extra={"covariates": cov},
    )


def _model_offsets(model: RangeModel, df: pd.DataFrame, covariates, simulated, run, verb: str):
    """The simulated channel error of a ``simulate:`` model plus ``run(effects, links, device)``
    (the effects' offsets) for the rows of each device (an unregistered one uses ``model.device``
    or :data:`FALLBACK_DEVICE`, noted)."""
    from uwbml.devices import get_device

    n = len(df)
    if model.simulate is None:
        sim_off, notes = np.zeros(n), []
    else:
        sim_off, notes = simulated if simulated is not None else simulated_errors(model.simulate, df)
        notes = list(notes)
    if not model.effects or n == 0:
        return sim_off, notes
    cov = model_covariates(df) if covariates is None else covariates
    if len(cov) != n:
        raise InvalidValueError(f"covariates have {len(cov)} rows, the frame {n}")
    effects = build_effects(list(model.effects))
    dev_col = as_labels(df["device"]) if "device" in df.columns else np.full(n, model.device or FALLBACK_DEVICE)
    out = np.zeros(n)
    for dev_id in np.unique(dev_col):  # one call per device (a few)
        rows = np.flatnonzero(dev_col == dev_id)
        try:
            dev = get_device(dev_id)
        except Exception:
            dev = get_device(model.device or FALLBACK_DEVICE)
            notes.append(f"{rows.size} rows of unregistered device {dev_id!r} {verb} with the {dev.id!r} profile")
        if rows.size == n:  # one device: the frames as they are (no copy of 1e6 rows, issue 16)
            links = _links(df, cov if _plain_index(cov) else cov.reset_index(drop=True))
        else:
            links = _links(df.iloc[rows], cov.iloc[rows].reset_index(drop=True))
        out[rows] = run(effects, links, dev)
    return out + sim_off, notes


def predict_offsets(
    model: RangeModel, df: pd.DataFrame, *, covariates: pd.DataFrame | None = None,
    simulated: tuple[np.ndarray, list[str]] | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Sum of the model's range offsets (m) for each row of a data-contract frame.

    ``predicted_distance = true_distance + offsets``: the effects applied to the rows as
    links (the effect stage of the simulator, without the simulator around it: the fast
    path).  ``simulated``: the :func:`simulated_errors` of a ``simulate:`` model computed
    before (reused, not re-simulated).  Rows are grouped by their ``device`` value; an
    unregistered device uses ``model.device`` or :data:`FALLBACK_DEVICE` (reported in the
    returned notes).

    Returns
    -------
    offsets : ndarray of shape (len(df),)
    notes : list of str
    """
    return _model_offsets(model, df, covariates, simulated,
                          lambda effects, links, dev: apply_effects(effects, links, dev, rng=0)[0], "predicted")


def resimulate(
    model: RangeModel, df: pd.DataFrame, *, covariates: pd.DataFrame | None = None,
    simulated: tuple[np.ndarray, list[str]] | None = None, rng: int = 0,
) -> tuple[np.ndarray, list[str]]:
    """Re-run the model through the simulator at the rows' geometries and conditions.

    Every row becomes a link (its anchor and tag positions, ids, session, time,
    condition and measured covariates) and is simulated with the model's effects:
    in the simulator's ``ideal`` mode (a perfect channel and chip: ``measured =
    true + effects``), plus, for a ``simulate:`` model, the simulated channel and
    detector error of the row's geometry (:func:`simulated_errors`; pass it as
    ``simulated`` to reuse one simulation -- the channel does not depend on the
    range-domain effects, which are added after the detector).  The same numbers
    as :func:`predict_offsets` (its fast path) up to the simulator clipping
    negative ranges to 0.

    Returns
    -------
    offsets : ndarray of shape (len(df),)
        ``re-simulated measured - true`` distance (m).
    notes : list of str
    """
    from uwbml.sim.config import SimulationConfig
    from uwbml.sim.simulator import simulate_links

    def run(effects, links, dev):
        cfg = SimulationConfig(mode="ideal", devices=(dev.id,), effects=tuple(model.effects), store_cir=False)
        table = simulate_links(links, dev, rng, config=cfg, effects=effects).table
        return table.column("measured_distance_m").to_numpy() - links.true_distance_m

    return _model_offsets(model, df, covariates, simulated, run, "re-simulated")


def cir_setup(spec: str | Path | Mapping[str, Any] | None):
    """The :class:`~uwbml.diagnosis.cir_level.CirSetup` of a ``simulate.setup`` entry.

    ``None``: the simulator's defaults; a path: a YAML written by the CIR-level fit
    (``device``, ``condition_map``, ``overrides``); a mapping of the same keys.
    """
    from .cir_setup import CirSetup

    if spec is None:
        return CirSetup(), None
    raw = read_yaml_mapping(Path(spec), "CIR setup") if isinstance(spec, (str, Path)) else dict(spec)
    unknown = set(raw) - {"device", "condition_map", "overrides"}
    if unknown:
        raise ConfigError(f"CIR setup {spec}: unknown key(s) {sorted(unknown)}; allowed: device, condition_map, overrides")
    setup = CirSetup(condition_map=dict(raw.get("condition_map") or CirSetup().condition_map))
    dev = raw.get("device")
    return setup.with_overrides(dict(raw.get("overrides") or {}), dev), dev


def simulated_errors(sim: Mapping[str, Any], df: pd.DataFrame) -> tuple[np.ndarray, list[str]]:
    """Simulated range error (m) of each row's geometry (the ``simulate:`` model).

    Rows sharing anchor and tag positions, condition and device share one
    prediction: the median (``statistic: median``, the default: robust to the rare
    gross leading-edge errors that dominate a mean of a few dozen draws) or the mean
    over ``draws`` independent channel draws (default 32) of ``simulated measured -
    true`` distance.  Rows whose geometry never produced a
    link (lost at low SNR in every draw) or lacks positions get 0 and a note.
    """
    from .cir_setup import simulate_matching

    setup, _ = cir_setup(sim.get("setup"))
    draws = int(sim.get("draws", 32))
    if draws < 1:
        raise ConfigError(f"simulate.draws must be >= 1, got {draws}")
    n = len(df)
    keys = [c for c in ("anchor_x_m", "anchor_y_m", "anchor_z_m", "tag_x_m", "tag_y_m", "tag_z_m", "condition", "device")
            if c in df.columns]
    need = {"anchor_x_m", "anchor_y_m", "tag_x_m", "tag_y_m"}
    if not need <= set(keys):
        raise ConfigError(f"a simulate: model needs anchor and tag positions; missing {sorted(need - set(keys))}")
    key_frame = df[keys].reset_index(drop=True).astype({c: str for c in ("condition", "device") if c in keys})
    has_pos = key_frame[sorted(need)].notna().all(axis=1).to_numpy()
    codes, _ = pd.factorize(pd.MultiIndex.from_frame(key_frame.fillna(-1e9)))
    first = pd.Series(np.arange(n)).groupby(codes).first().to_numpy()
    geo = df.iloc[first].reset_index(drop=True)
    rep = geo.loc[np.repeat(np.arange(len(geo)), draws)].reset_index(drop=True)
    rep = rep[has_pos[first][np.repeat(np.arange(len(geo)), draws)]]
    notes: list[str] = []
    mean = np.full(len(geo), np.nan)
    if len(rep):
        simf = simulate_matching(rep.reset_index(drop=True), setup=setup, rng=int(sim.get("seed", 0)))
        geo_of = np.repeat(np.arange(len(geo)), draws)[has_pos[first][np.repeat(np.arange(len(geo)), draws)]]
        src = geo_of[simf["epoch"].to_numpy()]
        err = simf["measured_distance_m"].to_numpy(float) - simf["true_distance_m"].to_numpy(float)
        s = pd.Series(err).groupby(src).agg(sim.get("statistic", "median"))
        mean[s.index.to_numpy()] = s.to_numpy()
    lost = ~np.isfinite(mean)
    if lost.any():
        notes.append(f"{int(lost.sum())} of {len(geo)} geometries gave no simulated link (or lack positions): predicted 0")
    return np.nan_to_num(mean)[codes], notes
