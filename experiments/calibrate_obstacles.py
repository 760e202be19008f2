"""Fit, once, the simulator parameters that the seeds do not measure directly.

Targets: thesis Table 3.3 (P2; 6.5 GHz, distances 1-10 m, tripods ~1 m high, a
large office): mean / std / IQR of the ranging error of DW1000 and 3db in LOS
and NLOS with drywall, concrete and a human body.

What is fitted, stage by stage (each stage a Nelder-Mead on a fixed-seed, hence
deterministic, objective):

1. ``los``: the K-factor at 1 m of the office environment and the processing
   gain (hence the CIR SNR) of each device.

Errors are compared after P2's linear calibration (P2 appendix A, eqs. (16)-(17):
a per-device linear fit of measured vs true distance on LOS data at 2, 5 and
10 m, applied to every condition), because that is how Table 3.3 was measured.
2. ``drywall``, ``concrete``: excess delay and attenuation of the slab.
3. ``human``: direct-path and early-multipath attenuation, and the creeping-wave
   (diffraction) delay and gain.

The fitted values are written into ``configs/`` (devices, environments,
materials) and the fit record into ``configs/calibration/table33_fit.json``.
Tests never re-fit: they check the frozen configs against Table 3.3.

Usage::

    python experiments/calibrate_obstacles.py [--quick] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import minimize

from uwbml.channel.link import ChannelConfig
from uwbml.channel.obstacles import Material, load_materials
from uwbml.devices import get_device
from uwbml.mitigation.calibration import LinearRangeCalibration
from uwbml.paths import config_dir
from uwbml.sim.config import SimulationConfig
from uwbml.sim.links import LinkBatch
from uwbml.sim.simulator import simulate_links

#: thesis Table 3.3: (mean, std, IQR) in metres
TABLE_3_3 = {
    "dw1000": {"los": (0.00, 0.05, 0.07), "drywall": (-0.01, 0.09, 0.10), "concrete": (0.44, 0.07, 0.14), "human": (0.60, 0.26, 0.46)},
    "3db": {"los": (0.02, 0.07, 0.09), "drywall": (-0.04, 0.08, 0.12), "concrete": (0.46, 0.14, 0.19), "human": (0.55, 0.32, 0.29)},
}
DEVICES = ("dw1000", "3db")


def p2_links(condition: str, n_per_distance: int) -> LinkBatch:
    """P2 ranging line: responder at the origin, initiator at 1..10 m, both 1 m high."""
    d = np.repeat(np.arange(1.0, 11.0), n_per_distance)
    n = len(d)
    return LinkBatch.from_positions(
        np.tile([0.0, 0.0, 1.0], (n, 1)),
        np.c_[d, np.zeros(n), np.ones(n)],
        condition=condition,
        anchor_id="A0",
        epoch=np.arange(n),
    )


def error_stats(errors: np.ndarray) -> tuple[float, float, float]:
    q75, q25 = np.percentile(errors, [75, 25])
    return float(np.mean(errors)), float(np.std(errors)), float(q75 - q25)


def p2_calibration(device, *, materials, k0_db, n_per_distance, repeats, seed) -> LinearRangeCalibration:
    """P2 appendix A: linear fit on LOS measurements at 2, 5 and 10 m."""
    cfg = SimulationConfig(devices=(device.id,), store_cir=False, channel=ChannelConfig(k0_db=k0_db))
    d = np.repeat([2.0, 5.0, 10.0], n_per_distance * 3)
    n = len(d)
    links = LinkBatch.from_positions(np.tile([0.0, 0.0, 1.0], (n, 1)), np.c_[d, np.zeros(n), np.ones(n)], anchor_id="A0")
    t = simulate_links(links, device, seed, config=cfg, repeats=repeats, materials=materials).table
    return LinearRangeCalibration().fit(t.column("true_distance_m").to_numpy(), t.column("measured_distance_m").to_numpy())


def simulate_errors(device, condition, *, materials, k0_db, n_per_distance, repeats, seed, calibrate=True) -> np.ndarray:
    """Ranging errors on the P2 line, after P2's linear calibration (as Table 3.3 reports them)."""
    cfg = SimulationConfig(devices=(device.id,), store_cir=False, channel=ChannelConfig(k0_db=k0_db))
    res = simulate_links(
        p2_links(condition, n_per_distance), device, seed, config=cfg, repeats=repeats, materials=materials
    )
    t = res.table
    measured = t.column("measured_distance_m").to_numpy()
    if calibrate:
        cal = p2_calibration(device, materials=materials, k0_db=k0_db, n_per_distance=n_per_distance, repeats=repeats, seed=seed + 77)
        measured = cal.transform(measured)
    return measured - t.column("true_distance_m").to_numpy()


def loss(stats, ref) -> float:
    m, s, q = stats
    mr, sr, qr = ref
    # 1.5 cm on the mean and 15 % on the spreads weigh the same
    return ((m - mr) / 0.015) ** 2 + (np.log(max(s, 1e-4) / sr) / 0.15) ** 2 + 0.5 * (np.log(max(q, 1e-4) / qr) / 0.2) ** 2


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
    def __init__(self, quick: bool):
        self.n_per_distance = 20 if quick else 40
        self.repeats = 3 if quick else 5
        self.maxiter = 40 if quick else 120
        self.materials = dict(load_materials())
        base = {d: get_device(d) for d in DEVICES}
        self.devices = dict(base)
        env = yaml.safe_load((config_dir("channel") / "environments.yaml").read_text())
        self.k0_db = float(env["office_los"]["k0_db"])
        self.record: dict = {"stages": {}}

    def stats(self, condition: str, materials=None, devices=None, k0=None) -> dict:
        out = {}
        for i, d in enumerate(DEVICES):
            dev = (devices or self.devices)[d]
            e = simulate_errors(
                dev, condition, materials=materials or self.materials, k0_db=self.k0_db if k0 is None else k0,
                n_per_distance=self.n_per_distance, repeats=self.repeats, seed=1000 + i,
            )
            out[d] = error_stats(e)
        return out

    def objective(self, condition: str, **kw) -> float:
        st = self.stats(condition, **kw)
        return sum(loss(st[d], TABLE_3_3[d][condition]) for d in DEVICES)

    def stage_los(self):
        def unpack(x):
            k0, g_dw, g3 = x
            devs = {
                "dw1000": _dev(self.devices["dw1000"], gain=g_dw),
                "3db": _dev(self.devices["3db"], gain=g3),
            }
            return k0, devs

        def f(x):
            k0, devs = unpack(x)
            return self.objective("los", devices=devs, k0=k0)

        x0 = [self.k0_db, self.devices["dw1000"].link.processing_gain_db, self.devices["3db"].link.processing_gain_db]
        res = minimize(f, x0, method="Nelder-Mead", options={"maxiter": self.maxiter, "xatol": 0.1, "fatol": 0.05, "initial_simplex": _simplex(x0, [4, 4, 6])})
        self.k0_db, self.devices = unpack(res.x)
        self.record["stages"]["los"] = {"x": res.x.tolist(), "loss": float(res.fun), "stats": self.stats("los")}

    def stage_material(self, name: str, keys: list[str], steps: list[float]):
        mat0 = self.materials[name]

        def build(x):
            # every fitted quantity is a non-negative physical size except a relative gain
            upd = {k: (float(v) if "gain" in k else max(float(v), 0.0)) for k, v in zip(keys, x, strict=True)}
            return _with(mat0, **upd)

        def f(x):
            mats = dict(self.materials)
            mats[name] = build(x)
            return self.objective(name, materials=mats)

        x0 = [_get(mat0, k) for k in keys]
        res = minimize(f, x0, method="Nelder-Mead", options={"maxiter": self.maxiter, "xatol": 0.01, "fatol": 0.05, "initial_simplex": _simplex(x0, steps)})
        self.materials[name] = build(res.x)
        self.record["stages"][name] = {"keys": keys, "x": [_get(self.materials[name], k) for k in keys], "loss": float(res.fun), "stats": self.stats(name)}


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
        raise RuntimeError(f"{key} not found in {path}")
    path.write_text(new)


def write_back(fit: Fit) -> None:
    cdir = config_dir()
    for d in DEVICES:
        dev = fit.devices[d]
        _set_scalar(cdir / "devices" / f"{d}.yaml", "processing_gain_db", dev.link.processing_gain_db)
    envp = cdir / "channel" / "environments.yaml"
    text = envp.read_text()
    text = re.sub(r"(office_los:\s*\{sv: office_los, k0_db: )[-0-9.]+", lambda m: f"{m.group(1)}{fit.k0_db:.2f}", text)
    envp.write_text(text)
    mpath = cdir / "obstacles" / "materials.yaml"
    header = "".join(line for line in mpath.read_text().splitlines(keepends=True) if line.startswith("#"))
    out = {"materials": {}}
    for name, mat in fit.materials.items():
        if name == "los":
            continue
        out["materials"][name] = mat.model_dump(exclude_defaults=True, mode="json")
    mpath.write_text(header + yaml.safe_dump(out, sort_keys=False, default_flow_style=None, width=110))
    rec = cdir / "calibration" / "table33_fit.json"
    rec.parent.mkdir(exist_ok=True)
    old = json.loads(rec.read_text()) if rec.exists() else {"stages": {}}
    old["stages"].update(fit.record["stages"])
    rec.write_text(json.dumps(old, indent=2) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer links and iterations (smoke run)")
    ap.add_argument("--dry-run", action="store_true", help="fit but do not write configs")
    ap.add_argument("--stages", default="los,drywall,concrete,human")
    args = ap.parse_args(argv)
    fit = Fit(args.quick)
    stages = args.stages.split(",")
    if "los" in stages:
        fit.stage_los()
        print("los", fit.record["stages"]["los"], flush=True)
    for name, keys, steps in [
        # slab: excess delay (mean, spread) and the attenuation of the direct path and of the
        # multipath crossing the same slab
        ("drywall", ["excess_delay_m.mean", "excess_delay_m.std", "direct_attenuation_db.mean", "multipath_attenuation_db.mean"], [0.03, 0.03, 2.0, 2.0]),
        ("concrete", ["excess_delay_m.mean", "excess_delay_m.std", "direct_attenuation_db.mean", "multipath_attenuation_db.mean"], [0.05, 0.03, 3.0, 3.0]),
        ("human", ["direct_attenuation_db.mean", "early_attenuation_db.mean", "early_block_ns", "diffraction.relative_gain_db.mean", "diffraction.excess_delay_m.mean", "diffraction.excess_delay_m.std"], [5.0, 4.0, 2.0, 4.0, 0.15, 0.1]),
    ]:
        if name in stages:
            fit.stage_material(name, keys, steps)
            print(name, fit.record["stages"][name], flush=True)
            if not args.dry_run:
                write_back(fit)  # after every stage, so a long fit keeps what it has
    if not args.dry_run:
        write_back(fit)
        print("configs updated", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
