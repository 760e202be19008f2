"""Channel-impulse-response (CIR) features, vectorised over a batch of CIRs.

Two feature sets from the thesis publications:

* :func:`cir_statistics` -- the cross-device CIR statistics of P3 (sec. 5.3,
  Table 3): number of significant peaks, delay between the first and the last
  significant peak, energy, mean excess delay (MED) and RMS delay spread.
* :func:`p4_features` -- the six LOS/NLOS features of P4 (sec. III-C: energy,
  maximum amplitude, mean excess delay, RMS delay spread, kurtosis and the
  TOA-to-maximum delay) plus rise time, first-path power ratio and the number of
  significant peaks.

Conventions (shared by every function here)
-------------------------------------------
* ``cir`` is an ndarray of shape ``(n, taps)``, real or complex, exactly as the
  device reports it.  The *magnitude* ``|cir|`` is what P3 compares across
  devices ("we use the absolute value of the CIR"), so peak search, maximum
  amplitude, kurtosis and rise time use ``|cir|`` for both kinds.
* ``kind`` says what the samples are: ``"amplitude"`` (coherent receivers;
  power = ``|cir|**2``) or ``"energy"`` (energy-detection receivers such as
  3db, whose samples already are non-negative energies; power = ``cir``).
* ``toa_index`` is the fractional first-path (TOA) index, in samples, one per
  CIR.  P3 computes energy, MED and RMS "on the CIR starting from the TOA until
  the end of the buffer"; here that window starts at sample
  ``floor(toa_index)`` (the sample holding the TOA, so a first path whose peak
  falls between two samples is not cut), and excess delays are measured from
  the fractional TOA: ``tau_k = (k - toa_index) * period_ns`` (the first
  sample of the window may therefore have a delay in ``(-period_ns, 0]``).
* Energy is the plain sum of power samples (native units squared for
  ``"amplitude"``, native units for ``"energy"``); no ``dt`` factor, as in P3.
* Quantities that are undefined for a row (zero energy, no significant peak)
  are NaN for that row; nothing is raised for them.

Batches are processed in chunks of rows that fit the CPU cache, ordered by TOA so the
post-TOA window of a chunk is computed on its own columns only (see :class:`uwbml.features.cir_kernels.Window`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..errors import DataValidationError, InvalidValueError
from . import cir_kernels as _k

__all__ = [
    "CirKind",
    "CIR_STATISTICS_KEYS",
    "P4_FEATURES",
    "P4_FEATURE_KEYS",
    "significant_peaks",
    "cir_statistics",
    "p4_features",
    "feature_matrix",
]

CirKind = Literal["amplitude", "energy"]

#: keys returned by :func:`cir_statistics`
CIR_STATISTICS_KEYS: tuple[str, ...] = ("n_peaks", "first_last_ns", "energy", "med_ns", "rms_ns")

#: the six features of P4 sec. III-C, in the paper's order
P4_FEATURES: tuple[str, ...] = (
    "energy",
    "max_amplitude",
    "mean_excess_delay_ns",
    "rms_delay_spread_ns",
    "kurtosis",
    "toa_to_max_ns",
)

#: every key returned by :func:`p4_features`
P4_FEATURE_KEYS: tuple[str, ...] = P4_FEATURES + (
    "rise_time_ns",
    "first_path_power_ratio",
    "n_peaks",
)

# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------
def _check_cir(cir, kind: str) -> np.ndarray:
    if kind not in ("amplitude", "energy"):
        raise InvalidValueError(
            f"kind must be 'amplitude' (power = |cir|**2) or 'energy' (samples are energies); got {kind!r}"
        )
    arr = np.asarray(cir)
    if arr.ndim != 2:
        raise DataValidationError(
            f"cir must have shape (n, taps); got shape {arr.shape}. Pass cir[None, :] for a single CIR."
        )
    if arr.shape[1] < 3:
        raise DataValidationError(f"cir needs at least 3 taps to find peaks; got {arr.shape[1]}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise DataValidationError(f"cir must be numeric; got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise DataValidationError(f"cir contains NaN or inf (first bad row {bad})")
    if kind == "energy":
        if np.iscomplexobj(arr):
            raise DataValidationError(
                "kind='energy' expects real, non-negative energies but cir is complex; use kind='amplitude'"
            )
        if arr.size and arr.min() < 0:
            bad = int(np.argwhere(arr < 0)[0, 0])
            raise DataValidationError(
                f"kind='energy' expects non-negative energies; row {bad} has negative samples. "
                "Use kind='amplitude' for signed CIRs."
            )
    return arr


def _check_period(period_ns) -> float:
    p = float(period_ns)
    if not np.isfinite(p) or p <= 0:
        raise InvalidValueError(f"period_ns must be a positive CIR sample period in ns; got {period_ns!r}")
    return p


def _check_toa(toa_index, n: int, taps: int) -> np.ndarray:
    toa = np.asarray(toa_index, dtype=float)
    if toa.ndim == 0:
        toa = np.full(n, float(toa))
    if toa.shape != (n,):
        raise DataValidationError(f"toa_index must have shape ({n},) to match cir; got {toa.shape}")
    bad = ~np.isfinite(toa) | (toa < 0) | (toa >= taps)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataValidationError(
            f"toa_index must be a finite sample index in [0, {taps}); row {i} has {toa[i]!r}"
        )
    return toa


def _separation_samples(min_separation_ns: float, period_ns: float) -> int:
    if not np.isfinite(min_separation_ns) or min_separation_ns < 0:
        raise InvalidValueError(f"min_separation_ns must be >= 0 ns; got {min_separation_ns!r}")
    # ceil as in scipy.signal.find_peaks(distance=...); the 1e-9 guards 2.0/0.5 -> 4.000000001
    return max(1, int(np.ceil(min_separation_ns / period_ns - 1e-9)))


def _magnitude_power(arr: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    amp = np.abs(arr).astype(np.float64, copy=False)
    power = amp * amp if kind == "amplitude" else amp
    return amp, power


def significant_peaks(
    cir: np.ndarray,
    period_ns: float,
    *,
    kind: CirKind = "amplitude",
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> np.ndarray:
    """Mask of the significant peaks of each CIR (P3 sec. 5.3).

    A significant peak is a local maximum of ``|cir|`` that exceeds
    ``rel_height`` times the CIR's maximum magnitude, with peaks closer than
    ``min_separation_ns`` resolved in favour of the higher one.  The search runs
    on the raw CIR (the whole buffer, not only after the TOA), as in P3.

    Parameters
    ----------
    cir : ndarray of shape (n, taps)
        Real or complex CIRs as reported by the device.
    period_ns : float
        CIR sample period, ns.
    kind : {"amplitude", "energy"}
        Only validated here (the search uses ``|cir|`` either way).
    rel_height : float
        Threshold as a fraction of the maximum magnitude (P3: 0.25).
    min_separation_ns : float
        Minimum time between two peaks, ns (P3: 2 ns).  Converted to
        ``ceil(min_separation_ns / period_ns)`` samples, as
        ``scipy.signal.find_peaks(distance=...)`` does.

    Returns
    -------
    ndarray of bool, shape (n, taps)
        True at the sample index of each significant peak.  Equal to
        ``find_peaks(|cir|[i], height=<just above the threshold>,
        distance=ceil(min_separation_ns / period_ns))`` row by row (see
        :func:`uwbml.features.cir_kernels.enforce_separation` for the only difference: ties between
        exactly equal peak heights).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(64.0)
    >>> cir = np.exp(-0.5 * (t - 20) ** 2) + 0.5 * np.exp(-0.5 * (t - 32) ** 2)
    >>> np.flatnonzero(significant_peaks(cir[None, :], 1.0)[0])
    array([20, 32])
    """
    arr = _check_cir(cir, kind)
    period = _check_period(period_ns)
    _check_rel_height(rel_height)
    distance = _separation_samples(min_separation_ns, period)
    out = np.zeros(arr.shape, dtype=bool)
    for lo in range(0, len(arr), _k.CHUNK_ROWS):
        amp, _ = _magnitude_power(arr[lo : lo + _k.CHUNK_ROWS], kind)
        rows, cols = _k.peak_positions(amp, rel_height, distance)
        out[lo + rows, cols] = True
    return out


def _check_rel_height(rel_height) -> None:
    if not 0 <= rel_height < 1:
        raise InvalidValueError(
            f"rel_height must be in [0, 1) (fraction of the maximum); got {rel_height!r}"
        )


def _array_magnitude(arr: np.ndarray, kind: str):
    """``magnitude`` of :func:`uwbml.features.cir_kernels.batch_features` for an (n, taps) array of CIRs."""
    return lambda idx, sc: _magnitude_power(arr[idx], kind)  # noqa: ARG005 - no scratch needed

def cir_statistics(
    cir: np.ndarray,
    period_ns: float,
    toa_index: np.ndarray,
    kind: CirKind = "amplitude",
    *,
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> dict[str, np.ndarray]:
    """The CIR statistics of P3 (sec. 5.3, Table 3) for each CIR.

    Parameters
    ----------
    cir : ndarray of shape (n, taps)
        Real or complex CIRs as reported (native units).
    period_ns : float
        CIR sample period, ns.
    toa_index : ndarray of shape (n,) or float
        Fractional first-path index, samples, in ``[0, taps)``.
    kind : {"amplitude", "energy"}
        ``"amplitude"``: power = ``|cir|**2``; ``"energy"``: the samples are
        non-negative energies and power = ``cir``.
    rel_height, min_separation_ns : float
        Significant-peak rule (P3: 25 % of the maximum, 2 ns apart); see
        :func:`significant_peaks`.

    Returns
    -------
    dict of str to ndarray of shape (n,)
        ``n_peaks`` (int64) -- significant peaks in the raw CIR;
        ``first_last_ns`` -- delay between the first and the last significant
        peak, ns (0 with one peak, NaN with none);
        ``energy`` -- sum of power from ``floor(toa_index)`` to the end;
        ``med_ns`` -- power-weighted mean excess delay after the TOA, ns;
        ``rms_ns`` -- RMS delay spread over the same window, ns.

    Raises
    ------
    DataValidationError
        Wrong shapes, NaN/inf samples, TOA outside the buffer, negative energies.

    Examples
    --------
    >>> import numpy as np
    >>> cir = np.zeros((1, 32)); cir[0, 10] = 1.0; cir[0, 20] = 1.0
    >>> s = cir_statistics(cir, 1.0, np.array([10.0]))
    >>> float(s["med_ns"][0]), float(s["rms_ns"][0])
    (5.0, 5.0)
    """
    arr = _check_cir(cir, kind)
    period = _check_period(period_ns)
    n, taps = arr.shape
    toa = _check_toa(toa_index, n, taps)
    _check_rel_height(rel_height)
    distance = _separation_samples(min_separation_ns, period)
    f = _k.batch_features(_array_magnitude(arr, kind), toa, period, {"peaks", "moments"}, rel_height=rel_height,
               distance=distance)
    return {k: f[k] for k in CIR_STATISTICS_KEYS}


def p4_features(
    cir: np.ndarray,
    period_ns: float,
    toa_index: np.ndarray,
    kind: CirKind = "amplitude",
    *,
    first_path_samples: int = 3,
    rise_fraction: float = 0.6,
    rel_height: float = 0.25,
    min_separation_ns: float = 2.0,
) -> dict[str, np.ndarray]:
    """LOS/NLOS features of P4 (sec. III-C) plus three companions, per CIR.

    Parameters
    ----------
    cir : ndarray of shape (n, taps)
        Real or complex CIRs as reported (native units).
    period_ns : float
        CIR sample period, ns.
    toa_index : ndarray of shape (n,) or float
        Fractional first-path index, samples, in ``[0, taps)``.
    kind : {"amplitude", "energy"}
        ``"amplitude"``: power = ``|cir|**2``; ``"energy"``: power = ``cir``.
    first_path_samples : int
        Length of the first-path window for ``first_path_power_ratio``.
    rise_fraction : float
        Level, as a fraction of the post-TOA maximum magnitude, that ends the
        rise (0.6 as the ``beta`` of Marano et al., IEEE JSAC 2010).
    rel_height, min_separation_ns : float
        Significant-peak rule for ``n_peaks`` (see :func:`significant_peaks`).

    Returns
    -------
    dict of str to ndarray of shape (n,)
        ``energy`` -- sum of power from ``floor(toa_index)`` to the end;
        ``max_amplitude`` -- maximum of ``|cir|`` over the whole buffer (native);
        ``mean_excess_delay_ns``, ``rms_delay_spread_ns`` -- as ``med_ns`` and
        ``rms_ns`` of :func:`cir_statistics`;
        ``kurtosis`` -- Pearson kurtosis ``m4 / m2**2`` (3 for Gaussian
        samples) of ``|cir|`` over the post-TOA window, NaN if constant;
        ``toa_to_max_ns`` -- ``(argmax |cir| - toa_index) * period_ns``, ns
        (P4's Delta T(TOA, Max); negative if the maximum precedes the TOA);
        ``rise_time_ns`` -- from the TOA to the first crossing of
        ``rise_fraction * max`` after it (linearly interpolated between
        samples, clipped at 0), ns.  Marano et al. start the rise at a noise
        threshold; the device's TOA plays that role here;
        ``first_path_power_ratio`` -- power in samples ``floor(toa_index)`` ..
        ``floor(toa_index) + first_path_samples - 1`` over ``energy``;
        ``n_peaks`` (int64) -- significant peaks in the raw CIR.

    Examples
    --------
    >>> import numpy as np
    >>> cir = np.zeros((1, 32)); cir[0, 10] = 1.0; cir[0, 14] = 2.0
    >>> f = p4_features(cir, 1.0, np.array([10.0]))
    >>> float(f["toa_to_max_ns"][0]), float(f["energy"][0]), int(f["n_peaks"][0])
    (4.0, 5.0, 2)
    """
    arr = _check_cir(cir, kind)
    period = _check_period(period_ns)
    n, taps = arr.shape
    toa = _check_toa(toa_index, n, taps)
    kw = _p4_params(first_path_samples, rise_fraction, rel_height, min_separation_ns, period)
    f = _k.batch_features(_array_magnitude(arr, kind), toa, period, P4_GROUPS, **kw)
    return {k: f[_P4_SOURCE.get(k, k)] for k in P4_FEATURE_KEYS}


#: the :func:`uwbml.features.cir_kernels.chunk_features` groups behind :func:`p4_features`
P4_GROUPS = ("peaks", "moments", "max", "kurtosis", "rise", "first_path")
#: p4_features key -> chunk_features key where they differ
_P4_SOURCE = {"mean_excess_delay_ns": "med_ns", "rms_delay_spread_ns": "rms_ns"}


def _p4_params(first_path_samples, rise_fraction, rel_height, min_separation_ns, period) -> dict:
    """Validated keyword arguments of :func:`uwbml.features.cir_kernels.chunk_features` for the P4 features."""
    if int(first_path_samples) != first_path_samples or first_path_samples < 1:
        raise InvalidValueError(
            f"first_path_samples must be a positive integer; got {first_path_samples!r}"
        )
    if not 0 < rise_fraction <= 1:
        raise InvalidValueError(f"rise_fraction must be in (0, 1]; got {rise_fraction!r}")
    _check_rel_height(rel_height)
    return {"first_path_samples": int(first_path_samples), "rise_fraction": rise_fraction,
            "rel_height": rel_height, "distance": _separation_samples(min_separation_ns, period)}


def feature_matrix(
    features: dict[str, np.ndarray], names: tuple[str, ...] = P4_FEATURES
) -> np.ndarray:
    """Stack named features into a design matrix.

    Parameters
    ----------
    features : dict of str to ndarray of shape (n,)
        Output of :func:`p4_features` or :func:`cir_statistics`.
    names : tuple of str
        Columns, in order (default: the six P4 features).

    Returns
    -------
    ndarray of float64, shape (n, len(names))
    """
    missing = [k for k in names if k not in features]
    if missing:
        raise KeyError(f"features lack {missing}; available: {sorted(features)}")
    return np.column_stack([np.asarray(features[k], dtype=float) for k in names])
