"""The P3-style cross-platform campaign in simulation, its location splits and the real DW1000 set.

P3 (Flueratoru et al., WiNTECH'22, sec. 3-4) measured the *same locations* with
several UWB devices (tripods at marked positions, so geometry and obstacles are
identical across devices) and split the data *by location*: one location for
test, one for validation, the rest for training, repeated 10 times, with the same
split for every device.  This module re-creates that campaign in the simulator:

* an *environment* is a channel environment of ``configs/channel/environments.yaml``
  (``office_los``, ``residential_los``, ``industrial_los``, ...): one kind of space;
* a *location* is one spot in one environment: an anchor and ``links_per_location``
  tag positions around it (1 m high tripods, P3 sec. 3), each link with a fixed
  obstruction condition drawn from a P3-like mix (:data:`P3_LIKE_CONDITIONS`), each
  measured ``repeats`` times (P3 recorded >= 30 s per test point; the channel of a
  static link is drawn once and only the receiver noise changes between repeats);
* every location is simulated through every device with the *same* links and the
  *same* seed, so geometry and conditions are identical and the channel rays match
  as far as the simulator allows (the rays below a device's dynamic range differ).

The location id is the data-contract ``session`` (``"<environment>/L<k>"``); the
environment is also stored in ``truth_environment``.  A per-device LOS calibration
offset (the constant antenna-delay calibration every deployment does at a known
LOS distance, P2 appendix A) is measured on a separate calibration set
(:func:`los_calibration_offsets`); it never sees the campaign's test locations.

Generated campaigns are cached as one contract parquet file per device under a
directory named by the hash of the spec (:func:`load_or_generate_campaign`).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..errors import InvalidValueError
from ..rng import child_seed

__all__ = [
    "P3_LIKE_CONDITIONS",
    "CampaignSpec",
    "LocationSplit",
    "campaign_links",
    "simulate_campaign",
    "calibration_frame",
    "los_calibration_offsets",
    "load_or_generate_campaign",
    "location_splits",
    "check_splits",
    "geometry_signature",
    "range_error",
    "load_kolakowski",
    "kolakowski_calibrated_setup",
]

#: P3-like obstruction mix: ~50/50 LOS/NLOS (P3 sec. 3); the NLOS half over the obstacles
#: of P3 Table 2 (TV screen / fridge -> metal, pillar -> concrete, door -> wood, half wall ->
#: drywall) plus the human body, glass and a blocked direct path, which P3's spaces
#: (meeting rooms, offices, corridors, cafeterias) also contain.  P3 does not publish the
#: shares; these are our assumption.
P3_LIKE_CONDITIONS: tuple[tuple[str, float], ...] = (
    ("los", 0.50),
    ("metal", 0.10),
    ("concrete", 0.10),
    ("wood", 0.08),
    ("drywall", 0.08),
    ("human", 0.06),
    ("glass", 0.04),
    ("ndp", 0.04),
)

DEVICES = ("dw1000", "dw3000", "3db", "tdsr")


class CampaignSpec(BaseModel):
    """What the simulated multi-device campaign contains.

    Attributes
    ----------
    devices : tuple of str
        Device profile ids; every location is measured by each.
    environments : tuple of str
        Channel environments (``configs/channel/environments.yaml``).
    locations_per_environment : int
    links_per_location : int
        Tag positions around the location's anchor.
    repeats : int
        Measurements per link (same channel, fresh receiver noise).
    distance_m : (float, float)
        Uniform range of the anchor-tag distance, metres.
    height_m : float
        Height of both tripods, metres.
    conditions : tuple of (str, float)
        Obstruction mix (condition, weight); drawn once per link.
    seed : int
    calibration_links, calibration_repeats : int
        Size of the LOS calibration set of each device.
    calibration_distance_m : (float, float)
    calibration_environment : str
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    devices: tuple[str, ...] = DEVICES
    environments: tuple[str, ...] = ("office_los", "residential_los", "industrial_los")
    locations_per_environment: int = Field(default=10, ge=2)
    links_per_location: int = Field(default=16, ge=1)
    repeats: int = Field(default=8, ge=1)
    distance_m: tuple[float, float] = (1.0, 10.0)
    height_m: float = Field(default=1.0, gt=0)
    conditions: tuple[tuple[str, float], ...] = P3_LIKE_CONDITIONS
    seed: int = 0
    calibration_links: int = Field(default=24, ge=1)
    calibration_repeats: int = Field(default=10, ge=1)
    calibration_distance_m: tuple[float, float] = (2.0, 8.0)
    calibration_environment: str = "office_los"

    @field_validator("devices", "environments")
    @classmethod
    def _nonempty(cls, v):
        if not v:
            raise InvalidValueError("must list at least one entry")
        return v

    @field_validator("distance_m", "calibration_distance_m")
    @classmethod
    def _range(cls, v):
        if not 0 < v[0] < v[1]:
            raise InvalidValueError(f"distance range must satisfy 0 < lo < hi, got {v}")
        return v

    @field_validator("conditions")
    @classmethod
    def _weights(cls, v):
        w = np.array([x for _, x in v], dtype=float)
        if len(v) == 0 or np.any(w < 0) or w.sum() <= 0:
            raise InvalidValueError(f"condition weights must be >= 0 and not all zero, got {list(v)}")
        return v

    def fingerprint(self) -> str:
        """Short stable hash of the spec (the cache key)."""
        return hashlib.sha256(json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()[:16]

    @property
    def locations(self) -> list[str]:
        return [location_id(e, k) for e in self.environments for k in range(self.locations_per_environment)]


def location_id(environment: str, k: int) -> str:
    return f"{environment}/L{k:02d}"


def campaign_links(spec: CampaignSpec, environment: str, k: int):
    """The links of location ``k`` of ``environment`` (a :class:`~uwbml.sim.links.LinkBatch`).

    Drawn from ``child_seed(spec.seed, "geometry", environment, k)`` only, so the
    geometry of a location does not depend on the devices or on the other locations.
    """
    from ..sim.links import LinkBatch

    gen = np.random.default_rng(child_seed(spec.seed, "geometry", environment, k))
    n = spec.links_per_location
    anchor = np.r_[gen.uniform(0.0, 20.0, 2), spec.height_m]  # the location's spot in its space
    d = gen.uniform(*spec.distance_m, n)
    th = gen.uniform(0.0, 2 * np.pi, n)
    tags = np.c_[anchor[0] + d * np.cos(th), anchor[1] + d * np.sin(th), np.full(n, spec.height_m)]
    names = np.array([c for c, _ in spec.conditions])
    w = np.array([x for _, x in spec.conditions], dtype=float)
    cond = gen.choice(names, size=n, p=w / w.sum())
    loc = location_id(environment, k)
    return LinkBatch.from_positions(
        np.tile(anchor, (n, 1)), tags, condition=cond, anchor_id=np.array([f"{loc}/A"] * n),
        tag_id=np.array([f"{loc}/T{i:02d}" for i in range(n)]), session=loc, epoch=np.arange(n),
    )


def _simulate(links, device, seed, environment: str, repeats: int, *, setup=None) -> pd.DataFrame:
    from ..channel.link import ChannelConfig
    from ..sim.config import SimulationConfig
    from ..sim.simulator import simulate_links

    dev = device if setup is None else setup.device
    dev_id = getattr(dev, "id", dev)
    channel = ChannelConfig(environment=environment) if setup is None else setup.channel.model_copy(update={"environment": environment})
    cfg = SimulationConfig(devices=(dev_id,), store_cir=True, channel=channel)
    materials = None if setup is None else setup.materials
    res = simulate_links(links, dev, np.random.default_rng(seed), config=cfg, repeats=repeats, materials=materials, n_threads=1)
    return res.table.to_pandas()


def simulate_campaign(spec: CampaignSpec, *, devices: Sequence[str] | None = None, setup=None,
                      progress: bool = True) -> pd.DataFrame:
    """Every location of ``spec`` through every device (data-contract rows).

    Parameters
    ----------
    spec : CampaignSpec
    devices : sequence of str, optional
        Subset of ``spec.devices``.
    setup : uwbml.diagnosis.cir_setup.CirSetup, optional
        Simulate with this device profile / materials / channel options (one
        device) instead of the stock ones (used for the CIR-calibrated DW1000
        training set of the sim-to-real check).
    progress : bool

    Returns
    -------
    DataFrame
        ``session`` = location id, ``truth_environment`` = environment; the seed of
        a location is the same for every device.
    """
    from tqdm.auto import tqdm

    devices = list(devices or spec.devices)
    jobs = [(e, k, dev) for e in spec.environments for k in range(spec.locations_per_environment) for dev in devices]
    parts = []
    for env, k, dev in tqdm(jobs, desc="simulate campaign", unit="loc", disable=not progress, leave=False):
        links = campaign_links(spec, env, k)
        seed = child_seed(spec.seed, "channel", env, k)  # identical for every device
        df = _simulate(links, dev, seed, env, spec.repeats, setup=setup)
        df["truth_environment"] = env
        parts.append(df)
    return pd.concat(parts, ignore_index=True)


def calibration_frame(spec: CampaignSpec, device, *, setup=None) -> pd.DataFrame:
    """The LOS calibration measurements of one device (data-contract rows).

    The constant antenna-delay calibration of a deployment (P2 appendix A; Decawave
    APS014): LOS links at known distances in ``spec.calibration_environment``, seeded
    apart from the campaign (the same links and seed for every device), so no campaign
    location is involved.
    """
    from ..sim.links import LinkBatch

    gen = np.random.default_rng(child_seed(spec.seed, "calibration-geometry"))
    n = spec.calibration_links
    d = gen.uniform(*spec.calibration_distance_m, n)
    th = gen.uniform(0.0, 2 * np.pi, n)
    links = LinkBatch.from_positions(np.tile([0.0, 0.0, spec.height_m], (n, 1)),
                                     np.c_[d * np.cos(th), d * np.sin(th), np.full(n, spec.height_m)],
                                     condition="los", anchor_id="CAL", session="calibration")
    df = _simulate(links, device, child_seed(spec.seed, "calibration-channel"), spec.calibration_environment,
                   spec.calibration_repeats, setup=setup)
    df["truth_environment"] = spec.calibration_environment
    return df


def los_calibration_offsets(spec: CampaignSpec, *, devices: Sequence[str] | None = None, setup=None) -> dict[str, float]:
    """Median LOS range error of each device on its own calibration set (metres,
    :func:`calibration_frame`)."""
    out = {}
    for dev in devices or spec.devices:
        df = calibration_frame(spec, dev, setup=setup)
        out[str(df["device"].iloc[0])] = float(np.median(range_error(df)))
    return out


def range_error(frame: pd.DataFrame) -> np.ndarray:
    """``measured - true`` distance of every row (m)."""
    return frame["measured_distance_m"].to_numpy(float) - frame["true_distance_m"].to_numpy(float)


def load_or_generate_campaign(spec: CampaignSpec, cache_dir: str | Path | None, *,
                              progress: bool = True) -> tuple[pd.DataFrame, dict]:
    """The campaign frame and its metadata, from ``cache_dir`` when already generated.

    Returns
    -------
    frame : DataFrame
        All devices, all locations.
    meta : dict
        ``fingerprint``, ``calibration_offsets_m`` (per device), ``rows`` (per
        device), ``simulate_s`` (seconds spent simulating, 0 for a cache hit),
        ``cache`` (the directory or None), ``cached`` (bool), ``bytes`` (parquet size),
        ``calibration_frame`` (the LOS calibration rows of every device, :func:`calibration_frame`).
    """
    from ..io import read_parquet, write_parquet

    fp = spec.fingerprint()
    folder = Path(cache_dir) / f"campaign_{fp}" if cache_dir is not None else None
    meta_path = folder / "meta.json" if folder else None
    if meta_path is not None and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        files = [folder / f"{d}.parquet" for d in spec.devices] + [folder / f"calibration_{d}.parquet" for d in spec.devices]
        if all(f.exists() for f in files):
            frame = pd.concat([read_parquet(folder / f"{d}.parquet") for d in spec.devices], ignore_index=True)
            cal = pd.concat([read_parquet(folder / f"calibration_{d}.parquet") for d in spec.devices], ignore_index=True)
            return frame, {**meta, "cached": True, "simulate_s": 0.0, "calibration_frame": cal}
    t0 = time.perf_counter()
    frame = simulate_campaign(spec, progress=progress)
    cal = pd.concat([calibration_frame(spec, d) for d in spec.devices], ignore_index=True)
    offsets = {d: float(np.median(range_error(cal[cal["device"] == d]))) for d in spec.devices}
    meta = {"fingerprint": fp, "spec": spec.model_dump(mode="json"), "calibration_offsets_m": offsets,
            "rows": {d: int((frame["device"] == d).sum()) for d in spec.devices},
            "simulate_s": round(time.perf_counter() - t0, 2), "cache": str(folder) if folder else None}
    if folder is not None:
        size = 0
        for d in spec.devices:
            size += write_parquet(frame[frame["device"] == d], folder / f"{d}.parquet").stat().st_size
            write_parquet(cal[cal["device"] == d], folder / f"calibration_{d}.parquet")
        meta["bytes"] = int(size)
        meta_path.write_text(json.dumps(meta, indent=1))
    return frame, {**meta, "cached": False, "calibration_frame": cal}


# ---------------------------------------------------------------------------
# splits by location (P3 sec. 4)
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LocationSplit:
    """One P3 split: disjoint location ids for train / validation / test."""

    index: int
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]


def location_splits(locations: Sequence[str], n_splits: int, *, n_test: int = 1, n_val: int = 1,
                    seed: int = 0) -> list[LocationSplit]:
    """P3's splits: ``n_test`` locations for test, ``n_val`` for validation, the rest train.

    The test locations of successive splits walk through one random permutation of
    the locations (so with ``n_splits * n_test <= len(locations)`` no location is
    tested twice and the aggregated test set is as varied as possible); the
    validation locations are drawn at random from the others.  The same splits are
    used for every device (the caller applies them to each device's rows).
    """
    locs = sorted(set(map(str, locations)))
    if n_test < 1 or n_val < 1:
        raise InvalidValueError(f"n_test and n_val must be >= 1, got {n_test}, {n_val}")
    if len(locs) < n_test + n_val + 1:
        raise InvalidValueError(f"{len(locs)} locations cannot hold {n_test} test + {n_val} validation + >= 1 train location; "
                         "add locations or lower n_test / n_val")
    if n_splits < 1:
        raise InvalidValueError(f"n_splits must be >= 1, got {n_splits}")
    gen = np.random.default_rng(child_seed(seed, "location-splits"))
    perm = list(gen.permutation(locs))
    out = []
    for k in range(n_splits):
        test = [perm[(k * n_test + j) % len(perm)] for j in range(n_test)]
        rest = [x for x in locs if x not in test]
        val = [str(x) for x in gen.choice(rest, size=n_val, replace=False)]
        train = [x for x in rest if x not in val]
        out.append(LocationSplit(k, tuple(sorted(train)), tuple(sorted(val)), tuple(sorted(test))))
    check_splits(out)
    return out


def check_splits(splits: Sequence[LocationSplit]) -> None:
    """Raise ``ValueError`` if a split shares a location between its parts or has an empty part."""
    for s in splits:
        a, b, c = set(s.train), set(s.val), set(s.test)
        if not (a and b and c):
            raise InvalidValueError(f"split {s.index} has an empty part (train {len(a)}, val {len(b)}, test {len(c)})")
        shared = (a & b) | (a & c) | (b & c)
        if shared:
            raise InvalidValueError(f"split {s.index} puts location(s) {sorted(shared)} in more than one part")


def geometry_signature(frame: pd.DataFrame) -> pd.DataFrame:
    """Per device, the sorted (location, link, positions, condition) rows: equal across
    devices when every device measured the same scenes (duplicates from repeats removed)."""
    cols = ["session", "tag_id", "anchor_x_m", "anchor_y_m", "anchor_z_m", "tag_x_m", "tag_y_m", "tag_z_m",
            "true_distance_m", "condition"]
    return frame[["device", *cols]].drop_duplicates().sort_values(["device", *cols]).reset_index(drop=True)


# ---------------------------------------------------------------------------
# the real DW1000 data (Kolakowski 2018) and its CIR-calibrated simulated counterpart
# ---------------------------------------------------------------------------
def load_kolakowski(root: str | Path | None = None) -> tuple[pd.DataFrame | None, str]:
    """Kolakowski 2018 rows with CIRs, or ``(None, reason)`` when the data root is absent.

    Rows without a CIR / first-path index are dropped and counted in the reason string.
    """
    from ..paths import data_root

    base = data_root(root, required=False)
    if base is None or not (base / "kolakowski2018").is_dir():
        return None, f"data root {'absent' if base is None else base} has no kolakowski2018/ (set UWBML_DATA or pass --data-root)"
    from ..io.importers import read_kolakowski2018

    imp = read_kolakowski2018(base / "kolakowski2018")
    df = imp.frame
    bad = df["cir_re"].isna() | df["fp_index"].isna() | df["true_distance_m"].isna()
    df = df[~bad].reset_index(drop=True)
    return df, f"{len(df)} rows from {df['session'].nunique()} recordings ({int(bad.sum())} without CIR dropped)"


def kolakowski_calibrated_setup():
    """The CIR-level channel/device configuration fitted to Kolakowski 2018
    (``configs/fitted/kolakowski2018_channel.yaml``) as a
    :class:`~uwbml.diagnosis.cir_setup.CirSetup`, and its condition map.

    Note: the fit used Kolakowski's measured CIRs, so a training set simulated with it
    is not blind to the real data (reported separately from the stock simulator).
    """
    from dataclasses import replace

    import yaml

    from ..devices import get_device
    from ..diagnosis.cir_setup import CirSetup
    from ..paths import config_dir

    raw = yaml.safe_load((config_dir("fitted") / "kolakowski2018_channel.yaml").read_text())
    setup = CirSetup().with_overrides(raw.get("overrides", {}), frame_device=raw.get("device", "dw1000"))
    if setup.device is None:
        setup = replace(setup, device=get_device(raw.get("device", "dw1000")))
    return setup, dict(setup.condition_map)
