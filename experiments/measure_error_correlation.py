"""Measure how fast range errors decorrelate along a moving tag's path (Hanyang 2025 dynamic).

The AnchorSelection environment's empirical mode can correlate each link's range error
along the tag's path: ``error_correlation_m`` (decorrelation distance D) and
``error_white_share`` (w, the share of the error variance that is new every epoch).
This script measures both on the real moving-tag recordings with RTK ground truth
(:mod:`uwbml.evaluation.error_correlation`: normal scores per link, pairs binned by
path length, fit ``r(s) = (1 - w) exp(-s / D)``), per recording and pooled, and writes

* ``OUT/report.json`` (binned correlations, pair counts, fits), ``OUT/fig_correlation.png``;
* with ``--write-config``, the median over recordings into
  ``configs/fitted/error_correlation.yaml``, which ``experiments/train_anchor_policy.py``
  reads (``--error-model fitted``, the default).

Caveat (also in the config): the recordings are outdoor (a parking lot, ground
reflection, few scatterers); indoor multipath may decorrelate faster.

Usage::

    python experiments/measure_error_correlation.py --out out/error_correlation [--write-config] [--data-root DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from uwbml.evaluation.error_correlation import measure_error_correlation
from uwbml.paths import config_dir, data_root

CONFIG_NAME = "error_correlation.yaml"


def _figure(rep: dict, path: Path) -> None:
    from uwbml.reporting import subplots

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
    fig.savefig(path, dpi=130)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--data-root", default=None, help="datasets folder (default: $UWBML_DATA or ../shared/datasets)")
    ap.add_argument("--max-lag-s", type=float, default=30.0, help="pairs at most this far apart in time (s)")
    ap.add_argument("--write-config", action="store_true", help=f"write configs/fitted/{CONFIG_NAME}")
    args = ap.parse_args(argv)

    root = data_root(args.data_root, required=False)
    if root is None or not (Path(root) / "hanyang2025" / "Dynamic_measurements").is_dir():
        print(f"skipped: no Hanyang 2025 dynamic recordings under the data root ({root}); "
              "set UWBML_DATA or --data-root", file=sys.stderr)
        return 0
    from uwbml.io.importers.hanyang2025 import read_hanyang2025_dynamic

    frame = read_hanyang2025_dynamic(Path(root) / "hanyang2025").frame
    rep = measure_error_correlation(frame, max_lag_s=args.max_lag_s)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(rep, indent=1))
    _figure(rep, out / "fig_correlation.png")
    med, pooled = rep["median_session"], rep["pooled"]["fit"]
    print(json.dumps({"median_session": med, "pooled": pooled,
                      "sessions": {k: v["fit"] for k, v in rep["sessions"].items()}}, indent=1))
    if args.write_config:
        if med is None:
            print("no recording could be fitted; config not written", file=sys.stderr)
            return 1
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
        path = config_dir("fitted") / CONFIG_NAME
        path.write_text(text + yaml.safe_dump(body, sort_keys=False))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
