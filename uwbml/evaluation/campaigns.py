"""Measurement campaigns of the seeds, re-created in simulation.

* P2 (thesis sec. 3.2.4): a ranging line, responder fixed, initiator at 1-10 m,
  both on tripods 1 m high, in a large office; NLOS by one obstruction.
  Errors reported after P2's linear calibration (appendix A).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..channel.link import ChannelConfig
from ..devices import get_device
from ..features import cir_statistics
from ..metrics import error_stats as _error_stats
from ..mitigation.calibration import LinearRangeCalibration
from ..sim.config import SimulationConfig
from ..sim.links import LinkBatch
from ..sim.simulator import simulate_links

__all__ = ["p2_line_links", "p2_calibration", "p2_errors", "error_stats", "p3_cir_statistics", "p3_mixture"]


P2_DISTANCES_M = tuple(float(d) for d in range(1, 11))  # 1..10 m


def p2_line_links(condition: str, distances_m=P2_DISTANCES_M, n_positions: int = 12, height_m: float = 1.0) -> LinkBatch:
    """Links of the P2 ranging line: ``n_positions`` placements (directions) per distance."""
    d = np.repeat(np.asarray(distances_m, dtype=float), n_positions)
    th = np.tile(2 * np.pi * np.arange(n_positions) / n_positions, len(distances_m))
    n = len(d)
    return LinkBatch.from_positions(
        np.tile([0.0, 0.0, height_m], (n, 1)),
        np.c_[d * np.cos(th), d * np.sin(th), np.full(n, height_m)],
        condition=condition,
        anchor_id="A0",
        epoch=np.arange(n),
    )


def _sim(links, device, seed, repeats, materials, k0_db):
    cfg = SimulationConfig(devices=(getattr(device, "id", device),), store_cir=False, channel=ChannelConfig(k0_db=k0_db))
    return simulate_links(links, device, seed, config=cfg, repeats=repeats, materials=materials).table


def p2_calibration(device, *, seed: int, n_positions: int = 12, repeats: int = 10, materials=None, k0_db=None) -> LinearRangeCalibration:
    """P2 appendix A: linear fit of measured vs true distance on LOS data at 2, 5 and 10 m."""
    t = _sim(p2_line_links("los", (2.0, 5.0, 10.0), n_positions * 3), device, seed, repeats, materials, k0_db)
    return LinearRangeCalibration().fit(t.column("true_distance_m").to_numpy(), t.column("measured_distance_m").to_numpy())


def p2_errors(device, condition: str, *, seed: int, n_positions: int = 12, repeats: int = 10, materials=None, k0_db=None, calibrate: bool = True) -> np.ndarray:
    """Ranging errors (m) on the P2 line; after P2's calibration unless ``calibrate=False``."""
    t = _sim(p2_line_links(condition, n_positions=n_positions), device, seed, repeats, materials, k0_db)
    measured = t.column("measured_distance_m").to_numpy()
    if calibrate:
        cal = p2_calibration(device, seed=seed + 77, n_positions=n_positions, repeats=repeats, materials=materials, k0_db=k0_db)
        measured = cal.transform(measured)
    return measured - t.column("true_distance_m").to_numpy()


def error_stats(errors: np.ndarray) -> tuple[float, float, float]:
    """(mean, std, IQR) in metres (:func:`uwbml.metrics.error_stats`)."""
    s = _error_stats(errors, ("mean_m", "std_m", "iqr_m"))
    return s["mean_m"], s["std_m"], s["iqr_m"]


def p3_mixture() -> tuple[tuple[str, float], ...]:
    """P3's campaign mix: ~50/50 LOS/NLOS (P3 sec. 3), the NLOS half spread equally over the
    obstacles of P3 Table 2 (TV screen, fridge, door, pillar, half wall), mapped onto materials
    by :data:`uwbml.evaluation.reference.P3_OBSTACLE_MATERIAL`.  P3 does not publish how often
    each obstacle occurs; equal shares are our assumption."""
    from .reference import P3_OBSTACLE_MATERIAL

    merged: dict[str, float] = {"los": 0.5}
    for mat in P3_OBSTACLE_MATERIAL.values():
        merged[mat] = merged.get(mat, 0.0) + 0.5 / len(P3_OBSTACLE_MATERIAL)
    return tuple(merged.items())


def p3_mixed_links(n_positions: int = 24, *, seed: int = 0) -> LinkBatch:
    """P2-line geometry (1-10 m) with conditions drawn from :func:`p3_mixture`."""
    links = p2_line_links("los", n_positions=n_positions)
    names = np.array([c for c, _ in p3_mixture()])
    w = np.array([x for _, x in p3_mixture()])
    cond = np.random.default_rng(seed).choice(names, size=len(links), p=w / w.sum())
    return links.with_(condition=cond)


def p3_cir_stats(device, *, seed: int, n_positions: int = 24, repeats: int = 2, materials=None, k0_db=None) -> dict:
    """P3 Table 3 statistics of ``device`` on the P3-mixed campaign."""
    cfg = SimulationConfig(devices=(getattr(device, "id", device),), store_cir=True, channel=ChannelConfig(k0_db=k0_db))
    t = simulate_links(p3_mixed_links(n_positions, seed=seed), device, seed, config=cfg, repeats=repeats, materials=materials).table
    return p3_cir_statistics(t.to_pandas(), getattr(device, "id", device))


def _to_1ns(cir: np.ndarray, period_ns: float, toa: np.ndarray):
    """P3 preprocessing: |CIR|, TDSR resampled to 1 ns by linear interpolation."""
    a = np.abs(cir)
    if abs(period_ns - 1.0) < 0.05:
        return a, period_ns, toa
    t_src = np.arange(a.shape[1]) * period_ns
    t_dst = np.arange(0.0, t_src[-1], 1.0)
    idx = t_dst / period_ns
    lo = np.floor(idx).astype(int)
    hi = np.minimum(lo + 1, a.shape[1] - 1)
    w = idx - lo
    out = a[:, lo] * (1 - w) + a[:, hi] * w
    return out, 1.0, toa * period_ns


def p3_cir_statistics(df: pd.DataFrame, device_id: str) -> dict:
    """P3 Table 3 statistics of one device's CIRs, processed as P3 did.

    Absolute value, TDSR downsampled to 1 ns, amplitudes min-max scaled by the
    dataset-wide minimum and maximum of the device (P3 sec. 3), then
    significant peaks (> 25 % of the CIR's maximum, >= 2 ns apart) on the raw
    CIR and energy / MED / RMS from the device's TOA to the end of the buffer.
    """
    dev = get_device(device_id)
    sub = df[df["device"] == device_id]
    re = np.stack(sub["cir_re"].to_numpy())
    cir = re + 1j * np.stack(sub["cir_im"].to_numpy()) if dev.cir_complex else re
    a, period, toa = _to_1ns(cir, dev.cir_period_ns, sub["fp_index"].to_numpy(dtype=float))
    lo, hi = a.min(), a.max()
    a = (a - lo) / (hi - lo)
    st = cir_statistics(a, period, np.clip(toa, 0, a.shape[1] - 1), kind="amplitude")
    return {
        "n": int(len(sub)),
        "n_peaks": float(np.mean(st["n_peaks"])),
        "first_last_ns": float(np.nanmean(st["first_last_ns"])),
        "energy": float(np.mean(st["energy"])),
        "med_ns": float(np.mean(st["med_ns"])),
        "rms_ns": float(np.mean(st["rms_ns"])),
        "effective_length_ns": float(np.mean((a.shape[1] - toa) * period)),
    }
