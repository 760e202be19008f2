"""The preamble accumulator as a chip's CIR dump shows it (profile ``accumulator``).

A DW1000 builds its CIR by accumulating the correlation of every received
preamble symbol (DW1000 UM 4.7: the RX level is ``10 log10(C 2^17 / N^2) - A``
with ``N = RXPACC`` symbols, so the dump's amplitude grows as ``N``).  What the
dump then shows besides the channel -- the symbol count, where accumulation
stopped, the noise and DC offset in raw units, integer samples -- is the
:class:`~uwbml.devices.profile.AccumulatorModel`; this module holds its pure
kernels, called by :func:`uwbml.sim.simulator._cir_block`:

* :func:`draw_quantiles` -- inverse-CDF draws from a quantile table (the
  first-path buffer index, the symbols available);
* :func:`gain_compression` -- the gain control's per-row amplitude factor;
* :func:`symbols_accumulated` -- RXPACC under the saturation stop;
* :func:`native_noise_std` -- per-row native noise std for a symbol count;
* :func:`accumulator_planes` -- clean CIR + coloured noise + DC, written as
  float32 planes (the data contract's ``cir_re`` / ``cir_im`` layout).

Everything here works in the simulator's sqrt(mW) units; the caller scales the
result by ``N 10^((A + gain_db) / 20)`` into native units.
"""

from __future__ import annotations

import numpy as np

from ..devices.profile import AccumulatorModel, PowerFormula
from ..rng import gaussian_fill

__all__ = [
    "draw_quantiles",
    "symbols_available",
    "symbols_accumulated",
    "native_noise_std",
    "self_noise_std",
    "accumulator_planes",
    "per_symbol_scale",
    "gain_compression",
]


def draw_quantiles(quantiles, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` draws from the distribution whose quantiles at evenly spaced probabilities
    ``0, 1/(m-1), ..., 1`` are ``quantiles`` (linear inverse-CDF interpolation)."""
    q = np.asarray(quantiles, dtype=float)
    return np.interp(rng.random(n), np.linspace(0.0, 1.0, len(q)), q)


def per_symbol_scale(pf: PowerFormula, acc: AccumulatorModel) -> float:
    """Native amplitude per symbol per sqrt(mW): ``10^((A + gain_db) / 20)`` (DW1000 UM 4.7.1)."""
    return float(10.0 ** ((pf.a_db + acc.gain_db) / 20.0))


def gain_compression(rx_power_mw: np.ndarray, knee_dbm: float | None) -> np.ndarray:
    """Amplitude factor of the receiver's gain control, ``1 / sqrt(1 + P / P_knee)``, shape (n,).

    A gain control that holds the power at the ADC (signal ``P`` plus in-band
    noise ``P_knee``) constant scales the signal amplitude by ``sqrt(P_knee /
    (P + P_knee))`` re its gain at low power: linear for ``P << P_knee``, a
    constant output amplitude for ``P >> P_knee``.  ``knee_dbm`` None: ones.
    """
    p = np.asarray(rx_power_mw, dtype=float)
    if knee_dbm is None:
        return np.ones_like(p)
    return 1.0 / np.sqrt(1.0 + p / 10.0 ** (knee_dbm / 10.0))


def symbols_available(pf: PowerFormula, acc: AccumulatorModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """Symbols the preamble offers each row (before any saturation stop), shape (n,), float."""
    if acc.symbols_quantiles is not None:
        return np.maximum(np.round(draw_quantiles(acc.symbols_quantiles, n, rng)), 1.0)
    jitter = rng.integers(-pf.rxpacc_jitter, pf.rxpacc_jitter + 1, size=n) if pf.rxpacc_jitter else 0
    return np.broadcast_to(np.asarray(pf.rxpacc + jitter, dtype=float), (n,)).copy()


def symbols_accumulated(
    component_per_symbol: np.ndarray, available: np.ndarray, saturation_level: float | None
) -> np.ndarray:
    """RXPACC: symbols accumulated before the largest component reaches ``saturation_level``.

    Parameters
    ----------
    component_per_symbol : ndarray of shape (n,)
        Largest ``max(|re|, |im|)`` of one symbol's clean CIR, native units.
    available : ndarray of shape (n,)
        Symbols the preamble offers.
    saturation_level : float or None
        Native component level after which accumulation stops (None: never).

    Returns
    -------
    ndarray of shape (n,), float
        ``min(available, ceil(saturation_level / component_per_symbol))``, at least 1.
    """
    if saturation_level is None:
        return np.asarray(available, dtype=float)
    with np.errstate(divide="ignore"):
        stop = np.ceil(saturation_level / np.maximum(component_per_symbol, 1e-300))
    return np.maximum(np.minimum(available, stop), 1.0)


def native_noise_std(
    acc: AccumulatorModel, symbols: np.ndarray, rng: np.random.Generator, *, thermal_native: np.ndarray
) -> np.ndarray:
    """Per-row native noise std per quadrature.

    ``acc.noise_std`` None: ``thermal_native`` (the link budget's noise scaled
    into native units by the caller).  Otherwise ``noise_std (N / N_ref) ^
    exponent``, times ``10^(noise_spread_db z / 20)`` with ``z`` standard
    normal per row.
    """
    n = len(symbols)
    if acc.noise_std is None:
        base = np.asarray(thermal_native, dtype=float)
    else:
        base = acc.noise_std * (np.asarray(symbols, float) / acc.noise_ref_symbols) ** acc.noise_rxpacc_exponent
    if acc.noise_spread_db > 0:
        base = base * 10.0 ** (acc.noise_spread_db * rng.standard_normal(n) / 20.0)
    return base


def self_noise_std(acc: AccumulatorModel, clean_peak: np.ndarray, symbols: np.ndarray) -> np.ndarray | None:
    """Per-row self-noise std per quadrature, in the units of ``clean_peak`` (the accumulated
    CIR's peak over ``N``): ``10^(self_noise_db / 20) clean_peak / sqrt(N)`` -- a per-symbol
    interference proportional to the per-symbol peak adds up incoherently over ``N`` symbols
    (``sqrt(N) peak / N``).  None when the model has no self-noise."""
    if acc.self_noise_db is None:
        return None
    return 10.0 ** (acc.self_noise_db / 20.0) * np.asarray(clean_peak, float) / np.sqrt(np.asarray(symbols, float))


def _coloured_unit_noise(n: int, taps: int, fir: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
    """Complex noise of unit variance per quadrature, shape (n, taps), white or through ``fir``
    (unit power gain, so the variance is kept)."""
    pad = 0 if fir is None else len(fir) - 1
    w = np.empty((n, taps + pad), dtype=np.complex64)
    gaussian_fill(w.view(np.float32), 1.0, rng)
    if fir is None:
        return w
    out = np.zeros((n, taps), dtype=np.complex64)
    for j, c in enumerate(fir.astype(np.complex64)):  # a short FIR: one shifted slice per tap
        out += c * w[:, pad - j : pad - j + taps]
    return out


def accumulator_planes(
    clean: np.ndarray,
    first_tap: int,
    n_taps: int,
    noises: list[tuple[np.ndarray, np.ndarray | None]],
    dc: np.ndarray | None,
    rng: np.random.Generator,
    *,
    out: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """Noisy CIR as float32 ``[real, imag]`` planes with per-row noises, colours and DC.

    Parameters
    ----------
    clean : ndarray of shape (n, n_taps - first_tap), complex
        Noiseless window (:func:`uwbml.sim.cir.render_cir_window`), sqrt(mW).
    first_tap, n_taps : int
        Buffer index of ``clean``'s first column, buffer length.
    noises : list of (std, fir)
        Independent noise components: per-row std per quadrature (sqrt(mW),
        shape (n,)) and colouring filter (unit power gain) or None (white).
    dc : ndarray of shape (n,), complex, or None
        DC offset added to every tap, sqrt(mW).
    rng : Generator
    out : list of two C-contiguous float32 arrays of shape (n, n_taps), optional
        Planes to fill (e.g. rows of the output table).
    """
    n = clean.shape[0]
    noise = np.zeros((n, n_taps), dtype=np.complex64)
    for std, fir in noises:
        part = _coloured_unit_noise(n, n_taps, fir, rng)
        part *= np.asarray(std, dtype=np.float32)[:, None]
        noise += part
    noise[:, first_tap:] += clean
    if dc is not None:
        noise += np.asarray(dc, dtype=np.complex64)[:, None]
    planes = out if out is not None else [np.empty((n, n_taps), dtype=np.float32) for _ in range(2)]
    planes[0][...] = noise.real
    planes[1][...] = noise.imag
    return planes
