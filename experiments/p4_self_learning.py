"""P4 self-learning NLOS detection and mitigation, reproduced beside the paper (issue 4).

For each measurement database -- ``synthetic_3db`` and ``synthetic_dw1000`` (P4's TABLE I
campaign simulated through the chip) and ``kolakowski2018`` (real DW1000 CIR/range
pairs: LOS vs NLOS + NDP) -- runs :func:`uwbml.evaluation.p4.run_p4`: KDE bandwidth on a
labelled development scene, residual self-labelling (P4 TABLE II), the random forest
trained on the self-labels only (P4 Fig. 7), and the localization methods on a held-out
scene (P4 TABLE III) beside the position error bound.

Also compares our localization on the Hanyang 2025 dynamic runs with the dataset authors' LS
and ESKF outputs (``hanyang2025``: [{run, method, rmse_m, ...}],
:func:`uwbml.evaluation.hanyang_dynamic.hanyang_dynamic_comparison`).

Writes ``OUT/report.json`` (per database: ``labelling``, ``rf``, ``localization``) and
``OUT/report.md`` (the tables with P4's numbers in adjacent columns).

Usage::

    python experiments/p4_self_learning.py --out out/p4 [--quick] [--databases synthetic_3db,...]

``--quick`` (the test suite): 1 m tag grid, 400 simulated measurements per condition, a
smaller RF grid; under two minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from uwbml.evaluation.p4 import p4_markdown, run_p4
from uwbml.evaluation.p4_data import measured_database, synthetic_database

DATABASES = ("synthetic_3db", "synthetic_dw1000", "kolakowski2018")


def load_database(key: str, *, quick: bool, seed: int, root: str | None):
    if key.startswith("synthetic_"):
        return synthetic_database(key.split("_", 1)[1], n_per_condition=3000, quick=quick, seed=seed)
    if key == "kolakowski2018":
        from uwbml.io.importers import read_kolakowski2018
        from uwbml.paths import data_root

        base = data_root(root, required=False)
        if base is None or not (base / "kolakowski2018").is_dir():
            return None
        return measured_database(read_kolakowski2018(base / "kolakowski2018").frame, name="kolakowski2018")
    raise SystemExit(f"unknown database {key!r}; choose from {', '.join(DATABASES)}")


def markdown(rep: dict) -> str:
    L = ["# P4 self-learning NLOS detection and mitigation: ours | P4", "",
         f"Run {rep['runtime_s']} s{' (quick: coarse grid, small databases)' if rep['quick'] else ''}.  "
         "Localization on a held-out scene (other half of the database, fresh NLOS draws); "
         "the RF is trained on self-labels only.", ""]
    for key, r in rep["databases"].items():
        L.append(p4_markdown(key, r))
        L += [f"![{Path(f).stem}]({f})" for f in rep.get("figures", []) if Path(f).name.startswith(key)] + [""]
    rows = rep.get("hanyang2025")
    if rows:
        L += ["## Hanyang 2025 dynamic runs (4 real anchors, RTK truth) vs the authors' LS / ESKF", "",
              "3-D RMSE (`rmse_m`) and horizontal RMSE (`rmse_h_m`); `*_2d` methods solve in the horizontal plane "
              "for a 1.0 m tag height.  PEB: Cramer-Rao bound at the true positions.", "",
              "| run | method | RMSE (m) | horizontal RMSE (m) | mean (m) | P95 (m) | epochs | PEB (m) |",
              "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            L.append(f"| {r['run']} | {r['method']} | {r['rmse_m']:.3f} | {r.get('rmse_h_m', float('nan')):.3f} | "
                     f"{r.get('mean_m', float('nan')):.3f} | {r.get('p95_m', float('nan')):.3f} | {r.get('n_epochs', '')} | "
                     f"{r.get('peb_m') if r.get('peb_m') is None else round(r['peb_m'], 3)} |")
    elif "hanyang2025" in rep:
        L += ["## Hanyang 2025 dynamic runs", "", "Skipped: the data are not under the data root.", ""]
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--databases", default=",".join(DATABASES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--no-hanyang", action="store_true", help="skip the Hanyang 2025 dynamic comparison")
    args = ap.parse_args(argv)
    t0 = time.time()
    rep = {"quick": args.quick, "seed": args.seed, "databases": {}}
    for key in [k.strip() for k in args.databases.split(",") if k.strip()]:
        db = load_database(key, quick=args.quick, seed=args.seed, root=args.data_root)
        if db is None:
            rep["databases"][key] = {"skipped": f"{key} not under the data root"}
            continue
        rep["databases"][key] = run_p4(db, grid_spacing_m=1.0 if args.quick else 0.33, seed=args.seed, quick=args.quick)
    if not args.no_hanyang:
        from uwbml.evaluation.hanyang_dynamic import hanyang_dynamic_comparison

        rep["hanyang2025"] = hanyang_dynamic_comparison(args.data_root, quick=args.quick)
    rep["runtime_s"] = round(time.time() - t0, 1)
    args.out.mkdir(parents=True, exist_ok=True)
    # the machine-readable keys at the top level of each database section
    (args.out / "report.json").write_text(json.dumps({**rep, **rep["databases"]}, indent=2, default=float) + "\n")
    from uwbml.evaluation.p4 import p4_figures

    rep["figures"] = [f for key, r in rep["databases"].items() for f in p4_figures(key, r, args.out)]
    (args.out / "report.json").write_text(json.dumps({**rep, **rep["databases"]}, indent=2, default=float) + "\n")
    (args.out / "report.md").write_text(markdown(rep))
    print(json.dumps({"report": str(args.out / "report.json"), "runtime_s": rep["runtime_s"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
