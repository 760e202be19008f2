"""Seed 000 (Liu et al.) antenna-delay calibration: Tables II and III on simulated DW1000 devices.

Three devices with hidden TX/RX delays, drawn independently of the paper's results (combined
delays ~ N(DECAWAVE_DEFAULT_COMBINED_UNITS, DELAY_SPREAD_UNITS^2) from seed TRUE_DELAY_SEED; the
paper's Table II is printed beside ours for its format, and the check is the recovery of the
drawn truth: ``table2_recovery``), +-20 ppm clocks, 130 ps RX-timestamp noise,
15.65 ps quantisation, 2 % late-first-path outliers (mean +0.2 m) and the APS011 level bias (ch5 / PRF64, zero
at 5.01 m = -77 dBm) are ranged by 4M-AltDS-TWR at timestamp level.  Each test calibrates with
Decawave's APS014 method and with TWS-IFE at 5.01 m; Table III ranges two calibrated devices
(2000 single exchanges per distance) at 1, 3, 5, 7, 9 m.  A Monte Carlo over random device sets
gives the delay-estimation error per method (quick: 4 sets of 3 devices, 300 ranges per
distance; full: 40 sets of 6 devices, 2000 ranges).

Writes DIR/report.json (keys ``liu_table2``, ``liu_table3``, ``exchanges_and_time``,
``delay_error_monte_carlo``, ``settings``) and DIR/report.md.

Usage::

    uwbml run calib_liu --out DIR [--quick] [--config FILE]   (or python experiments/calib_liu.py --out DIR [--quick])
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..errors import DataValidationError
from ..evaluation.report import Report
from ..metrics import error_stats
from ..mitigation.calibration.antenna_delay import (
    EXCHANGE_TIME_S,
    METRES_PER_DW_UNIT,
    SimulatedDelayNetwork,
    calibrate_aps014,
    calibrate_tws_ife,
    extend_calibration,
    load_antenna_delay_options,
)

__all__ = ["CAL_DISTANCE_M", "DECAWAVE_DEFAULT_COMBINED_UNITS", "DELAY_SPREAD_UNITS", "DISTANCES_M", "PAPER_TABLE2",
           "PAPER_TABLE3", "TRUE_DELAY_SEED", "TRUE_UNITS", "Config", "liu_tables", "markdown", "run", "summary",
           "true_units"]

CAL_DISTANCE_M = 5.01
DISTANCES_M = (1.0, 3.0, 5.0, 7.0, 9.0)
# seed 000 Table II (DW units): per test TWS (one value for all) and IFE per device; Decawave per device
PAPER_TABLE2 = {
    "Test-1": {"TWS": [32870] * 3, "IFE": [32860, 32858, 32888]},
    "Test-2": {"TWS": [32875] * 3, "IFE": [32857, 32857, 32889]},
    "Test-3": {"TWS": [32873] * 3, "IFE": [32865, 32861, 32881]},
    "Test-4": {"TWS": [32867] * 3, "IFE": [32859, 32865, 32881]},
    "Decawave": {"APS014": [32918, 32916, 32914]},
}
# seed 000 Table III (m): mean, std, IQR of e_d = d' - d
PAPER_TABLE3 = {
    ("Decawave", "1"): (0.24, 0.02, 0.47),
    ("Decawave", "3,5,7,9"): (0.07, 0.03, 0.14),
    ("TWS-IFE", "1"): (0.09, 0.01, 0.18),
    ("TWS-IFE", "3,5,7,9"): (0.02, 0.01, 0.03),
}
#: Decawave's default antenna delays for 64 MHz PRF, TX_ANT_DLY = RX_ANT_DLY = 16436 DW units
#: (DW1000 API examples, e.g. ex_05a_ds_twr_init): the combined delay a device is shipped with
DECAWAVE_DEFAULT_COMBINED_UNITS = 2 * 16436
#: device-to-device spread of the combined delay (DW units, 0.07 m of range): an assumption,
#: not a measured figure (sensitivity: tests/test_calib_liu.py recovers delays drawn at 2x this)
DELAY_SPREAD_UNITS = 15.0
#: seed of the Table II devices' true delays (unrelated to the paper's numbers)
TRUE_DELAY_SEED = 20240


def true_units(seed: int = TRUE_DELAY_SEED, n_devices: int = 3, spread_units: float = DELAY_SPREAD_UNITS) -> np.ndarray:
    """The hidden combined delays of the Table II devices (DW units), drawn around Decawave's default."""
    g = np.random.default_rng(seed)
    return DECAWAVE_DEFAULT_COMBINED_UNITS + spread_units * g.standard_normal(n_devices)


TRUE_UNITS = true_units()


def _stats(err: np.ndarray) -> dict:
    return error_stats(err, ("mean_m", "mean_abs_m", "std_m", "iqr_m"))


def _range_test(net, cal, n, devices=(0, 1)) -> dict[float, np.ndarray]:
    """Seed 000 Table III protocol: two calibrated devices, single 4M-AltDS-TWR exchanges, both roles."""
    settings = np.zeros(net.n_devices)
    settings[[int(k) for k in cal.device_ids]] = cal.combined_delay_units
    a, b = devices
    out = {}
    for d in DISTANCES_M:
        r = net.range_m([a, b], [b, a], d, settings, n // 2).ravel()
        out[d] = r - d
    return out


#: late-first-path shares of the tail sensitivity (the replica's default is 0.02)
TAIL_OUTLIER_RATES = (0.02, 0.1, 0.2, 0.3)


def paper_consistency(n: int = 2000) -> dict:
    """Can the paper's Table II and Table III come from the same devices?

    The paper's IFE delays (Table II) are taken as the truth (IFE's own Table III error is
    0.02 m, so they are right to a few units) and the paper's Decawave delays as the settings;
    our network ranges the three device pairs at Table III's distances with each.  The range
    error of a pair is the mean of the two devices' setting errors times 4.69 mm, so the two
    methods' errors differ by ``implied_gap_m`` whatever else the hardware adds (the level bias
    and outliers are the same for both settings).  The paper's Table III allows a gap of at most
    ``|0.07| + |0.02| = 0.09 m`` at 3-9 m (its means, whatever their signs).
    """
    ife = np.array(PAPER_TABLE2["Test-1"]["IFE"], float)
    dec = np.array(PAPER_TABLE2["Decawave"]["APS014"], float)
    rows = []
    for a, b in ((0, 1), (0, 2), (1, 2)):
        out = {}
        for name, settings in (("IFE", ife), ("Decawave", dec)):
            net = SimulatedDelayNetwork.from_combined_units(ife, rng=555)
            e = np.concatenate([net.range_m([a, b], [b, a], d, settings, n // 2).ravel() - d for d in DISTANCES_M[1:]])
            out[name] = float(np.mean(e))
        rows.append({"devices": f"Device{a + 1}-Device{b + 1}", "ife_settings_mean_m": out["IFE"],
                     "decawave_settings_mean_m": out["Decawave"],
                     "implied_gap_m": out["Decawave"] - out["IFE"],
                     "delay_gap_units": float(0.5 * ((dec[a] - ife[a]) + (dec[b] - ife[b])))})
    bound = abs(PAPER_TABLE3[("Decawave", "3,5,7,9")][0]) + abs(PAPER_TABLE3[("TWS-IFE", "3,5,7,9")][0])
    gaps = np.abs([r["implied_gap_m"] for r in rows])
    return {"pairs": rows, "paper_table3_gap_bound_m": bound, "min_implied_gap_m": float(gaps.min()),
            "consistent": bool(gaps.min() <= bound),
            "note": "truth = the paper's Test-1 IFE delays; settings = its IFE or its Decawave delays; "
                    "3-9 m, 2000 exchanges per distance"}


def tail_sensitivity(quick: bool, rates=TAIL_OUTLIER_RATES) -> list[dict]:
    """APS014 averages the ranges (mean), TWS-IFE takes medians: how each fares as the share of
    late first paths (exponential, mean 0.2 m: the replica's model) grows.  Same device sets and
    seeds per rate; Table III at 3-9 m and the delay error."""
    opt = load_antenna_delay_options()
    n_sets, n_test = (4, 300) if quick else (12, 1000)
    out = []
    for rate in rates:
        err = {"APS014": [], "TWS-IFE": []}
        rng_err = {"APS014": [], "TWS-IFE": []}
        failed = 0
        for k in range(n_sets):
            net = SimulatedDelayNetwork.random(3, mean_units=DECAWAVE_DEFAULT_COMBINED_UNITS,
                                               spread_units=DELAY_SPREAD_UNITS, rng=3000 + k, outlier_rate=rate)
            cals = {"APS014": calibrate_aps014(net, distance_m=CAL_DISTANCE_M, options=opt, rng=k)}
            try:  # its distance sampling refuses a pair with too few ranges near the median
                cals["TWS-IFE"] = calibrate_tws_ife(net, distance_m=CAL_DISTANCE_M, options=opt)
            except DataValidationError:
                failed += 1
            for m, cal in cals.items():
                err[m].append(np.asarray(cal.combined_delay_units) - net.true_combined_units[:3])
                rng_err[m].append(np.concatenate([e for d, e in _range_test(net, cal, n_test).items() if d >= 3.0]))
        row = {"outlier_rate": float(rate), "device_sets": n_sets, "TWS-IFE_refused_sets": failed}
        for m in err:
            if not err[m]:
                continue
            e, r = np.concatenate(err[m]), np.concatenate(rng_err[m])
            row[f"{m}_delay_mean_error_units"] = float(e.mean())
            row[f"{m}_delay_rms_units"] = float(np.sqrt(np.mean(e**2)))
            row[f"{m}_range_median_m"] = float(np.median(r))
            row[f"{m}_range_mean_abs_m"] = float(np.mean(np.abs(r)))
        out.append(row)
    return out


#: how far above its group's median a range counts as a late (tail) range, m
TAIL_MARGIN_M = 0.1


def measured_tails(data_root=None, max_distance_m: float = 10.0) -> dict | None:
    """The late-range share of measured DW1000 line-of-sight ranges (Hanyang 2025 static, one
    group per session and distance up to ``max_distance_m``): what the tail sensitivity's
    outlier rate is on hardware.  None where the data root has no hanyang2025."""
    from ..io.importers import read_hanyang2025_static
    from ..paths import data_root as _root

    base = _root(data_root, required=False)
    if base is None or not (base / "hanyang2025").exists():
        return None
    df = read_hanyang2025_static(base / "hanyang2025", errors="skip").frame
    df = df[df["los"] & (df["true_distance_m"] <= max_distance_m)]
    e = (df["measured_distance_m"] - df["true_distance_m"]).to_numpy()
    key = df["session"].astype(str) + "|" + df["true_distance_m"].astype(str)
    codes = np.unique(key.to_numpy(), return_inverse=True)[1]
    n_g = int(codes.max()) + 1
    med = np.array([np.median(e[codes == k]) for k in range(n_g)])
    late = e > med[codes] + TAIL_MARGIN_M
    share = np.bincount(codes, weights=late, minlength=n_g) / np.bincount(codes, minlength=n_g)
    mean_minus_median = np.bincount(codes, weights=e, minlength=n_g) / np.bincount(codes, minlength=n_g) - med
    return {"dataset": "hanyang2025 static, LOS", "max_distance_m": max_distance_m, "groups": n_g,
            "ranges": int(e.size), "margin_m": TAIL_MARGIN_M, "late_share": float(late.mean()),
            "late_share_max_group": float(share.max()),
            "mean_minus_median_m_mean": float(mean_minus_median.mean()),
            "mean_minus_median_m_max": float(np.abs(mean_minus_median).max())}


def liu_tables(quick: bool, data_root=None) -> dict:
    """Seed 000 Tables II and III, the Monte Carlo and the cost per method: the report's numbers."""
    t_start = time.perf_counter()
    opt = load_antenna_delay_options()
    n_test = 300 if quick else 2000
    n_mc = 4 if quick else 40
    table2, method_cost = [], {"APS014": [], "TWS": [], "TWS-IFE": []}
    errors = {"Decawave": {d: [] for d in DISTANCES_M}, "TWS-IFE": {d: [] for d in DISTANCES_M}}
    # ---- Table II: four tests on the paper-like devices (Test-4 swaps devices 2 and 3)
    for t, name in enumerate(("Test-1", "Test-2", "Test-3", "Test-4")):
        true = TRUE_UNITS[[0, 2, 1]] if name == "Test-4" else TRUE_UNITS
        net = SimulatedDelayNetwork.from_combined_units(true, rng=100 + t)
        cal = calibrate_tws_ife(net, distance_m=CAL_DISTANCE_M, options=opt)
        for dev in range(3):
            for meth, ours, paper in (
                ("TWS", cal.info["coarse_units"], PAPER_TABLE2[name]["TWS"][dev]),
                ("IFE", cal.combined_delay_units[dev], PAPER_TABLE2[name]["IFE"][dev]),
            ):
                table2.append(
                    {
                        "test": name,
                        "method": meth,
                        "device": f"Device{dev + 1}",
                        "ours_units": float(ours),
                        "true_units": float(true[dev]),
                        "ours_error_units": float(ours - true[dev]),
                        "paper_units": paper,
                    }
                )
        if name == "Test-1":
            dw = calibrate_aps014(net, distance_m=CAL_DISTANCE_M, options=opt, rng=7)
            for dev in range(3):
                table2.append(
                    {
                        "test": "Decawave",
                        "method": "APS014",
                        "device": f"Device{dev + 1}",
                        "ours_units": dw.combined_delay_units[dev],
                        "true_units": float(true[dev]),
                        "ours_error_units": dw.combined_delay_units[dev] - float(true[dev]),
                        "paper_units": PAPER_TABLE2["Decawave"]["APS014"][dev],
                    }
                )
    recovery = []
    for meth in ("TWS", "IFE", "APS014"):
        e = np.array([r["ours_error_units"] for r in table2 if r["method"] == meth])
        recovery.append({"method": meth, "n_estimates": int(e.size), "mean_abs_error_units": float(np.abs(e).mean()),
                         "max_abs_error_units": float(np.abs(e).max()),
                         "mean_abs_error_m_range_equiv": float(np.abs(e).mean() * METRES_PER_DW_UNIT)})
    # ---- Monte Carlo: random device sets; delay errors, exchanges, Table III pooled
    mc = {"APS014": [], "TWS": [], "TWS-IFE": []}
    ext_err = []
    for k in range(n_mc):
        net = SimulatedDelayNetwork.random(3 if quick else 6, mean_units=DECAWAVE_DEFAULT_COMBINED_UNITS,
                                           spread_units=DELAY_SPREAD_UNITS, rng=1000 + k)
        true = net.true_combined_units
        res = {
            "APS014": calibrate_aps014(net, distance_m=CAL_DISTANCE_M, options=opt, rng=k),
            "TWS": calibrate_tws_ife(net, distance_m=CAL_DISTANCE_M, options=opt, fine=False),
        }
        res["TWS-IFE"] = calibrate_tws_ife(net, distance_m=CAL_DISTANCE_M, options=opt)
        for m, cal in res.items():
            mc[m].append(np.asarray(cal.combined_delay_units) - true[:3])
            method_cost[m].append((cal.info["exchanges"], cal.info["cpu_time_s"]))
        for m, key in (("APS014", "Decawave"), ("TWS-IFE", "TWS-IFE")):
            for d, e in _range_test(net, res[m], n_test).items():
                errors[key][d].append(e)
        if net.n_devices > 3:
            ext = extend_calibration(
                net, res["TWS-IFE"], range(3, net.n_devices), distance_m=CAL_DISTANCE_M, options=opt
            )
            ext_err.append(np.asarray(ext.combined_delay_units[3:]) - true[3:])
    delay_mc = []
    for m, v in mc.items():
        e = np.concatenate(v)
        delay_mc.append(
            {
                "method": m,
                "n_devices": int(e.size),
                "mean_error_units": float(e.mean()),
                "mean_abs_error_units": float(np.abs(e).mean()),
                "max_abs_error_units": float(np.abs(e).max()),
                "rms_error_units": float(np.sqrt(np.mean(e**2))),
                "rms_error_m_range_equiv": float(np.sqrt(np.mean(e**2)) * METRES_PER_DW_UNIT),
            }
        )
    if ext_err:
        e = np.concatenate(ext_err)
        delay_mc.append(
            {
                "method": "TWS-IFE + extension (devices 4-6)",
                "n_devices": int(e.size),
                "mean_error_units": float(e.mean()),
                "mean_abs_error_units": float(np.abs(e).mean()),
                "max_abs_error_units": float(np.abs(e).max()),
                "rms_error_units": float(np.sqrt(np.mean(e**2))),
                "rms_error_m_range_equiv": float(np.sqrt(np.mean(e**2)) * METRES_PER_DW_UNIT),
            }
        )
    table3 = []
    for method in ("Decawave", "TWS-IFE"):
        for label, ds in (
            ("1", (1.0,)),
            ("3", (3.0,)),
            ("5", (5.0,)),
            ("7", (7.0,)),
            ("9", (9.0,)),
            ("3,5,7,9", (3.0, 5.0, 7.0, 9.0)),
        ):
            err = np.concatenate([np.concatenate(errors[method][d]) for d in ds])
            paper = PAPER_TABLE3.get((method, label))
            row = {
                "method": method,
                "distance_m": label,
                **{f"ours_{k}": v for k, v in _stats(err).items()},
                "paper_mean_m": paper[0] if paper else None,
                "paper_std_m": paper[1] if paper else None,
                "paper_iqr_m": paper[2] if paper else None,
                "n_ranges": int(err.size),
            }
            table3.append(row)
    cost = []
    paper_cost = {
        "APS014": None,
        "TWS": "Theta(log2 n) * t_DS, t_DS ~ 0.1 s",
        "TWS-IFE": "TWS + IFE (N^3 * t_DS printed; 72 DS calls for 12 steps x 3 devices x 2 signs)",
    }
    for m, v in method_cost.items():
        x = np.array(v, dtype=float)
        cost.append(
            {
                "method": m,
                "exchanges_mean": float(x[:, 0].mean()),
                "exchanges_max": float(x[:, 0].max()),
                "air_time_s_mean": float(x[:, 0].mean() * EXCHANGE_TIME_S),
                "cpu_time_s_mean": float(x[:, 1].mean()),
                "paper": paper_cost[m],
            }
        )
    report = {
        "liu_table2": table2,
        "table2_recovery": recovery,
        "true_delays": {"units": [float(x) for x in TRUE_UNITS], "mean_units": DECAWAVE_DEFAULT_COMBINED_UNITS,
                        "spread_units": DELAY_SPREAD_UNITS, "seed": TRUE_DELAY_SEED,
                        "source": "Decawave DW1000 default TX/RX antenna delay 16436 units each; spread assumed"},
        "liu_table3": table3,
        "paper_consistency": paper_consistency(),
        "tail_sensitivity": tail_sensitivity(quick),
        "measured_tails": measured_tails(data_root),
        "exchanges_and_time": cost,
        "delay_error_monte_carlo": delay_mc,
        "settings": {
            "quick": quick,
            "calibration_distance_m": CAL_DISTANCE_M,
            "n_monte_carlo": n_mc,
            "ranges_per_distance_per_trial": n_test,
            "exchange_time_s": EXCHANGE_TIME_S,
            "options": opt.__dict__,
            "runtime_s": time.perf_counter() - t_start,
        },
    }
    return report


class Config(BaseModel):
    """The devices, seeds and campaign sizes are fixed (quick / full); the data root is only
    read for the measured tails (``measured_tails``; skipped without hanyang2025)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    data_root: str | None = Field(None, description="data root holding hanyang2025/ (default: UWBML_DATA or ../shared/datasets)")


def run(cfg: Config, out: Path, quick: bool = False) -> Report:  # noqa: ARG001 - the registry writes
    """Seed 000 Tables II and III beside ours, the delay-error Monte Carlo and the cost per method."""
    report = liu_tables(quick, cfg.data_root)
    return Report("calib_liu", report, markdown(report))


def summary(rep: dict) -> dict:
    """What the script prints: Table III (pooled distances) and the run time."""
    return {"liu_table3": [{k: r[k] for k in ("method", "distance_m", "ours_mean_m", "ours_std_m", "paper_mean_m")}
                           for r in rep["liu_table3"] if r["distance_m"] in ("1", "3,5,7,9")],
            "runtime_s": rep["settings"]["runtime_s"]}


def markdown(r: dict) -> str:
    """report.md of :func:`liu_tables`' numbers."""
    lines = [
        "# Seed 000 antenna-delay calibration, simulated (experiments/calib_liu.py)",
        "",
        "## Table II: combined delays (DW units)",
        "",
        "The simulated devices' true delays are drawn around Decawave's default (2 x 16436 units; "
        "spread assumed) independently of the paper's results: the paper's column shows its hardware, "
        "ours - true is the check.",
        "",
        "| test | method | device | ours | true | ours - true | paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in r["liu_table2"]:
        lines.append(
            f"| {x['test']} | {x['method']} | {x['device']} | {x['ours_units']:.1f} | {x['true_units']:.2f} "
            f"| {x['ours_error_units']:+.1f} | {x['paper_units']} |"
        )
    if r.get("table2_recovery"):
        lines += ["", "Recovery of the drawn delays (Table II devices, all tests):", "",
                  "| method | estimates | mean abs error (units) | max abs (units) | mean abs (m of range) |",
                  "|---|---|---|---|---|"]
        lines += [f"| {x['method']} | {x['n_estimates']} | {x['mean_abs_error_units']:.2f} | {x['max_abs_error_units']:.1f} "
                  f"| {x['mean_abs_error_m_range_equiv']:.4f} |" for x in r["table2_recovery"]]
    lines += [
        "",
        "## Table III: range error after calibration (m), e = d' - d",
        "",
        "| method | distance | ours mean | ours mean abs | ours std | ours IQR | paper mean | paper std | paper IQR |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for x in r["liu_table3"]:
        p = [
            ("-" if x[k] is None else f"{x[k]:.2f}")
            for k in ("paper_mean_m", "paper_std_m", "paper_iqr_m")
        ]
        lines.append(
            f"| {x['method']} | {x['distance_m']} | {x['ours_mean_m']:+.3f} | {x['ours_mean_abs_m']:.3f} | "
            f"{x['ours_std_m']:.3f} | {x['ours_iqr_m']:.3f} | {p[0]} | {p[1]} | {p[2]} |"
        )
    pc = r.get("paper_consistency")
    if pc:
        lines += ["", "## Are the paper's Table II and Table III the same devices?", "",
                  "Truth = the paper's Test-1 IFE delays, settings = its IFE or its Decawave (APS014) delays, "
                  "ranged by our network at 3-9 m. A delay error moves the range by the same amount whatever "
                  "else the hardware adds, so the two settings' Table III means must differ by the implied gap; "
                  f"the paper's means allow at most {pc['paper_table3_gap_bound_m']:.2f} m.", "",
                  "| devices | delay gap (units) | IFE settings mean (m) | Decawave settings mean (m) | implied gap (m) |",
                  "|---|---|---|---|---|"]
        lines += [f"| {x['devices']} | {x['delay_gap_units']:.0f} | {x['ife_settings_mean_m']:+.3f} | "
                  f"{x['decawave_settings_mean_m']:+.3f} | {x['implied_gap_m']:+.3f} |" for x in pc["pairs"]]
        lines += ["", f"Consistent: {pc['consistent']} (smallest implied gap {pc['min_implied_gap_m']:.2f} m). "
                  "The paper's Decawave row of Table III cannot come from its Table II Decawave delays on the "
                  "same devices under a delay model; the configuration of that test is not in the paper."]
    ts = r.get("tail_sensitivity")
    if ts:
        lines += ["", "## Tail sensitivity: APS014 averages, TWS-IFE takes medians", "",
                  "| late-path share | APS014 delay mean err (units) | APS014 rms | TWS-IFE mean err | TWS-IFE rms "
                  "| TWS-IFE refused sets |", "|---|---|---|---|---|---|"]
        for x in ts:
            lines.append(f"| {x['outlier_rate']:.2f} | {x.get('APS014_delay_mean_error_units', float('nan')):+.1f} | "
                         f"{x.get('APS014_delay_rms_units', float('nan')):.1f} | "
                         f"{x.get('TWS-IFE_delay_mean_error_units', float('nan')):+.1f} | "
                         f"{x.get('TWS-IFE_delay_rms_units', float('nan')):.1f} | {x['TWS-IFE_refused_sets']}/{x['device_sets']} |")
    mt = r.get("measured_tails")
    if mt:
        lines += ["", f"Measured ({mt['dataset']}, <= {mt['max_distance_m']:.0f} m, {mt['ranges']} ranges in "
                  f"{mt['groups']} groups): {100 * mt['late_share']:.2f} % of ranges lie more than "
                  f"{mt['margin_m']:.1f} m above their group's median (worst group {100 * mt['late_share_max_group']:.1f} %); "
                  f"mean - median {1000 * mt['mean_minus_median_m_mean']:.1f} mm on average."]
    lines += [
        "",
        "## Delay estimation error, Monte Carlo (DW units)",
        "",
        "| method | devices | mean | mean abs | max abs | rms | rms (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in r["delay_error_monte_carlo"]:
        lines.append(
            f"| {x['method']} | {x['n_devices']} | {x['mean_error_units']:+.2f} | {x['mean_abs_error_units']:.2f} "
            f"| {x['max_abs_error_units']:.1f} | {x['rms_error_units']:.2f} | {x['rms_error_m_range_equiv']:.4f} |"
        )
    lines += [
        "",
        "## Exchanges and time per calibration",
        "",
        "| method | exchanges (mean) | air time (s, 1.67 ms/exchange) | CPU (s) |",
        "|---|---|---|---|",
    ]
    for x in r["exchanges_and_time"]:
        lines.append(
            f"| {x['method']} | {x['exchanges_mean']:.0f} | {x['air_time_s_mean']:.2f} | {x['cpu_time_s_mean']:.3f} |"
        )
    lines += [
        "",
        f"Runtime {r['settings']['runtime_s']:.1f} s, quick={r['settings']['quick']}.",
        "",
    ]
    return "\n".join(lines)
