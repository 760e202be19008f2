"""How separable are the generator's LOS and NLOS CIRs at all?  The supervised ceiling.

P4 reports a self-trained random forest with NLOS > 90 % and LOS > 95 % accuracy on
its measured 3db database.  On our synthetic TABLE I database the self-trained RF
stays near 70 % balanced on a held-out scene (docs/p4_results.md).  This experiment
separates the two possible causes: the self-labels, or the CIRs themselves.  It
trains the same random forest on the *true* labels (grouped 4-fold CV over
recordings, so no channel draw is on both sides) and reports its accuracy per
condition, for the shipped obstacle materials and for variants of the concrete
wall in which the direct path is attenuated more than the multipath (as P4's
database paper describes its walls and pillars: they "sharply attenuate the
direct path", and the signal still arrives through reflections; seed 003 line 1854).

Each variant's concrete range-error statistics are reported beside thesis Table 3.3
(3db 0.46 / 0.14 / 0.19 m, DW1000 0.44 / 0.07 / 0.14 m mean / std / IQR), which is
what the shipped materials were calibrated to: a variant that separates better but
leaves that table is not a more faithful generator.

Writes ``OUT/report.json`` (key ``supervised_ceiling``: one row per device and variant) and
``OUT/report.md`` (the same as a table); prints ``{"supervised_ceiling": [...]}`` as the old
script did.  The old script's ``--out FILE.json`` (optional) is now ``--out DIR`` (required);
``--quick`` (new): 300 measurements per condition instead of 1500.

Usage::

    uwbml run p4_cir_ceiling --out DIR [--quick] [--config FILE]
    python experiments/p4_cir_ceiling.py --out DIR [--quick] [--devices 3db dw1000] [--n 1500]
"""

from __future__ import annotations

import copy
import sys
import tempfile
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..evaluation.report import Report

__all__ = ["TABLE_3_3_CONCRETE", "VARIANTS", "Config", "ceiling", "markdown", "run", "summary"]

#: thesis Table 3.3, NLOS with concrete wall: (mean, std, IQR) m
TABLE_3_3_CONCRETE = {"3db": (0.46, 0.14, 0.19), "dw1000": (0.44, 0.07, 0.14)}

#: (label, direct-path attenuation dB, multipath attenuation dB); None = shipped value
VARIANTS = [("shipped", None, None), ("direct +15 dB", 15.0, 0.0), ("direct +25 dB", 25.0, 0.0)]

N_FULL, N_QUICK = 1500, 300


class Config(BaseModel):
    """Settings of the supervised-ceiling run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    devices: tuple[Literal["3db", "dw1000"], ...] = Field(
        ("3db", "dw1000"), min_length=1, description="simulated chips (those of thesis Table 3.3)")
    n: int | None = Field(None, ge=1, description=f"measurements per condition (default {N_FULL}; quick {N_QUICK})")


def _materials_file(tmp: Path, label: str, direct_db, multipath_db) -> str | None:
    import yaml

    from ..paths import config_dir

    if direct_db is None:
        return None
    mats = yaml.safe_load((config_dir("obstacles") / "materials.yaml").read_text())
    c = copy.deepcopy(mats)["materials"]["concrete"]
    c["direct_attenuation_db"]["mean"] = direct_db
    c["multipath_attenuation_db"]["mean"] = multipath_db
    mats["materials"]["concrete"] = c
    path = tmp / f"materials_{label.replace(' ', '_').replace('+', '')}.yaml"
    path.write_text(yaml.safe_dump(mats))
    return str(path)


def ceiling(device: str, n: int, materials_file: str | None, seed: int = 3) -> dict:
    """Supervised RF accuracy per condition and the concrete range-error statistics of one database."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.model_selection import GroupKFold, cross_val_predict

    from ..channel.link import ChannelConfig
    from ..evaluation.p4_data import synthetic_database

    channel = ChannelConfig(materials_file=materials_file) if materials_file else None
    db = synthetic_database(device, n_per_condition=n, seed=seed, channel=channel)
    los = db.condition == "los"
    err = db.error_m - np.median(db.error_m[los])  # P4's calibration: LOS median removed
    e = err[db.condition == "concrete"]
    q25, q75 = np.percentile(e, [25, 75])
    # NLOS is two thirds of the database (two obstacles): weigh the classes equally, as the
    # balanced accuracy that P4 reports does
    rf = RandomForestClassifier(n_estimators=200, min_samples_leaf=2, class_weight="balanced", n_jobs=1, random_state=0)
    pred = cross_val_predict(rf, db.features, db.nlos, cv=GroupKFold(4), groups=db.group)
    acc = {c: float(np.mean(pred[db.condition == c] == db.nlos[db.condition == c])) for c in np.unique(db.condition)}
    acc_los = acc["los"]
    acc_nlos = float(np.mean(pred[db.nlos]))
    return {
        "device": device,
        "concrete_error_m": {"mean": float(e.mean()), "std": float(e.std()), "iqr": float(q75 - q25)},
        "table_3_3_concrete_m": dict(zip(("mean", "std", "iqr"), TABLE_3_3_CONCRETE[device], strict=True)),
        "acc_per_condition": acc,
        "acc_los": acc_los,
        "acc_nlos": acc_nlos,
        "acc_balanced": 0.5 * (acc_los + acc_nlos),
        "n": len(db),
    }


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """Every device x variant; one line per row on stderr as it goes."""
    n = cfg.n or (N_QUICK if quick else N_FULL)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for dev in cfg.devices:
            for label, direct, multi in VARIANTS:
                r = ceiling(dev, n, _materials_file(Path(tmp), label, direct, multi))
                r["variant"] = label
                rows.append(r)
                print(f"{dev:7s} {label:14s} concrete err mean {r['concrete_error_m']['mean']:.2f} std "
                      f"{r['concrete_error_m']['std']:.2f} | supervised RF LOS {r['acc_los']:.1%} NLOS {r['acc_nlos']:.1%} "
                      f"(concrete {r['acc_per_condition']['concrete']:.1%}, human {r['acc_per_condition']['human']:.1%})",
                      file=sys.stderr, flush=True)
    data = {"supervised_ceiling": rows, "n_per_condition": n}
    return Report("p4_cir_ceiling", data, markdown(data))


def markdown(rep: dict[str, Any]) -> str:
    L = ["# Supervised ceiling: random forest on the true LOS/NLOS labels (grouped 4-fold CV)", "",
         f"{rep['n_per_condition']} measurements per condition.  Concrete range error (LOS median removed) "
         "beside thesis Table 3.3; accuracies in %.", "",
         "| device | variant | concrete mean [m] | std [m] | IQR [m] | Table 3.3 mean / std / IQR [m] | "
         "LOS | NLOS | balanced | concrete | human |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rep["supervised_ceiling"]:
        e, t, a = r["concrete_error_m"], r["table_3_3_concrete_m"], r["acc_per_condition"]
        L.append(f"| {r['device']} | {r['variant']} | {e['mean']:.2f} | {e['std']:.2f} | {e['iqr']:.2f} | "
                 f"{t['mean']:.2f} / {t['std']:.2f} / {t['iqr']:.2f} | {100 * r['acc_los']:.1f} | "
                 f"{100 * r['acc_nlos']:.1f} | {100 * r['acc_balanced']:.1f} | {100 * a['concrete']:.1f} | "
                 f"{100 * a['human']:.1f} |")
    return "\n".join(L) + "\n"


def summary(rep: dict[str, Any]) -> dict[str, Any]:
    """What the script prints: the rows."""
    return {"supervised_ceiling": rep["supervised_ceiling"]}
