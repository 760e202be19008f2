"""Plausibility checks: values that pass the contract but cannot be right.

The data contract (:mod:`uwbml.io.schema`) refuses values that are impossible on
their own (a negative distance, a NaN CIR sample).  A table can pass it and still
be wrong as a whole, most often through a unit mistake: ranges in millimetres
stored as metres, anchor positions in centimetres, powers in mW stored as dBm.
Such a table gives plausible-looking wrong answers downstream (a linear
calibration then fits a slope of 1000), so the CLI refuses it before any
command reads it, with a message that names the likely mistake.

Every check is a physical bound, not a fit to a dataset:

``distance_ratio``
    ``measured_distance_m / true_distance_m`` (median over rows with a true
    distance of at least 1 m).  UWB range errors are centimetres in line of sight
    and decimetres to a few metres in NLOS, so the median ratio of a real
    recording stays well inside ``[1/3, 3]``; a unit mistake moves it to 10, 100,
    1000 (or 3.28 for feet).  Where ``true_distance_m`` is absent, the geometric
    distance from the anchor and tag positions stands in; where both exist, the
    true distance is compared with the geometry too (``position_ratio``: positions
    in another unit).
``anchor_spread``
    Triangle inequality in one epoch (one tag position): two anchors heard at
    ranges ``r_i`` and ``r_j`` are at most ``r_i + r_j`` apart, so the anchors of an
    epoch span at most twice its longest range.  Anchor positions in centimetres
    break it by a factor of about 50 in most epochs.
``range_spread``
    The same inequality the other way: ``|r_i - r_j| <= |a_i - a_j|`` up to the
    range errors.  Ranges in millimetres (or positions in kilometres) break it.
``range_magnitude``
    A median range beyond 1 km: no UWB link reaches that far (802.15.4a/z
    chips range over tens to a few hundred metres), so the ranges are not metres.
``power``
    A received power (``rx_power_dbm``, ``fp_power_dbm``) cannot exceed what the
    transmitter may radiate: UWB emission is capped at -41.3 dBm/MHz (FCC 47 CFR
    15.519, ETSI EN 302 065), i.e. about -14 dBm over a 500 MHz channel (the
    device profile's ``link.tx_power_dbm``).  A median above the profile's TX power
    plus 10 dB of antenna gain, or any value above +30 dBm (1 W) or below -250 dBm,
    means the column is not dBm (mW or W values, or a linear register value).

Epochs count for the geometric checks only with at least two anchors at distinct
positions; a finding needs the rule broken in more than half of them
(:data:`EPOCH_SHARE`), so a few NLOS outliers or mislabelled epochs never trip it.
The command-line flag ``--allow-implausible`` skips the checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa

from ..errors import ImplausibleDataError, InvalidValueError

__all__ = [
    "EPOCH_SHARE",
    "RATIO_BAND",
    "CHECKS",
    "RANGE_CHECKS",
    "Finding",
    "check_plausible",
    "plausibility_findings",
]

#: median measured / true distance outside this band is a unit or scale mistake
RATIO_BAND = (1.0 / 3.0, 3.0)
#: true distances below this are left out of the ratio (a 0.3 m range with a 0.5 m NLOS error is legal)
MIN_TRUE_M = 1.0
#: share of epochs that must break a triangle inequality before it is a finding
EPOCH_SHARE = 0.5
#: metres of range error allowed on each side of a triangle inequality
TRIANGLE_SLACK_M = 1.0
#: metres of (NLOS) excess delay allowed in |r_i - r_j| <= |a_i - a_j|
EXCESS_SLACK_M = 20.0
#: a median range beyond this is not metres
MAX_MEDIAN_RANGE_M = 1000.0
#: bounds on any received power in dBm, and the antenna gain allowed above the TX power
POWER_BOUNDS_DBM = (-250.0, 30.0)
ANTENNA_MARGIN_DB = 10.0
#: the regulatory cap over a 500 MHz channel, for devices without a link budget
DEFAULT_TX_POWER_DBM = -14.3

_EPOCH_COLUMNS = ("dataset", "session", "epoch", "tag_id")
_UNITS = (  # factor of the wrong unit to metres, its name
    (1000.0, "millimetres"),
    (100.0, "centimetres"),
    (39.37, "inches"),
    (10.0, "decimetres"),
    (3.2808, "feet"),
    (1e-3, "kilometres"),
)


@dataclass(frozen=True)
class Finding:
    """One failed plausibility check.

    Attributes
    ----------
    check : str
        ``distance_ratio``, ``anchor_spread``, ``range_spread``, ``range_magnitude`` or ``power``.
    column : str
        The column that is most likely wrong.
    message : str
        What was measured, the rule it breaks and the likely mistake.
    """

    check: str
    column: str
    message: str


def _unit_guess(factor: float) -> str:
    """Name the unit whose conversion factor is closest to ``factor`` (within 15 %)."""
    for f, name in _UNITS:
        if abs(np.log(factor / f)) < np.log(1.15):
            return name
    return ""


def _numeric(df: pd.DataFrame, name: str) -> np.ndarray | None:
    if name not in df.columns:
        return None
    return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)


def _ratio_finding(num: np.ndarray, den: np.ndarray, num_name: str, den_name: str,
                   what: str, check: str = "distance_ratio") -> Finding | None:
    ok = np.isfinite(num) & np.isfinite(den) & (den >= MIN_TRUE_M) & (num > 0)
    if not ok.any():
        return None
    ratio = float(np.median(num[ok] / den[ok]))
    lo, hi = RATIO_BAND
    if lo <= ratio <= hi:
        return None
    if den_name.startswith("the anchor"):
        unit = _unit_guess(ratio if ratio > 1 else 1.0 / ratio)
        guess = (f"the anchor or tag positions (anchor_*_m, tag_*_m) or {num_name} are not metres"
                 + (f" ({unit}?)" if unit else f" (a factor of {max(ratio, 1 / ratio):.3g})"))
    elif ratio > 1:
        unit = _unit_guess(ratio)
        guess = (f"{num_name} looks like {unit}, not metres (or {den_name} is in a unit {ratio:.3g}x larger)"
                 if unit else f"a scale factor of {ratio:.3g} between them")
    else:
        unit = _unit_guess(1.0 / ratio)
        guess = (f"{den_name} looks like {unit}, not metres (or {num_name} is in a unit {1 / ratio:.3g}x larger)"
                 if unit else f"a scale factor of {1 / ratio:.3g} between them")
    offset = float(np.median(num[ok] - den[ok]))
    spread = float(np.median(np.abs(num[ok] - den[ok] - offset)))
    if not unit and ratio > 1 and spread < 0.05 * abs(offset):  # nearly constant: an offset, not a scale
        guess += (f", or a constant offset of {offset:.4g} m (raw ranges before antenna-delay calibration? "
                  "`uwbml calibrate antenna-delay` reads them as they are)")
    return Finding(
        check, num_name if ratio > 1 else den_name,
        f"{num_name} is {ratio:.4g}x {what} (median over {int(ok.sum())} rows with {den_name} >= "
        f"{MIN_TRUE_M:g} m; UWB range errors keep it within {lo:.2g}..{hi:g}): {guess}; every *_m column is metres",
    )


def _epoch_codes(df: pd.DataFrame) -> np.ndarray:
    keys = [c for c in _EPOCH_COLUMNS if c in df.columns]
    if "epoch" not in keys:
        return np.zeros(0, dtype=np.int64)
    return df.groupby(keys, sort=False, dropna=False).ngroup().to_numpy()


def _geometry_findings(df: pd.DataFrame, r: np.ndarray) -> list[Finding]:
    ax, ay = _numeric(df, "anchor_x_m"), _numeric(df, "anchor_y_m")
    if ax is None or ay is None:
        return []
    az = _numeric(df, "anchor_z_m")
    coords = [ax, ay] + ([az] if az is not None and np.isfinite(az).any() else [])
    if az is not None and len(coords) == 3:
        coords[2] = np.where(np.isfinite(az), az, 0.0)
    ok = np.isfinite(r) & np.isfinite(ax) & np.isfinite(ay)
    if ok.sum() < 2:
        return []
    codes = _epoch_codes(df)
    if codes.size == 0:
        return []
    codes, r = codes[ok], r[ok]
    pos = np.stack([c[ok] for c in coords], axis=1)
    n = int(codes.max()) + 1
    r_max = np.full(n, -np.inf)
    r_min = np.full(n, np.inf)
    np.maximum.at(r_max, codes, r)
    np.minimum.at(r_min, codes, r)
    lo = np.full((n, pos.shape[1]), np.inf)
    hi = np.full((n, pos.shape[1]), -np.inf)
    np.minimum.at(lo, codes, pos)
    np.maximum.at(hi, codes, pos)
    diag = np.sqrt(((hi - lo) ** 2).sum(axis=1))  # bounding-box diagonal >= widest anchor pair
    widest_lower = diag / np.sqrt(pos.shape[1])  # the widest pair spans at least diag / sqrt(dims)
    valid = diag > 0  # epochs with two anchors at distinct positions
    n_valid = int(valid.sum())
    if n_valid == 0:
        return []
    out = []
    too_wide = valid & (widest_lower > 2.0 * r_max + TRIANGLE_SLACK_M)
    if too_wide.sum() > EPOCH_SHARE * n_valid:
        e = int(np.argmax(too_wide))
        out.append(Finding(
            "anchor_spread", "anchor_x_m",
            f"in {int(too_wide.sum())} of {n_valid} epochs the anchors heard span more than twice the "
            f"longest range (e.g. epoch {e}: anchors at least {widest_lower[e]:.4g} m apart, longest range "
            f"{r_max[e]:.4g} m), which no tag position allows: "
            + "the anchor positions look like centimetres or millimetres, not metres (or the ranges like a "
            "unit larger than metres, or the epoch column groups different tag positions)",
        ))
    too_long = valid & (r_max - r_min > diag + EXCESS_SLACK_M)
    if too_long.sum() > EPOCH_SHARE * n_valid:
        e = int(np.argmax(too_long))
        out.append(Finding(
            "range_spread", "measured_distance_m",
            f"in {int(too_long.sum())} of {n_valid} epochs the ranges differ by more than the anchors' "
            f"spacing plus {EXCESS_SLACK_M:g} m (e.g. epoch {e}: ranges {r_min[e]:.4g}..{r_max[e]:.4g} m, anchors "
            f"within {diag[e]:.4g} m), which no tag position allows: "
            + "the ranges look like millimetres or centimetres, not metres (or the anchor positions like a "
            "unit larger than metres)",
        ))
    return out


def _geometric_distance(df: pd.DataFrame) -> np.ndarray | None:
    cols = [_numeric(df, f"{w}_{a}_m") for a in "xy" for w in ("anchor", "tag")]
    if any(c is None for c in cols):
        return None
    ax, tx, ay, ty = cols
    d2 = (ax - tx) ** 2 + (ay - ty) ** 2
    az, tz = _numeric(df, "anchor_z_m"), _numeric(df, "tag_z_m")
    if az is not None and tz is not None:
        dz = az - tz
        d2 = d2 + np.where(np.isfinite(dz), dz, 0.0) ** 2
    return np.sqrt(d2)


def _device_tx_power(df: pd.DataFrame) -> np.ndarray:
    from ..devices import get_device

    tx = np.full(len(df), DEFAULT_TX_POWER_DBM)
    if "device" not in df.columns:
        return tx
    dev = df["device"].astype(object).to_numpy()
    for d in pd.unique(dev):
        try:
            power = get_device(str(d)).link.tx_power_dbm
        except Exception:  # noqa: BLE001 - an unknown device is the contract's error, not this one's
            continue
        tx[dev == d] = power
    return tx


def _power_findings(df: pd.DataFrame) -> list[Finding]:
    out = []
    tx = None
    for name in ("rx_power_dbm", "fp_power_dbm"):
        p = _numeric(df, name)
        if p is None or not np.isfinite(p).any():
            continue
        ok = np.isfinite(p)
        lo, hi = POWER_BOUNDS_DBM
        bad = ok & ((p < lo) | (p > hi))
        if bad.any():
            row = int(np.argmax(bad))
            out.append(Finding(
                "power", name,
                f"column {name!r}, row {row}: {p[row]:.6g} dBm, and {int(bad.sum())} of {int(ok.sum())} values "
                f"outside {lo:g}..{hi:g} dBm, is no received power: the column is not dBm",
            ))
            continue
        tx = _device_tx_power(df) if tx is None else tx
        median, cap = float(np.median(p[ok])), float(np.median(tx[ok])) + ANTENNA_MARGIN_DB
        if median > cap:
            guess = ("values near 0 dBm are what mW or W values (1e-9..1e-6) become when read as dBm"
                     if abs(median) < 1.0 else "is it a linear register value or a gain?")
            out.append(Finding(
                "power", name,
                f"median {name} {median:.4g} dBm exceeds what a UWB transmitter may radiate (at most "
                f"{cap - ANTENNA_MARGIN_DB:.3g} dBm under the -41.3 dBm/MHz limit, +{ANTENNA_MARGIN_DB:g} dB antenna "
                f"gain): the column is not dBm ({guess}); map it with unit: mW or W, or convert to dBm",
            ))
    return out


#: the checks on the measured ranges: skipped for raw ranges before antenna-delay calibration
RANGE_CHECKS = ("distance_ratio", "range_magnitude", "range_spread", "anchor_spread")
CHECKS = (*RANGE_CHECKS, "position_ratio", "power")


def plausibility_findings(data: pd.DataFrame | pa.Table, *, skip: tuple[str, ...] = ()) -> list[Finding]:
    """Run every plausibility check on a contract table; return what failed.

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        Contract rows (extra columns are ignored).
    skip : tuple of str
        Checks not to run (names in :data:`CHECKS`); :data:`RANGE_CHECKS` for raw
        ranges that still carry the antenna delays (``uwbml calibrate antenna-delay``).

    Returns
    -------
    list of Finding
        Empty when the table is plausible.  See the module docstring for the rules.
    """
    df = data.to_pandas() if isinstance(data, pa.Table) else data
    if len(df) == 0:
        return []
    unknown = set(skip) - set(CHECKS)
    if unknown:
        raise InvalidValueError(f"unknown plausibility checks {sorted(unknown)}; known: {', '.join(CHECKS)}")
    out: list[Finding] = []
    r = _numeric(df, "measured_distance_m")
    true = _numeric(df, "true_distance_m")
    geo = _geometric_distance(df)
    if r is not None:
        finite = r[np.isfinite(r)]
        if finite.size and float(np.median(finite)) > MAX_MEDIAN_RANGE_M:
            med = float(np.median(finite))
            out.append(Finding(
                "range_magnitude", "measured_distance_m",
                f"median measured_distance_m {med:.6g} m: no UWB link ranges beyond about "
                f"{MAX_MEDIAN_RANGE_M:g} m, so the ranges are not metres (millimetres read as metres are 1000x "
                "too large)",
            ))
        has_true = true is not None and np.isfinite(true).any()
        if has_true:
            f = _ratio_finding(r, true, "measured_distance_m", "true_distance_m", "true_distance_m")
            out += [f] if f else []
        elif geo is not None:
            f = _ratio_finding(r, geo, "measured_distance_m", "the anchor-tag distance",
                               "the distance between the anchor and tag positions")
            out += [f] if f else []
        out += _geometry_findings(df, r)
    if true is not None and geo is not None and "position_ratio" not in skip:
        f = _ratio_finding(true, geo, "true_distance_m", "the anchor-tag distance",
                           "the distance between the anchor and tag positions", check="position_ratio")
        out += [f] if f else []
    if "power" not in skip:
        out += _power_findings(df)
    return [f for f in out if f.check not in skip]


def check_plausible(data: pd.DataFrame | pa.Table, *, source: str, skip: tuple[str, ...] = ()) -> None:
    """Raise :class:`~uwbml.errors.ImplausibleDataError` if any plausibility check fails.

    Parameters
    ----------
    data : pandas.DataFrame or pyarrow.Table
        Contract rows.
    source : str
        Name of the data in the message (the file or shard directory).
    skip : tuple of str
        Checks not to run, as in :func:`plausibility_findings`.

    Raises
    ------
    ImplausibleDataError
        One line per failed check, each naming the column, what was measured and
        the likely unit mistake.

    Examples
    --------
    >>> import pandas as pd
    >>> from uwbml.io.plausibility import check_plausible
    >>> df = pd.DataFrame({"measured_distance_m": [3010.0, 5020.0], "true_distance_m": [3.0, 5.0]})
    >>> check_plausible(df, source="run.csv")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    uwbml.errors.ImplausibleDataError: run.csv: implausible values ...measured_distance_m looks like millimetres...
    """
    findings = plausibility_findings(data, skip=skip)
    if findings:
        lines = "; ".join(f"[{f.check}] {f.message}" for f in findings)
        raise ImplausibleDataError(
            f"{source}: implausible values ({len(findings)} check{'s' if len(findings) > 1 else ''} failed): "
            f"{lines}. Fix the units, or pass --allow-implausible if the values are right"
        )
