"""Z-score correction vs regression baselines (seed 002, Tables II-V), simulated and on Hanyang 2025.

For each simulated environment (configs/channel/environments.yaml: office, residential,
industrial, outdoor LOS) and device (dw1000, dw3000), a reference campaign at 1, 2, ..., 50 m
(the paper's 1 m steps) calibrates every method; an independent test campaign at one
off-grid location per metre (i + U(0.1, 0.9) m, other channel draws) is corrected and scored.
Table layout of seed 002: min / mean / max over test locations of the absolute error of the
location's mean corrected range (our reading of the paper's per-environment statistics).
On the real Hanyang 2025 static LOS data the methods are calibrated on some anchor heights
and scored on the others (skipped, with the reason in ``hanyang_skipped``, where the data
root has no ``hanyang2025``).  Quick: two environments, dw1000, 25 ranges per location, 40
Hanyang rows per session.

Writes DIR/report.json (key ``smaoui_tables``: one row per source / device / environment /
method, with ours and the paper's min / mean / max) and DIR/report.md.

Usage::

    uwbml run calib_smaoui --out DIR [--quick] [--config FILE]   # FILE: data_root
    python experiments/calib_smaoui.py --out DIR [--quick] [--data-root DIR]
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report
from ..mitigation.calibration.linear_frame import LinearFrameCalibration
from ..mitigation.calibration.regression import RegressionCalibration
from ..mitigation.calibration.zscore import ZScoreCalibration

__all__ = ["ENV_TO_PAPER", "METHODS", "PAPER_COLUMNS", "PAPER_TABLES", "TRAIN_HEIGHTS_M", "Config", "calibrate_all",
           "keep_full_distances", "load_hanyang", "markdown", "paper_values", "run", "run_hanyang", "run_sim",
           "score", "simulate_campaign"]

# seed 002 Tables II-V: method -> per column (min, mean, max) in metres.  Column headers of
# Tables II and IV are printed swapped (II is captioned "university hallway" but headed
# "bridge"); the text (sec. V-B/C: indoor = hallway + tunnel, outdoor = bridge + park) fixes them.
PAPER_COLUMNS = {
    "indoor": ("Unoccupied hallway", "Crowded hallway", "Tunnel"),
    "outdoor": ("Unoccupied bridge", "Crowded bridge", "Park"),
}
PAPER_TABLES = {
    ("II", "radino32", "indoor"): {
        "ZS": [(0.01, 0.02, 0.04), (0.00, 0.01, 0.05), (0.00, 0.02, 0.04)],
        "POW": [(0.01, 0.10, 0.12), (0.02, 0.05, 0.12), (0.01, 0.07, 0.12)],
        "POLY1": [(0.02, 0.08, 0.32), (0.02, 0.09, 0.32), (0.00, 0.09, 0.32)],
        "POLY2": [(0.01, 0.04, 0.17), (0.01, 0.04, 0.16), (0.01, 0.04, 0.17)],
        "POLY3": [(0.02, 0.09, 0.12), (0.00, 0.06, 0.10), (0.03, 0.07, 0.15)],
        "NNI": [(0.00, 0.03, 0.07), (0.00, 0.03, 0.08), (0.00, 0.03, 0.07)],
    },
    ("III", "trek1000", "indoor"): {
        "ZS": [(0.02, 0.05, 0.08), (0.00, 0.02, 0.06), (0.00, 0.01, 0.04)],
        "POW": [(0.01, 0.05, 0.08), (0.00, 0.05, 0.10), (0.01, 0.08, 0.15)],
        "POLY1": [(0.01, 0.15, 0.26), (0.00, 0.10, 0.31), (0.00, 0.09, 0.36)],
        "POLY2": [(0.01, 0.11, 0.15), (0.03, 0.08, 0.15), (0.00, 0.05, 0.20)],
        "POLY3": [(0.01, 0.03, 0.07), (0.00, 0.04, 0.09), (0.02, 0.10, 0.14)],
        "NNI": [(0.00, 0.07, 0.14), (0.00, 0.04, 0.10), (0.00, 0.02, 0.06)],
    },
    ("IV", "radino32", "outdoor"): {
        "ZS": [(0.00, 0.02, 0.04), (0.00, 0.02, 0.04), (0.00, 0.02, 0.08)],
        "POW": [(0.04, 0.10, 0.20), (0.03, 0.10, 0.20), (0.02, 0.09, 0.30)],
        "POLY1": [(0.02, 0.11, 0.39), (0.02, 0.12, 0.38), (0.00, 0.06, 0.50)],
        "POLY2": [(0.01, 0.06, 0.23), (0.00, 0.06, 0.22), (0.00, 0.04, 0.33)],
        "POLY3": [(0.00, 0.09, 0.16), (0.01, 0.09, 0.15), (0.02, 0.10, 0.26)],
        "NNI": [(0.01, 0.03, 0.07), (0.00, 0.02, 0.05), (0.00, 0.03, 0.14)],
    },
    ("V", "trek1000", "outdoor"): {
        "ZS": [(0.00, 0.01, 0.02), (0.00, 0.01, 0.03), (0.00, 0.02, 0.09)],
        "POW": [(0.05, 0.06, 0.13), (0.05, 0.06, 0.12), (0.00, 0.03, 0.09)],
        "POLY1": [(0.00, 0.06, 0.34), (0.00, 0.06, 0.33), (0.01, 0.07, 0.19)],
        "POLY2": [(0.00, 0.01, 0.18), (0.00, 0.01, 0.17), (0.00, 0.04, 0.07)],
        "POLY3": [(0.04, 0.08, 0.12), (0.03, 0.08, 0.11), (0.01, 0.04, 0.09)],
        "NNI": [(0.00, 0.02, 0.06), (0.00, 0.01, 0.05), (0.00, 0.03, 0.17)],
    },
}
#: our environment -> (paper setting, paper column index): the closest paper scene
ENV_TO_PAPER = {
    "office_los": ("indoor", 0),  # hallway: walls, windows, a door
    "residential_los": ("indoor", 1),  # crowded hallway: furniture
    "industrial_los": ("indoor", 2),  # sealed concrete tunnel: dense multipath
    "outdoor_los": ("outdoor", 2),  # park: few reflections
    "hanyang2025_static": ("outdoor", 2),  # open outdoor field
    "hanyang2025_between": ("outdoor", 2),  # the same field, tested between the reference distances
}
METHODS = ("RAW", "ZS", "ZS-1", "ZS-R", "ZS-B", "POW", "POLY1", "POLY2", "POLY3", "NNI", "P2-LIN")
MIN_PER_DISTANCE = 5


def paper_values(env: str, method: str) -> dict:
    setting, col = ENV_TO_PAPER[env]
    out = {"paper_setting": setting, "paper_environment": PAPER_COLUMNS[setting][col]}
    for (table, platform, s), rows in PAPER_TABLES.items():
        if s != setting:
            continue
        v = rows.get(method)
        out[f"paper_table_{platform}"] = table
        for k, name in enumerate(("min", "mean", "max")):
            out[f"paper_{platform}_{name}_m"] = None if v is None else v[col][k]
    return out


# ---- data ---------------------------------------------------------------------------
def simulate_campaign(distances_m, env: str, device: str, repeats: int, seed: int) -> pd.DataFrame:
    """LOS ranges between one anchor and one tag 1 m above ground, ``repeats`` per distance."""
    from ..channel.link import ChannelConfig
    from ..sim.config import SimulationConfig
    from ..sim.links import LinkBatch
    from ..sim.simulator import simulate_links

    d = np.asarray(distances_m, dtype=float)
    a = np.tile([0.0, 0.0, 1.0], (len(d), 1))
    t = np.c_[d, np.zeros(len(d)), np.ones(len(d))]
    links = LinkBatch.from_positions(a, t, anchor_id="A0", session=np.array([f"{env}/{x:.3f}m" for x in d]))
    cfg = SimulationConfig(
        devices=(device,), channel=ChannelConfig(environment=env), store_cir=False,
        # the paper's crowded / dynamic scenes: every range sees its own channel draw
        fresh_channel_per_repeat=True,
        effects=({"name": "antenna_delay", "params": {"unit_seed": 7}},),
    )
    res = simulate_links(links, device, seed, config=cfg, repeats=repeats)
    cols = ["session", "device", "anchor_id", "tag_id", "measured_distance_m", "true_distance_m", "los", "condition"]
    return res.table.select(cols).to_pandas()


def keep_full_distances(ref: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Drop reference distances whose link was lost too often (< MIN_PER_DISTANCE ranges)."""
    n = ref.groupby("session")["measured_distance_m"].transform("size")
    dropped = int(ref.loc[n < MIN_PER_DISTANCE, "session"].nunique())
    return ref[n >= MIN_PER_DISTANCE].reset_index(drop=True), dropped


def load_hanyang(root, quick: bool):
    from ..io.importers import read_hanyang2025_static
    from ..paths import data_root

    base = data_root(root, required=False)
    if base is None or not (base / "hanyang2025").is_dir():
        return None, f"Hanyang 2025 data not found under the data root ({base}); skipped"
    df = read_hanyang2025_static(base / "hanyang2025", errors="skip").frame
    df = df[df["los"].astype(bool)].reset_index(drop=True)
    if quick:
        df = df.groupby("session", sort=False).head(40).reset_index(drop=True)
    return df, None


# ---- scoring --------------------------------------------------------------------------
def calibrate_all(ref: pd.DataFrame) -> dict:
    cals = {
        "ZS": ZScoreCalibration.calibrate_from_frame(ref, group_by=("session",), min_measurements_per_distance=MIN_PER_DISTANCE),
        "ZS-R": ZScoreCalibration.calibrate_from_frame(
            ref, group_by=("session",), robust=True, min_measurements_per_distance=MIN_PER_DISTANCE),
        "ZS-B": ZScoreCalibration.calibrate_from_frame(
            ref, group_by=("session",), robust=True, neighbours="bracket", min_measurements_per_distance=MIN_PER_DISTANCE),
        "ZS-1": ZScoreCalibration.calibrate_from_frame(ref, min_measurements_per_distance=MIN_PER_DISTANCE),
        "P2-LIN": LinearFrameCalibration.calibrate_from_frame(ref, min_measurements_per_distance=MIN_PER_DISTANCE),
    }
    for m in ("pow", "poly1", "poly2", "poly3", "nni"):
        cals[m.upper()] = RegressionCalibration.calibrate_from_frame(ref, model=m, min_measurements_per_distance=MIN_PER_DISTANCE)
    return cals


def score(test: pd.DataFrame, cals: dict) -> dict:
    """Per method: min / mean / max over locations of |mean corrected - true|, and the per-range MAE."""
    out = {}
    for method in METHODS:
        if method == "RAW":
            y = test["measured_distance_m"].to_numpy(dtype=float)
            n_ext = 0
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # extrapolation is counted below
                res = cals[method].apply(test)
            y = res["measured_distance_m"].to_numpy(dtype=float)
            n_ext = int((res["calibration_status"] == "extrapolated").sum())
        err = y - test["true_distance_m"].to_numpy(dtype=float)
        loc = np.abs(pd.Series(err).groupby(test["session"].to_numpy()).mean().to_numpy())
        out[method] = {
            "ours_min_m": float(loc.min()), "ours_mean_m": float(loc.mean()), "ours_max_m": float(loc.max()),
            "ours_range_mae_m": float(np.nanmean(np.abs(err))), "n_locations": int(loc.size),
            "n_ranges": int(len(err)), "n_extrapolated": n_ext,
        }
    return out


def rows_for(source: str, device: str, env: str, scores: dict, extra: dict) -> list[dict]:
    rows = []
    for method, s in scores.items():
        r = {"source": source, "device": device, "environment": env, "method": method, **s, **extra}
        r.update(paper_values(env, method))
        rows.append(r)
    return rows


def run_sim(quick: bool, log) -> list[dict]:
    envs = ("office_los", "outdoor_los") if quick else ("office_los", "residential_los", "industrial_los", "outdoor_los")
    devices = ("dw1000",) if quick else ("dw1000", "dw3000")
    repeats = 25 if quick else 200
    rows = []
    for di, device in enumerate(devices):
        for ei, env in enumerate(envs):
            ref, dropped = keep_full_distances(simulate_campaign(np.arange(1.0, 51.0), env, device, repeats, 1000 + 10 * di + ei))
            rng = np.random.default_rng(2000 + 10 * di + ei)
            test_d = np.arange(1.0, 50.0) + rng.uniform(0.1, 0.9, size=49)
            test = simulate_campaign(test_d, env, device, repeats, 3000 + 10 * di + ei)
            cals = calibrate_all(ref)
            s = score(test, cals)
            extra = {"reference_distances": int(ref["session"].nunique()), "reference_distances_dropped": dropped,
                     "repeats": repeats}
            rows += rows_for("sim", device, env, s, extra)
            log(f"sim {device} {env}: ZS mean {s['ZS']['ours_mean_m']:.3f} m, NNI {s['NNI']['ours_mean_m']:.3f} m, "
                f"RAW {s['RAW']['ours_mean_m']:.3f} m")
    return rows


TRAIN_HEIGHTS_M = (0.5, 1.0, 1.5, 2.0)


#: the between-distance hold-out: references at horizontal distances 2, 6, 10, ... m, tests at
#: 4, 8, 12, ... m, midway between two references (the data step is 2 m: CARD.md)
REFERENCE_STEP_M = 4.0


def run_hanyang(root, quick: bool, log) -> tuple[list[dict], str | None]:
    """Two hold-outs on the Hanyang static LOS data: other anchor heights at the reference
    distances (``hanyang2025_static``), and other heights *between* the reference distances
    (``hanyang2025_between``: references every 4 m, tests midway), which is where a
    lookup-table method such as Z-score has to interpolate."""
    df, why = load_hanyang(root, quick)
    if df is None:
        log(why)
        return [], why
    h = df["anchor_z_m"].round(4)
    horizontal = np.hypot(df["anchor_x_m"] - df["tag_x_m"], df["anchor_y_m"] - df["tag_y_m"]).round(1)
    on_grid = np.isclose(np.mod(horizontal - 2.0, REFERENCE_STEP_M), 0.0)  # 2, 6, 10, ... m
    inside = (horizontal > horizontal[on_grid].min()) & (horizontal < horizontal[on_grid].max())  # no extrapolation
    splits = {
        "hanyang2025_static": (h.isin(TRAIN_HEIGHTS_M), ~h.isin(TRAIN_HEIGHTS_M)),
        "hanyang2025_between": (h.isin(TRAIN_HEIGHTS_M) & on_grid, ~h.isin(TRAIN_HEIGHTS_M) & ~on_grid & inside),
    }
    rows = []
    for env, (tr, te) in splits.items():
        train, test = df[tr].reset_index(drop=True), df[te].reset_index(drop=True)
        s = score(test, calibrate_all(train))
        extra = {"train_heights_m": list(TRAIN_HEIGHTS_M),
                 "test_heights_m": sorted(float(x) for x in test["anchor_z_m"].round(4).unique()),
                 "reference_distances": int(train["true_distance_m"].round(2).nunique()),
                 "train_horizontal_m": sorted(float(x) for x in horizontal[tr].unique()),
                 "test_horizontal_m": sorted(float(x) for x in horizontal[te].unique()),
                 "quick_rows_per_session": 40 if quick else None}
        log(f"{env}: ZS mean {s['ZS']['ours_mean_m']:.3f} m, NNI {s['NNI']['ours_mean_m']:.3f} m, "
            f"RAW {s['RAW']['ours_mean_m']:.3f} m")
        rows += rows_for("hanyang2025", "dw1000", env, s, extra)
    return rows, None


# ---- report -----------------------------------------------------------------------------
def _fmt(x):
    return "-" if x is None else f"{x:.2f}"


def markdown(rows: list[dict], skipped: str | None, cmd: str, runtime_s: float) -> str:
    lines = ["# Seed 002 Tables II-V: Z-score correction vs regression baselines", "",
             f"Command: `{cmd}` ({runtime_s:.1f} s).", "",
             "Cells: ours min / mean / max (m) of |mean corrected range - true| over test locations; "
             "in brackets the paper's value for radino32 (Tables II/IV) and TREK1000 (Tables III/V) in the "
             "closest paper scene. ZS = Algorithm 1 on each location's set of ranges; ZS-1 = each range alone; ZS-R = Algorithm 1 with median / MAD (robust extension); ZS-B = ZS-R with the two bracketing references (sec. IV-B's i < x < i+1) instead of the two smallest |Z|; "
             "RAW = uncorrected; P2-LIN = thesis P2 linear calibration (not in the paper).", ""]
    for (source, device), grp in pd.DataFrame(rows).groupby(["source", "device"], sort=False):
        envs = list(dict.fromkeys(grp["environment"]))
        lines.append(f"## {source} / {device}")
        lines.append("")
        head = "| method | " + " | ".join(f"{e} (paper: {paper_values(e, 'ZS')['paper_environment']})" for e in envs) + " |"
        lines += [head, "|---|" + "---|" * len(envs)]
        for method in METHODS:
            cells = []
            for e in envs:
                r = grp[(grp.environment == e) & (grp.method == method)].iloc[0]
                ours = f"{r.ours_min_m:.2f} / {r.ours_mean_m:.2f} / {r.ours_max_m:.2f}"
                pr = " / ".join(_fmt(r.get(f"paper_radino32_{k}_m")) for k in ("min", "mean", "max"))
                pt = " / ".join(_fmt(r.get(f"paper_trek1000_{k}_m")) for k in ("min", "mean", "max"))
                cells.append(ours if method in ("RAW", "ZS-1", "ZS-R", "ZS-B", "P2-LIN") else f"{ours} [r32 {pr}; trek {pt}]")
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("")
    if skipped:
        lines += [f"Hanyang 2025: {skipped}", ""]
    return "\n".join(lines)


class Config(BaseModel):
    """Settings of the seed 002 reproduction (the campaigns and seeds are fixed: quick / full)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(None, description="data root holding hanyang2025/ (default: UWBML_DATA or ../shared/datasets)")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:
    """Seed 002 Tables II-V beside ours: simulated environments, then Hanyang 2025 held-out heights."""
    t0 = time.time()

    def log(msg):
        print(f"[{time.time() - t0:6.1f} s] {msg}", file=sys.stderr)

    rows = run_sim(quick, log)
    hrows, skipped = run_hanyang(cfg.data_root, quick, log)
    rows += hrows
    runtime = time.time() - t0
    cmd = "python experiments/calib_smaoui.py --out " + str(out) + (" --quick" if quick else "")
    report = {"smaoui_tables": rows, "hanyang_skipped": skipped, "quick": quick, "runtime_s": runtime,
              "command": cmd, "metric": "min/mean/max over test locations of |mean(corrected) - true| (m)"}
    return Report("calib_smaoui", report, markdown(rows, skipped, cmd, runtime))
