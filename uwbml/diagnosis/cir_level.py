"""CIR-level diagnosis: measured CIRs against CIRs simulated for the same setup.

The residual-level diagnosis (:mod:`uwbml.diagnosis.loop`) asks what the
simulator lacks in the *ranges*; this module asks what it lacks in the *channel
impulse responses* (issue 3, "CIR level"):

1. :func:`cir_level_features` reduces every CIR (measured or simulated, the
   same code path) to six scale-free shape features, :data:`CIR_LEVEL_FEATURES`;
2. :func:`simulate_matching` simulates, for every measured row, a CIR for the
   same device, geometry and condition;
3. :func:`compare_cir_features` measures how far the two feature distributions
   are apart: a 1-D Wasserstein distance per feature, normalised by the
   measured feature's IQR, their mean as the headline ``distance``, and the
   cross-validated AUC of a classifier that tries to tell the two apart
   (0.5: indistinguishable);
4. :func:`cir_sensitivity` perturbs channel, obstacle, geometry and device
   parameters (:data:`DEFAULT_PARAMETERS`) one at a time and ranks them by how
   much they move that distance;
5. :func:`fit_cir_configuration` searches the top-ranked parameters by
   coordinate descent on one half of the sessions and reports the distance
   before and after on the other (held-out) half;
6. :func:`cir_level_report` runs it all and returns the JSON-able
   ``"cir_level"`` section of the diagnosis report.

A configuration is a :class:`CirSetup` (channel config, obstacle materials,
condition mapping, device profile, default node height); a change to it is a
flat mapping of *override keys* to values (see :meth:`CirSetup.with_overrides`),
so fitted configurations are plain JSON.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ..channel.link import ChannelConfig
from ..channel.obstacles import load_materials
from ..devices import DeviceProfile, get_device
from ..features.cir import significant_peaks
from ..paths import config_dir
from ..rng import RNGLike, as_generator

__all__ = [
    "CIR_LEVEL_FEATURES",
    "DEFAULT_CONDITION_MAP",
    "DEFAULT_PARAMETERS",
    "CirParameter",
    "CirSetup",
    "cir_level_features",
    "compare_cir_features",
    "simulate_matching",
    "cir_sensitivity",
    "fit_cir_configuration",
    "split_sessions",
    "cir_level_report",
]

#: the CIR shape features compared between measurement and simulation
CIR_LEVEL_FEATURES: tuple[str, ...] = (
    "energy",
    "peak_count",
    "rise_time_ns",
    "med_ns",
    "rms_delay_spread_ns",
    "fp_to_peak_ns",
)

#: measured condition label -> simulator condition (``los`` or a material of
#: ``configs/obstacles/materials.yaml``).  ``nlos`` -> ``drywall``: in the
#: Kolakowski 2018 apartment (``kolakowski2018/CARD.md``) the "NLOS" links keep
#: their direct path (the "NDP NLOS" class is the one without) and their mean
#: range error is only ~0.10 m above LOS (+0.38 vs +0.28 m), which fits an
#: interior partition wall (drywall: 0.04 m mean excess delay) better than a
#: load-bearing concrete wall (0.39 m).  ``ndp`` -> ``ndp`` (blocked direct path).
DEFAULT_CONDITION_MAP: Mapping[str, str] = {"los": "los", "nlos": "drywall", "ndp": "ndp"}

_CIR_COLUMNS = ("cir_re", "cir_period_ns", "fp_index")


# ---------------------------------------------------------------------------
# features
# ---------------------------------------------------------------------------
def _check_cir_frame(frame: pd.DataFrame) -> None:
    if not isinstance(frame, pd.DataFrame):
        raise TypeError(f"frame must be a pandas DataFrame of data-contract rows; got {type(frame).__name__}")
    missing = [c for c in _CIR_COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(
            f"frame has no CIRs: column(s) {missing} missing; CIR-level diagnosis needs the data-contract "
            "columns cir_re (and cir_im for complex CIRs), cir_period_ns and fp_index (simulate with "
            "store_cir=True or import a dataset that records CIRs)"
        )
    if len(frame) == 0:
        raise ValueError("frame is empty: CIR-level diagnosis needs at least one row")
    if frame["cir_re"].isna().any():
        bad = int(np.flatnonzero(frame["cir_re"].isna().to_numpy())[0])
        raise ValueError(f"frame column cir_re is null in row {bad} (0-based); drop rows without CIRs first")


def _stack(values: np.ndarray) -> np.ndarray:
    return np.stack([np.asarray(v, dtype=np.float32) for v in values]) if len(values) else np.empty((0, 0), np.float32)


def _amplitude(frame: pd.DataFrame) -> np.ndarray:
    """``|cir_re + j cir_im|`` as float64, shape (n, taps) (one tap count per call)."""
    re = _stack(frame["cir_re"].to_numpy())
    if "cir_im" in frame.columns and frame["cir_im"].notna().all():
        im = _stack(frame["cir_im"].to_numpy())
        return np.sqrt(re.astype(np.float64) ** 2 + im.astype(np.float64) ** 2)
    return np.abs(re.astype(np.float64))


def _group_features(amp, period_ns, fp, *, guard_ns, window_ns, moment_threshold_db, rel_height, min_separation_ns):
    """Features of CIRs sharing one tap count and period (see :func:`cir_level_features`)."""
    n, taps = amp.shape
    k = np.arange(taps)[None, :]
    fp = np.clip(fp, 0.0, taps - 1.0)
    start = np.floor(fp).astype(np.int64)[:, None]
    # noise floor: median power of the taps well before the first path; |h|^2 of complex
    # Gaussian noise is exponential, whose median is sigma^2 ln 2 (robust to the odd
    # wrapped-around late path at the start of a circular accumulator)
    noise_end = start - int(np.ceil(guard_ns / period_ns))
    noise_mask = k < noise_end
    power = amp**2
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows without a noise window: NaN
        sigma2 = np.nanmedian(np.where(noise_mask, power, np.nan), axis=1) / np.log(2.0)
    sigma2 = np.where((noise_mask.sum(axis=1) >= 16) & (sigma2 > 0), sigma2, np.nan)
    p = power / sigma2[:, None]  # power in units of the mean noise power per tap

    stop = start + max(2, int(np.round(window_ns / period_ns)))
    win = (k >= start) & (k < stop)
    tau_ns = (k - fp[:, None]) * period_ns

    out = {}
    # energy: noise-subtracted signal energy in the window over the noise power per tap
    excess = np.where(win, p - 1.0, 0.0).sum(axis=1)
    out["energy"] = 10.0 * np.log10(np.maximum(excess, 1.0))

    # peak count: P3 significant peaks of the windowed magnitude
    amp_w = np.where(win, amp, 0.0)
    out["peak_count"] = significant_peaks(
        amp_w, period_ns, rel_height=rel_height, min_separation_ns=min_separation_ns
    ).sum(axis=1).astype(float)

    # strongest tap in the window and the first-path-to-peak delay
    a_max = amp_w.max(axis=1)
    k_max = np.argmax(amp_w, axis=1)
    out["fp_to_peak_ns"] = (k_max - fp) * period_ns

    # rise time: 10 % -> 90 % of the window maximum.  The 90 % point is the first window tap
    # at or above 0.9 max; the 10 % point is the last crossing of 0.1 max before it, searched
    # back to `guard_ns` before the first path (the chip's first path is a threshold
    # crossing, which can sit after the 10 % level of a strong pulse)
    rows = np.arange(n)
    lo = start - int(np.ceil(guard_ns / period_ns))
    hi_mask = win & (amp >= 0.9 * a_max[:, None])
    k90 = np.argmax(hi_mask, axis=1)
    below = (amp < 0.1 * a_max[:, None]) & (k >= lo) & (k < k90[:, None])
    has_below = below.any(axis=1)
    k10 = np.where(has_below, taps - 1 - np.argmax(below[:, ::-1], axis=1), np.maximum(lo[:, 0], 0))
    a10, a10n = amp[rows, k10], amp[rows, np.minimum(k10 + 1, taps - 1)]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac10 = np.where(has_below & (a10n > a10), (0.1 * a_max - a10) / (a10n - a10), 0.0)
        a90p, a90 = amp[rows, np.maximum(k90 - 1, 0)], amp[rows, k90]
        frac90 = np.where((k90 > 0) & (a90 > a90p) & (a90p < 0.9 * a_max), (0.9 * a_max - a90p) / (a90 - a90p), 1.0)
    t10 = k10 + np.clip(frac10, 0.0, 1.0)
    t90 = k90 - 1 + np.clip(frac90, 0.0, 1.0)
    out["rise_time_ns"] = np.maximum(t90 - t10, 0.0) * period_ns

    # MED / RMS delay spread of the taps at least `moment_threshold_db` above the noise
    # (noise subtracted), delays from the first path (P3 sec. 5.3 moments)
    thr = 10.0 ** (moment_threshold_db / 10.0)
    pw = np.where(win & (p >= thr), p - 1.0, 0.0)
    e = pw.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        med = (pw * tau_ns).sum(axis=1) / e
        rms = np.sqrt((pw * (tau_ns - med[:, None]) ** 2).sum(axis=1) / e)
    out["med_ns"] = np.where(e > 0, med, np.nan)
    out["rms_delay_spread_ns"] = np.where(e > 0, rms, np.nan)

    bad = ~np.isfinite(sigma2) | (a_max <= 0)
    for key in out:
        out[key] = np.where(bad, np.nan, out[key])
    return out


def cir_level_features(
    frame: pd.DataFrame,
    *,
    guard_ns: float = 20.0,
    window_ns: float = 150.0,
    moment_threshold_db: float = 10.0,
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> pd.DataFrame:
    """Six scale-free CIR shape features per data-contract row.

    Measured CIRs (raw accumulator integers) and simulated ones (simulator
    units) differ in amplitude scale, so every feature is either a delay or a
    power relative to the CIR's own noise floor:

    * noise floor ``sigma^2``: median of ``|h|^2`` over the taps more than
      ``guard_ns`` before ``fp_index``, divided by ``ln 2`` (median of an
      exponential variable); rows with fewer than 16 such taps get NaN;
    * window: taps ``floor(fp_index)`` to ``floor(fp_index) + window_ns``;
    * ``energy``: ``10 log10(sum(|h|^2 / sigma^2 - 1))`` over the window, dB
      re the noise power of one tap (noise-subtracted, floored at 0 dB);
    * ``peak_count``: significant peaks (P3 rule: local maxima above
      ``rel_height`` of the window maximum, ``min_separation_ns`` apart) in the
      window;
    * ``rise_time_ns``: 10 % to 90 % rise of ``|h|`` towards the window
      maximum: from the last up-crossing of 10 % (searched back to
      ``guard_ns`` before the first path) to the first tap at 90 %, linearly
      interpolated between taps;
    * ``med_ns``, ``rms_delay_spread_ns``: mean excess delay and RMS delay
      spread of the noise-subtracted power of the window taps at least
      ``moment_threshold_db`` above the noise floor, delays from ``fp_index``;
    * ``fp_to_peak_ns``: ``(argmax |h| in the window - fp_index) * period``.

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows with ``cir_re`` (and ``cir_im``), ``cir_period_ns``
        and ``fp_index``; several tap counts / periods are handled group-wise.
    guard_ns, window_ns, moment_threshold_db, rel_height, min_separation_ns : float
        See above.

    Returns
    -------
    DataFrame of shape (n, 6 [+ 2])
        :data:`CIR_LEVEL_FEATURES`, plus ``condition`` and ``session`` copied
        from ``frame`` when present; same index as ``frame``.

    Raises
    ------
    ValueError
        The frame has no CIR columns or a null CIR.
    """
    _check_cir_frame(frame)
    taps = frame["cir_re"].map(len).to_numpy()
    period = np.round(frame["cir_period_ns"].to_numpy(dtype=float), 6)
    fp = frame["fp_index"].to_numpy(dtype=float)
    res = {k: np.full(len(frame), np.nan) for k in CIR_LEVEL_FEATURES}
    keys = pd.DataFrame({"t": taps, "p": period})
    for (_, per), pos in keys.groupby(["t", "p"]).indices.items():  # a few groups, not rows
        g = _group_features(
            _amplitude(frame.iloc[pos]), float(per), fp[pos], guard_ns=guard_ns, window_ns=window_ns,
            moment_threshold_db=moment_threshold_db, rel_height=rel_height, min_separation_ns=min_separation_ns,
        )
        for key, v in g.items():
            res[key][pos] = v
    out = pd.DataFrame(res, index=frame.index)
    for col in ("condition", "session"):
        if col in frame.columns:
            out[col] = frame[col].to_numpy()
    return out


# ---------------------------------------------------------------------------
# two-sample comparison
# ---------------------------------------------------------------------------
def _wasserstein(meas: pd.DataFrame, sim: pd.DataFrame, features) -> dict:
    from scipy.stats import wasserstein_distance

    raw, norm, scale = {}, {}, {}
    for f in features:
        a = meas[f].to_numpy(dtype=float)
        b = sim[f].to_numpy(dtype=float)
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if len(a) == 0 or len(b) == 0:
            raw[f] = norm[f] = scale[f] = float("nan")
            continue
        q75, q25 = np.percentile(a, [75, 25])
        s = q75 - q25
        if not s > 0:  # discrete features (peak_count) can have a zero IQR
            s = float(np.std(a))
        s = s if s > 0 else 1.0
        raw[f] = float(wasserstein_distance(a, b))
        scale[f] = float(s)
        norm[f] = raw[f] / s
    vals = np.array([v for v in norm.values() if np.isfinite(v)])
    return {
        "wasserstein": raw,
        "wasserstein_normalised": norm,
        "scale": scale,
        "distance": float(vals.mean()) if len(vals) else float("nan"),
    }


def _classifier_auc(meas: pd.DataFrame, sim: pd.DataFrame, features, seed: int, folds: int = 5) -> float:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.metrics import roc_auc_score
    from sklearn.model_selection import StratifiedKFold, cross_val_predict
    from threadpoolctl import threadpool_limits

    x = np.vstack([meas[list(features)].to_numpy(dtype=float), sim[list(features)].to_numpy(dtype=float)])
    y = np.r_[np.ones(len(meas)), np.zeros(len(sim))]
    if min(len(meas), len(sim)) < 2 * folds:
        return float("nan")
    clf = HistGradientBoostingClassifier(
        max_iter=60, learning_rate=0.1, max_leaf_nodes=15, min_samples_leaf=20, early_stopping=False, random_state=seed
    )
    cv = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
    # one OpenMP thread: after the simulator's worker threads, a multi-threaded fit was seen
    # to stall indefinitely on a 2-core machine; single-threaded it takes well under a second
    with threadpool_limits(limits=1, user_api="openmp"):
        prob = cross_val_predict(clf, x, y, cv=cv, method="predict_proba")[:, 1]
    return float(roc_auc_score(y, prob))


def compare_cir_features(
    measured_feats: pd.DataFrame,
    simulated_feats: pd.DataFrame,
    *,
    features: Sequence[str] = CIR_LEVEL_FEATURES,
    classifier: bool = True,
    per_condition: bool = True,
    rng: RNGLike = 0,
) -> dict:
    """Two-sample distances between measured and simulated CIR features.

    Parameters
    ----------
    measured_feats, simulated_feats : DataFrame
        Outputs of :func:`cir_level_features`.
    features : sequence of str
    classifier : bool
        Also fit the classifier two-sample test (slower).
    per_condition : bool
        Repeat everything per ``condition`` present in both frames.
    rng : Generator, int or None
        Seeds the cross-validation split and the classifier.

    Returns
    -------
    dict
        ``n_measured``, ``n_simulated``; ``wasserstein`` (per feature, in the
        feature's unit); ``wasserstein_normalised`` (divided by the measured
        feature's IQR, its std where the IQR is 0); ``scale`` (that divisor);
        ``distance`` (mean of the normalised distances: 0 identical, ~1 shifted
        by an IQR); ``auc`` (5-fold cross-validated ROC AUC of a gradient-
        boosted classifier telling measured from simulated rows: 0.5 means
        indistinguishable, 1 perfectly separable; NaN if not computed or fewer
        than 10 rows a side); ``per_condition`` (the same per condition);
        ``condition_distance`` (mean of the per-condition distances, each
        normalised by that condition's IQRs; ``distance`` where there are no
        conditions).  Pooling the conditions can hide a mismatch (a simulated
        LOS set that looks like measured NLOS still matches the pooled
        distribution), so :func:`cir_sensitivity` and
        :func:`fit_cir_configuration` score ``condition_distance``.
    """
    missing = [f for f in features if f not in measured_feats.columns or f not in simulated_feats.columns]
    if missing:
        raise ValueError(f"features {missing} are not columns of both frames; compute them with cir_level_features")
    seed = int(as_generator(rng).integers(2**31 - 1))
    out: dict[str, Any] = {"n_measured": int(len(measured_feats)), "n_simulated": int(len(simulated_feats))}
    out.update(_wasserstein(measured_feats, simulated_feats, features))
    out["auc"] = _classifier_auc(measured_feats, simulated_feats, features, seed) if classifier else float("nan")
    if per_condition and "condition" in measured_feats.columns and "condition" in simulated_feats.columns:
        out["per_condition"] = {}
        for cond in sorted(set(measured_feats["condition"]) & set(simulated_feats["condition"])):
            m = measured_feats[measured_feats["condition"] == cond]
            s = simulated_feats[simulated_feats["condition"] == cond]
            out["per_condition"][str(cond)] = compare_cir_features(
                m, s, features=features, classifier=classifier, per_condition=False, rng=seed
            )
        d = [v["distance"] for v in out["per_condition"].values() if np.isfinite(v["distance"])]
        out["condition_distance"] = float(np.mean(d)) if d else out["distance"]
    else:
        out["condition_distance"] = out["distance"]
    return out


# ---------------------------------------------------------------------------
# the simulated counterpart
# ---------------------------------------------------------------------------
def _environment_k0(name: str) -> float:
    envs = yaml.safe_load((config_dir("channel") / "environments.yaml").read_text())
    return float(envs[name]["k0_db"])


def _copy_nested(model, path: Sequence[str], value):
    """``model`` with the (nested pydantic) field ``path`` set to ``value``."""
    head, *rest = path
    if head not in type(model).model_fields:
        raise ValueError(f"{type(model).__name__} has no field {head!r}; fields: {sorted(type(model).model_fields)}")
    new = value if not rest else _copy_nested(getattr(model, head), rest, value)
    if not rest and hasattr(getattr(model, head), "mean") and not hasattr(value, "mean"):
        new = getattr(model, head).model_copy(update={"mean": float(value)})  # Normal: set its mean
    return model.model_copy(update={head: new})


def _get_nested(model, path: Sequence[str]):
    v = model
    for p in path:
        v = getattr(v, p)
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
        raise ValueError(f"unknown override key {key!r}; expected channel.*, device.*, material.*, condition_map.* or height_m")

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
                    raise ValueError(f"override {key!r}: unknown material {name!r}; known: {sorted(s.materials)}")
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


def _sim_conditions(frame: pd.DataFrame) -> np.ndarray:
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
) -> pd.DataFrame:
    """Simulate a CIR for every measured row: same device, geometry and condition.

    Every row becomes one link with its own channel draw (``repeats`` noise
    realisations of it), so the simulated rows sample the *ensemble* of
    channels of the configured environment; the measured rows of a static
    geometry share one physical channel, which the comparison must keep in
    mind (few geometries: a lumpy measured distribution).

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
        Simulated rows per measured row.
    rng : Generator, int or None
    setup : CirSetup, optional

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
        raise ValueError("frame is empty: nothing to simulate")
    need = ["anchor_x_m", "anchor_y_m", "tag_x_m", "tag_y_m"]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise ValueError(f"simulate_matching needs tag and anchor positions; column(s) {missing} missing")
    gen = as_generator(rng)

    def pos(prefix: str) -> np.ndarray:
        z = frame[f"{prefix}_z_m"].to_numpy(dtype=float) if f"{prefix}_z_m" in frame.columns else np.full(len(frame), np.nan)
        return np.c_[frame[f"{prefix}_x_m"].to_numpy(dtype=float), frame[f"{prefix}_y_m"].to_numpy(dtype=float),
                     np.where(np.isfinite(z), z, setup.height_m)]

    label = _sim_conditions(frame)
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


def _distance(meas_feats, frame, setup, rng, classifier=False, range_errors=False):
    """:func:`compare_cir_features` of ``frame`` against its simulation under ``setup``
    (with ``range_errors``, also the range errors of the same simulation)."""
    sim = simulate_matching(frame, setup=setup, rng=rng)
    out = compare_cir_features(meas_feats, cir_level_features(sim), classifier=classifier, rng=rng)
    if range_errors:
        out["range_error"] = range_error_comparison(frame, sim)
    return out


def range_error_comparison(measured: pd.DataFrame, simulated: pd.DataFrame) -> dict:
    """Measured vs simulated range error (``measured - true``, m) per condition.

    Per condition: the median of each, and the 1-D Wasserstein distance between the
    two error distributions (m); ``"all"`` pools the rows.  The simulated rows are
    :func:`simulate_matching`'s (same geometry and condition label).
    """
    from scipy.stats import wasserstein_distance

    def err(f):
        return pd.to_numeric(f["measured_distance_m"], errors="coerce").to_numpy(float) - \
            pd.to_numeric(f["true_distance_m"], errors="coerce").to_numpy(float)

    em, es = err(measured), err(simulated)
    cm = measured["condition"].astype(str).to_numpy() if "condition" in measured.columns else np.full(len(em), "all")
    cs = simulated["condition"].astype(str).to_numpy() if "condition" in simulated.columns else np.full(len(es), "all")
    out = {}
    for c in [*sorted(set(cm)), "all"]:
        a = em[np.isfinite(em) & ((cm == c) | (c == "all"))]
        b = es[np.isfinite(es) & ((cs == c) | (c == "all"))]
        if a.size and b.size:
            out[c] = {"measured_median_m": float(np.median(a)), "simulated_median_m": float(np.median(b)),
                      "wasserstein_m": float(wasserstein_distance(a, b)), "n_measured": int(a.size), "n_simulated": int(b.size)}
    return out


def _score(meas_feats, frame, setup, rng) -> float:
    """The objective of the sensitivity and the fit: the per-condition distance."""
    return _distance(meas_feats, frame, setup, rng)["condition_distance"]


def _applicable(params, setup, frame) -> list[CirParameter]:
    conds = set(_sim_conditions(frame))
    out = []
    for p in params:
        if (".@nlos" in p.key or p.key == "condition_map.nlos") and "nlos" not in conds:
            continue
        if p.key.startswith("material.ndp") and "ndp" not in set(setup.condition_map.get(c, c) for c in conds):
            continue
        out.append(p)
    return out


def _frame_device(frame) -> str | None:
    return str(frame["device"].iloc[0]) if "device" in frame.columns else None


def cir_sensitivity(
    frame: pd.DataFrame,
    *,
    parameters: Sequence[CirParameter] | None = None,
    setup: CirSetup | None = None,
    rng: RNGLike = 0,
    progress: bool | None = None,
) -> list[dict]:
    """Rank channel/device parameters by how much they move the CIR distance.

    Each parameter is set to each of its perturbed values
    (:meth:`CirParameter.values`) with everything else at ``setup``, and
    scored by the ``condition_distance`` of :func:`compare_cir_features`; the
    simulation is redrawn with the *same* seed for every value (common random
    numbers), so the differences are the parameter's, not the noise's.

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows with CIRs.
    parameters : sequence of CirParameter, optional
        Default :data:`DEFAULT_PARAMETERS` (those that apply to the frame's
        conditions).
    setup : CirSetup, optional
        The configuration perturbed (default: :class:`CirSetup`).
    rng : Generator, int or None
    progress : bool or None
        tqdm progress bar (None: only on a terminal).

    Returns
    -------
    list of dict, most influential first
        ``parameter``, ``base_value``, ``base_distance``, ``values``,
        ``distances`` (one per value), ``effect`` (largest ``|distance -
        base_distance|``), ``best_value`` / ``best_distance`` (lowest
        distance, base included), ``improvement`` (``base_distance -
        best_distance``) and ``note``.  Sorted by ``improvement`` (how much
        the parameter moves the distance towards the measurement), ties by
        ``effect``.
    """
    from tqdm.auto import tqdm

    setup = setup or CirSetup()
    seed = int(as_generator(rng).integers(2**31 - 1))
    meas = cir_level_features(frame)
    dev_id = _frame_device(frame)
    params = _applicable(parameters or DEFAULT_PARAMETERS, setup, frame)
    base = _score(meas, frame, setup, seed)
    results = []
    for p in tqdm(params, desc="CIR sensitivity", disable=None if progress is None else not progress, leave=False):
        current = setup.get(p.key, dev_id)
        values = p.values(current)
        dists = [_score(meas, frame, setup.with_overrides({p.key: v}, dev_id), seed) for v in values]
        d = np.array(dists, dtype=float)
        best = int(np.nanargmin(d)) if np.isfinite(d).any() else None
        improves = best is not None and d[best] < base
        results.append({
            "parameter": p.key,
            "base_value": _plain(current),
            "base_distance": float(base),
            "values": [_plain(v) for v in values],
            "distances": [float(x) for x in d],
            "effect": float(np.nanmax(np.abs(d - base))) if np.isfinite(d).any() else float("nan"),
            "best_value": _plain(values[best]) if improves else _plain(current),
            "best_distance": float(d[best]) if improves else float(base),
            "improvement": float(base - d[best]) if improves else 0.0,
            "note": p.note,
        })
    # rank by how far the parameter moves the distance *towards* the measurement, then by how
    # far it moves it at all (a parameter that only makes things worse is not the diagnosis)
    results.sort(key=lambda r: (-r["improvement"], -r["effect"] if np.isfinite(r["effect"]) else np.inf))
    return results


def _plain(v):
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def split_sessions(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks (fit, held-out) splitting the sessions of each condition in two.

    Sessions (one static geometry each in Kolakowski 2018) are sorted within
    their condition and dealt alternately to the two halves, so both halves see
    every condition and no geometry is in both.  With fewer than two sessions
    in a condition, its rows go to both halves.
    """
    sess = frame["session"].astype(str).to_numpy() if "session" in frame.columns else np.full(len(frame), "s")
    cond = _sim_conditions(frame)
    first = pd.DataFrame({"s": sess, "c": cond}).drop_duplicates("s")
    fit_s, test_s = set(), set()
    for _, g in first.groupby("c"):
        names = sorted(g["s"])
        if len(names) < 2:
            fit_s.update(names)
            test_s.update(names)
            continue
        fit_s.update(names[0::2])
        test_s.update(names[1::2])
    return np.isin(sess, list(fit_s)), np.isin(sess, list(test_s))


def fit_cir_configuration(
    frame: pd.DataFrame,
    *,
    parameters: Sequence[CirParameter] | None = None,
    setup: CirSetup | None = None,
    sensitivity: list[dict] | None = None,
    top_k: int = 4,
    rounds: int = 2,
    holdout: bool = True,
    rng: RNGLike = 0,
    progress: bool | None = None,
) -> dict:
    """Coordinate descent over the most influential parameters, scored on held-out sessions.

    The search runs on the fit half of :func:`split_sessions` (all rows if
    ``holdout=False``): the ``top_k`` parameters of the sensitivity ranking
    are visited in rank order, each set to the best of its candidate values
    (its perturbed values around the current setting; the step is halved in
    later rounds) if that lowers the ``condition_distance``; ``rounds``
    sweeps.  The
    before/after comparison is then made on the held-out half.

    Returns
    -------
    dict
        ``overrides`` (key -> value, JSON-able), ``history`` (accepted
        steps), ``fit_distance_before``/``fit_distance_after``,
        ``fit_sessions``/``test_sessions``, ``before``/``after``
        (:func:`compare_cir_features` on the held-out rows) and
        ``sensitivity`` (the ranking used).
    """
    from tqdm.auto import tqdm

    setup = setup or CirSetup()
    seed = int(as_generator(rng).integers(2**31 - 1))
    dev_id = _frame_device(frame)
    fit_m, test_m = split_sessions(frame) if holdout else (np.ones(len(frame), bool), np.ones(len(frame), bool))
    fit_f, test_f = frame[fit_m], frame[test_m]
    if sensitivity is None:
        sensitivity = cir_sensitivity(fit_f, parameters=parameters, setup=setup, rng=seed, progress=progress)
    by_key = {p.key: p for p in (parameters or DEFAULT_PARAMETERS)}
    # the top_k by improvement (what lowers the distance most) and the top_k by effect (what
    # moves it most: one that only worsens it alone may still help in combination)
    ranked = [r for r in sensitivity if r["parameter"] in by_key and r["effect"] > 0]
    gain = [r["parameter"] for r in ranked if r.get("improvement", 0.0) > 0][:top_k]
    moves = [r["parameter"] for r in sorted(ranked, key=lambda r: -r["effect"])][:top_k]
    keys = list(dict.fromkeys(gain + moves))
    top = [by_key[k] for k in keys]
    meas_fit = cir_level_features(fit_f)
    overrides: dict[str, Any] = {}
    current = setup
    best = _score(meas_fit, fit_f, current, seed)
    start = best
    history = []
    steps = [(r, p) for r in range(rounds) for p in top]
    for r, p in tqdm(steps, desc="CIR fit", disable=None if progress is None else not progress, leave=False):
        now = current.get(p.key, dev_id)
        for v in p.candidates(now, fine=r > 0):
            cand = current.with_overrides({p.key: v}, dev_id)
            d = _score(meas_fit, fit_f, cand, seed)
            if d < best - 1e-9:
                best, now_best = d, v
                current, overrides[p.key] = cand, _plain(v)
                history.append({"round": r, "parameter": p.key, "value": _plain(now_best), "distance": float(d)})
    setup_after = setup.with_overrides(overrides, dev_id)
    meas_test = cir_level_features(test_f)
    before = _distance(meas_test, test_f, setup, seed + 1, classifier=True, range_errors=True)
    after = _distance(meas_test, test_f, setup_after, seed + 1, classifier=True, range_errors=True)
    sess = frame["session"].astype(str) if "session" in frame.columns else pd.Series(["s"] * len(frame))
    return {
        "overrides": overrides,
        "history": history,
        "fit_distance_before": float(start),
        "fit_distance_after": float(best),
        "fit_sessions": sorted(set(sess[fit_m])),
        "test_sessions": sorted(set(sess[test_m])),
        "before": before,
        "after": after,
        "sensitivity": sensitivity,
    }


# ---------------------------------------------------------------------------
# the report section
# ---------------------------------------------------------------------------
def _subsample(frame: pd.DataFrame, n: int, rng: np.random.Generator) -> pd.DataFrame:
    """About ``n`` rows: each row kept with probability ``n / len(frame)``, so every session
    keeps (in expectation) the same share of its rows and no geometry drops out."""
    if len(frame) <= n:
        return frame
    keep = rng.random(len(frame)) < n / len(frame)
    return frame[keep]


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def cir_level_report(
    frame: pd.DataFrame,
    *,
    quick: bool = False,
    rng: RNGLike = 0,
    setup: CirSetup | None = None,
    parameters: Sequence[CirParameter] | None = None,
    max_rows: int | None = None,
    progress: bool | None = None,
) -> dict:
    """The ``"cir_level"`` section of the diagnosis report.

    Parameters
    ----------
    frame : DataFrame
        Measured data-contract rows with CIRs.
    quick : bool
        Subsample to ~1200 rows and fit the top 3 parameters in one sweep (well
        under a minute on two cores); otherwise all rows, top 5, two sweeps.
    rng : Generator, int or None
    setup : CirSetup, optional
        Starting configuration (the simulator's defaults).
    parameters : sequence of CirParameter, optional
    max_rows : int, optional
        Override the row budget.
    progress : bool or None

    Returns
    -------
    dict (JSON-able; NaN written as None)
        ``n_measured``, ``n_simulated``, ``device``, ``features``,
        ``condition_map``, ``before``/``after`` (held-out comparison:
        ``wasserstein``, ``wasserstein_normalised``, ``distance``, ``auc``,
        ``per_condition``), ``sensitivity`` (ranking), ``overrides``,
        ``fit``, ``runtime_s``.

    Raises
    ------
    ValueError
        The frame has no CIR columns.
    """
    t0 = time.perf_counter()
    _check_cir_frame(frame)
    gen = as_generator(rng)
    seed = int(gen.integers(2**31 - 1))
    budget = max_rows if max_rows is not None else (1200 if quick else len(frame))
    sub = _subsample(frame.reset_index(drop=True), budget, np.random.default_rng(seed))
    setup = setup or CirSetup()
    fit = fit_cir_configuration(
        sub, parameters=parameters, setup=setup, top_k=3 if quick else 5, rounds=1 if quick else 2, rng=seed,
        progress=progress,
    )
    devices = sorted(set(sub["device"].astype(str))) if "device" in sub.columns else []
    strip = ("n_measured", "n_simulated")
    out = {
        "n_measured": fit["before"]["n_measured"],
        "n_simulated": fit["before"]["n_simulated"],
        "n_rows_used": int(len(sub)),
        "device": devices[0] if len(devices) == 1 else devices,
        "features": list(CIR_LEVEL_FEATURES),
        "condition_map": dict(setup.condition_map),
        "quick": bool(quick),
        "heldout_sessions": fit["test_sessions"],
        "fit_sessions": fit["fit_sessions"],
        "before": {k: v for k, v in fit["before"].items() if k not in strip},
        "sensitivity": [{k: r[k] for k in ("parameter", "improvement", "effect", "base_value", "best_value",
                                           "base_distance", "best_distance", "note")}
                        for r in fit["sensitivity"]],
        "overrides": fit["overrides"],
        "fit": {k: fit[k] for k in ("history", "fit_distance_before", "fit_distance_after")},
        "after": {k: v for k, v in fit["after"].items() if k not in strip},
        "n_simulated_after": fit["after"]["n_simulated"],
    }
    out["runtime_s"] = float(time.perf_counter() - t0)
    return _jsonable(out)
