"""Ground roughness of the outdoor scene fitted to Hanyang 2025 LOS ranges, checked on held-out heights.

Issue 19 item 2: on the simulated outdoor replica Smaoui's Z-score method is metres off, because the
simulator's ground reflection is coherent (Fresnel coefficient near -1 at grazing incidence). At the
distances where the reflected ray comes one carrier wavelength late (``2 h_a h_t / d = lambda``:
43 m for two nodes 1 m high on channel 5) it cancels the first path, and the leading edge jumps to
later multipath. The measured Hanyang ground (DW1000, tag 1.0 m high, anchor 0.5-2.0 m, 2-60 m)
shows no such loss at any height or distance.

The missing effect is the ground's roughness: a rough surface keeps only
``rho = exp(-8 (pi h sin psi / lambda)^2)`` of the specular reflection
(:func:`uwbml.channel.ground.roughness_factor`; ``GroundConfig.roughness_m``, or an environment's
``ground_roughness_m``). Its rms height ``h`` is fitted by a grid search on the LOS sessions of the
fit heights (0.5, 1.0, 1.5, 2.0 m). The score is the share of ranges lost or more than 0.5 m from
their (height, distance) cell's median, against the measured one. The other six
anchor heights are held out: their cancellation distances differ (``d = 2 h_a h_t / lambda``), and
they are reported before (smooth ground) and after (fitted roughness).

Writes DIR/report.json (``grid``: the fit loss per roughness; ``fitted_roughness_m``;
``cells``: per height and distance, measured and simulated outlier share and IQR before and after;
``summary``: fit and held-out heights before and after), DIR/report.md and DIR/figures/ground_hanyang.png
(with the ``[plot]`` extra).

Usage::

    uwbml run ground_hanyang --out DIR [--quick] [--config FILE]   # FILE: data_root, grid
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field

from ..errors import DataValidationError
from ..evaluation.report import Report

__all__ = ["FAILED_SCALE", "FIT_HEIGHTS_M", "OUTLIER_M", "Config", "cell_stats", "fit_loss", "measured_cells", "run",
           "simulated_cells", "summary"]

#: anchor heights whose cells the fit sees (every other height of the campaign); the rest are held out
FIT_HEIGHTS_M = (0.5, 1.0, 1.5, 2.0)
#: a range this far from its cell's median is an outlier (the first path lost)
OUTLIER_M = 0.5
#: loss scale of the failed share (5 % of a cell's ranges)
FAILED_SCALE = 0.05


def cell_stats(frame: pd.DataFrame, expected: int | None = None) -> pd.DataFrame:
    """Per (anchor height, horizontal distance) cell: ranges, median error, outlier share, IQR (m),
    and ``failed_share``: lost ranges (``expected`` minus the rows present, when the number of
    ranges tried is known) plus outliers, over the ranges tried."""
    e = frame["measured_distance_m"] - frame["true_distance_m"]
    dh = np.hypot(frame["tag_x_m"] - frame["anchor_x_m"], frame["tag_y_m"] - frame["anchor_y_m"])
    df = pd.DataFrame({"height_m": np.round(frame["anchor_z_m"].to_numpy(float), 3),
                       "distance_m": np.round(dh.to_numpy(float)), "e": e.to_numpy(float)})
    bad = ~np.isfinite(df["e"])
    if bad.any():  # a lost range is reported, not dropped: it counts as an outlier of its cell
        df.loc[bad, "e"] = np.inf
    g = df.groupby(["height_m", "distance_m"])["e"]
    med = g.transform(lambda x: np.median(x[np.isfinite(x)]) if np.isfinite(x).any() else np.nan)
    df["out"] = ~(np.abs(df["e"] - med) <= OUTLIER_M)
    out = df.groupby(["height_m", "distance_m"]).agg(
        n=("e", "size"), median_m=("e", lambda x: float(np.median(x[np.isfinite(x)]))),
        outlier_share=("out", "mean"),
        iqr_m=("e", lambda x: float(np.subtract(*np.quantile(x[np.isfinite(x)], [0.75, 0.25])))))
    out = out.reset_index()
    tried = out["n"].to_numpy(float) if expected is None else np.maximum(float(expected), out["n"].to_numpy(float))
    out["lost_share"] = 1.0 - out["n"] / tried
    out["failed_share"] = out["lost_share"] + out["n"] / tried * out["outlier_share"]
    return out


def measured_cells(data_root=None) -> pd.DataFrame:
    """Cell statistics of the Hanyang 2025 static LOS sessions."""
    from ..io.importers import read_hanyang2025_static
    from ..paths import data_root as _root

    base = _root(data_root, required=False)
    if base is None or not (base / "hanyang2025").exists():
        raise DataValidationError("ground_hanyang needs hanyang2025/ under the data root (set UWBML_DATA or "
                                  "pass data_root in --config)")
    df = read_hanyang2025_static(base / "hanyang2025", errors="skip").frame
    return cell_stats(df[df["los"]])


def simulated_cells(heights_m, distances_m, roughness_m: float, *, n_positions: int, repeats: int,
                    seed: int = 0) -> pd.DataFrame:
    """The same statistics of simulated DW1000 ranges at the Hanyang geometry: tag 1.0 m high, anchors
    at ``heights_m``, ``n_positions`` tag positions per distance within +-0.1 m across the line,
    ``repeats`` ranges each, scene ``outdoor_los`` with the given ground roughness."""
    from ..channel.link import ChannelConfig, GroundConfig
    from ..sim.config import SimulationConfig
    from ..sim.links import LinkBatch
    from ..sim.simulator import simulate_links

    g = np.random.default_rng(seed)
    h = np.repeat(np.asarray(heights_m, float), len(distances_m) * n_positions)
    d = np.tile(np.repeat(np.asarray(distances_m, float), n_positions), len(heights_m))
    lat = g.uniform(-0.1, 0.1, d.size)
    a = np.stack([np.zeros_like(d), np.zeros_like(d), h], 1)
    t = np.stack([d, lat, np.ones_like(d)], 1)
    cfg = SimulationConfig(devices=("dw1000",), store_cir=False,
                           channel=ChannelConfig(environment="outdoor_los", ground=GroundConfig(roughness_m=roughness_m)))
    tab = simulate_links(LinkBatch.from_positions(a, t), "dw1000", seed, config=cfg, repeats=repeats).table.to_pandas()
    st = cell_stats(tab, expected=n_positions * repeats)
    # a cell whose every range was lost has no row: add it, failed entirely
    full = pd.MultiIndex.from_product([np.round(np.asarray(heights_m, float), 3), np.round(np.asarray(distances_m, float))],
                                      names=["height_m", "distance_m"]).to_frame(index=False)
    st = full.merge(st, on=["height_m", "distance_m"], how="left")
    none = st["n"].isna()
    st.loc[none, ["n", "outlier_share", "lost_share", "failed_share"]] = [0, 0.0, 1.0, 1.0]
    return st


def fit_loss(sim: pd.DataFrame, meas: pd.DataFrame) -> float:
    """Mean over the cells both have of the squared misfit of the failed share (lost ranges and
    outliers), per :data:`FAILED_SCALE`.  The spread is not scored: the measured ranges come in
    1.9 cm steps and their IQR (median 3.8 cm) is the same for every roughness."""
    m = sim.merge(meas, on=["height_m", "distance_m"], suffixes=("_sim", "_meas"))
    if m.empty:
        raise DataValidationError("no (height, distance) cell in common between simulation and measurement")
    r = (m["failed_share_sim"] - m["failed_share_meas"]) / FAILED_SCALE
    return float(np.mean(r**2))


class Config(BaseModel):
    """Settings of the roughness fit (quick: 8 positions x 3 repeats per cell, 6 grid values)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    data_root: str | None = Field(None, description="data root holding hanyang2025/ (default: UWBML_DATA or ../shared/datasets)")
    grid_m: tuple[float, ...] = Field((0.0, 0.02, 0.04, 0.06, 0.08, 0.1, 0.12, 0.15, 0.2, 0.25, 0.3),
                                      description="rms ground heights tried (m)")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - the registry writes
    """Fit the roughness on the fit heights; evaluate every height before and after."""
    meas = measured_cells(cfg.data_root)
    heights = sorted(meas["height_m"].unique())
    distances = sorted(meas["distance_m"].unique())
    fit_h = [h for h in heights if any(abs(h - f) < 1e-6 for f in FIT_HEIGHTS_M)]
    held_h = [h for h in heights if h not in fit_h]
    n_pos, rep = (8, 3) if quick else (20, 5)
    grid = cfg.grid_m[::2] if quick else cfg.grid_m
    meas_fit = meas[meas["height_m"].isin(fit_h)]
    losses = []
    for r in grid:
        sim = simulated_cells(fit_h, distances, float(r), n_positions=n_pos, repeats=rep, seed=11)
        losses.append({"roughness_m": float(r), "fit_loss": fit_loss(sim, meas_fit),
                       "fit_failed_share": float(sim["failed_share"].mean())})
    best = min(losses, key=lambda x: (x["fit_loss"], x["roughness_m"]))["roughness_m"]
    # evaluation on every height, on seeds the fit never used
    before = simulated_cells(heights, distances, 0.0, n_positions=n_pos, repeats=rep, seed=23)
    after = simulated_cells(heights, distances, best, n_positions=n_pos, repeats=rep, seed=23)
    cells = meas.merge(before, on=["height_m", "distance_m"], suffixes=("", "_before")).merge(
        after, on=["height_m", "distance_m"], suffixes=("", "_after"))
    cells = cells.rename(columns={"n": "n_meas", "median_m": "median_meas_m", "outlier_share": "outlier_share_meas",
                                  "iqr_m": "iqr_meas_m", "failed_share": "failed_share_meas",
                                  "lost_share": "lost_share_meas"})
    rows = []
    for part, hs in (("fit", fit_h), ("held_out", held_h)):
        c = cells[cells["height_m"].isin(hs)]
        mm = meas[meas["height_m"].isin(hs)]
        rows.append({"part": part, "heights_m": [float(h) for h in hs], "cells": int(len(c)),
                     "failed_share_meas": float(c["failed_share_meas"].mean()),
                     "failed_share_before": float(c["failed_share_before"].mean()),
                     "failed_share_after": float(c["failed_share_after"].mean()),
                     "worst_cell_failed_before": float(c["failed_share_before"].max()),
                     "worst_cell_failed_after": float(c["failed_share_after"].max()),
                     "cells_failing_over_10pct_before": int((c["failed_share_before"] > 0.1).sum()),
                     "cells_failing_over_10pct_after": int((c["failed_share_after"] > 0.1).sum()),
                     # the range error per distance, never fitted: the median after a constant offset
                     # (an antenna delay the simulated chip does not share)
                     **_median_agreement(c),
                     "loss_before": fit_loss(before[before["height_m"].isin(hs)], mm),
                     "loss_after": fit_loss(after[after["height_m"].isin(hs)], mm),
                     })
    data = {"grid": losses, "fitted_roughness_m": best, "fit_heights_m": [float(h) for h in fit_h],
            "held_out_heights_m": [float(h) for h in held_h], "summary": rows,
            "cells": cells.to_dict(orient="records"),
            "settings": {"quick": quick, "positions_per_cell": n_pos, "repeats": rep, "outlier_m": OUTLIER_M,
                         "device": "dw1000", "environment": "outdoor_los"}}
    from ..extras import MissingExtraError

    try:
        data["figures"] = figure(data, out)
    except MissingExtraError as exc:  # matplotlib is the [plot] extra
        data["figures"], data["figures_skipped"] = [], str(exc)
    return Report("ground_hanyang", data, markdown(data))


def figure(rep: dict, out: Path) -> list[str]:
    """Per held-out height: failed share and median error vs distance, measured / smooth / rough ground."""
    from ..extras import require

    require("matplotlib", "the ground_hanyang figure")
    from matplotlib.figure import Figure

    c = pd.DataFrame(rep["cells"])
    hs = rep["held_out_heights_m"]
    fig = Figure(figsize=(3.0 * len(hs), 5.2), constrained_layout=True)
    axes = fig.subplots(2, len(hs), sharex=True, sharey="row", squeeze=False)
    for j, h in enumerate(hs):
        x = c[c["height_m"] == h].sort_values("distance_m")
        top, bot = axes[0, j], axes[1, j]
        top.plot(x["distance_m"], 100 * x["failed_share_before"], "C3.-", lw=1, label="smooth ground")
        top.plot(x["distance_m"], 100 * x["failed_share_after"], "C0.-", lw=1,
                 label=f"roughness {rep['fitted_roughness_m']:.2f} m")
        top.plot(x["distance_m"], 100 * x["failed_share_meas"], "k.", label="Hanyang")
        top.set_title(f"anchor {h:.3g} m (held out)", fontsize=9)
        off = rep["summary"][1]["median_offset_m"]
        bot.plot(x["distance_m"], x["median_meas_m"] - off, "k.", label="Hanyang - offset")
        bot.plot(x["distance_m"], x["median_m_after"], "C0-", lw=1, label="simulated (rough)")
        bot.set_xlabel("horizontal distance (m)")
    axes[0, 0].set_ylabel("ranges lost or > 0.5 m off (%)")
    axes[1, 0].set_ylabel("median error (m)")
    axes[1, 0].set_ylim(-0.3, 0.6)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    path = out / "figures" / "ground_hanyang.png"
    fig.savefig(path, dpi=110)
    return [str(path.relative_to(out))]


def _median_agreement(c: pd.DataFrame) -> dict:
    d = (c["median_meas_m"] - c["median_m_after"]).to_numpy(float)
    ok = np.isfinite(d)
    off = float(np.median(d[ok]))
    return {"median_offset_m": off, "median_residual_m": float(np.mean(np.abs(d[ok] - off))),
            "median_corr": float(np.corrcoef(c["median_meas_m"].to_numpy(float)[ok], c["median_m_after"].to_numpy(float)[ok])[0, 1])}


def summary(rep: dict) -> dict:
    return {"fitted_roughness_m": rep["fitted_roughness_m"], "summary": rep["summary"]}


def markdown(r: dict) -> str:
    L = ["# Ground roughness of the outdoor scene, fitted to Hanyang 2025 LOS (issue 19)", "",
         f"Fit heights {r['fit_heights_m']} m, held-out heights {r['held_out_heights_m']} m; "
         f"fitted rms ground height **{r['fitted_roughness_m']:.3f} m**.", "",
         "| roughness (m) | fit loss | simulated failed share (fit heights) |", "|---|---|---|"]
    L += [f"| {g['roughness_m']:.3f} | {g['fit_loss']:.3f} | {100 * g['fit_failed_share']:.2f} % |" for g in r["grid"]]
    L += ["", "| part | cells | measured failed | before (smooth ground) | after | worst cell before | worst cell after "
          "| cells > 10 % before | after | loss before | loss after |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    L += [f"| {s['part']} | {s['cells']} | {100 * s['failed_share_meas']:.2f} % | {100 * s['failed_share_before']:.2f} % "
          f"| {100 * s['failed_share_after']:.2f} % | {100 * s['worst_cell_failed_before']:.0f} % "
          f"| {100 * s['worst_cell_failed_after']:.0f} % | {s['cells_failing_over_10pct_before']} "
          f"| {s['cells_failing_over_10pct_after']} | {s['loss_before']:.3f} | {s['loss_after']:.3f} |"
          for s in r["summary"]]
    L += ["", "Range error per distance (never fitted): the measured median error per cell against the simulated "
          "one after the fit, less a constant offset (an antenna delay the simulated chip does not share):", "",
          "| part | offset (m) | mean abs residual (m) | correlation |", "|---|---|---|---|"]
    L += [f"| {s['part']} | {s['median_offset_m']:+.3f} | {s['median_residual_m']:.3f} | {s['median_corr']:.2f} |"
          for s in r["summary"]]
    L += ["", f"Failed: a range lost, or more than {r['settings']['outlier_m']} m from its (height, distance) cell's "
          "median. The loss is the mean over cells of the squared failed-share misfit, per 5 %.", ""]
    return "\n".join(L)
