"""Seed 001 (De Preter et al.): range-bias model, LM positioning and anchor autocalibration.

Simulated replica of the paper's field (4 anchors at the corners of a rectangle,
lawn-mower coverage path, widespread autocalibration path; configs/calibration/anchors.yaml
and bias.yaml) with a documented bias generator -- APS011 received-level bias
(``uwbml.sim.effects.level``) on a Friis + wide-band two-ray received level, plus per-anchor
constants and Gaussian noise -- then the bias model fitted on the real Hanyang 2025 static
data (LOS), evaluated on held-out anchor heights (skipped, with the reason in
``notes.hanyang``, where the data root has no ``hanyang2025``).  Quick: 2 replicas, a third
of the calibration samples, a coarser coverage path, half the autocalibration epochs and a
subsample of the Hanyang rows.

Writes DIR/report.json (keys ``depreter_positioning``, ``depreter_table1``,
``depreter_bias_model``, ``depreter_hanyang``, ``notes``) and DIR/report.md.

Usage::

    uwbml run calib_depreter --out DIR [--quick] [--config FILE]   # FILE: data_root
    python experiments/calib_depreter.py --out DIR [--quick] [--data-root DIR]
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from pydantic import BaseModel, ConfigDict, Field

from ..channel.ground import ground_reflection
from ..channel.pathloss import free_space_path_loss_db
from ..evaluation.report import Report
from ..mitigation.calibration.autocalibration import AnchorCalibration
from ..mitigation.calibration.bias_model import (
    CalibrationWarning,
    RangeBiasModel,
    locate_lm,
)
from ..mitigation.calibration.linear import LinearRangeCalibration
from ..paths import config_dir
from ..rng import as_generator
from ..sim.effects.level import load_range_bias_table, rsl_range_bias_m

__all__ = ["PAPER_MODEL_ERROR_M", "PAPER_POSITIONING", "PAPER_TABLE1", "Config", "calib_init", "frame_rows",
           "hanyang", "lawnmower", "received_level_dbm", "run", "run_replica", "simulate_ranges", "widespread"]

PAPER_POSITIONING = {"no_bias_model": 0.16, "bias_model_exact": 0.03, "autocalibrated": 0.09}
PAPER_TABLE1 = {"b_1": 0.09, "A_2x": 0.15, "A_2y": 0.08, "b_2": 0.0, "A_3x": 0.18,
                "A_3y": 0.02, "b_3": 0.03, "A_4x": 0.05, "b_4": 0.02}
PAPER_MODEL_ERROR_M = 0.017  # Sec. III-E: average modelling error (anchor 2, 0 deg)


# ---- documented bias generator ----------------------------------------------------------
def received_level_dbm(d_h_m, h_a_m, h_b_m, gen: dict) -> np.ndarray:
    """Friis level with a wide-band two-ray ground term (power averaged over the band)."""
    d_h = np.asarray(d_h_m, float)
    d3 = np.hypot(d_h, np.asarray(h_a_m) - np.asarray(h_b_m))
    tau, gain, _ = ground_reflection(d_h, h_a_m, h_b_m, eps_r=gen["ground_eps_r"])
    f = gen["centre_freq_hz"] + gen["bandwidth_hz"] * np.linspace(-0.5, 0.5, 15)
    two_ray = np.mean(np.abs(1 + gain[..., None] * np.exp(-2j * np.pi * f * tau[..., None])) ** 2,
                      axis=-1)
    return (gen["tx_power_dbm"] - free_space_path_loss_db(d3, gen["centre_freq_hz"])
            + 10 * np.log10(np.maximum(two_ray, 1e-6)))


def simulate_ranges(anchors_xy, b_m, tag_xy, anchor_z, tag_z, gen, rng):
    """Ranges (n_epochs, n_anchors), RSSi, true distances: R = d + APS011(RSL) + b_j + w."""
    table = load_range_bias_table()
    diff = tag_xy[:, None, :] - anchors_xy[None]
    d_h = np.linalg.norm(diff, axis=-1)
    dz = anchor_z[None, :] - tag_z
    d = np.hypot(d_h, dz)
    rsl = received_level_dbm(d_h, np.broadcast_to(anchor_z, d.shape), np.full(d.shape, tag_z), gen)
    level_bias = rsl_range_bias_m(rsl, table.rsl_dbm, table.row_m(gen["rsl_table_row"]))
    R = d + level_bias + b_m[None, :] + rng.normal(0, gen["range_noise_m"], d.shape)
    S = rsl + rng.normal(0, gen["rssi_noise_db"], d.shape)
    return R, S, d


def lawnmower(L, W, margin, lane, step):
    ys = np.arange(margin, W - margin + 1e-9, lane)
    pts = []
    for i, y in enumerate(ys):
        xs = np.arange(margin, L - margin + 1e-9, step)
        pts.append(np.c_[xs if i % 2 == 0 else xs[::-1], np.full(len(xs), y)])
    return np.vstack(pts)


def widespread(L, W, n, rng):
    """Rosette-like pattern over the whole area (Fig. 9 shows a widespread drive)."""
    t = np.linspace(0, 2 * np.pi, n)
    x = L / 2 + 0.42 * L * np.sin(3 * t) * np.cos(t)
    y = W / 2 + 0.42 * W * np.sin(2 * t + 0.3)
    return np.c_[x, y] + rng.normal(0, 0.05, (n, 2))


def frame_rows(R, S, d, ids, anchors_xy, anchor_z, tag_xy, tag_z, session):
    n_e, n_a = R.shape
    return pd.DataFrame({
        "dataset": "sim", "session": session, "epoch": np.repeat(np.arange(n_e), n_a),
        "time_s": np.repeat(np.arange(n_e) * 0.1, n_a), "device": "dw1000",
        "anchor_id": np.tile(ids, n_e),
        "anchor_x_m": np.tile(anchors_xy[:, 0], n_e), "anchor_y_m": np.tile(anchors_xy[:, 1], n_e),
        "anchor_z_m": np.tile(anchor_z, n_e), "measured_distance_m": R.ravel(),
        "true_distance_m": d.ravel(), "rx_power_dbm": S.ravel(),
        "tag_x_m": np.repeat(tag_xy[:, 0], n_a), "tag_y_m": np.repeat(tag_xy[:, 1], n_a),
        "tag_z_m": tag_z, "los": True,
    })


def run_replica(cfg_a, cfg_b, seed, quick):
    rng = as_generator(seed)
    fld = cfg_a["field"]
    gen = {k: (v if isinstance(v, str) and not v[0].isdigit() else float(v))
           for k, v in cfg_b["generator"].items()}
    ids = list(fld["anchors"])
    A = np.asarray([fld["anchors"][a] for a in ids], float)
    b = np.asarray([fld["anchor_constant_bias_m"][a] for a in ids], float)
    az = np.full(len(ids), fld["anchor_height_m"])
    tz = fld["tag_height_m"]
    # Sec. III-B calibration runs: per anchor, tag driven along a line 1..40 m from it
    cr = cfg_b["calibration_run"]
    n_cal = cr["samples_per_anchor"] // (3 if quick else 1)
    cal = []
    for j, a in enumerate(ids):
        dist = rng.uniform(*cr["distances_m"], n_cal)
        ang = rng.uniform(0, 2 * np.pi)
        txy = A[j] + dist[:, None] * [np.cos(ang), np.sin(ang)]
        R, S, d = simulate_ranges(A[j:j + 1], b[j:j + 1], txy, az[j:j + 1], tz, gen, rng)
        cal.append(frame_rows(R, S, d, [a], A[j:j + 1], az[j:j + 1], txy, tz, f"cal/{a}"))
    cal = pd.concat(cal, ignore_index=True)
    fit = cfg_b["fit"]
    opts = {"lambda_": fit["lambda"], "n_lambdas": fit["n_lambdas"],
            "max_terms": fit["max_terms"], "nlos": fit["nlos"]}
    if fit["terms"]:
        opts["terms"] = fit["terms"]
    model = RangeBiasModel.calibrate_from_frame(cal, **opts)
    model_err = float(np.mean(np.abs(
        model.bias_m(cal.measured_distance_m, cal.rx_power_dbm, cal.anchor_id)
        - (cal.measured_distance_m - cal.true_distance_m))))
    # Sec. III-F coverage trajectory
    cp = cfg_a["coverage_path"]
    step = cp["step_m"] * (4 if quick else 1)
    T = lawnmower(fld["length_m"], fld["width_m"], cp["margin_m"], cp["lane_spacing_m"], step)
    R, S, d = simulate_ranges(A, b, T, az, tz, gen, rng)
    dz = az - tz
    est_raw, _ = locate_lm(A, R, dz_m=dz)
    cov = frame_rows(R, S, d, ids, A, az, T, tz, "coverage")
    corr = model.apply(cov)["measured_distance_m"].to_numpy().reshape(R.shape)
    est_model, _ = locate_lm(A, corr, dz_m=dz)
    # Sec. IV: autocalibration from a widespread drive; initial guess from anchor-to-anchor ranges
    n_auto = cfg_a["autocalibration_path"]["n_epochs"] // (2 if quick else 1)
    Ta = widespread(fld["length_m"], fld["width_m"], n_auto, rng)
    Ra, Sa, da = simulate_ranges(A, b, Ta, az, tz, gen, rng)
    auto_df = frame_rows(Ra, Sa, da, ids, A, az, Ta, tz, "autocal")
    Raa, _, _ = simulate_ranges(A, 0.5 * b, A, az, fld["anchor_height_m"], gen, rng)
    Raa = Raa + 0.5 * b[:, None]  # anchor-anchor link sees (b_i + b_j) / 2
    Raa = 0.5 * (Raa + Raa.T)
    np.fill_diagonal(Raa, 0.0)
    ac = cfg_a["autocalibration"]
    t0 = time.perf_counter()
    calib = AnchorCalibration.calibrate_from_frame(
        auto_df, bias_model=model, anchor_ranges_m=pd.DataFrame(Raa, index=ids, columns=ids),
        origin_anchor=ac["origin_anchor"], axis_anchor=ac["axis_anchor"],
        positive_anchor=ac["positive_anchor"], loss=ac["loss"], max_nfev=ac["max_nfev"],
        min_epochs=ac["min_epochs"],
    )
    t_auto = time.perf_counter() - t0
    # positioning with autocalibrated parameters (shared f from the model, b_n and A_n estimated)
    f_cov = model.f_m(cov.measured_distance_m, cov.rx_power_dbm).reshape(R.shape)
    A_est = np.c_[calib.anchor_x_m, calib.anchor_y_m]
    b_est = np.asarray(calib.anchor_bias_m)
    est_auto, _ = locate_lm(A_est, R - f_cov - b_est[None], dz_m=dz)
    err = {k: float(np.mean(np.linalg.norm(v - T, axis=1)))
           for k, v in (("no_bias_model", est_raw), ("bias_model_exact", est_model),
                        ("autocalibrated", est_auto))}
    # Table I in the paper's frame (A1 origin, A4 on x axis, A2 y > 0): the true field is already so
    tab = {}
    for j in range(len(ids)):
        tab[f"b_{j + 1}"] = abs(b_est[j] - b[j])
        if j in (1, 2):
            tab[f"A_{j + 1}x"] = abs(A_est[j, 0] - A[j, 0])
            tab[f"A_{j + 1}y"] = abs(A_est[j, 1] - A[j, 1])
        if j == 3:
            tab["A_4x"] = abs(A_est[j, 0] - A[j, 0])
    init_err = float(np.max(np.linalg.norm(calib_init(Raa, az, ids, ac) - A, axis=1)))
    return {"err": err, "table": tab, "model": model, "model_err": model_err,
            "t_auto_s": t_auto, "n_auto": n_auto, "n_cov": len(T), "calib": calib,
            "mds_init_max_error_m": init_err}


def calib_init(Raa, az, ids, ac):
    from ..mitigation.calibration.autocalibration import classical_mds, frame_transform

    Dh = np.sqrt(np.maximum(Raa**2 - (az[:, None] - az[None]) ** 2, 0))
    X = classical_mds(Dh)
    M, t = frame_transform(X, ids.index(ac["origin_anchor"]), ids.index(ac["axis_anchor"]),
                           ids.index(ac["positive_anchor"]))
    return (X - t) @ M.T


# ---- Hanyang 2025 static: held-out heights ------------------------------------------------
def hanyang(cfg_b, quick, data_root):
    from ..io.importers import read_hanyang2025_static
    from ..paths import data_root as _root

    base = _root(data_root, required=False)
    if base is None or not (base / "hanyang2025").exists():
        return [], "Hanyang 2025 data not under the data root (set UWBML_DATA or add ../shared/datasets); section skipped"
    root = base / "hanyang2025"
    df = read_hanyang2025_static(root, errors="skip").frame
    los, nlos = df[df["los"]], df[~df["los"]]
    if quick:
        los = los.sample(n=min(6000, len(los)), random_state=0)
        nlos = nlos.sample(n=min(3000, len(nlos)), random_state=0)
    heights = np.sort(los["anchor_z_m"].unique())
    splits = {
        "interleaved": (heights[0::2], heights[1::2]),
        "low_to_high": (heights[heights <= 1.25], heights[heights > 1.25]),
    }
    rows = []
    for name, (tr_h, te_h) in splits.items():
        tr = los[los["anchor_z_m"].isin(tr_h)]
        te = los[los["anchor_z_m"].isin(te_h)]
        te_n = nlos[nlos["anchor_z_m"].isin(te_h)]
        m_full = RangeBiasModel.calibrate_from_frame(tr, n_lambdas=cfg_b["fit"]["n_lambdas"])
        m_range = RangeBiasModel.calibrate_from_frame(
            tr, terms=["r", "r^2", "r^3", "sqrt(r)", "log(r)", "1/r", "exp(-r)"])
        lin = LinearRangeCalibration().fit(tr["true_distance_m"], tr["measured_distance_m"])
        const = float(np.mean(tr["measured_distance_m"] - tr["true_distance_m"]))

        def stats(test, corrected):
            e = corrected - test["true_distance_m"].to_numpy()
            return float(np.mean(np.abs(e))), float(np.sqrt(np.mean(e**2))), float(np.mean(e))

        for cond, test in (("los", te), ("nlos (LOS model)", te_n)):
            if not len(test):
                continue
            Rm = test["measured_distance_m"].to_numpy()
            methods = {
                "raw": Rm,
                "constant offset": Rm - const,
                "linear (P2 eq. 16-17)": lin.transform(Rm),
                "bias model, range only": m_range.apply(test)["measured_distance_m"].to_numpy(),
                "bias model, range + RSSI (seed 001)":
                    m_full.apply(test)["measured_distance_m"].to_numpy(),
            }
            for meth, corr in methods.items():
                mae, rmse, mean = stats(test, corr)
                rows.append({
                    "split": name, "train_heights_m": [float(h) for h in tr_h],
                    "test_heights_m": [float(h) for h in te_h], "test_condition": cond,
                    "method": meth, "n_test": int(len(test)),
                    "ours_mae_m": mae, "ours_rmse_m": rmse, "ours_mean_error_m": mean,
                    "terms": m_full.terms if "RSSI" in meth else (
                        m_range.terms if "range only" in meth else None),
                    "paper_note": "seed 001 has no Hanyang result; its in-sample modelling "
                                  "error is 0.017 m (anchor 2, own hardware)",
                })
    return rows, f"{len(los)} LOS + {len(nlos)} NLOS rows, heights {heights.tolist()}"


def _md_table(rows, cols):
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(
            f"{r[c]:.3f}" if isinstance(r.get(c), float) else str(r.get(c)) for c in cols) + " |")
    return "\n".join(out)


class Config(BaseModel):
    """Settings of the seed 001 reproduction (the field, generator and fit: configs/calibration/anchors.yaml, bias.yaml)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(None, description="data root holding hanyang2025/ (default: UWBML_DATA or ../shared/datasets)")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """Seed 001's positioning errors, Table I and bias model beside ours; the bias model on Hanyang 2025."""
    t_start = time.perf_counter()
    cfg_a = yaml.safe_load((config_dir("calibration") / "anchors.yaml").read_text())
    cfg_b = yaml.safe_load((config_dir("calibration") / "bias.yaml").read_text())
    n_seeds = 2 if quick else int(cfg_a["seeds"])
    reps = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)  # a simulated LOS field must not warn
        for s in range(n_seeds):
            reps.append(run_replica(cfg_a, cfg_b, 1000 + s, quick))
            print(f"replica {s}: {reps[-1]['err']} nfev={reps[-1]['calib'].nfev} t={reps[-1]['t_auto_s']:.2f}s", file=sys.stderr)

    def agg(vals):
        v = np.asarray(vals, float)
        return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0

    positioning = []
    for key, paper in PAPER_POSITIONING.items():
        m, sd = agg([r["err"][key] for r in reps])
        positioning.append({"case": key, "ours_mean_error_m": m, "ours_sd_over_replicas_m": sd,
                            "paper_mean_error_m": paper, "n_replicas": n_seeds,
                            "n_epochs_per_replica": reps[0]["n_cov"]})
    table1 = []
    for key, paper in PAPER_TABLE1.items():
        m, sd = agg([r["table"][key] for r in reps])
        table1.append({"parameter": key, "ours_abs_error_m": m, "ours_sd_over_replicas_m": sd,
                       "ours_first_replica_abs_error_m": float(reps[0]["table"][key]),
                       "paper_abs_error_m": paper})
    terms_count = pd.Series([t for r in reps for t in r["model"].terms]).value_counts()
    bias_rows = [{
        "quantity": "mean |modelled - true bias| on the calibration runs",
        "ours_m": agg([r["model_err"] for r in reps])[0], "paper_m": PAPER_MODEL_ERROR_M,
        "kept_terms_first_replica": reps[0]["model"].terms,
        "term_selection_counts": {k: int(v) for k, v in terms_count.items()},
        "autocalibration_time_s": agg([r["t_auto_s"] for r in reps])[0],
        "autocalibration_epochs": reps[0]["n_auto"],
        "mds_initial_guess_max_anchor_error_m": agg([r["mds_init_max_error_m"] for r in reps])[0],
    }]
    han_rows, han_note = hanyang(cfg_b, quick, cfg.data_root)
    report = {
        "depreter_positioning": positioning,
        "depreter_table1": table1,
        "depreter_bias_model": bias_rows,
        "depreter_hanyang": han_rows,
        "notes": {"quick": quick, "hanyang": han_note,
                  "first_replica_model": reps[0]["model"].to_dict() | {"sweep": None},
                  "first_replica_anchors": reps[0]["calib"].to_dict(),
                  "runtime_s": time.perf_counter() - t_start},
    }
    md = [f"# Seed 001 (De Preter et al.) reproduction{' (quick)' if quick else ''}", "",
          "## Positioning error (mean Euclidean, m)", "",
          _md_table(positioning, ["case", "ours_mean_error_m", "ours_sd_over_replicas_m",
                                  "paper_mean_error_m"]), "",
          "## Table I: autocalibration parameter errors (m)", "",
          _md_table(table1, ["parameter", "ours_abs_error_m", "ours_sd_over_replicas_m",
                             "ours_first_replica_abs_error_m", "paper_abs_error_m"]), "",
          "## Bias model", "", json.dumps(bias_rows[0], indent=1), "",
          "## Hanyang 2025 static, held-out heights (range error, m)", "", han_note, "",
          _md_table(han_rows, ["split", "test_condition", "method", "n_test", "ours_mae_m",
                               "ours_rmse_m", "ours_mean_error_m"]), ""]
    return Report("calib_depreter", report, "\n".join(md))
