"""Model inputs from data-contract CIR rows: TOA-aligned windows and feature vectors (issue 5).

Every representation is a small scikit-learn-style transformer (``fit`` /
``transform`` / ``get_state`` / ``from_state``) made by
:func:`make_representation` from a name in :data:`REPRESENTATIONS`:

* ``naive_window`` -- P3's pipeline: :func:`toa_window` (30 samples before and
  10 after the device's TOA on a 1 ns grid, TDSR resampled from 61 ps) and a
  per-device global min-max scaling to [0, 1] fitted on the training frame.
* ``agnostic_window`` -- the device-agnostic design (:func:`agnostic_power`):
  the same physical channel seen by different chips gives similar windows.
* ``p4_features`` / ``extended_features`` -- P4's six features, and those plus
  rise time, peak count, first-path power ratio, ... in each chip's native units.
* ``agnostic_features`` -- delays in ns and powers in dB over the CIR's own
  noise floor, computed on the agnostic grid.
* ``agnostic_link_features`` -- the best device-agnostic pipeline of the
  cross-platform evaluation as one exportable object: ``agnostic_features`` over
  the first 15 ns after the TOA without the absolute SNRs, plus the measured
  distance and the first-path / peak loss relative to each chip's own LOS
  calibration, and that chip's antenna-delay offset (:class:`AgnosticLinkFeatures`;
  the only representation here that needs a per-device calibration, learnt from LOS
  rows at known distances, and extendable to a new chip with
  :meth:`AgnosticLinkFeatures.add_calibration`).
* ``diagnostic_features`` -- the chip's diagnostic registers alone (RX / FP level,
  first-path amplitudes, RXPACC, noise): no CIR needed
  (:class:`uwbml.features.diagnostics.DiagnosticFeatures`).

Device-agnostic design (``agnostic_*``)
---------------------------------------
Four things make a CIR chip-specific, and each is removed by physics, not by
statistics fitted on a data set (so nothing needs fitting and an unseen chip is
handled like a seen one):

1. *sample kind*: complex baseband (DW1000/DW3000) -> ``|h|``; RF-sampled real
   scan (TDSR) -> Hilbert envelope; energy detector (3db) -> the reported
   envelope (the simulator and the chip report ``sqrt(mean tone energy)``, see
   :func:`uwbml.sim.simulator._reported_cir`, so ``cir_re`` already is an
   amplitude and is not square-rooted again).  Power = amplitude squared.
2. *pulse / bandwidth*: the power profile is smoothed with a Gaussian so that
   every chip's pulse has the power-domain width of the *reference pulse*, the
   widest of the registered chips (3db, 380 MHz at -10 dB, envelope std
   1.27 ns).  A Gaussian pulse of envelope std ``s`` has a power profile of std
   ``s / sqrt(2)``, so the kernel std is ``sqrt((s_ref**2 - s_dev**2) / 2)``
   (0 for the reference chip; a chip wider than the reference is left as is,
   since it cannot be sharpened).  Smoothing power (not the complex samples)
   averages the interference of unresolved paths the way the widest receiver
   sees it, and it is the anti-aliasing filter for TDSR's 61 ps -> 1 ns step.
3. *time grid*: linear interpolation onto a 1 ns grid aligned at the chip's
   own fractional TOA (``fp_index``), like :func:`toa_window`.
4. *amplitude scale / gain*: power is divided by the CIR's own noise floor
   (robust mean of the smoothed power over the taps more than ``guard_ns``
   before the TOA, :func:`noise_floor`) and expressed in dB, clipped to
   ``[clip_low_db, clip_high_db]`` (default 0 .. 60 dB: below the mean noise
   power a sample is noise whatever the chip; 60 dB is above every simulated
   chip's CIR SNR).  No data-set-wide min-max scaling.

With ``reference="first_path"`` the window is instead the shape relative to
the smoothed power at the TOA (dB, clipped to ``+-clip_high_db``); with
``reference="both"`` both parts are concatenated.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pandas as pd
from sklearn.base import BaseEstimator, TransformerMixin

from ..errors import DataValidationError, InvalidValueError
from .cir import P4_FEATURE_KEYS, P4_FEATURES, P4_GROUPS, _p4_params, p4_features
from .cir_kernels import Scratch, batch_features
from .cir_windows import (
    CirBlocks,
    CirRows,
    agnostic_power,
    calibrated_toa,
    check_cir_frame,
    check_fp_index,
    check_window,
    chunk_noise_floor,
    cir_amplitude,
    device_groups,
    equalisation_sigma_ns,
    noise_floor,
    power_db,
    reference_pulse_sigma_ns,
    row_label,
    toa_window,
)
from .link_budget import link_loss_columns, los_link_budget

__all__ = [
    "REPRESENTATIONS",
    "register_representation",
    "CIR_REPRESENTATIONS",
    "EXTENDED_FEATURES",
    "AGNOSTIC_FEATURES",
    "Representation",
    "NaiveWindow",
    "AgnosticWindow",
    "P4Features",
    "ExtendedFeatures",
    "AgnosticFeatures",
    "AgnosticLinkFeatures",
    "make_representation",
    "LINK_DROPPED_FEATURES",
    "LINK_FEATURES",
    "cir_amplitude",
    "toa_window",
    "reference_pulse_sigma_ns",
    "equalisation_sigma_ns",
    "noise_floor",
    "agnostic_power",
    "calibrated_toa",
]

#: names accepted by :func:`make_representation`
REPRESENTATIONS: tuple[str, ...] = (
    "naive_window",
    "agnostic_window",
    "p4_features",
    "extended_features",
    "agnostic_features",
    "agnostic_link_features",
    "diagnostic_features",
)
#: the representations that read CIRs (all but ``diagnostic_features``)
CIR_REPRESENTATIONS: tuple[str, ...] = tuple(r for r in REPRESENTATIONS if r != "diagnostic_features")

#: columns of ``extended_features`` (native units of each chip)
EXTENDED_FEATURES: tuple[str, ...] = P4_FEATURE_KEYS + ("first_last_ns", "noise_energy_db")

#: columns of ``agnostic_features`` (ns, dB over the CIR's own noise floor, dB ratios)
AGNOSTIC_FEATURES: tuple[str, ...] = (
    "fp_snr_db",
    "peak_snr_db",
    "energy_db",
    "pre_toa_energy_db",
    "fp_power_ratio_db",
    "fp_to_peak_ns",
    "rise_time_ns",
    "mean_excess_delay_ns",
    "rms_delay_spread_ns",
    "kurtosis",
    "n_peaks",
)



# ---------------------------------------------------------------------------
# transformers
# ---------------------------------------------------------------------------
#: name -> representation class (see :func:`register_representation`)
_CLASSES: dict[str, type] = {}


def register_representation(cls):
    """Class decorator: make ``cls`` known to :func:`make_representation` and ``from_state`` by ``cls.name``."""
    if not cls.name or _CLASSES.get(cls.name, cls) is not cls:
        raise InvalidValueError(f"representation name {cls.name!r} is empty or already taken by {_CLASSES.get(cls.name)}")
    _CLASSES[cls.name] = cls
    return cls


class Representation(TransformerMixin, BaseEstimator):
    """Base of the representations: scikit-learn transformers with a JSON state.

    ``fit`` / ``transform`` / ``fit_transform``, ``get_params`` / ``set_params`` and
    :func:`sklearn.base.clone` work as for any transformer (a representation can sit in a
    :class:`sklearn.pipeline.Pipeline`); the saved form is :meth:`get_state` (JSON, no
    pickle).  Subclasses set ``name``, ``kind`` ("vector" or "window") and ``_params``
    (constructor arguments that make up the state together with the fitted values).
    """

    name: ClassVar[str] = ""
    kind: ClassVar[str] = "vector"
    _params: ClassVar[tuple[str, ...]] = ()

    def fit(self, frame: pd.DataFrame, y=None) -> Representation:  # noqa: ARG002 - sklearn signature
        """No-op for representations without fitted values; returns ``self``."""
        check_cir_frame(frame)
        return self

    def transform(self, frame: pd.DataFrame) -> np.ndarray:
        """The model input of every row of ``frame`` (see the class)."""
        return self._transform(frame, None)

    def _transform(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None) -> np.ndarray:
        """:meth:`transform` reading the CIRs from ``cir_blocks`` (the frame's buffers, stacked
        once by :func:`uwbml.models.predictor.represent`) where given."""
        raise NotImplementedError

    def fit_transform(self, frame: pd.DataFrame, y=None) -> np.ndarray:
        return self.fit(frame, y).transform(frame)

    @property
    def feature_names(self) -> list[str]:
        raise NotImplementedError

    def get_feature_names_out(self, input_features=None) -> np.ndarray:  # noqa: ARG002 - sklearn signature
        """:attr:`feature_names` as scikit-learn's ``get_feature_names_out`` returns them."""
        return np.asarray(self.feature_names, dtype=object)

    def _fitted_state(self) -> dict:
        return {}

    def _set_fitted_state(self, state: dict) -> None:
        pass

    def get_state(self) -> dict:
        """JSON-serialisable state: ``name``, the parameters and any fitted values."""
        return {"name": self.name, "params": {k: getattr(self, k) for k in self._params}, **self._fitted_state()}

    @classmethod
    def from_state(cls, state: dict) -> Representation:
        """Rebuild a representation (fitted values included) from :meth:`get_state`."""
        if not isinstance(state, dict) or "name" not in state:
            raise InvalidValueError(f"state must be a dict from get_state() with a 'name'; got {state!r:.80}")
        target = _classes().get(state["name"])
        if target is None:
            raise InvalidValueError(f"unknown representation {state['name']!r} in state; known: {', '.join(REPRESENTATIONS)}")
        if cls is not Representation and target is not cls:
            raise InvalidValueError(f"state is of {state['name']!r}, not {cls.name!r}")
        rep = target(**state.get("params", {}))
        rep._set_fitted_state(state)
        return rep

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={getattr(self, k)!r}" for k in self._params)
        return f"{type(self).__name__}({args})"


@register_representation
class NaiveWindow(Representation):
    """P3's baseline: :func:`toa_window` scaled by a per-device global min-max to [0, 1].

    ``fit`` records the minimum and maximum window amplitude of each device in the
    training frame; ``transform`` maps a row with its own device's values and
    refuses a device that was not fitted.
    """

    name = "naive_window"
    kind = "window"
    _params = ("before", "after", "period_ns")

    def __init__(self, *, before: int = 30, after: int = 10, period_ns: float = 1.0):
        self.before, self.after, self.period_ns = check_window(before, after, period_ns)
        self.min_: dict[str, float] = {}
        self.max_: dict[str, float] = {}

    @property
    def feature_names(self) -> list[str]:
        return [f"w{j - self.before:+d}" for j in range(self.before + self.after)]

    def fit(self, frame: pd.DataFrame, y=None) -> NaiveWindow:  # noqa: ARG002
        w = toa_window(frame, self.before, self.after, self.period_ns)
        dev = frame["device"].astype(str).to_numpy()
        self.min_ = {d: float(w[dev == d].min()) for d in pd.unique(dev)}
        self.max_ = {d: float(w[dev == d].max()) for d in pd.unique(dev)}
        return self

    def _transform(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None) -> np.ndarray:
        w = toa_window(frame, self.before, self.after, self.period_ns, cir_blocks=cir_blocks)
        dev = frame["device"].astype(str).to_numpy()
        unseen = [d for d in pd.unique(dev) if d not in self.min_]
        if unseen:
            i = int(np.flatnonzero(dev == unseen[0])[0])
            raise DataValidationError(
                f"column device: naive_window has no min-max for device {unseen[0]!r} ({row_label(frame, i)}); "
                f"it was fitted on {sorted(self.min_) or 'nothing (call fit first)'}. The naive scaling is per "
                "device; use agnostic_window for devices without training data"
            )
        lo = np.array([self.min_[d] for d in dev])[:, None]
        span = np.array([self.max_[d] - self.min_[d] for d in dev])[:, None]
        return ((w - lo) / np.where(span > 0, span, 1.0)).astype(np.float32)

    def _fitted_state(self) -> dict:
        return {"min": dict(self.min_), "max": dict(self.max_)}

    def _set_fitted_state(self, state: dict) -> None:
        self.min_ = {str(k): float(v) for k, v in state.get("min", {}).items()}
        self.max_ = {str(k): float(v) for k, v in state.get("max", {}).items()}


@register_representation
class AgnosticWindow(Representation):
    """Device-agnostic window: equalised power in dB on a common 1 ns grid (see module docstring).

    Parameters
    ----------
    before, after : int
        Grid samples before / from the (calibrated) TOA on.
    period_ns : float
        Grid spacing, ns.
    reference : {"peak", "noise", "first_path", "both"}
        ``"peak"`` (default): dB re the window's strongest sample, clipped to
        ``[-dynamic_range_db, 0]``, and samples less than ``noise_gate_db`` over
        the own noise floor set to ``-dynamic_range_db`` (noise reads the same on
        every chip, whatever its SNR); ``"noise"``: dB over the own noise floor,
        clipped to ``[0, clip_high_db]``; ``"first_path"``: dB re the sample at the
        TOA, clipped to ``+-dynamic_range_db``; ``"both"``: ``noise`` then ``peak``.
    align : {"calibrated", "toa"}
        ``"calibrated"``: :func:`calibrated_toa` (default); ``"toa"``: ``fp_index``.
    """

    name = "agnostic_window"
    kind = "window"
    _params = ("before", "after", "period_ns", "reference", "align", "reference_sigma_ns", "guard_ns",
               "dynamic_range_db", "noise_gate_db", "clip_high_db")

    def __init__(self, *, before: int = 30, after: int = 10, period_ns: float = 1.0, reference: str = "peak",
                 align: str = "calibrated", reference_sigma_ns: float | None = None, guard_ns: float = 20.0,
                 dynamic_range_db: float = 30.0, noise_gate_db: float = 6.0, clip_high_db: float = 60.0):
        self.before, self.after, self.period_ns = check_window(before, after, period_ns)
        if reference not in ("peak", "noise", "first_path", "both"):
            raise InvalidValueError(f"reference must be 'peak', 'noise', 'first_path' or 'both'; got {reference!r}")
        if align not in ("calibrated", "toa"):
            raise InvalidValueError(f"align must be 'calibrated' or 'toa'; got {align!r}")
        self.reference, self.align = reference, align
        # fixed at construction so a saved state keeps its reference when devices are added
        self.reference_sigma_ns = float(reference_pulse_sigma_ns() if reference_sigma_ns is None else reference_sigma_ns)
        self.guard_ns = float(guard_ns)
        self.dynamic_range_db = float(dynamic_range_db)
        self.noise_gate_db = float(noise_gate_db)
        self.clip_high_db = float(clip_high_db)

    @property
    def feature_names(self) -> list[str]:
        base = [f"w{j - self.before:+d}" for j in range(self.before + self.after)]
        if self.reference == "both":
            return [f"noise_{b}" for b in base] + [f"peak_{b}" for b in base]
        return base

    def _snr(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None = None) -> np.ndarray:
        if self.align == "calibrated":
            _check_fp_all(frame)  # before the shift, so the message quotes the row's own fp_index
            taps = _buffer_lengths(frame)
            frame = frame.assign(fp_index=np.minimum(calibrated_toa(frame), taps - 1))
        snr, _ = agnostic_power(frame, self.before, self.after, period_ns=self.period_ns,
                                reference_sigma_ns=self.reference_sigma_ns, guard_ns=self.guard_ns,
                                cir_blocks=cir_blocks)
        return snr

    def _transform(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None) -> np.ndarray:
        db = power_db(self._snr(frame, cir_blocks))  # -inf outside the buffer
        r = self.dynamic_range_db
        noise = np.clip(db, 0.0, self.clip_high_db)
        if self.reference == "noise":
            return noise.astype(np.float32)
        if self.reference == "first_path":
            return np.clip(db - noise[:, [self.before]], -r, r).astype(np.float32)
        peak = np.where(db < self.noise_gate_db, -r, np.clip(db - db.max(axis=1, keepdims=True), -r, 0.0))
        if self.reference == "peak":
            return peak.astype(np.float32)
        return np.hstack([noise, peak]).astype(np.float32)


def _buffer_lengths(frame: pd.DataFrame) -> np.ndarray:
    values = frame["cir_re"].to_numpy()
    return np.fromiter(map(len, values), dtype=np.int64, count=len(values))


def _check_fp_all(frame: pd.DataFrame) -> None:
    """fp_index inside each row's buffer (before any alignment shift)."""
    check_cir_frame(frame)
    taps = _buffer_lengths(frame)
    fp = frame["fp_index"].to_numpy(dtype=float)
    bad = fp > taps - 1
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataValidationError(
            f"column fp_index must lie inside the CIR buffer [0, {taps[i] - 1}]; {row_label(frame, i)} has {fp[i]!r}"
        )


class _NativeCir:
    """The CIRs of one device group as reported (validated, stored dtype) and the
    :mod:`uwbml.features.cir` kind: what the P4 / extended features read.

    ``magnitude(idx, scratch)`` gives ``|cir|`` and the power of the rows ``idx`` in float64,
    ``np.abs`` of the complex samples for a complex chip (a magnitude-only row is ``|h| + 0j``:
    the features use the magnitude only, so they are the same as from the complex samples).
    """

    def __init__(self, frame: pd.DataFrame, pos: np.ndarray, device, cir_blocks: CirBlocks | None = None):
        rows = CirRows(frame, pos, device, cir_blocks)  # the checks of cir_amplitude, in its order
        self.re, self.im = rows.re, rows.im
        if device.cir_kind == "complex_baseband":
            self.kind = "amplitude"
        else:
            self.kind = "energy" if device.cir_kind == "energy" else "amplitude"

    def check_kind(self) -> None:
        """The checks of :func:`uwbml.features.cir.p4_features` that the stored rows may fail."""
        taps = self.taps
        if taps < 3:
            raise DataValidationError(f"cir needs at least 3 taps to find peaks; got {taps}")
        if self.kind == "energy" and self.re.size and self.re.min() < 0:
            bad = int(np.argwhere(self.re < 0)[0, 0])
            raise DataValidationError(
                f"kind='energy' expects non-negative energies; row {bad} has negative samples. "
                "Use kind='amplitude' for signed CIRs."
            )

    @property
    def taps(self) -> int:
        return self.re.shape[1]

    def magnitude(self, idx: np.ndarray, scratch) -> tuple[np.ndarray, np.ndarray]:
        m = len(idx)
        amp = scratch.array("native_amp", (m, self.taps))
        rows = scratch.array("native_rows", (m, self.taps), self.re.dtype)
        np.take(self.re, idx, axis=0, out=rows)
        if self.im is not None:
            c = scratch.array("native_cplx", (m, self.taps), np.complex128)
            c.real[...] = rows
            np.take(self.im, idx, axis=0, out=scratch.array("native_rows_im", (m, self.taps), self.im.dtype))
            c.imag[...] = scratch.array("native_rows_im", (m, self.taps), self.im.dtype)
            np.abs(c, out=amp)
        else:
            np.abs(rows, out=amp)
        if self.kind == "energy":
            return amp, amp
        return amp, np.multiply(amp, amp, out=scratch.array("native_power", (m, self.taps)))


@register_representation
class P4Features(Representation):
    """The six P4 features (:data:`uwbml.features.cir.P4_FEATURES`) in native units."""

    name = "p4_features"
    _keys: ClassVar[tuple[str, ...]] = P4_FEATURES
    #: the groups of :func:`uwbml.features.cir_kernels.chunk_features` behind the columns
    _groups: ClassVar[tuple[str, ...]] = P4_GROUPS

    @property
    def feature_names(self) -> list[str]:
        return list(self._keys)

    def _noise(self, period: float):  # noqa: ARG002
        return None

    def _transform(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None) -> np.ndarray:
        out = np.zeros((len(frame), len(self._keys)), dtype=np.float32)
        scratch = Scratch()  # buffers shared by the chunks of every device group
        for dev, period, pos in device_groups(frame):
            cir = _NativeCir(frame, pos, dev, cir_blocks)
            fp = check_fp_index(frame, pos, cir.taps)
            cir.check_kind()
            f = batch_features(cir.magnitude, fp, period, self._groups, noise=self._noise(period), scratch=scratch,
                           **_p4_params(3, 0.6, 0.25, 2.0, period))
            f.update({"mean_excess_delay_ns": f["med_ns"], "rms_delay_spread_ns": f["rms_ns"]})
            if "noise_excess" in f:
                f["noise_energy_db"] = power_db(np.maximum(f["noise_excess"], 1.0))
            out[pos] = np.column_stack([np.asarray(f[k], dtype=float) for k in self._keys])
        return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)  # undefined (zero-energy rows) -> 0


@register_representation
class ExtendedFeatures(P4Features):
    """P4's features plus rise time, peak count, first-path power ratio, first-to-last peak delay
    and the noise-relative energy (:data:`EXTENDED_FEATURES`), native units.

    ``noise_energy_db`` is ``10 log10(max(sum(power / noise - 1), 1))`` over the post-TOA
    window, ``noise`` the row's :func:`noise_floor` of its native power."""

    name = "extended_features"
    _keys = EXTENDED_FEATURES
    _groups = P4_GROUPS + ("noise_excess",)

    def _noise(self, period: float):
        return lambda power, fp, scratch: chunk_noise_floor(power, fp, period, scratch)


@register_representation
class AgnosticFeatures(Representation):
    """Physical-unit features on the agnostic grid (:data:`AGNOSTIC_FEATURES`).

    The equalised power over the own noise floor (:func:`agnostic_power`, calibrated
    TOA, 1 ns grid from ``before`` ns before to ``after`` ns after it) is gated
    (samples less than ``noise_gate_db`` over the noise count as 0, the rest
    noise-subtracted) and reduced to: SNR at the TOA and at the peak (dB over the
    noise power per ns), noise-subtracted energy from the TOA on and before it
    (dB re noise x 1 ns), energy within +-2 ns of the TOA over the total (dB), and
    :func:`uwbml.features.cir.p4_features` of the gated amplitude: TOA-to-peak,
    rise time, mean excess delay and RMS delay spread (ns), kurtosis, peak count.
    """

    name = "agnostic_features"
    _params = ("before", "after", "reference_sigma_ns", "guard_ns", "noise_gate_db")

    def __init__(self, *, before: int = 30, after: int = 100, reference_sigma_ns: float | None = None,
                 guard_ns: float = 20.0, noise_gate_db: float = 6.0):
        self.before, self.after, _ = check_window(before, after, 1.0)
        self.reference_sigma_ns = float(reference_pulse_sigma_ns() if reference_sigma_ns is None else reference_sigma_ns)
        self.guard_ns = float(guard_ns)
        self.noise_gate_db = float(noise_gate_db)

    @property
    def feature_names(self) -> list[str]:
        return list(AGNOSTIC_FEATURES)

    def _transform(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None) -> np.ndarray:
        win = AgnosticWindow(before=self.before, after=self.after, reference="noise",
                             reference_sigma_ns=self.reference_sigma_ns, guard_ns=self.guard_ns)
        snr = win._snr(frame, cir_blocks)
        b = self.before
        gated = np.where(snr >= 10.0 ** (self.noise_gate_db / 10.0), snr - 1.0, 0.0)
        total = gated[:, b:].sum(axis=1)
        near = gated[:, max(b - 2, 0): b + 3].sum(axis=1)
        f = {
            "fp_snr_db": power_db(np.maximum(snr[:, b], 1.0)),
            "peak_snr_db": power_db(np.maximum(snr.max(axis=1), 1.0)),
            "energy_db": power_db(np.maximum(total, 1.0)),
            "pre_toa_energy_db": power_db(1.0 + gated[:, :b].sum(axis=1)),
            "fp_power_ratio_db": np.where(total > 0, power_db(np.maximum(near, 1e-3 * np.maximum(total, 1e-300)) / np.maximum(total, 1e-300)), -30.0),
        }
        p4 = p4_features(np.sqrt(gated), 1.0, np.full(len(frame), float(b)))
        f.update({"fp_to_peak_ns": p4["toa_to_max_ns"], "rise_time_ns": p4["rise_time_ns"],
                  "mean_excess_delay_ns": p4["mean_excess_delay_ns"], "rms_delay_spread_ns": p4["rms_delay_spread_ns"],
                  "kurtosis": p4["kurtosis"], "n_peaks": p4["n_peaks"]})
        out = np.column_stack([np.asarray(f[k], dtype=float) for k in AGNOSTIC_FEATURES]).astype(np.float32)
        return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


#: ``agnostic_features`` columns that :class:`AgnosticLinkFeatures` leaves out: absolute SNRs
#: and energies over the noise floor carry each chip's link budget (transmit power, antenna
#: and receiver gain), not the channel's
LINK_DROPPED_FEATURES: tuple[str, ...] = ("fp_snr_db", "peak_snr_db", "energy_db", "pre_toa_energy_db")

#: columns :class:`AgnosticLinkFeatures` appends to the kept ``agnostic_features``
LINK_FEATURES: tuple[str, ...] = ("measured_distance_m", "fp_loss_db", "peak_loss_db")


@register_representation
class AgnosticLinkFeatures(Representation):
    """``agnostic_features`` plus the link budget relative to each chip's LOS calibration.

    A material on the direct path attenuates it (``configs/obstacles/materials.yaml``:
    drywall ~0.2 dB, concrete ~5 dB, metal / human ~35-40 dB); that attenuation belongs
    to the channel, not to the chip, but a CIR normalised to its own noise floor hides
    it and a raw power is in chip units.  The LOS calibration every deployment does for
    the antenna delay (known distances, LOS; P2 appendix A, Decawave APS014) also gives
    each chip's LOS link budget, and this representation holds both per device:

    * ``fp_db = median(fp_snr_db + 20 log10 d_true)``, ``peak_db`` likewise (dB), over
      the chip's LOS calibration rows (``fp_snr_db`` / ``peak_snr_db`` of
      :class:`AgnosticFeatures` on the same window; ``20 log10 d``: free-space loss);
    * ``offset_m = median(measured - true)`` over the same rows: the antenna-delay
      offset, returned per row by :meth:`error_offset` (a regressor learns
      ``e - offset`` and a prediction adds the offset of the row's chip back).

    Columns: :class:`AgnosticFeatures` over ``before`` ns before to ``after`` ns after
    the TOA (default 15 ns: every chip's buffer holds them; TDSR's ends ~19 ns after its
    TOA) without :data:`LINK_DROPPED_FEATURES`, then :data:`LINK_FEATURES`:
    ``measured_distance_m``, ``fp_loss_db = fp_db - (fp_snr_db + 20 log10 d_meas)``
    (first-path loss beyond free space, about 0 dB in LOS) and ``peak_loss_db``.

    :meth:`fit` learns the calibration of every device of ``calibration_frame`` (or,
    without one, of the LOS rows of the fitted frame); :meth:`add_calibration` adds a
    new chip from its LOS calibration rows; :meth:`transform` of a device without a
    calibration raises a ``ValueError`` saying how to add it.

    ``correction_scale`` (0-1] is the share of a regressor's learnt correction beyond
    the offset that :meth:`error_from_residual` applies: ``e_hat = offset +
    correction_scale * r_hat`` (shrinkage towards the calibration-only correction; a
    model's correction is noisier on a chip it was not trained on, and a precise chip's
    LOS rows lose more from a wrong correction than they gain).  A hyperparameter chosen
    on a development campaign, never on the reported test locations.

    Examples
    --------
    >>> rep = make_representation("agnostic_link_features")
    >>> rep.feature_names[-3:]
    ['measured_distance_m', 'fp_loss_db', 'peak_loss_db']
    """

    name = "agnostic_link_features"
    _params = ("before", "after", "reference_sigma_ns", "guard_ns", "noise_gate_db", "correction_scale")

    def __init__(self, *, before: int = 30, after: int = 15, reference_sigma_ns: float | None = None,
                 guard_ns: float = 20.0, noise_gate_db: float = 6.0, correction_scale: float = 1.0):
        if not 0.0 < float(correction_scale) <= 1.0:
            raise InvalidValueError(f"correction_scale must be in (0, 1], got {correction_scale!r}")
        self.correction_scale = float(correction_scale)
        self._base = AgnosticFeatures(before=before, after=after, reference_sigma_ns=reference_sigma_ns,
                                      guard_ns=guard_ns, noise_gate_db=noise_gate_db)
        self.before, self.after = self._base.before, self._base.after
        self.reference_sigma_ns = self._base.reference_sigma_ns
        self.guard_ns, self.noise_gate_db = self._base.guard_ns, self._base.noise_gate_db
        self.calibration_: dict[str, dict[str, float]] = {}

    @property
    def feature_names(self) -> list[str]:
        return [n for n in AGNOSTIC_FEATURES if n not in LINK_DROPPED_FEATURES] + list(LINK_FEATURES)

    @property
    def calibrated_devices(self) -> list[str]:
        """Devices with a LOS calibration (sorted)."""
        return sorted(self.calibration_)

    def _calibrate(self, frame: pd.DataFrame) -> dict[str, dict[str, float]]:
        check_cir_frame(frame)
        for c in ("measured_distance_m", "true_distance_m"):
            if c not in frame.columns:
                raise DataValidationError(f"LOS calibration rows need column {c!r} (known distances); it is missing")
        if "condition" in frame.columns:
            los = frame["condition"].astype(str).to_numpy() == "los"
        elif "los" in frame.columns:
            los = frame["los"].to_numpy(dtype=bool)
        else:
            raise DataValidationError("LOS calibration rows need a 'condition' or 'los' column to pick the LOS rows")
        d_true = pd.to_numeric(frame["true_distance_m"], errors="coerce").to_numpy(dtype=float)
        use = los & np.isfinite(d_true) & (d_true > 0)
        if not use.any():
            raise DataValidationError(f"no LOS rows with a positive true_distance_m among {len(frame)} calibration rows")
        cal = frame[use]
        f = self._base.transform(cal)
        names = list(AGNOSTIC_FEATURES)
        err = pd.to_numeric(cal["measured_distance_m"], errors="coerce").to_numpy(dtype=float) - d_true[use]
        dev = cal["device"].astype(str).to_numpy()
        budget = los_link_budget(f[:, names.index("fp_snr_db")], f[:, names.index("peak_snr_db")], d_true[use], dev)
        out = {}
        for d, b in budget.items():
            m = dev == d
            out[d] = {"fp_db": b["fp"], "peak_db": b["peak"], "offset_m": float(np.nanmedian(err[m])), "n_rows": int(m.sum())}
        return out

    def fit(self, frame: pd.DataFrame, y=None, *, calibration_frame: pd.DataFrame | None = None) -> AgnosticLinkFeatures:  # noqa: ARG002
        """Learn the LOS calibration of the devices of ``calibration_frame`` (default: ``frame``'s LOS rows).

        Parameters
        ----------
        frame : DataFrame
            Training rows (checked; used for the calibration only when no
            ``calibration_frame`` is given).
        calibration_frame : DataFrame, optional
            LOS rows at known distances (``true_distance_m``, ``condition`` or ``los``).
        """
        check_cir_frame(frame)
        self.calibration_ = self._calibrate(frame if calibration_frame is None else calibration_frame)
        return self

    def add_calibration(self, calibration_frame: pd.DataFrame) -> AgnosticLinkFeatures:
        """Add (or replace) the calibration of the devices in ``calibration_frame`` from its LOS rows."""
        self.calibration_ = {**self.calibration_, **self._calibrate(calibration_frame)}
        return self

    def _require(self, frame: pd.DataFrame) -> np.ndarray:
        dev = frame["device"].astype(str).to_numpy()
        missing = sorted(set(dev) - set(self.calibration_))
        if missing:
            raise InvalidValueError(
                f"agnostic_link_features has no LOS calibration for device(s) {missing} (calibrated: "
                f"{self.calibrated_devices or 'none'}); add one from LOS rows at known distances with "
                "add_calibration(frame) (Predictor.calibrate(frame) for a saved model)")
        return dev

    def error_offset(self, frame: pd.DataFrame) -> np.ndarray:
        """Antenna-delay offset (m) of each row's device, shape (n,)."""
        dev = self._require(frame)
        return np.array([self.calibration_[d]["offset_m"] for d in dev], dtype=float)

    def error_from_residual(self, residual_m: np.ndarray, frame: pd.DataFrame) -> np.ndarray:
        """Range error (m) from a regressor's prediction of ``e - offset``: ``offset + correction_scale * r``."""
        return self.error_offset(frame) + self.correction_scale * np.asarray(residual_m, dtype=float).reshape(len(frame))

    def _transform(self, frame: pd.DataFrame, cir_blocks: CirBlocks | None) -> np.ndarray:
        f = self._base._transform(frame, cir_blocks)  # validates the CIR columns and device names first
        dev = self._require(frame)
        names = list(AGNOSTIC_FEATURES)
        d = pd.to_numeric(frame["measured_distance_m"], errors="coerce").to_numpy(dtype=float)
        b_fp = np.array([self.calibration_[x]["fp_db"] for x in dev])
        b_pk = np.array([self.calibration_[x]["peak_db"] for x in dev])
        keep = [i for i, n in enumerate(names) if n not in LINK_DROPPED_FEATURES]
        extra = link_loss_columns(f[:, names.index("fp_snr_db")], f[:, names.index("peak_snr_db")], d, b_fp, b_pk)
        out = np.hstack([f[:, keep], extra]).astype(np.float32)
        return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)

    def _fitted_state(self) -> dict:
        return {"calibration": {k: dict(v) for k, v in self.calibration_.items()}}

    def _set_fitted_state(self, state: dict) -> None:
        cal = state.get("calibration") or {}
        self.calibration_ = {str(k): {kk: (int(vv) if kk == "n_rows" else float(vv)) for kk, vv in v.items()}
                             for k, v in cal.items()}


def _classes() -> dict[str, type[Representation]]:
    # filled by @register_representation; DiagnosticFeatures registers when uwbml.features
    # imports uwbml.features.diagnostics (no import back from here: no cycle)
    return dict(_CLASSES)


def make_representation(name: str, **kw) -> Representation:
    """A representation by name (:data:`REPRESENTATIONS`), constructed with ``kw``.

    Examples
    --------
    >>> make_representation("naive_window").kind
    'window'
    """
    classes = _classes()
    if name not in classes:
        raise InvalidValueError(f"unknown representation {name!r}; known: {', '.join(REPRESENTATIONS)}")
    return classes[name](**kw)
