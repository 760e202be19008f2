"""Fit, once, the simulator parameters that the seeds do not measure directly (thesis Table 3.3).

Targets: thesis Table 3.3 (P2; 6.5 GHz, distances 1-10 m, tripods ~1 m high, a
large office): mean / std / IQR of the ranging error of DW1000 and 3db in LOS
and NLOS with drywall, concrete and a human body.

What is fitted, stage by stage (each stage a Nelder-Mead on a fixed-seed, hence
deterministic, objective):

0. ``p3_cir``: the K-factor at 1 m of the office environment, from P3 Table 3
   (significant peaks, first-to-last peak delay, MED, RMS delay spread of DW3000,
   3db and TDSR CIRs on a P3-style mixed campaign).
1. ``los``: the processing gain (hence the CIR SNR) of each device.

Errors are compared after P2's linear calibration (P2 appendix A, eqs. (16)-(17):
a per-device linear fit of measured vs true distance on LOS data at 2, 5 and
10 m, applied to every condition), because that is how Table 3.3 was measured.

2. ``drywall``, ``concrete``: excess delay and attenuation of the slab.
3. ``human``: direct-path attenuation, the span of blocked early multipath, the
   creeping-wave (diffraction) delay, spread and gain, the DW1000 processing gain and
   the 3db detection threshold (only NLOS constrains those two).

Writes ``DIR/report.json`` (``stages``: the fit record of every stage, the last run of a
repeated stage; ``history``: every stage in the order run; ``written``: the config files
written) and ``DIR/report.md``.  The configs are written only when asked: ``--no-dry-run``
(``dry_run: false``) writes the fitted values into ``configs/`` (devices, environments,
materials; the package's or ``$UWBML_CONFIG``'s) and the fit record into
``configs/calibration/table33_fit.json``, after every stage, so a long fit keeps what it
has.  Flags: ``--dry-run`` keeps its meaning (fit without writing) but is now the default:
the old script wrote the configs unless told ``--dry-run``, the registered run writes them
only with ``--no-dry-run``.  ``--stages`` takes the old comma-separated list
(``--stages los,human``) or the names as separate values (``--stages los human``).
Tests never re-fit: they check the frozen configs against Table 3.3.

Usage::

    uwbml run calibrate_obstacles --out DIR [--quick] [--config FILE]
    python experiments/calibrate_obstacles.py --out DIR [--quick] [--stages los,human] [--no-dry-run]

``--quick``: 8 instead of 24 positions, 3 instead of 5 repeats, 40 instead of 120
Nelder-Mead iterations (a smoke run).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator
from scipy.optimize import minimize

from ..channel.obstacles import Material, load_materials
from ..devices import get_device
from ..errors import ConfigError
from ..evaluation.campaigns import error_stats, p2_errors, p3_cir_stats
from ..evaluation.reference import P3_TABLE_3
from ..evaluation.report import Report
from ..paths import config_dir

__all__ = ["DEVICES", "DEVICE_BOUNDS", "EVAL_SEED", "MATERIAL_STAGES", "NEUTRAL_START", "PRIOR_NTM", "SPREAD_ONLY",
           "STAGES", "TABLE_3_3", "Config", "Fit", "evaluate", "in_bands", "loss", "markdown", "parameters", "run",
           "summary", "write_back"]

#: thesis Table 3.3: (mean, std, IQR) in metres
TABLE_3_3 = {
    "dw1000": {"los": (0.00, 0.05, 0.07), "drywall": (-0.01, 0.09, 0.10), "concrete": (0.44, 0.07, 0.14), "human": (0.60, 0.26, 0.46)},
    "3db": {"los": (0.02, 0.07, 0.09), "drywall": (-0.04, 0.08, 0.12), "concrete": (0.46, 0.14, 0.19), "human": (0.55, 0.32, 0.29)},
}
DEVICES = ("dw1000", "3db")

#: lower bounds of device parameters fitted in NLOS stages.  A processing gain under ~41 dB
#: leaves a DW1000 link through concrete at 10 m within a few dB of the detection threshold,
#: and the detector then jumps metres late now and then, which Table 3.3 (concrete std 0.07 m)
#: rules out.
DEVICE_BOUNDS = {"link.processing_gain_db": 41.0}

#: material stages: fitted keys (``dev:<id>:<section>.<field>`` for device parameters) and the
#: initial simplex steps
MATERIAL_STAGES = {
    # slab: excess delay (mean, spread) and the attenuation of the direct path and of the
    # multipath crossing the same slab
    "drywall": (["excess_delay_m.mean", "excess_delay_m.std", "direct_attenuation_db.mean", "multipath_attenuation_db.mean"], [0.03, 0.03, 2.0, 2.0]),
    "concrete": (["excess_delay_m.mean", "excess_delay_m.std", "direct_attenuation_db.mean", "multipath_attenuation_db.mean"], [0.05, 0.03, 3.0, 3.0]),
    # body: blocked direct path, blocked early multipath, creeping wave; the DW1000 SNR and
    # the 3db threshold are fitted here too, because only NLOS constrains them (in LOS the
    # leading-edge ripple, not the noise, sets the spread)
    "human": (["direct_attenuation_db.mean", "early_block_ns", "diffraction.relative_gain_db.mean", "diffraction.excess_delay_m.mean",
               "diffraction.excess_delay_m.std", "dev:dw1000:link.processing_gain_db", "dev:3db:toa.noise_threshold_multiple"],
              [5.0, 1.0, 3.0, 0.15, 0.1, 4.0, 5.0]),
}
STAGES = ("p3_cir", "los", "drywall", "concrete", "human")
Stage = Literal["p3_cir", "los", "drywall", "concrete", "human"]


def loss(stats, ref, use_mean: bool = True) -> float:
    """Squared misfit of (mean, std, IQR), plus hinge terms that keep the fit inside the
    acceptance bands of issue 2 (mean within 0.05 m, std within a factor 1.5) with a margin
    (0.04 m, factor 1.4) wherever the model can reach them."""
    m, s, q = stats
    mr, sr, qr = ref
    s, q = max(s, 1e-4), max(q, 1e-4)
    # 1.5 cm on the mean and 15 % on the spreads weigh the same
    base = (np.log(s / sr) / 0.15) ** 2 + 0.5 * (np.log(q / qr) / 0.2) ** 2
    hinge = (max(0.0, abs(np.log(s / sr)) - np.log(1.4)) / 0.02) ** 2
    if use_mean:
        base += ((m - mr) / 0.015) ** 2
        hinge += (max(0.0, abs(m - mr) - 0.04) / 0.005) ** 2
    return base + hinge


#: the ``neutral`` start of a held-out fit (``start: neutral``): round values of every fitted key, chosen
#: before any fit and not read from Table 3.3 or from the fitted configs (a slab delays a few
#: centimetres and takes a few dB; a body takes tens of dB and its creeping wave comes tens of
#: centimetres late; both chips start at the same processing gain)
NEUTRAL_START = {
    "drywall": {"excess_delay_m.mean": 0.1, "excess_delay_m.std": 0.05, "direct_attenuation_db.mean": 3.0,
                "multipath_attenuation_db.mean": 3.0},
    "concrete": {"excess_delay_m.mean": 0.1, "excess_delay_m.std": 0.05, "direct_attenuation_db.mean": 3.0,
                 "multipath_attenuation_db.mean": 3.0},
    "human": {"direct_attenuation_db.mean": 20.0, "early_block_ns": 1.0, "diffraction.relative_gain_db.mean": -6.0,
              "diffraction.excess_delay_m.mean": 0.3, "diffraction.excess_delay_m.std": 0.2},
    "devices": {"link.processing_gain_db": 45.0},
}
#: the 3db's detection threshold where no 3db NLOS row is fitted: the DW1000 user manual's
#: recommended NTM (sec. 2.5.5.4; the 3db's own detector is not published)
PRIOR_NTM = 13.0
#: the acceptance bands of issue 2: mean within 0.05 m, std within a factor 1.5
MEAN_BAND_M, STD_FACTOR = 0.05, 1.5


def in_bands(stats, ref) -> dict:
    """Whether simulated (mean, std, IQR) lie in the acceptance bands around Table 3.3's."""
    m, sd, _ = stats
    mr, sr, _ = ref
    return {"mean_ok": bool(abs(m - mr) <= MEAN_BAND_M), "std_ok": bool(sr / STD_FACTOR <= sd <= sr * STD_FACTOR)}


#: conditions whose mean the model cannot reach (see docs/simulator.md): fit the spread only.
#: Behind drywall the thesis measured slightly *negative* errors, which no mechanism of the
#: model produces; chasing that mean would only shrink the spread the slab adds.
SPREAD_ONLY = {"drywall"}


def _with(mat: Material, **upd) -> Material:
    data = mat.model_dump()
    for key, val in upd.items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = val
    return Material.model_validate(data)


class Fit:
    """The fit's state: the current materials, devices and office K-factor, and the record."""

    def __init__(self, quick: bool, fit_devices=DEVICES, start: str = "configs", p3_fit_devices=None):
        self.n_positions = 8 if quick else 24
        self.repeats = 3 if quick else 5
        self.maxiter = 40 if quick else 120
        #: the devices whose NLOS rows of Table 3.3 the material stages fit (LOS fits every device's gain)
        self.fit_devices = tuple(fit_devices)
        #: the devices of P3 Table 3 the K-factor stage fits (the others are held out)
        self.p3_fit_devices = tuple(p3_fit_devices) if p3_fit_devices else tuple(P3_TABLE_3)
        self.start = start
        self.materials = dict(load_materials())
        base = {d: get_device(d) for d in DEVICES}
        self.devices = dict(base)
        if start == "neutral":  # nothing fitted to Table 3.3 survives in the start
            for name, vals in NEUTRAL_START.items():
                if name in self.materials:
                    self.materials[name] = _with(self.materials[name], **vals)
            for d in DEVICES:
                self.devices[d] = _dev(self.devices[d], gain=NEUTRAL_START["devices"]["link.processing_gain_db"])
            if "3db" not in self.fit_devices:
                dev = self.devices["3db"]
                self.devices["3db"] = dev.model_copy(update={"toa": dev.toa.model_copy(
                    update={"noise_threshold_multiple": PRIOR_NTM})})
        env = yaml.safe_load((config_dir("channel") / "environments.yaml").read_text())
        self.k0_db = float(env["office_los"]["k0_db"])
        self.record: dict = {"stages": {}}

    def stats(self, condition: str, materials=None, devices=None, k0=None) -> dict:
        # the human-body case is the widest (std ~0.3 m): 2.5x more positions keep the
        # standard error of its mean near 1 cm, so the fit does not chase one seed's noise
        n_pos = self.n_positions * (5 if condition == "human" else 2) // 2
        out = {}
        for i, d in enumerate(DEVICES):
            dev = (devices or self.devices)[d]
            e = p2_errors(
                dev, condition, materials=materials or self.materials, k0_db=self.k0_db if k0 is None else k0,
                n_positions=n_pos, repeats=self.repeats, seed=1000 + i,
            )
            out[d] = error_stats(e)
        return out

    def objective(self, condition: str, **kw) -> float:
        st = self.stats(condition, **kw)
        devs = DEVICES if condition == "los" else self.fit_devices
        return sum(loss(st[d], TABLE_3_3[d][condition], use_mean=condition not in SPREAD_ONLY) for d in devs)

    def stage_p3_cir(self):
        """K-factor of the office environment from P3 Table 3 (CIR statistics of DW3000, 3db,
        TDSR on the P3-mixed campaign): the diffuse-to-direct energy ratio is what sets the
        number of significant peaks and the first-to-last peak delay, while LOS ranging
        statistics hardly depend on it."""
        from scipy.optimize import minimize_scalar

        keys = ("n_peaks", "first_last_ns", "med_ns", "rms_ns")
        devs = {d: get_device(d) for d in P3_TABLE_3}
        devs.update({d: self.devices[d] for d in DEVICES if d in devs})

        def f(k0):
            tot = 0.0
            for i, (d, ref) in enumerate(P3_TABLE_3.items()):
                if d not in self.p3_fit_devices:
                    continue
                st = p3_cir_stats(devs[d], seed=2000 + i, n_positions=self.n_positions // 2, materials=self.materials, k0_db=float(k0))
                tot += sum((np.log(max(st[k], 1e-3) / ref[k]) / 0.3) ** 2 for k in keys)
            return tot

        res = minimize_scalar(f, bounds=(-6.0, 12.0), method="bounded", options={"xatol": 0.2, "maxiter": 25})
        self.k0_db = float(res.x)
        stats = {d: p3_cir_stats(devs[d], seed=2000 + i, n_positions=self.n_positions // 2, materials=self.materials, k0_db=self.k0_db)
                 for i, d in enumerate(P3_TABLE_3)}
        self.record["stages"]["p3_cir"] = {"keys": ["office_los.k0_db"], "x": [self.k0_db], "loss": float(res.fun), "stats": stats,
                                           "fit_devices": list(self.p3_fit_devices)}

    def stage_los(self):
        def unpack(x):
            g_dw, g3 = x
            devs = {
                "dw1000": _dev(self.devices["dw1000"], gain=g_dw),
                "3db": _dev(self.devices["3db"], gain=g3),
            }
            return self.k0_db, devs

        def f(x):
            k0, devs = unpack(x)
            return self.objective("los", devices=devs, k0=k0)

        x0 = [self.devices["dw1000"].link.processing_gain_db, self.devices["3db"].link.processing_gain_db]
        res = minimize(f, x0, method="Nelder-Mead", options={"maxiter": self.maxiter, "xatol": 0.1, "fatol": 0.05, "initial_simplex": _simplex(x0, [4, 6])})
        self.k0_db, self.devices = unpack(res.x)
        self.record["stages"]["los"] = {
            "keys": ["dev:dw1000:link.processing_gain_db", "dev:3db:link.processing_gain_db"],
            "x": res.x.tolist(), "loss": float(res.fun), "stats": self.stats("los"),
        }

    def stage_material(self, name: str, keys: list[str], steps: list[float]):
        """Fit material ``name``; keys ``dev:<id>:<section>.<field>`` fit device parameters too."""
        mat0 = self.materials[name]
        # a device parameter is fitted only where that device's NLOS rows are
        kept = [(k, st) for k, st in zip(keys, steps, strict=True)
                if not k.startswith("dev:") or k.split(":")[1] in self.fit_devices]
        keys, steps = [k for k, _ in kept], [st for _, st in kept]
        mkeys = [k for k in keys if not k.startswith("dev:")]
        dkeys = [k for k in keys if k.startswith("dev:")]

        def build(x):
            vals = dict(zip(keys, (float(v) for v in x), strict=True))
            # every fitted quantity is a non-negative physical size, except a diffracted
            # path's gain, which must stay under the unobstructed direct path (<= -3 dB)
            upd = {k: (min(vals[k], -3.0) if "gain" in k else max(vals[k], 0.0)) for k in mkeys}
            devs = dict(self.devices)
            for k in dkeys:
                _, dev_id, path = k.split(":")
                section, field = path.split(".")
                dev = devs[dev_id]
                v = max(vals[k], DEVICE_BOUNDS.get(path, 0.0))
                devs[dev_id] = dev.model_copy(update={section: getattr(dev, section).model_copy(update={field: v})})
            return _with(mat0, **upd), devs

        def f(x):
            mats = dict(self.materials)
            mats[name], devs = build(x)
            return self.objective(name, materials=mats, devices=devs)

        x0 = [_get(mat0, k) for k in mkeys] + [_get_dev(self.devices, k) for k in dkeys]
        keys = mkeys + dkeys
        res = minimize(f, x0, method="Nelder-Mead", options={"maxiter": self.maxiter, "xatol": 0.01, "fatol": 0.05, "initial_simplex": _simplex(x0, steps)})
        self.materials[name], self.devices = build(res.x)
        fitted = [_get(self.materials[name], k) for k in mkeys] + [_get_dev(self.devices, k) for k in dkeys]
        self.record["stages"][name] = {"keys": keys, "x": fitted, "loss": float(res.fun), "stats": self.stats(name)}


def _get_dev(devices, key: str) -> float:
    _, dev_id, path = key.split(":")
    section, field = path.split(".")
    return float(getattr(getattr(devices[dev_id], section), field))


def _get(mat: Material, key: str) -> float:
    node = mat.model_dump()
    for p in key.split("."):
        node = node[p]
    return float(node)


def _simplex(x0, steps):
    x0 = np.asarray(x0, dtype=float)
    pts = [x0]
    for i, s in enumerate(steps):
        p = x0.copy()
        p[i] += s
        pts.append(p)
    return np.array(pts)


def _dev(dev, *, snr=None, gain=None):
    upd = {}
    if snr is not None:
        upd["toa"] = dev.toa.model_copy(update={"calibration_snr_db": float(snr)})
    if gain is not None:
        upd["link"] = dev.link.model_copy(update={"processing_gain_db": float(gain)})
    return dev.model_copy(update=upd)


def _set_scalar(path: Path, key: str, value: float) -> None:
    text = path.read_text()
    new, k = re.subn(rf"(^\s*{key}:\s*)[-0-9.eE+]+", lambda m: f"{m.group(1)}{value:.2f}", text, count=1, flags=re.M)
    if k != 1:
        raise ConfigError(f"{key} not found in {path}; the device file must set it as a plain number")
    path.write_text(new)


def write_back(fit: Fit) -> list[str]:
    """Write the fitted values into ``configs/`` and merge the fit record into
    ``configs/calibration/table33_fit.json``; returns the files written."""
    cdir = config_dir()
    written = []
    for d in DEVICES:
        dev = fit.devices[d]
        _set_scalar(cdir / "devices" / f"{d}.yaml", "processing_gain_db", dev.link.processing_gain_db)
        _set_scalar(cdir / "devices" / f"{d}.yaml", "noise_threshold_multiple", dev.toa.noise_threshold_multiple)
        written.append(str(cdir / "devices" / f"{d}.yaml"))
    envp = cdir / "channel" / "environments.yaml"
    text = envp.read_text()
    text, k = re.subn(r"(office_los:\s*\{sv: office_los,\s*k0_db: )[-0-9.]+", lambda m: f"{m.group(1)}{fit.k0_db:.2f}", text)
    if k != 1:
        raise ConfigError(f"office_los k0_db not found in {envp}; expected `office_los: {{sv: office_los, k0_db: <number>, ...}}`")
    envp.write_text(text)
    written.append(str(envp))
    mpath = cdir / "obstacles" / "materials.yaml"
    header = "".join(line for line in mpath.read_text().splitlines(keepends=True) if line.startswith("#"))
    out = {"materials": {}}
    for name, mat in fit.materials.items():
        if name == "los":
            continue
        out["materials"][name] = mat.model_dump(exclude_defaults=True, mode="json")
    mpath.write_text(header + yaml.safe_dump(out, sort_keys=False, default_flow_style=None, width=110))
    written.append(str(mpath))
    rec = cdir / "calibration" / "table33_fit.json"
    rec.parent.mkdir(exist_ok=True)
    old = json.loads(rec.read_text()) if rec.exists() else {"stages": {}}
    old["stages"].update(fit.record["stages"])
    rec.write_text(json.dumps(old, indent=2) + "\n")
    written.append(str(rec))
    return written


class Config(BaseModel):
    """Settings of the Table 3.3 fit (quick: 8 positions, 3 repeats, 40 iterations per stage)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    stages: tuple[Stage, ...] = Field(
        ("p3_cir", "los", "human", "drywall", "concrete", "human"),
        description="stages, run in order (repeats allowed: coordinate descent); names or one comma-separated list")
    dry_run: bool = Field(
        True, description="fit without writing configs/ (the default); --no-dry-run writes the fitted values into "
                          "configs/ (devices, environments, materials, calibration/table33_fit.json) after every stage")
    fit_devices: tuple[Literal["dw1000", "3db"], ...] = Field(
        DEVICES, description="devices whose NLOS rows of Table 3.3 the material stages fit; the others are held out "
                             "(evaluated, never fitted). A held-out fit never writes configs/")
    p3_fit_devices: tuple[Literal["dw3000", "3db", "tdsr"], ...] = Field(
        ("dw3000", "3db", "tdsr"), description="devices of P3 Table 3 the K-factor stage fits; the others are held out")
    start: Literal["configs", "neutral"] = Field(
        "configs", description="start from the fitted configs, or from NEUTRAL_START (a held-out fit must not start "
                               "from values fitted to what it holds out)")
    holdout_record: bool = Field(
        False, description="write the held-out fit's parameters and evaluation to "
                           "configs/calibration/table33_holdout.json (what tests/test_generator_vs_seeds.py re-checks)")

    @field_validator("stages", "fit_devices", "p3_fit_devices", mode="before")
    @classmethod
    def _split_commas(cls, v: Any) -> Any:
        # the old script's --stages was one comma-separated string (the device lists take the same)
        if isinstance(v, str):
            v = [v]
        if isinstance(v, (list, tuple)):
            return tuple(s.strip() for item in v for s in (item.split(",") if isinstance(item, str) else [item]) if s != "")
        return v


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - out: the registry writes
    """Run the stages in order; write configs/ only when ``cfg.dry_run`` is False."""
    held = [d for d in DEVICES if d not in cfg.fit_devices] + [d for d in P3_TABLE_3 if d not in cfg.p3_fit_devices]
    if held and not cfg.dry_run:
        raise ConfigError(f"a held-out fit (fit_devices={list(cfg.fit_devices)}) never writes configs/: drop --no-dry-run")
    if held and cfg.start != "neutral":
        raise ConfigError("a held-out fit must start from neutral values (start: neutral): the configs were fitted "
                          f"to the held-out rows of {held}")
    fit = Fit(quick, cfg.fit_devices, cfg.start, cfg.p3_fit_devices)
    history, written = [], []
    for name in cfg.stages:
        if name == "los":
            fit.stage_los()
        elif name == "p3_cir":
            fit.stage_p3_cir()
        else:
            keys, steps = MATERIAL_STAGES[name]
            fit.stage_material(name, keys, steps)
        history.append({"stage": name, "record": fit.record["stages"][name]})
        print(name, fit.record["stages"][name], file=sys.stderr, flush=True)
        if not cfg.dry_run:
            written = write_back(fit)  # after every stage, so a long fit keeps what it has
    if not cfg.dry_run:
        print("configs updated", file=sys.stderr, flush=True)
    data = {"stages": fit.record["stages"], "history": history, "k0_db": fit.k0_db, "written": written,
            "dry_run": cfg.dry_run, "fit_devices": list(cfg.fit_devices), "p3_fit_devices": list(cfg.p3_fit_devices),
            "start": cfg.start}
    if held:
        data["evaluation"] = evaluate(fit)
        data["parameters"] = parameters(fit)
        if cfg.holdout_record:
            rec = config_dir() / "calibration" / "table33_holdout.json"
            rec.write_text(json.dumps({"fit_devices": list(cfg.fit_devices), "p3_fit_devices": list(cfg.p3_fit_devices),
                                       "start": cfg.start, "quick": quick,
                                       "parameters": data["parameters"], "evaluation": data["evaluation"]},
                                      indent=2) + "\n")
            data["written"] = [str(rec)]
    return Report("calibrate_obstacles", data, markdown(data))


def parameters(fit: Fit) -> dict:
    """The fitted values a held-out check needs to rebuild the simulator: materials, device gains
    and thresholds, the office K-factor."""
    return {"materials": {m: fit.materials[m].model_dump(exclude_defaults=True, mode="json") for m in TABLE_3_3["dw1000"]
                          if m != "los"},
            "devices": {d: {"link.processing_gain_db": float(fit.devices[d].link.processing_gain_db),
                            "toa.noise_threshold_multiple": float(fit.devices[d].toa.noise_threshold_multiple)}
                        for d in DEVICES},
            "k0_db": float(fit.k0_db)}


#: the held-out evaluation's seeds: other than every seed the fit used (1000 + device index)
EVAL_SEED = 7000


def evaluate(fit: Fit) -> list[dict]:
    """Every device and condition of Table 3.3 with the fitted parameters, on seeds the fit never
    used: simulated (mean, std, IQR), Table 3.3's, the bands, and whether the row was fitted."""
    rows = []
    for k, cond in enumerate(TABLE_3_3["dw1000"]):
        n_pos = fit.n_positions * (5 if cond == "human" else 2) // 2
        for i, d in enumerate(DEVICES):
            st = error_stats(p2_errors(fit.devices[d], cond, materials=fit.materials, k0_db=fit.k0_db,
                                       n_positions=n_pos, repeats=fit.repeats, seed=EVAL_SEED + 10 * k + i))
            ref = TABLE_3_3[d][cond]
            rows.append({"device": d, "condition": cond, "role": "fit" if cond == "los" or d in fit.fit_devices else "held_out",
                         "mean_m": st[0], "std_m": st[1], "iqr_m": st[2], "table_mean_m": ref[0], "table_std_m": ref[1],
                         "table_iqr_m": ref[2], **in_bands(st, ref)})
    return rows


def markdown(rep: dict) -> str:
    """The fitted values of every stage run, and the fitted statistics beside Table 3.3."""
    L = ["# Table 3.3 fit: simulator parameters the seeds do not measure", "",
         "Configs " + ("not written (dry run)." if rep["dry_run"] else "written: " + ", ".join(f"`{p}`" for p in rep["written"]) + "."), "",
         "| step | stage | loss | fitted |", "|---|---|---|---|"]
    for k, h in enumerate(rep["history"], 1):
        r = h["record"]
        fitted = ", ".join(f"`{key}` = {x:.4g}" for key, x in zip(r["keys"], r["x"], strict=True))
        L.append(f"| {k} | {h['stage']} | {r['loss']:.3f} | {fitted} |")
    if rep.get("evaluation"):
        L += ["", f"Held-out evaluation (fitted on the NLOS rows of {', '.join(rep['fit_devices'])} only, from the "
              f"{rep['start']} start; every row re-simulated on seeds the fit never used), metres:", "",
              "| device | condition | role | mean | std | Table 3.3 mean | std | mean in band | std in band |",
              "|---|---|---|---|---|---|---|---|---|"]
        L += [f"| {r['device']} | {r['condition']} | {r['role']} | {r['mean_m']:+.3f} | {r['std_m']:.3f} | "
              f"{r['table_mean_m']:+.2f} | {r['table_std_m']:.2f} | {r['mean_ok']} | {r['std_ok']} |" for r in rep["evaluation"]]
    rows = [(name, d, r["stats"][d]) for name, r in rep["stages"].items() if name in TABLE_3_3["dw1000"] for d in DEVICES]
    if rows:
        L += ["", "Ranging error after the fit (last run of each stage) vs thesis Table 3.3, metres:", "",
              "| condition | device | mean | std | IQR | Table 3.3 mean | std | IQR |", "|---|---|---|---|---|---|---|---|"]
        for name, d, (m, s, q) in rows:
            mr, sr, qr = TABLE_3_3[d][name]
            L.append(f"| {name} | {d} | {m:.3f} | {s:.3f} | {q:.3f} | {mr:.2f} | {sr:.2f} | {qr:.2f} |")
    return "\n".join(L) + "\n"


def summary(rep: dict) -> dict:
    """What the old script printed after each stage: the record of every stage run, in order."""
    return {"history": rep["history"], "written": rep["written"]}
