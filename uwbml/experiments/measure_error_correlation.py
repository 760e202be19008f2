"""Measure how fast range errors decorrelate along a moving tag's path (Hanyang 2025 dynamic).

The AnchorSelection environment's empirical mode can correlate each link's range error
along the tag's path: ``error_correlation_m`` (decorrelation distance D) and
``error_white_share`` (w, the share of the error variance that is new every epoch).
This experiment measures both on the real moving-tag recordings with RTK ground truth
(:mod:`uwbml.evaluation.error_correlation`: normal scores per link, pairs binned by
path length, fit ``r(s) = (1 - w) exp(-s / D)``), per recording and pooled, and writes

* ``DIR/report.json`` (binned correlations, pair counts, fits; NaN as null),
  ``DIR/report.md``, ``DIR/figures/correlation.png`` and ``DIR/error_correlation.yaml``
  (the config that ``--write-config`` commits);
* with ``--write-config``, the median over recordings into
  ``configs/fitted/error_correlation.yaml``, which ``experiments/train_anchor_policy.py``
  reads (``--error-model fitted``, the default).

Without the recordings under the data root the run is skipped (``report.json``:
``skipped``).  ``--quick`` changes nothing (the measurement takes seconds).

Caveat (also in the config): the recordings are outdoor (a parking lot, ground
reflection, few scatterers); indoor multipath may decorrelate faster.

Usage::

    uwbml run measure_error_correlation --out DIR [--quick] [--config FILE]
    python experiments/measure_error_correlation.py --out out/error_correlation [--write-config] [--data-root DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

from ..errors import DataValidationError
from ..evaluation.error_correlation import measure_error_correlation
from ..evaluation.report import Report
from ..paths import config_dir, data_root

__all__ = ["CONFIG_NAME", "Config", "config_text", "figure", "markdown", "run", "summary"]

CONFIG_NAME = "error_correlation.yaml"


class Config(BaseModel):
    """Settings of the measurement (no quick setting: the run takes seconds)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(None, description="datasets folder (default: $UWBML_DATA or ../shared/datasets)")
    max_lag_s: float = Field(30.0, gt=0, description="pairs at most this far apart in time (s)")
    write_config: bool = Field(False, description=f"write configs/fitted/{CONFIG_NAME} (the committed config)")


def figure(rep: dict):
    """The binned correlations per recording and pooled, with the median fit."""
    from ..reporting import subplots

    fig, ax = subplots(figsize=(6.4, 4.0))
    s_fine = np.linspace(0, 10, 200)
    for name, b in rep["sessions"].items():
        ax.plot(b["centre_m"], b["correlation"], "o-", ms=3, lw=0.8, alpha=0.6, label=name.replace("dynamic/", ""))
    p = rep["pooled"]
    ax.plot(p["centre_m"], p["correlation"], "ks", ms=5, label="pooled")
    med = rep["median_session"]
    if med:
        ax.plot(s_fine, (1 - med["white_share"]) * np.exp(-s_fine / med["decorrelation_m"]), "k--",
                label=f"fit (median): D = {med['decorrelation_m']:.1f} m, w = {med['white_share']:.2f}")
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xlabel("path length between the two samples (m)")
    ax.set_ylabel("correlation of the error scores")
    ax.set_title("Hanyang 2025 dynamic: range-error correlation along the path")
    ax.legend(fontsize=6.5)
    fig.tight_layout()
    return fig


def config_text(rep: dict) -> str:
    """``configs/fitted/error_correlation.yaml`` from a measurement with a median fit."""
    med, pooled = rep["median_session"], rep["pooled"]["fit"]
    text = (
        "# Range-error correlation along a moving tag's path, measured by\n"
        "# `python experiments/measure_error_correlation.py --out out/error_correlation --write-config`\n"
        "# on Hanyang 2025 dynamic (6 outdoor runs, RTK ground truth, 4 anchors; DW1000-class radios):\n"
        "# r(s) = (1 - white_share) * exp(-s / decorrelation_m), s = path length between two epochs.\n"
        "# Median over the runs (the pooled fit is kept for reference). Outdoor data: indoor multipath may\n"
        "# decorrelate faster. Read by experiments/train_anchor_policy.py (--error-model fitted).\n"
    )
    body = {"source": "hanyang2025 Dynamic_measurements", "decorrelation_m": round(med["decorrelation_m"], 3),
            "white_share": round(med["white_share"], 3), "n_sessions": med["n_sessions"],
            "pooled": {"decorrelation_m": round(pooled["decorrelation_m"], 3),
                       "white_share": round(pooled["white_share"], 3)},
            "sessions": {k: {"decorrelation_m": round(v["fit"]["decorrelation_m"], 3),
                             "white_share": round(v["fit"]["white_share"], 3)}
                         for k, v in rep["sessions"].items() if "decorrelation_m" in v["fit"]}}
    return text + yaml.safe_dump(body, sort_keys=False)


def markdown(rep: dict) -> str:
    """The fits per recording, pooled and the median."""
    L = ["# Range-error correlation along the path (Hanyang 2025 dynamic)", ""]
    if "skipped" in rep:
        return "\n".join(L + [f"Skipped: {rep['skipped']}."]) + "\n"

    def cell(fit, key, fmt):
        v = (fit or {}).get(key)
        return "-" if v is None else format(v, fmt)

    L += ["`r(s) = (1 - w) exp(-s / D)`, s the path length between two samples of one link.", "",
          "| recording | D (m) | w |", "|---|---|---|"]
    for name, v in rep["sessions"].items():
        L.append(f"| {name} | {cell(v['fit'], 'decorrelation_m', '.2f')} | {cell(v['fit'], 'white_share', '.3f')} |")
    L.append(f"| pooled | {cell(rep['pooled']['fit'], 'decorrelation_m', '.2f')} | {cell(rep['pooled']['fit'], 'white_share', '.3f')} |")
    med = rep["median_session"]
    L.append(f"| median of the recordings | {cell(med, 'decorrelation_m', '.2f')} | {cell(med, 'white_share', '.3f')} |")
    if rep.get("config_written"):
        L += ["", f"Wrote `{rep['config_written']}`."]
    return "\n".join(L) + "\n"


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - no quick setting
    """Measure D and w per recording and pooled; write the config into ``out`` (and configs/ when asked)."""
    root = data_root(cfg.data_root, required=False)
    if root is None or not (Path(root) / "hanyang2025" / "Dynamic_measurements").is_dir():
        reason = (f"no Hanyang 2025 dynamic recordings under the data root ({root}); "
                  "set UWBML_DATA or --data-root")
        print(f"skipped: {reason}", file=sys.stderr)
        data = {"skipped": reason}
        return Report("measure_error_correlation", data, markdown(data))
    from ..io.importers.hanyang2025 import read_hanyang2025_dynamic

    frame = read_hanyang2025_dynamic(Path(root) / "hanyang2025").frame
    rep = measure_error_correlation(frame, max_lag_s=cfg.max_lag_s)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if rep["median_session"] is not None:
        (out / CONFIG_NAME).write_text(config_text(rep))
    if cfg.write_config:
        if rep["median_session"] is None:
            Report("measure_error_correlation", rep, markdown(rep), {"correlation": figure(rep)}).write(out)
            raise DataValidationError(f"no recording could be fitted; {CONFIG_NAME} not written (report in {out})")
        path = config_dir("fitted") / CONFIG_NAME
        path.write_text(config_text(rep))
        print(f"wrote {path}", file=sys.stderr)
        rep = {**rep, "config_written": str(path)}
    return Report("measure_error_correlation", rep, markdown(rep), {"correlation": figure(rep)})


def summary(rep: dict) -> dict:
    """What the old script printed: the median, pooled and per-recording fits."""
    if "skipped" in rep:
        return {"skipped": rep["skipped"]}
    return {"median_session": rep["median_session"], "pooled": rep["pooled"]["fit"],
            "sessions": {k: v["fit"] for k, v in rep["sessions"].items()}}
