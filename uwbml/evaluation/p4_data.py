"""P4's evaluation setup: the anchor layouts, the tag grid and the measurement databases.

P4 (Flueratoru et al., IPIN 2021, sec. IV) simulates localization from a
*database* of real measurements: for each tag location ``floor(N Q)`` anchors are
put in NLOS at random, and each anchor-tag range is the true distance plus the
error of a measurement drawn from the database's LOS or NLOS pool, together with
that measurement's CIR.  Here a database is a :class:`MeasurementDatabase` of
errors, conditions and the six P4 CIR features, built either

* from the generator (:func:`synthetic_database`: P4's TABLE I campaign --
  LOS at 1-8 m, NLOS behind a concrete wall at 1-10.5 m and behind a human body
  at 1-10 m -- simulated through a device's channel, CIR and leading-edge TOA), or
* from measured CIR/range pairs (:func:`measured_database`, e.g. Kolakowski
  2018: LOS vs NLOS + NDP, error = measured - true, features from the real CIR).

P4's "about 1700 locations spaced 20 cm apart" do not fit a 9 x 20 m area (a
20 cm grid has 4356 points); :func:`p4_grid` keeps the count (~1700, 0.33 m
spacing) by default and takes the spacing as a parameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import InvalidValueError
from ..features.cir import P4_FEATURES, feature_matrix, p4_features
from ..rng import RNGLike, as_generator

__all__ = ["P4_AREA_M", "p4_anchors", "p4_grid", "MeasurementDatabase", "synthetic_database",
           "measured_database", "sample_links"]

#: the P4 area, x by y (m)
P4_AREA_M = (9.0, 20.0)
#: P4 TABLE I: condition -> (min, max) distance (m) of the 3db measurement campaign
P4_TABLE_I = {"los": (1.0, 8.0), "concrete": (1.0, 10.5), "human": (1.0, 10.0)}
#: P4 TABLE I counts (LOS 16 814, concrete 13 770, human 8 462): the NLOS pool mixes both obstacles
P4_TABLE_I_COUNTS = {"los": 16814, "concrete": 13770, "human": 8462}


def p4_anchors(n: int, area_m: tuple[float, float] = P4_AREA_M) -> np.ndarray:
    """``n`` anchors spread evenly along the perimeter from the corner (0, 0); for odd
    ``n`` the last one is in the centre (P4 sec. IV).  Shape ``(n, 2)``, metres."""
    if n < 3:
        raise InvalidValueError(f"P4 layouts need at least 3 anchors, got {n}")
    w, h = area_m
    k = n - (n % 2)
    s = np.arange(k) * (2 * (w + h) / k)
    pts = []
    for t in s:  # walk the perimeter counter-clockwise: bottom, right, top, left
        if t <= w:
            pts.append((t, 0.0))
        elif t <= w + h:
            pts.append((w, t - w))
        elif t <= 2 * w + h:
            pts.append((w - (t - w - h), h))
        else:
            pts.append((0.0, h - (t - 2 * w - h)))
    if n % 2:
        pts.append((w / 2, h / 2))
    return np.asarray(pts, dtype=float)


def p4_grid(spacing_m: float = 0.33, area_m: tuple[float, float] = P4_AREA_M, margin_m: float = 0.2) -> np.ndarray:
    """Tag locations on a square grid inside the area (``(M, 2)``, metres).

    ``spacing_m=0.33`` gives 1716 locations (P4: "about 1700"); 0.2 m gives 4356.
    """
    if spacing_m <= 0:
        raise InvalidValueError(f"grid spacing must be > 0 m, got {spacing_m}")
    w, h = area_m
    xs = np.arange(margin_m, w - margin_m + 1e-9, spacing_m)
    ys = np.arange(margin_m, h - margin_m + 1e-9, spacing_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.c_[gx.ravel(), gy.ravel()]


@dataclass(frozen=True)
class MeasurementDatabase:
    """Range errors with their condition and CIR features, one row per measurement.

    Attributes
    ----------
    error_m : ndarray (M,)
        ``measured - true`` distance, m.
    nlos : ndarray of bool (M,)
    condition : ndarray of str (M,)
    features : ndarray (M, F)
        The P4 features (:data:`uwbml.features.cir.P4_FEATURES`) of each CIR.
    feature_names : tuple of str
    group : ndarray of str (M,)
        Recording group (session / geometry) for held-out splits.
    name : str
    calibration_offset_m : float
        Constant subtracted from the raw errors (see :func:`measured_database`).
    """

    error_m: np.ndarray
    nlos: np.ndarray
    condition: np.ndarray
    features: np.ndarray
    feature_names: tuple[str, ...]
    group: np.ndarray
    name: str
    calibration_offset_m: float = 0.0

    def __len__(self) -> int:
        return len(self.error_m)

    def take(self, idx) -> MeasurementDatabase:
        return MeasurementDatabase(self.error_m[idx], self.nlos[idx], self.condition[idx], self.features[idx],
                                   self.feature_names, self.group[idx], self.name, self.calibration_offset_m)

    def split(self, rng: RNGLike = 0, fraction: float = 0.5) -> tuple[MeasurementDatabase, MeasurementDatabase]:
        """Two disjoint halves by ``group`` (whole recordings on one side), stratified by condition."""
        gen = as_generator(rng)
        a = np.zeros(len(self), bool)
        for cond in np.unique(self.condition):
            groups = np.unique(self.group[self.condition == cond])
            pick = gen.permutation(groups)[: max(1, int(round(fraction * len(groups))))]
            a |= (self.condition == cond) & np.isin(self.group, pick)
        if a.all() or not a.any():  # single group per condition: split rows instead
            a = gen.random(len(self)) < fraction
        return self.take(np.flatnonzero(a)), self.take(np.flatnonzero(~a))

    @property
    def los_std_m(self) -> float:
        """Standard deviation of the LOS errors (the range noise of the position error bound)."""
        return float(np.std(self.error_m[~self.nlos]))

    def summary(self) -> dict:
        out = {"name": self.name, "n": int(len(self)), "calibration_offset_m": self.calibration_offset_m}
        for c in np.unique(self.condition):
            e = self.error_m[self.condition == c]
            out[str(c)] = {"n": int(e.size), "mean_m": float(e.mean()), "median_m": float(np.median(e)),
                           "std_m": float(e.std())}
        return out


def _features_from_table(df: pd.DataFrame) -> np.ndarray:
    """P4 features of data-contract rows (one device; CIR kind from its profile)."""
    from ..devices import get_device

    dev = get_device(str(df["device"].iloc[0]))
    re = np.stack(df["cir_re"].to_numpy())
    cir = re + 1j * np.stack(df["cir_im"].to_numpy()) if dev.cir_complex else re
    kind = "energy" if dev.cir_kind == "energy" else "amplitude"
    period = float(df["cir_period_ns"].iloc[0])
    f = p4_features(cir, period, df["fp_index"].to_numpy(float), kind=kind)
    return feature_matrix(f, P4_FEATURES)


def synthetic_database(device: str, *, n_per_condition: int = 3000, seed: int = 0, quick: bool = False,
                       channel=None) -> MeasurementDatabase:
    """P4's TABLE I campaign simulated for ``device``: LOS, concrete, human at uniform distances.

    Each measurement is one link at a uniformly drawn distance of its condition's
    TABLE I range, 1.0 m above the floor, through the 802.15.4a office channel and
    the chip's CIR and leading-edge detector; ``group`` is a block of 100 links
    (a "recording") so that database halves do not share channel draws.
    """
    from ..sim.config import SimulationConfig
    from ..sim.links import LinkBatch
    from ..sim.simulator import simulate_links

    gen = as_generator(seed)
    n = 400 if quick else n_per_condition
    parts = []
    for cond, (lo, hi) in P4_TABLE_I.items():
        d = gen.uniform(lo, hi, n)
        th = gen.uniform(0, 2 * np.pi, n)
        links = LinkBatch.from_positions(np.tile([0.0, 0.0, 1.0], (n, 1)), np.c_[d * np.cos(th), d * np.sin(th), np.ones(n)],
                                         condition=cond, anchor_id="A0", session=np.array([f"{cond}_{i // 100}" for i in range(n)]))
        cfg = SimulationConfig(devices=(device,), store_cir=True, **({"channel": channel} if channel is not None else {}))
        parts.append(simulate_links(links, device, gen, config=cfg).table.to_pandas())
    df = pd.concat(parts, ignore_index=True)
    return measured_database(df, name=f"synthetic_{device}")


def measured_database(df: pd.DataFrame, *, name: str = "measured", nlos_conditions=None,
                      offset_m: float | None = None) -> MeasurementDatabase:
    """A database from data-contract rows with CIRs (one device).

    ``nlos``: ``condition != "los"`` (Kolakowski 2018: NLOS and NDP pooled, as P4 pooled
    its two obstacles) unless ``nlos_conditions`` lists them.  Errors are taken
    relative to ``offset_m`` -- by default the median LOS error, i.e. the constant
    antenna-delay calibration every deployment does at a known LOS distance
    (raw simulated DW1000 LOS errors sit near -0.06 m, 3db near -0.27 m, Kolakowski's
    measured +0.13 m); the offset is kept in ``calibration_offset_m``.  Rows without a
    CIR, a first-path index or ground truth are refused with the count.
    """
    need = ["measured_distance_m", "true_distance_m", "condition", "cir_re", "fp_index", "cir_period_ns", "device"]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise InvalidValueError(f"measured_database needs columns {missing}")
    if df["device"].nunique() != 1:
        raise InvalidValueError(f"measured_database takes one device, got {sorted(df['device'].unique())}")
    bad = df["cir_re"].isna() | df["fp_index"].isna() | df["true_distance_m"].isna() | df["measured_distance_m"].isna()
    if bad.any():
        raise InvalidValueError(f"{int(bad.sum())} rows lack a CIR, fp_index or ground truth (first row {int(np.flatnonzero(bad)[0])}); "
                         "drop them explicitly before building a database")
    cond = df["condition"].astype(str).to_numpy()
    nlos = np.isin(cond, list(nlos_conditions)) if nlos_conditions is not None else cond != "los"
    err = df["measured_distance_m"].to_numpy(float) - df["true_distance_m"].to_numpy(float)
    if (~nlos).sum() == 0 and offset_m is None:
        raise InvalidValueError("no LOS rows to calibrate the constant offset from; pass offset_m")
    off = float(np.median(err[~nlos])) if offset_m is None else float(offset_m)
    err = err - off
    group = df["session"].astype(str).to_numpy() if "session" in df.columns else np.arange(len(df)).astype(str)
    feats = _features_from_table(df)
    return MeasurementDatabase(err, nlos, cond, feats, P4_FEATURES, group, name, off)


def sample_links(db: MeasurementDatabase, anchors: np.ndarray, tags: np.ndarray, q: float,
                 rng: RNGLike = 0) -> dict[str, np.ndarray]:
    """P4's measurement simulation for every tag location.

    ``floor(N q)`` anchors per location in NLOS, chosen at random; each range is the
    true distance plus the error of a database measurement drawn (with replacement)
    from the matching pool.

    Returns
    -------
    dict with ``true_m`` (M, N), ``ranges_m`` (M, N), ``nlos`` (M, N) bool, ``db_index``
    (M, N) int (row of the database, for its CIR features).
    """
    gen = as_generator(rng)
    anchors = np.asarray(anchors, float)
    tags = np.asarray(tags, float)
    m, n = len(tags), len(anchors)
    k = int(np.floor(n * q + 1e-9))
    order = np.argsort(gen.random((m, n)), axis=1)
    nlos = np.zeros((m, n), bool)
    np.put_along_axis(nlos, order[:, :k], True, axis=1)
    los_pool, nlos_pool = np.flatnonzero(~db.nlos), np.flatnonzero(db.nlos)
    if (nlos.any() and nlos_pool.size == 0) or los_pool.size == 0:
        raise InvalidValueError(f"database {db.name!r} has {los_pool.size} LOS and {nlos_pool.size} NLOS rows; both pools are needed")
    idx = np.where(nlos, nlos_pool[gen.integers(0, max(nlos_pool.size, 1), (m, n))] if nlos_pool.size else 0,
                   los_pool[gen.integers(0, los_pool.size, (m, n))])
    true = np.linalg.norm(tags[:, None, :] - anchors[None, :, :], axis=2)
    return {"true_m": true, "ranges_m": true + db.error_m[idx], "nlos": nlos, "db_index": idx}
