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

Writes ``OUT/report.json`` (per database: ``labelling``, ``rf``, ``localization``, both under
``databases`` and at the top level), ``OUT/report.md`` (the tables with P4's numbers in
adjacent columns) and ``OUT/figures/<database>_*.png``.  The JSON is strict: a NaN is ``null``.

``--quick`` (the test suite): 1 m tag grid, 400 simulated measurements per condition, a
smaller RF grid; under two minutes.

Usage::

    uwbml run p4_self_learning --out DIR [--quick] [--config FILE]
    python experiments/p4_self_learning.py --out DIR [--quick] [--databases synthetic_3db,...] [--no-hanyang]
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..evaluation.report import Report

__all__ = ["DATABASES", "Config", "load_database", "markdown", "run"]

DATABASES = ("synthetic_3db", "synthetic_dw1000", "kolakowski2018")


class Config(BaseModel):
    """Settings of the P4 reproduction."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    databases: tuple[Literal["synthetic_3db", "synthetic_dw1000", "kolakowski2018"], ...] = Field(
        DATABASES, min_length=1,
        description="measurement databases, in order (names or one comma-separated list, as the old script took)")
    seed: int = Field(0, description="seed of the simulated databases, the scenes and the forests")
    data_root: str | None = Field(None, description="data root for kolakowski2018 and Hanyang 2025 "
                                                    "(default: UWBML_DATA or ../shared/datasets)")
    hanyang: bool = Field(True, description="run the Hanyang 2025 dynamic comparison (skipped when its data are absent)")
    scheduler: str | None = Field(None, description="run the anchor counts of each database on a dask cluster: 'local', "
                                                     "'local:N' or a scheduler address (uwbml[dask]; same report; "
                                                     "docs/scaling.md)")

    @field_validator("databases", mode="before")
    @classmethod
    def _comma_list(cls, v: Any) -> Any:
        if isinstance(v, str):
            v = [v]
        if isinstance(v, (list, tuple)):
            return tuple(k.strip() for x in v for k in (x.split(",") if isinstance(x, str) else [x])
                         if not isinstance(k, str) or k.strip())
        return v


def load_database(key: str, *, quick: bool, seed: int, root: str | None):
    """One database, or None for ``kolakowski2018`` when its data are not under the data root."""
    from ..errors import InvalidValueError
    from ..evaluation.p4_data import measured_database, synthetic_database

    if key.startswith("synthetic_"):
        return synthetic_database(key.split("_", 1)[1], n_per_condition=3000, quick=quick, seed=seed)
    if key == "kolakowski2018":
        from ..io.importers import read_kolakowski2018
        from ..paths import data_root

        base = data_root(root, required=False)
        if base is None or not (base / "kolakowski2018").is_dir():
            return None
        return measured_database(read_kolakowski2018(base / "kolakowski2018").frame, name="kolakowski2018")
    raise InvalidValueError(f"unknown database {key!r}; choose from {', '.join(DATABASES)}")


def markdown(rep: dict) -> str:
    from ..evaluation.p4 import p4_markdown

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


def run(cfg: Config, out: Path, quick: bool = False) -> Report:
    """Every database of ``cfg.databases``, then the Hanyang comparison; the figures are written here."""
    from ..distributed import executor
    from ..evaluation.p4 import p4_figures, run_p4
    from ..reporting import write_json

    t0 = time.time()
    rep: dict[str, Any] = {"quick": quick, "seed": cfg.seed, "databases": {}}
    with executor(cfg.scheduler) as ex:  # one cluster for every database
        for key in cfg.databases:
            db = load_database(key, quick=quick, seed=cfg.seed, root=cfg.data_root)
            if db is None:
                rep["databases"][key] = {"skipped": f"{key} not under the data root"}
                continue
            rep["databases"][key] = run_p4(db, grid_spacing_m=1.0 if quick else 0.33, seed=cfg.seed, quick=quick,
                                           scheduler=ex.client)
    if cfg.hanyang:
        from ..evaluation.hanyang_dynamic import hanyang_dynamic_comparison

        rep["hanyang2025"] = hanyang_dynamic_comparison(cfg.data_root, quick=quick)
    rep["runtime_s"] = round(time.time() - t0, 1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # the numbers are on disk before the figures are drawn; the registry rewrites the file with them
    # (the machine-readable keys at the top level of each database section)
    write_json(out / "report.json", {**rep, **rep["databases"]})
    rep["figures"] = [f for key, r in rep["databases"].items() for f in p4_figures(key, r, out)]
    return Report("p4_self_learning", {**rep, **rep["databases"]}, markdown(rep))
