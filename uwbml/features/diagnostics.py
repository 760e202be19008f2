"""Model inputs from the chip's diagnostic registers alone: no CIR needed (issue 14).

Most DW1000 / DW3000 logs, and most public LOS/NLOS sets, keep the chip's diagnostic
registers but not the 1016-tap accumulator.  :class:`DiagnosticFeatures`
(``diagnostic_features``) turns them into a feature vector in units that do not depend on
the preamble length or the logging firmware:

=======================  =========  ====================================================
feature                  unit       definition
=======================  =========  ====================================================
``measured_distance_m``  m          the reported range
``rx_power_dbm``         dBm        RX level (DW1000 UM 4.7.2), column ``rx_power_dbm``
``fp_power_dbm``         dBm        first-path level (UM 4.7.1), column ``fp_power_dbm``
``power_diff_db``        dB         ``rx_power_dbm - fp_power_dbm`` (> 6 dB: likely NLOS,
                                    Decawave APS006 part 3)
``fp_ampl{1,2,3}_db``    dB         ``20 log10(FP_AMPLk / RXPACC)``: first-path amplitude
                                    per accumulated symbol
``fp_snr_db``            dB         ``20 log10(sqrt(F1^2+F2^2+F3^2) / STD_NOISE)``
``max_noise_db``         dB         ``20 log10(MAX_NOISE / STD_NOISE)``: noise peakiness
``cir_power_db``         dB         ``10 log10(CIR_PWR / RXPACC^2)``
``rxpacc``               symbols    preamble symbols accumulated (RXPACC)
=======================  =========  ====================================================

Registers are looked up in the contract columns first (``noise_std``) and then in the
``diag`` map under every name in :data:`REGISTER_ALIASES` (the DW1000 User Manual names,
Decawave's DecaRanging names, the Hanyang 2025 log header, ...).  Where a log has the CIR but
not the first-path amplitudes (Kolakowski 2018), ``FP_AMPLk`` is read off the CIR at tap
``floor(fp_index) + k`` as the chip defines it (UM 7.2.15), and ``STD_NOISE`` as the
per-quadrature standard deviation of the taps more than 20 ns before the first path.

``fit`` keeps the features whose inputs are present in at least ``min_coverage`` of the
training rows and records why the others were dropped (:attr:`dropped_`); ``transform``
then needs exactly those inputs (:attr:`required_inputs`), and :meth:`row_status` names the
rows that lack one (``missing_diagnostics``) before any model runs.
"""

from __future__ import annotations

import warnings
from typing import ClassVar

import numpy as np
import pandas as pd

from ..errors import DataValidationError, InvalidTypeError, InvalidValueError
from . import representation as _rep

__all__ = ["DIAGNOSTIC_FEATURES", "REGISTER_ALIASES", "DiagnosticFeatures", "register_values"]

#: every feature :class:`DiagnosticFeatures` can make, in order
DIAGNOSTIC_FEATURES: tuple[str, ...] = (
    "measured_distance_m",
    "rx_power_dbm",
    "fp_power_dbm",
    "power_diff_db",
    "fp_ampl1_db",
    "fp_ampl2_db",
    "fp_ampl3_db",
    "fp_snr_db",
    "max_noise_db",
    "cir_power_db",
    "rxpacc",
)

#: canonical register -> names it goes by (contract column first, then ``diag`` keys)
REGISTER_ALIASES: dict[str, tuple[str, ...]] = {
    "fp_ampl1": ("FP_AMPL1", "FirstPathAmp1", "fp_ampl1", "FPAmpl1", "F1"),
    "fp_ampl2": ("FP_AMPL2", "FirstPathAmp2", "fp_ampl2", "FPAmpl2", "F2"),
    "fp_ampl3": ("FP_AMPL3", "FirstPathAmp3", "fp_ampl3", "FPAmpl3", "F3"),
    "rxpacc": ("RXPACC", "Rx Preamble Count", "rxpacc", "PSC", "RXPACC_NOSAT"),
    "noise_std": ("noise_std", "STD_NOISE", "Standard Noise", "std_noise"),
    "max_noise": ("MAX_NOISE", "maxNoise", "max_noise"),
    "cir_power": ("CIR_PWR", "Max Growth CIR", "cir_power", "CIR_POWER"),
}

#: registers each feature is computed from (besides the column of the same name)
_NEEDS: dict[str, tuple[str, ...]] = {
    "measured_distance_m": ("measured_distance_m",),
    "rx_power_dbm": ("rx_power_dbm",),
    "fp_power_dbm": ("fp_power_dbm",),
    "power_diff_db": ("rx_power_dbm", "fp_power_dbm"),
    "fp_ampl1_db": ("fp_ampl1", "rxpacc"),
    "fp_ampl2_db": ("fp_ampl2", "rxpacc"),
    "fp_ampl3_db": ("fp_ampl3", "rxpacc"),
    "fp_snr_db": ("fp_ampl1", "fp_ampl2", "fp_ampl3", "noise_std"),
    "max_noise_db": ("max_noise", "noise_std"),
    "cir_power_db": ("cir_power", "rxpacc"),
    "rxpacc": ("rxpacc",),
}

#: a tap this far (ns) before the first path counts as noise for a STD_NOISE read off the CIR
_NOISE_GUARD_NS = 20.0


def _column(frame: pd.DataFrame, name: str) -> np.ndarray:
    return pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=np.float64)


_CIR_REGISTERS = ("fp_ampl1", "fp_ampl2", "fp_ampl3", "noise_std")


def _from_cir(frame: pd.DataFrame, registers) -> dict[str, np.ndarray]:
    """``FP_AMPLk`` / ``STD_NOISE`` read off complex-baseband CIRs (NaN elsewhere), one pass."""
    from ..devices import get_device

    out = {r: np.full(len(frame), np.nan) for r in registers}
    if not {"cir_re", "cir_im", "fp_index", "cir_period_ns", "device"} <= set(frame.columns):
        return out
    has = (frame["cir_re"].notna() & frame["cir_im"].notna()).to_numpy().copy()
    fp = _column(frame, "fp_index")
    has &= np.isfinite(fp)
    if not has.any():
        return out
    values = frame["cir_re"].to_numpy()
    lengths = np.zeros(len(frame), dtype=np.int64)
    lengths[has] = np.fromiter(map(len, values[has]), dtype=np.int64, count=int(has.sum()))
    keys = pd.DataFrame({
        "d": frame["device"].astype(str).to_numpy(),
        "t": lengths,
        "p": np.round(_column(frame, "cir_period_ns"), 9),
    })
    rows = np.flatnonzero(has)
    for (dev, taps, period), sub in keys.iloc[rows].groupby(["d", "t", "p"], sort=False).indices.items():
        pos = rows[sub]
        try:
            if get_device(dev).cir_kind != "complex_baseband" or taps < 8 or not period > 0:
                continue
        except Exception:  # noqa: BLE001 - unknown device: no CIR reading, the row is just missing it
            continue
        re = _stack(frame["cir_re"].to_numpy()[pos])
        im = _stack(frame["cir_im"].to_numpy()[pos])
        if re.shape != im.shape:
            continue
        fl = np.floor(fp[pos]).astype(np.int64)
        r = np.arange(len(pos))
        for reg in registers:
            if reg.startswith("fp_ampl"):
                idx = fl + int(reg[-1])
                inside = (idx >= 0) & (idx < taps)
                vals = np.full(len(pos), np.nan)
                vals[inside] = np.hypot(re[r[inside], idx[inside]], im[r[inside], idx[inside]])
            else:  # noise_std: per-quadrature std of the taps before the guard
                end = fl - int(np.ceil(_NOISE_GUARD_NS / period))
                mask = np.arange(taps)[None, :] < end[:, None]
                z = np.where(mask, 1.0, np.nan)
                with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # rows without noise taps -> NaN
                    sd = np.sqrt((np.nanvar(re * z, axis=1) + np.nanvar(im * z, axis=1)) / 2.0)
                vals = np.where(mask.sum(axis=1) >= 16, sd, np.nan)
            out[reg][pos] = vals
    return out


def _stack(values: np.ndarray) -> np.ndarray:
    """Row buffers as one float64 array: ``np.stack`` of them, one concatenation when they share a length."""
    lengths = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
    if len(values) and (lengths == lengths[0]).all():
        return np.concatenate(values).reshape(len(values), int(lengths[0])).astype(np.float64)
    return np.stack([np.asarray(v, dtype=np.float64) for v in values])


def _registers(frame: pd.DataFrame, registers, *, from_cir: bool) -> tuple[dict, dict]:
    """:func:`register_values` for several registers, the CIR read once."""
    vals, src = {}, {}
    diag = _diag_map(frame)
    for r in registers:
        vals[r], src[r] = register_values(frame, r, from_cir=False, _diag=diag)
    if from_cir:
        want = [r for r in registers if r in _CIR_REGISTERS and np.isnan(vals[r]).any()]
        if want:
            miss = np.flatnonzero(np.logical_or.reduce([np.isnan(vals[r]) for r in want]))
            got = _from_cir(frame.iloc[miss], want)
            for r in want:
                fill = np.isnan(vals[r][miss]) & np.isfinite(got[r])
                if fill.any():
                    vals[r][miss[fill]] = got[r][fill]
                    src[r] = "+".join(x for x in (src[r], "cir") if x)
    return vals, src


def _diag_map(frame: pd.DataFrame):
    """The ``diag`` column as one Arrow map array (None without the column), converted once."""
    import pyarrow as pa

    from ..io.parquet import diag_arrow

    if "diag" not in frame.columns:
        return None
    try:
        arr = diag_arrow(frame["diag"])
        return arr if arr is not None else pa.array(frame["diag"].tolist(), type=pa.map_(pa.string(), pa.float64()))
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError) as exc:
        raise DataValidationError(f"column diag is not a map of diagnostic name -> number: {exc}") from exc


def _lookup(diag, key: str, n: int) -> np.ndarray:
    import pyarrow as pa
    import pyarrow.compute as pc

    if diag is None:
        return np.full(n, np.nan)
    return pc.map_lookup(diag, pa.scalar(key, pa.string()), "first").to_numpy(zero_copy_only=False).astype(float)


def register_values(frame: pd.DataFrame, register: str, *, from_cir: bool = True,
                    _diag=False) -> tuple[np.ndarray, str | None]:
    """One register for every row, and where it came from (``None``: nowhere).

    Parameters
    ----------
    frame : DataFrame
        Data-contract rows.
    register : str
        A key of :data:`REGISTER_ALIASES`, or a contract column (``rx_power_dbm`` ...).
    from_cir : bool
        Read ``FP_AMPLk`` / ``STD_NOISE`` off the CIR for rows whose log lacks them.

    Returns
    -------
    values : ndarray of float64, shape (n,), NaN where the row has no value
    source : str or None
        ``"column <name>"``, ``"diag <key>"``, ``"cir"`` or a combination joined by ``+``.
    """
    n = len(frame)
    vals = np.full(n, np.nan)
    sources: list[str] = []
    names = REGISTER_ALIASES.get(register, (register,))
    diag = _diag_map(frame) if _diag is False else _diag
    for name in names:
        if name in frame.columns and name != "diag":
            v = _column(frame, name)
            src = f"column {name}"
        else:
            v = _lookup(diag, name, n)
            src = f"diag {name}"
        fill = np.isnan(vals) & np.isfinite(v)
        if fill.any():
            vals[fill] = v[fill]
            sources.append(src)
        if not np.isnan(vals).any():
            break
    if from_cir and register in _CIR_REGISTERS and np.isnan(vals).any():
        miss = np.flatnonzero(np.isnan(vals))
        v = _from_cir(frame.iloc[miss], [register])[register]
        if np.isfinite(v).any():
            vals[miss] = np.where(np.isnan(vals[miss]), v, vals[miss])
            sources.append("cir")
    return vals, ("+".join(sources) or None)


def _db20(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return 20.0 * np.log10(np.where(x > 0, x, np.nan))


def _compute(reg: dict[str, np.ndarray], name: str) -> np.ndarray:
    if name in ("measured_distance_m", "rx_power_dbm", "fp_power_dbm", "rxpacc"):
        return reg[name]
    if name == "power_diff_db":
        return reg["rx_power_dbm"] - reg["fp_power_dbm"]
    if name.startswith("fp_ampl"):
        return _db20(reg[name[:-3]] / reg["rxpacc"])
    if name == "fp_snr_db":
        return _db20(np.sqrt(reg["fp_ampl1"] ** 2 + reg["fp_ampl2"] ** 2 + reg["fp_ampl3"] ** 2) / reg["noise_std"])
    if name == "max_noise_db":
        return _db20(reg["max_noise"] / reg["noise_std"])
    if name == "cir_power_db":
        return 0.5 * _db20(reg["cir_power"] / reg["rxpacc"] ** 2)
    raise InvalidValueError(f"unknown diagnostic feature {name!r}; known: {', '.join(DIAGNOSTIC_FEATURES)}")


@_rep.register_representation
class DiagnosticFeatures(_rep.Representation):
    """Diagnostic-register features (:data:`DIAGNOSTIC_FEATURES`), no CIR needed.

    Parameters
    ----------
    features : sequence of str, optional
        The features to consider (default: all of :data:`DIAGNOSTIC_FEATURES`).
    min_coverage : float
        ``fit`` keeps a feature when its inputs are finite in at least this share of the
        training rows (default 0.95); the rest are listed in :attr:`dropped_` with the reason.
    from_cir : bool
        Read missing first-path amplitudes / noise std off the CIR where there is one.
    """

    name = "diagnostic_features"
    kind = "vector"
    needs_cir: ClassVar[bool] = False
    _params = ("features", "min_coverage", "from_cir")

    def __init__(self, features: list[str] | tuple[str, ...] | None = None, min_coverage: float = 0.95,
                 from_cir: bool = True) -> None:
        # kept as given (scikit-learn's clone checks the constructor stores its arguments unchanged)
        feats = features if features is not None else list(DIAGNOSTIC_FEATURES)
        unknown = [f for f in feats if f not in DIAGNOSTIC_FEATURES]
        if unknown:
            raise InvalidValueError(f"unknown diagnostic feature(s) {unknown}; known: {', '.join(DIAGNOSTIC_FEATURES)}")
        if not 0.0 < float(min_coverage) <= 1.0:
            raise InvalidValueError(f"min_coverage must be in (0, 1], got {min_coverage!r}")
        self.features = feats
        self.min_coverage = float(min_coverage)
        self.from_cir = bool(from_cir)
        self.selected_: list[str] | None = None
        self.dropped_: dict[str, str] = {}
        self.sources_: dict[str, str | None] = {}

    # --------------------------------------------------------------- inputs
    def _registers(self, frame: pd.DataFrame, names) -> tuple[dict[str, np.ndarray], dict[str, str | None]]:
        return _registers(frame, sorted({r for f in names for r in _NEEDS[f]}), from_cir=self.from_cir)

    @property
    def required_inputs(self) -> list[str]:
        """Registers a row must carry (after ``fit``)."""
        names = self.selected_ if self.selected_ is not None else self.features
        return sorted({r for f in names for r in _NEEDS[f]})

    @property
    def feature_names(self) -> list[str]:
        return list(self.selected_ if self.selected_ is not None else self.features)

    def fit(self, frame: pd.DataFrame, y=None) -> DiagnosticFeatures:  # noqa: ARG002 - sklearn signature
        """Choose the features whose inputs the training rows carry."""
        if not isinstance(frame, pd.DataFrame) or frame.empty:
            raise DataValidationError("diagnostic_features: fit needs a non-empty DataFrame of data-contract rows")
        reg, src = self._registers(frame, self.features)
        cover = {r: float(np.isfinite(v).mean()) for r, v in reg.items()}
        selected, dropped = [], {}
        for f in self.features:
            low = [r for r in _NEEDS[f] if cover[r] < self.min_coverage]
            if low:
                dropped[f] = "; ".join(
                    f"{r} present in {100 * cover[r]:.0f} % of the rows (looked for: "
                    f"{', '.join(REGISTER_ALIASES.get(r, (r,)))})" for r in low)
            else:
                selected.append(f)
        if not selected:
            absent = [r for r in sorted(cover) if cover[r] < self.min_coverage]
            raise DataValidationError(
                "diagnostic_features: the training rows carry none of the inputs of any feature; missing: "
                + ", ".join(f"{r} ({100 * cover[r]:.0f} %)" for r in absent)
                + ". Registers are read from the contract columns and the diag map under: "
                + "; ".join(f"{r}: {', '.join(REGISTER_ALIASES[r])}" for r in absent if r in REGISTER_ALIASES))
        self.selected_, self.dropped_ = selected, dropped
        self.sources_ = {r: src[r] for r in self.required_inputs}
        return self

    def transform_status(self, frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
        """The feature matrix and each row's status, the registers read once.

        Returns
        -------
        X : ndarray of float32, shape (n, n_features)
        status : ndarray of object, shape (n,)
            ``"ok"`` or ``"missing_diagnostics"`` (a required register absent or not finite).
        """
        if not isinstance(frame, pd.DataFrame):
            raise InvalidTypeError(f"frame must be a pandas DataFrame of data-contract rows; got {type(frame).__name__}")
        if "measured_distance_m" in self.feature_names and "measured_distance_m" not in frame.columns:
            raise DataValidationError("frame lacks column 'measured_distance_m' (diagnostic_features uses the range)")
        reg, _ = self._registers(frame, self.feature_names)
        ok = np.ones(len(frame), dtype=bool)
        for r in self.required_inputs:
            ok &= np.isfinite(reg[r])
        with np.errstate(invalid="ignore", divide="ignore"):
            cols = [_compute(reg, f) for f in self.feature_names]
        X = np.column_stack(cols).astype(np.float32) if cols else np.zeros((len(frame), 0), np.float32)
        return X, np.where(ok, "ok", "missing_diagnostics").astype(object)

    def row_status(self, frame: pd.DataFrame) -> np.ndarray:
        """``"ok"`` or ``"missing_diagnostics"`` per row (see :meth:`transform_status`)."""
        return self.transform_status(frame)[1]

    def transform(self, frame: pd.DataFrame) -> np.ndarray:
        return self.transform_status(frame)[0]

    # ---------------------------------------------------------------- state
    def _fitted_state(self) -> dict:
        return {"selected": self.selected_, "dropped": self.dropped_, "sources": self.sources_}

    def _set_fitted_state(self, state: dict) -> None:
        sel = state.get("selected")
        if sel is not None:
            unknown = [f for f in sel if f not in DIAGNOSTIC_FEATURES]
            if unknown:
                raise InvalidValueError(f"diagnostic_features state names unknown feature(s) {unknown}")
            self.selected_ = list(sel)
        self.dropped_ = dict(state.get("dropped") or {})
        self.sources_ = dict(state.get("sources") or {})
