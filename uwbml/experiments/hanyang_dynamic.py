"""Position accuracy on the Hanyang 2025 dynamic runs: our localisation beside the authors' LS and ESKF.

Runs :func:`uwbml.evaluation.hanyang_dynamic.hanyang_dynamic_comparison` (epochs from the
four anchors' ranges, the :mod:`uwbml.localization` engine and the NLOS baselines, every
method scored against the RTK truth; the choices are in that module's docstring) and
writes ``DIR/report.json`` (``rows``: one per run and method, the function's keys; NaN as
null) and ``DIR/report.md`` (the rows as a table).  Without the dataset the rows are empty
(a warning says where it was sought).

This replaces the library's manual report (``python -m uwbml.evaluation.hanyang_dynamic
[--quick] [--json]``): the rows it printed are the table of report.md, the JSON it printed
with ``--json`` is ``rows`` of report.json.

Usage::

    uwbml run hanyang_dynamic --out DIR [--quick] [--config FILE]
    python experiments/hanyang_dynamic.py --out DIR [--quick] [--data-root DIR]

``--quick``: only the first ``QUICK_SECONDS`` (30 s) of each run.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.hanyang_dynamic import NLOS_POWER_THRESHOLD_DB, hanyang_dynamic_comparison
from ..evaluation.report import Report

__all__ = ["Config", "markdown", "run", "summary"]


class Config(BaseModel):
    """Settings of the comparison (quick: the first 30 s of each run)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data_root: str | None = Field(
        None, description="data root or the hanyang2025 folder itself (default: $UWBML_DATA or ../shared/datasets)")
    max_dt_s: float = Field(0.05, gt=0, description="epoch formation tolerance, seconds (see form_epochs)")
    threshold_db: float = Field(NLOS_POWER_THRESHOLD_DB,
                                description="NLOS flag: total minus first-path power above this, dB")
    tag_height_m: float = Field(1.0, description="assumed tag height of the *_2d methods, metres")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """One row per (run, method): ours and the authors' LS / ESKF."""
    rows = hanyang_dynamic_comparison(cfg.data_root, quick=quick, max_dt_s=cfg.max_dt_s,
                                      threshold_db=cfg.threshold_db, tag_height_m=cfg.tag_height_m)
    data = {"rows": rows}
    return Report("hanyang_dynamic", data, markdown(data))


def markdown(rep: dict) -> str:
    """The rows as the manual report printed them (metres)."""
    L = ["# Hanyang 2025 dynamic: position error, ours and the authors' LS / ESKF", "",
         "Errors in metres (`rmse` in `dims` dimensions, `rmse h` horizontal); `peb`: mean position error bound.", ""]
    if not rep["rows"]:
        return "\n".join(L + ["No rows: the hanyang2025 dynamic runs were not found under the data root."]) + "\n"

    def f(v):
        return "nan" if v is None else f"{v:.3f}"

    L += ["| run | method | dims | rmse | rmse h | p95 | epochs | failed | peb |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rep["rows"]:
        L.append(f"| {r['run']} | {r['method']} | {r['dims']} | {f(r['rmse_m'])} | {f(r['rmse_h_m'])} | "
                 f"{f(r['p95_m'])} | {r['n_epochs']} | {r['n_failed']} | {f(r['peb_m'])} |")
    return "\n".join(L) + "\n"


def summary(rep: dict) -> dict:
    """RMSE per run and method (metres)."""
    out: dict = {}
    for r in rep["rows"]:
        out.setdefault(r["run"], {})[r["method"]] = r["rmse_m"]
    return {"rmse_m": out}
