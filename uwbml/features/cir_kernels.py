"""The chunked numpy kernels behind :mod:`uwbml.features.cir` (and the representations).

Every feature of a row depends on that row alone, so a batch is cut into chunks of
:data:`CHUNK_ROWS` rows whose temporaries stay in the CPU cache, and each feature group is
computed once per chunk for all rows (:func:`chunk_features`; :func:`batch_features` loops
over the chunks).  The results are those of the dense, full-buffer formulas the module
docstring of :mod:`uwbml.features.cir` states, bit for bit:

* the post-TOA window of a chunk is computed on the columns from the earliest window start
  of the chunk on (:class:`Window`; rows are chunked in order of their TOA, so that is a
  few samples before each row's own start), while every windowed *sum* still runs over a
  full-width row that holds the reference's values (0, or -0.0 for ``p * tau``) outside:
  the same array, so numpy's pairwise summation returns the same bits;
* the significant peaks are found sparsely (:func:`peak_positions`) with the rule of the
  dense search (:func:`local_maxima` on the rows with plateaus);
* temporaries are written into reused buffers (:class:`Scratch`) with ``out=``: with glibc
  a fresh temporary of a few hundred kB costs page faults as dear as the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["CHUNK_ROWS", "GROUPS", "Scratch", "Window", "batch_features", "chunk_features", "local_maxima",
           "peak_positions", "peak_summary", "chunks_by_start", "enforce_separation"]

# rows per chunk: a (chunk, taps) float64 temporary stays in the CPU cache (256 x 1016 x 8 B = 2 MB),
# which makes the dozen passes over it cheap; memory stays bounded for any batch
CHUNK_ROWS = 256


# ---------------------------------------------------------------------------
# peak search (P3 sec. 5.3)
# ---------------------------------------------------------------------------
def local_maxima(a: np.ndarray) -> np.ndarray:
    """Boolean mask of local maxima per row, with find_peaks' plateau rule.

    A peak is a run of equal samples whose left and right neighbours are both
    lower; its index is the run's middle (rounded down).  The first and last
    samples are never peaks (as in scipy.signal.find_peaks).  The general rule,
    run by :func:`peak_positions` only on the rows that hold a plateau above
    the significance threshold.
    """
    n, taps = a.shape
    step = np.sign(np.diff(a, axis=1))  # step[:, j] = sign(a[j+1] - a[j])
    pos = np.arange(taps - 1)
    last_nonzero = np.where(step != 0, pos, -1)
    np.maximum.accumulate(last_nonzero, axis=1, out=last_nonzero)
    # for a falling step at m, the previous non-zero step j < m must be rising
    prev = np.full_like(last_nonzero, -1)
    prev[:, 1:] = last_nonzero[:, :-1]
    prev_step = np.take_along_axis(step, np.clip(prev, 0, None), axis=1)
    ends = (step < 0) & (prev >= 0) & (prev_step > 0)
    rows, m = np.nonzero(ends)
    mid = (prev[rows, m] + 1 + m) // 2  # plateau spans prev+1 .. m
    mask = np.zeros((n, taps), dtype=bool)
    mask[rows, mid] = True
    return mask


def enforce_separation(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, distance: int) -> np.ndarray:
    """Which candidates survive the rule "at least ``distance`` samples apart, higher first".

    The candidates are given sparsely (``rows``, ``cols`` sorted by row, then column, and
    their amplitudes).  This is the greedy rule of ``scipy.signal.find_peaks(distance=...)``
    (process peaks by decreasing amplitude, drop every lower peak closer than
    ``distance``), computed for all rows at once in rounds: a candidate whose priority is
    the maximum among the still-undecided candidates within ``+-(distance - 1)`` samples is
    kept, and its neighbours within that window are dropped; repeat until none is
    undecided.  With unique priorities this gives exactly the sequential greedy result
    (the "parallel greedy" maximal independent set equals the sequential one).  A single
    round would differ: it also drops a peak whose only higher neighbour is itself dropped
    by a still higher one.  The number of rounds is the length of the longest chain of
    ever-lower peaks closer than ``distance`` -- a handful in real CIRs.

    Priorities are amplitude ranks within the row, ties broken towards the later sample;
    scipy leaves the order of exactly equal peaks unspecified.

    Returns
    -------
    ndarray of bool, shape (len(rows),)
    """
    m = len(rows)
    if distance <= 2 or m < 2:
        # local maxima are at least two samples apart (both neighbours of a peak or plateau
        # are lower), so a rule of two samples or less never binds
        return np.ones(m, dtype=bool)
    rank = np.empty(m, dtype=np.int64)
    rank[np.lexsort((cols, values, rows))] = np.arange(m)  # within a row: by amplitude, then sample
    # neighbours closer than `distance` in the same row: candidate i and i + o, o = 1, 2, ...
    pairs = []
    for o in range(1, m):
        i = np.flatnonzero((rows[o:] == rows[:-o]) & (cols[o:] - cols[:-o] < distance))
        if not i.size:  # columns grow along a row: no pair at offset o, none further out
            break
        pairs.append((i, i + o))
    undecided = np.ones(m, dtype=bool)
    keep = np.zeros(m, dtype=bool)
    while undecided.any():
        priority = np.where(undecided, rank, -1)
        local_max = priority.copy()
        for i, j in pairs:  # indices are unique within one offset
            local_max[i] = np.maximum(local_max[i], priority[j])
            local_max[j] = np.maximum(local_max[j], priority[i])
        winners = undecided & (priority == local_max)
        keep |= winners
        near = winners.copy()
        for i, j in pairs:
            near[i] |= winners[j]
            near[j] |= winners[i]
        undecided &= ~near
    return keep


def peak_positions(amp: np.ndarray, rel_height: float, distance: int,
                    amax: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Significant peaks of each row as ``(rows, cols)``, sorted by row, then column.

    Same peaks as ``local_maxima(amp) & (amp > rel_height * max)`` followed by the
    separation rule, found without the dense passes: a significant peak exceeds the
    threshold, so only the columns where some row does are searched, and a peak that is
    not a plateau is a sample above both neighbours.  Rows with two equal neighbouring
    samples above the threshold (a plateau that may be a peak) take the general
    :func:`local_maxima`.
    """
    n, taps = amp.shape
    above = amp > (rel_height * (amp.max(axis=1) if amax is None else amax))[:, None]
    col = np.flatnonzero(above[:, 1:-1].any(axis=0)) + 1
    if not col.size:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    a, b = int(col[0]), int(col[-1])  # candidate peak columns a..b (1 <= a <= b <= taps - 2)
    seg = amp[:, a - 1 : b + 2]
    mid, up = seg[:, 1:-1], above[:, a : b + 1]
    strict = (mid > seg[:, :-2]) & (mid > seg[:, 2:]) & up
    flat = np.flatnonzero(((mid == seg[:, 2:]) & up).any(axis=1))
    strict[flat] = False
    rows, cols = np.nonzero(strict)
    cols = cols + a
    if flat.size:
        fr, fc = np.nonzero(local_maxima(amp[flat]) & above[flat])
        rows = np.concatenate([rows, flat[fr]])
        cols = np.concatenate([cols, fc])
        order = np.argsort(rows * taps + cols, kind="stable")
        rows, cols = rows[order], cols[order]
    if distance <= 2:  # see enforce_separation: never binds
        return rows, cols
    keep = enforce_separation(rows, cols, amp[rows, cols], distance)
    return rows[keep], cols[keep]


def peak_summary(rows: np.ndarray, cols: np.ndarray, n: int, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Peak count and first-to-last peak delay (ns; NaN without a peak) per row."""
    n_peaks = np.bincount(rows, minlength=n).astype(np.int64)
    end = np.cumsum(n_peaks)
    has = n_peaks > 0
    first = np.zeros(n, dtype=np.int64)
    last = np.zeros(n, dtype=np.int64)
    first[has] = cols[(end - n_peaks)[has]]
    last[has] = cols[end[has] - 1]
    return n_peaks, np.where(has, (last - first) * period, np.nan)


# ---------------------------------------------------------------------------
# batches of rows and the post-TOA window
# ---------------------------------------------------------------------------
def chunks_by_start(toa: np.ndarray):
    """Row indices in chunks of ``CHUNK_ROWS``, ordered by window start ``floor(toa)``.

    Rows are independent; the order only decides which rows share a chunk.  Rows whose
    windows start close together let :class:`Window` touch only the columns from the
    earliest start of the chunk on (a DW1000 TOA sits ~750 samples into its 1016).
    """
    order = np.argsort(np.floor(toa), kind="stable")
    for lo in range(0, len(order), CHUNK_ROWS):
        yield order[lo : lo + CHUNK_ROWS]


class Scratch:
    """Buffers reused by the chunks of a batch.

    With glibc a temporary of a few hundred kB is fresh pages from the kernel on every
    allocation, and those page faults cost as much as the arithmetic of the features; the
    kernels write into these buffers with ``out=`` instead.
    """

    def __init__(self):
        self._arrays: dict = {}
        self._padded: dict = {}

    def array(self, name: str, shape: tuple[int, ...], dtype=np.float64) -> np.ndarray:
        """A C-contiguous array of ``shape`` (contents undefined)."""
        size = math.prod(shape)
        a = self._arrays.get(name)
        if a is None or a.size < size or a.dtype != dtype:
            a = self._arrays[name] = np.empty(max(size, 1), dtype=dtype)
        return a[:size].reshape(shape)

    def padded(self, name: str, n: int, taps: int, lo: int, hi: int, fill: float, dtype=np.float64) -> np.ndarray:
        """``n`` full rows of ``taps`` holding ``fill`` outside columns ``lo .. hi - 1`` (the caller's).

        Only the columns a previous chunk wrote outside ``lo .. hi - 1`` are reset."""
        key = (name, float(fill), bool(np.signbit(fill)))  # -0.0 and 0.0 are different fills
        buf, d0, d1 = self._padded.get(key) or (None, 0, 0)
        if buf is None or buf.shape[0] < n or buf.shape[1] != taps or buf.dtype != dtype:
            buf, d0, d1 = np.full((n, taps), fill, dtype=dtype), 0, 0
        for c0, c1 in ((d0, min(d1, lo)), (max(d0, hi), d1)):
            if c1 > c0:
                buf[:, c0:c1] = fill
        self._padded[key] = (buf, lo, hi)
        return buf[:n]


class Window:
    """The post-TOA windows ``[floor(toa), taps)`` of a chunk, on the columns ``lo..`` only.

    ``lo`` is the earliest window start of the chunk; ``inside`` (chunk, taps - lo) marks
    each row's window.  A windowed sum is taken over a full-width row that holds the
    windowed values on columns ``lo..`` and the reference's value before them
    (:meth:`full`): element for element the array the full-width
    ``np.where(in_window, x, 0.0)`` of the reference gives, so numpy's pairwise summation
    over the row returns the same bits.
    """

    def __init__(self, toa: np.ndarray, taps: int, scratch: Scratch):
        n = len(toa)
        self.n, self.taps, self.sc = n, taps, scratch
        self.start = np.floor(toa).astype(np.int64)
        self.lo = int(self.start.min())
        self.cols = np.arange(self.lo, taps)
        self.inside = scratch.array("inside", (n, taps - self.lo), bool)
        np.greater_equal(self.cols[None, :], self.start[:, None], out=self.inside)
        self.outside = scratch.array("outside", (n, taps - self.lo), bool)
        np.logical_not(self.inside, out=self.outside)

    def full(self, name: str, fill: float = 0.0, hi: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A full-width buffer holding ``fill`` outside columns ``lo .. hi - 1``, and its view on them.

        One buffer per name: ``"sum"`` is for a value summed at once; ``"pw"`` (the windowed
        power) is kept while the moments use it, ``"p_tau"`` has the fill -0.0."""
        hi = self.taps if hi is None else hi
        buf = self.sc.padded(name, self.n, self.taps, self.lo, hi, fill)
        return buf, buf[:, self.lo : hi]

    def masked(self, name: str, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``np.where(in_window, values, 0.0)`` as a full-width buffer, and its window view."""
        buf, part = self.full(name)
        np.copyto(part, values[:, self.lo :])
        np.copyto(part, 0.0, where=self.outside)
        return buf, part

    def tmp(self, name: str) -> np.ndarray:
        return self.sc.array(name, (self.n, self.taps - self.lo))


def _delay_moments(power: np.ndarray, toa: np.ndarray, win: Window, period: float):
    """Energy, MED and RMS delay spread of the windowed power delay profile."""
    full_p, pw = win.masked("pw", power)
    tau_ns = win.tmp("tau")
    np.subtract(win.cols[None, :], toa[:, None], out=tau_ns)
    tau_ns *= period
    energy = full_p.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # MED = sum(p tau) / sum(p); RMS = sqrt(sum(p (tau - MED)^2) / sum(p))
        # (first and second central moments of the PDP; P3 sec. 5.3, after [17]).
        # Before the window p = 0 and tau < 0, so p tau = -0.0 there
        full, part = win.full("p_tau", -0.0)
        np.multiply(pw, tau_ns, out=part)
        med = full.sum(axis=1) / energy
        dev = np.subtract(tau_ns, med[:, None], out=tau_ns)
        np.multiply(dev, dev, out=dev)  # the bits of dev**2
        full, part = win.full("sum")
        np.multiply(pw, dev, out=part)
        spread = full.sum(axis=1)
        if win.lo > 0:  # before the window 0 * (tau - MED)^2 is NaN where MED is not finite
            spread[~np.isfinite(med)] = np.nan
        rms = np.sqrt(spread / energy)
    med = np.where(energy > 0, med, np.nan)
    rms = np.where(energy > 0, rms, np.nan)
    return energy, med, rms


def _kurtosis(amp: np.ndarray, win: Window, amp_sum: np.ndarray) -> np.ndarray:
    """Pearson kurtosis ``m4 / m2**2`` of the post-TOA magnitude samples (NaN if constant);
    ``amp_sum`` is the windowed sum of ``amp`` (:meth:`Window.masked`)."""
    count = (win.taps - win.start).astype(float)
    mean = amp_sum / count
    dev = win.tmp("dev")
    np.subtract(amp[:, win.lo :], mean[:, None], out=dev)
    np.copyto(dev, 0.0, where=win.outside)
    full, part = win.full("sum")
    np.multiply(dev, dev, out=part)  # the bits of dev**2
    m2 = full.sum(axis=1) / count
    full, part = win.full("sum")
    np.power(dev, 4, out=part)  # dev**4 is pow; (dev * dev)**2 would round differently
    m4 = full.sum(axis=1) / count
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m2 > 0, m4 / m2**2, np.nan)


def _rise_time(amp: np.ndarray, toa: np.ndarray, win: Window, period: float, rise_fraction: float,
               amp_max: np.ndarray) -> np.ndarray:
    """From the TOA to the first window sample at or above ``rise_fraction`` x the window maximum
    ``amp_max``, ns."""
    rows = np.arange(len(toa))
    amp_w = amp[:, win.lo :]
    level = rise_fraction * amp_max
    above = win.sc.array("above", amp_w.shape, bool)
    np.greater_equal(amp_w, level[:, None], out=above)
    above &= win.inside
    k = np.argmax(above, axis=1) + win.lo
    a_k = amp[rows, k]
    a_prev = amp[rows, np.maximum(k - 1, 0)]
    interp = (k > 0) & (a_prev < level) & (a_k > a_prev)
    with np.errstate(invalid="ignore", divide="ignore"):
        crossing = np.where(interp, k - 1 + (level - a_prev) / (a_k - a_prev), k)
    rise = np.maximum(crossing - toa, 0.0) * period
    return np.where(level > 0, rise, np.nan)


#: what :func:`chunk_features` can compute, by group
GROUPS = {
    "peaks": ("n_peaks", "first_last_ns"),
    "moments": ("energy", "med_ns", "rms_ns"),
    "max": ("max_amplitude", "toa_to_max_ns"),
    "kurtosis": ("kurtosis",),
    "rise": ("rise_time_ns",),
    "first_path": ("first_path_power_ratio",),
    "noise_excess": ("noise_excess",),
}


def chunk_features(amp, power, toa, period, groups, *, rel_height=0.25, distance=2, first_path_samples=3,
                    rise_fraction=0.6, noise=None, scratch=None) -> dict[str, np.ndarray]:
    """Every feature of ``groups`` (keys of :data:`GROUPS`) for one chunk, each computed once.

    ``amp`` = ``|cir|`` and ``power`` (``amp**2``, or ``amp`` for energy samples) of shape
    (chunk, taps), float64, non-negative; ``toa`` validated.  ``noise_excess`` needs
    ``noise`` (the noise power per sample, :func:`uwbml.features.cir_windows.noise_floor`):
    the sum of ``power / noise - 1`` over the window.  ``scratch`` (:class:`Scratch`)
    holds the buffers across the chunks of a batch.
    """
    n, taps = amp.shape
    groups = set(groups)
    sc = Scratch() if scratch is None else scratch
    out: dict[str, np.ndarray] = {}
    amax = amp.max(axis=1) if groups & {"peaks", "max"} else None
    if "peaks" in groups:
        rows, cols = peak_positions(amp, rel_height, distance, amax)
        out["n_peaks"], out["first_last_ns"] = peak_summary(rows, cols, n, period)
    if "max" in groups:
        out["max_amplitude"] = amax
        out["toa_to_max_ns"] = (np.argmax(amp, axis=1) - toa) * period
    if not groups & {"moments", "kurtosis", "rise", "first_path", "noise_excess"}:
        return out
    win = Window(toa, taps, sc)
    if groups & {"moments", "first_path"}:
        out["energy"], out["med_ns"], out["rms_ns"] = _delay_moments(power, toa, win, period)
    if groups & {"kurtosis", "rise"}:
        full, aw = win.masked("sum", amp)
        amp_sum = full.sum(axis=1)
        # amp >= 0: the maximum of the masked copy (0 outside the window) is the window maximum
        amp_max = aw.max(axis=1)
        if "rise" in groups:
            out["rise_time_ns"] = _rise_time(amp, toa, win, period, rise_fraction, amp_max)
        if "kurtosis" in groups:
            out["kurtosis"] = _kurtosis(amp, win, amp_sum)
    if "first_path" in groups:
        # samples floor(toa) .. floor(toa) + first_path_samples - 1: columns lo .. hi - 1 hold them
        hi = min(int(win.start.max()) + int(first_path_samples), taps)
        cols = win.cols[None, : hi - win.lo]
        first = (cols >= win.start[:, None]) & (cols < win.start[:, None] + int(first_path_samples))
        full, part = win.full("sum", 0.0, hi)
        np.copyto(part, power[:, win.lo : hi])
        np.copyto(part, 0.0, where=~first)
        fp_power = full.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["first_path_power_ratio"] = np.where(out["energy"] > 0, fp_power / out["energy"], np.nan)
    if "noise_excess" in groups:
        full, part = win.full("sum")
        np.divide(power[:, win.lo :], noise[:, None], out=part)
        part -= 1.0
        np.copyto(part, 0.0, where=win.outside)
        out["noise_excess"] = full.sum(axis=1)
    return out


def batch_features(magnitude, toa: np.ndarray, period: float, groups, *, noise=None, scratch: Scratch | None = None,
           **kw) -> dict[str, np.ndarray]:
    """:func:`chunk_features` over all rows, chunk by chunk (rows sorted by window start).

    ``magnitude(idx, scratch)`` returns ``(amp, power)`` of the rows ``idx`` (float64,
    non-negative); ``noise(power, toa, scratch)``, needed for ``noise_excess``, the noise
    power of those rows.  Returns a dict of arrays of shape (len(toa),).
    """
    n = len(toa)
    out = {k: np.zeros(n, dtype=np.int64 if k == "n_peaks" else float) for g in groups for k in GROUPS[g]}
    sc = Scratch()
    for idx in chunks_by_start(toa):
        amp, power = magnitude(idx, sc)
        t = toa[idx]
        nz = None if noise is None else noise(power, t, sc)
        for k, v in chunk_features(amp, power, t, period, groups, noise=nz, scratch=sc, **kw).items():
            out.setdefault(k, np.zeros(n, dtype=v.dtype))[idx] = v
    return out


