"""Device profiles: what a UWB chip is, as frozen validated data.

A profile holds every number the simulator and the I/O layer need about one
chip model: radio (centre frequency, pulse bandwidth), the CIR it reports
(sampling period, buffer length, real or complex, native amplitude scale), its
leading-edge TOA estimator, the diagnostics it reports with their native names
and units, unit-to-unit spreads (antenna delay, crystal), ranging schemes and
the power drawn per radio state (energy per exchange).

Profiles are loaded from ``configs/devices/<id>.yaml`` (see
:mod:`uwbml.devices.registry`); a new chip is one new YAML file.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ..errors import InvalidValueError

__all__ = [
    "DeviceProfile",
    "ToaEstimatorConfig",
    "LinkBudget",
    "RadioMode",
    "DiagnosticSpec",
    "PowerFormula",
    "PulseTemplate",
    "AccumulatorModel",
    "DIAGNOSTIC_QUANTITIES",
    "CIR_PERIOD_RTOL",
]

#: relative tolerance when checking a CIR period against a profile (float32 storage)
CIR_PERIOD_RTOL = 1e-4

SPEED_OF_LIGHT_M_S = 299_792_458.0


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ToaEstimatorConfig(_Frozen):
    """Leading-edge (first-path) detector of the chip.

    The detector finds the strongest CIR sample, searches back at most
    ``back_search_ns`` for the earliest sample above
    ``max(noise_threshold_multiple * noise_std, min_peak_ratio * peak)`` and
    interpolates the threshold crossing to a fractional sample (Decawave LDE
    style; DW1000 UM 7.2.47 NTM/PMULT).  The constant delay between a path's
    arrival and the crossing is removed at ``calibration_snr_db`` (this is what
    an antenna-delay calibration at a reference distance does), so the
    remaining level-dependent shift is the received-level bias.
    """

    noise_threshold_multiple: float = Field(gt=0, description="NTM: threshold in noise std")
    back_search_ns: float = Field(gt=0, description="search window before the strongest peak")
    min_peak_ratio: float = Field(ge=0, lt=1, description="threshold as a fraction of the peak")
    first_path_index: tuple[float, float] = Field(
        description="range of buffer indices where the first path lands (uniform draw)"
    )
    calibration_snr_db: float = Field(
        description="first-path peak SNR (dB, amplitude^2/noise var) at which the crossing offset is calibrated"
    )
    noise_window: int = Field(gt=8, description="leading samples used to estimate the noise std")
    interpolation: Literal["linear", "log"] = Field(
        default="linear",
        description="how the crossing is interpolated between the two samples around the threshold",
    )
    first_path_index_quantiles: tuple[float, ...] | None = Field(
        default=None,
        description=(
            "quantiles (at evenly spaced probabilities 0..1) of the buffer index where the first path "
            "lands, drawn by inverse-CDF interpolation instead of the uniform first_path_index range; "
            "None: uniform. Fitted from measured LOS first-path indices (uwbml.diagnosis.cir_effects)"
        ),
    )

    peak_alignment: float = Field(
        default=0.0,
        ge=0.0,
        le=1.0,
        description=(
            "how far acquisition aligns the buffer on the strongest ray instead of the first: the first "
            "path lands peak_alignment x (strongest-ray excess delay) earlier than its drawn index "
            "(0: the first path lands at the drawn index; 1: the strongest ray does)"
        ),
    )

    first_path_per_frame: bool = Field(
        default=False,
        description=(
            "draw the buffer position for every frame of a repeated (static) link instead of once per "
            "link: the acquisition timing, hence the sub-tap position of the first path, changes from "
            "frame to frame"
        ),
    )

    @field_validator("first_path_index")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] > v[1]:
            raise InvalidValueError(f"first_path_index must be (low, high), got {v}")
        return v

    @field_validator("first_path_index_quantiles")
    @classmethod
    def _quantiles(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and (len(v) < 2 or np.any(np.diff(v) < 0) or not np.all(np.isfinite(v))):
            raise InvalidValueError(f"first_path_index_quantiles must be >= 2 finite non-decreasing values, got {v}")
        return v


class LinkBudget(_Frozen):
    """From received power to CIR signal-to-noise ratio.

    ``snr_per_tap_db = rx_power_dbm - (-174 + 10 log10(B) + noise_figure_db) + processing_gain_db``
    where B is the pulse bandwidth; the processing gain is that of preamble
    accumulation (coherent) or pulse integration (non-coherent).
    """

    tx_power_dbm: float = Field(description="mean transmitted power over the pulse bandwidth")
    antenna_gain_dbi: float = 0.0
    noise_figure_db: float = Field(ge=0)
    processing_gain_db: float = Field(ge=0)
    detection_snr_db: float = Field(
        description="peak SNR below which preamble acquisition fails (link lost)"
    )
    cir_dynamic_range_db: float | None = Field(
        default=None,
        gt=0,
        description=(
            "peak-to-floor ratio of a signal-dependent noise floor in the reported CIR "
            "(AGC + coarse ADC quantisation, code sidelobes): noise std^2 = thermal^2 + "
            "(peak 10^(-DR/20))^2; None: thermal noise only. Coherent CIRs only."
        ),
    )


class RadioMode(_Frozen):
    """One operating mode: packet duration and average power per radio state."""

    description: str = ""
    packet_s: float = Field(gt=0)
    tx_w: float | None = Field(default=None, ge=0, description="None where no public figure exists")
    rx_w: float | None = Field(default=None, ge=0)
    idle_w: float | None = Field(default=None, ge=0)
    data_rate_bps: float | None = None
    prf_mhz: float | None = None
    preamble_symbols: int | None = None
    source: str = ""


#: quantities the simulator computes for every CIR; a profile maps them to native names
DIAGNOSTIC_QUANTITIES = (
    "fp_index",  # leading-edge index (interpolated threshold crossing), fractional taps
    "fp_ampl1",  # magnitude at floor(fp_index)+1 (native units)
    "fp_ampl2",
    "fp_ampl3",
    "noise_std",  # std of the CIR noise (native units)
    "peak_amp",  # maximum CIR magnitude (native units)
    "peak_index",  # index of the maximum
    "le_amp",  # magnitude at the leading-edge tap (native units)
    "cir_power",  # sum of squared magnitudes / 2^quant_bits (Decawave CIR_PWR style)
    "rxpacc",  # preamble symbols accumulated
    "rx_power_dbm",  # vendor formula (needs power_formula)
    "fp_power_dbm",
    "poa_rad",  # phase of the first-path sample (complex CIRs)
)


class DiagnosticSpec(_Frozen):
    """A diagnostic the chip reports, with its native name and unit."""

    name: str
    unit: str
    quantity: str = Field(description="which simulated quantity it is (DIAGNOSTIC_QUANTITIES)")
    description: str = ""

    @field_validator("quantity")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in DIAGNOSTIC_QUANTITIES:
            raise InvalidValueError(f"unknown diagnostic quantity {v!r}; expected one of {DIAGNOSTIC_QUANTITIES}")
        return v


class PowerFormula(_Frozen):
    """Decawave-style power estimate ``10 log10(C 2^Q / N^2) - A`` (DW1000 UM 4.7)."""

    a_db: float = Field(description="A: 121.74 (DW1000 PRF64), 113.77 (PRF16), 121.7 (DW3000)")
    quant_bits: int = Field(description="Q: 17 (DW1000), 21 (DW3000 C0)")
    rxpacc: int = Field(gt=0, description="nominal preamble symbols accumulated (N)")
    rxpacc_jitter: int = Field(default=0, ge=0, description="N varies uniformly by +- this")


class PulseTemplate(_Frozen):
    """A sampled pulse shape (complex baseband) that replaces the Gaussian envelope.

    ``re[i] + j im[i]`` is the pulse at time ``(i - (len(re) - 1) / 2) * step_ns``
    from its centre (the centre sample is ``t = 0``, where a ray's delay puts
    it); between samples it is linearly interpolated, outside it is zero.
    Estimated from measured CIRs aligned on their first path
    (:func:`uwbml.diagnosis.cir_effects.estimate_pulse_template`).
    """

    step_ns: float = Field(gt=0, description="sample spacing of re / im, ns")
    re: tuple[float, ...] = Field(description="in-phase samples (peak magnitude 1 at the centre)")
    im: tuple[float, ...] = Field(default=(), description="quadrature samples; empty: a real pulse")
    source: str = ""

    @model_validator(mode="after")
    def _shape(self) -> PulseTemplate:
        n = len(self.re)
        if n < 3 or n % 2 == 0:
            raise InvalidValueError(f"pulse_template.re must have an odd length >= 3 (centre sample = t 0), got {n}")
        if self.im and len(self.im) != n:
            raise InvalidValueError(f"pulse_template.im has {len(self.im)} samples, re has {n}; give both or re only")
        if not np.any(np.asarray(self.re)) and not np.any(np.asarray(self.im or (0.0,))):
            raise InvalidValueError("pulse_template is all zeros")
        return self

    @property
    def half_span_ns(self) -> float:
        return 0.5 * (len(self.re) - 1) * self.step_ns

    def values(self, t_ns: np.ndarray) -> np.ndarray:
        """The pulse at times ``t_ns`` (ns from its centre), complex128, zero outside the span."""
        t = np.asarray(t_ns, dtype=float)
        grid = (np.arange(len(self.re)) - 0.5 * (len(self.re) - 1)) * self.step_ns
        out = np.interp(t, grid, self.re, left=0.0, right=0.0).astype(np.complex128)
        if self.im:
            out += 1j * np.interp(t, grid, self.im, left=0.0, right=0.0)
        return out


class AccumulatorModel(_Frozen):
    """The preamble accumulator as the chip's CIR dump shows it (DW1000 style).

    Without it the simulator writes ``CIR [sqrt(mW)] x RXPACC x 10^(A/20)``
    with ``RXPACC`` from :class:`PowerFormula` and the link budget's thermal
    noise scaled the same way (native noise proportional to RXPACC).  With it,
    per row:

    * per-symbol scale ``s = 10^((A + gain_db) / 20)`` native units per sqrt(mW):
      UM 4.7.1 gives back ``10 log10 P + gain_db`` from the dump;
    * symbols available ``N_max``: drawn from ``symbols_quantiles``
      (inverse CDF), else :class:`PowerFormula`'s ``rxpacc +- rxpacc_jitter``;
    * saturation: accumulation stops after the first symbol at which the
      largest component ``max(|re|, |im|)`` of the accumulated clean CIR
      reaches ``saturation_level``: ``N = min(N_max, ceil(saturation_level /
      (s max_k max(|re_k|, |im_k|))))`` (reported as RXPACC);
    * noise (native, per quadrature): ``noise_std (N / noise_ref_symbols) ^
      noise_rxpacc_exponent`` times a log-normal row factor of
      ``noise_spread_db`` (std of ``20 log10``), coloured by the FIR
      ``noise_filter_re + j noise_filter_im`` (normalised to unit power gain);
      ``noise_std`` None: the link budget's thermal noise, ``s N`` times its
      sqrt(mW) value;
    * self-noise: a white interference of std ``10^(self_noise_db / 20)`` times
      the per-symbol clean peak in every accumulated symbol, independent
      between symbols, so ``10^(self_noise_db / 20) peak / sqrt(N)`` in the
      dump (``peak``: the accumulated clean peak) -- the signal-dependent
      noise of a correlating accumulator; None: none; coloured by its own FIR
      ``self_noise_filter_re + j self_noise_filter_im`` (empty: white);
    * DC offset: ``N (dc_per_symbol + dc_spread_per_symbol (z_re + j z_im))``
      native units on every tap (a DC offset of the baseband samples adds up
      coherently with the preamble);
    * ``quantise``: the dump is rounded to integers (ACC_MEM holds 16-bit
      integers, DW1000 UM 7.2.38);
    * gain control: with ``agc_knee_dbm`` the per-symbol scale of a row whose
      received power (the link budget's, whole channel) is ``P`` is
      ``s / sqrt(1 + P / P_knee)``.  The front end's gain control holds the
      power at the ADC (signal plus in-band noise) about constant, so once the
      signal is stronger than the noise the dump's per-symbol amplitude stops
      growing: the DW1000's RX level estimate flattens above about -80 dBm
      (DW1000 UM 4.7.2, Figure 22).  The native noise model above is in the
      dump's units (fitted there), so the compression acts on the signal.

    The leading-edge detector sees the same noisy CIR.  Every part is off
    (or the no-accumulator behaviour) at its default.
    """

    gain_db: float = Field(default=0.0, description="native amplitude per symbol re 10^(A/20) sqrt(P_mW), dB")
    symbols_quantiles: tuple[float, ...] | None = Field(
        default=None, description="quantiles (probabilities 0..1, evenly spaced) of the symbols available"
    )
    saturation_level: float | None = Field(default=None, gt=0, description="component level that stops accumulation, native")
    noise_std: float | None = Field(default=None, gt=0, description="per-quadrature noise std at noise_ref_symbols, native")
    noise_ref_symbols: float = Field(default=1000.0, gt=0)
    noise_rxpacc_exponent: float = Field(default=0.5, description="noise std grows as N^exponent (0.5: independent per symbol)")
    noise_spread_db: float = Field(default=0.0, ge=0, description="row-to-row std of the noise level, dB")
    self_noise_db: float | None = Field(
        default=None, description="per-symbol self-noise std per quadrature re the per-symbol clean peak, dB"
    )
    noise_filter_re: tuple[float, ...] = Field(default=(), description="noise colouring FIR, real part; empty: white")
    noise_filter_im: tuple[float, ...] = ()
    self_noise_filter_re: tuple[float, ...] = Field(default=(), description="self-noise colouring FIR; empty: white")
    self_noise_filter_im: tuple[float, ...] = ()
    dc_per_symbol: tuple[float, float] = Field(default=(0.0, 0.0), description="mean DC offset per symbol (re, im), native")
    dc_spread_per_symbol: float = Field(default=0.0, ge=0, description="row-to-row std of the DC per symbol and quadrature")
    quantise: bool = False
    agc_knee_dbm: float | None = Field(
        default=None,
        description="received power (dBm, link budget) above which gain control compresses the per-symbol "
        "amplitude as 1 / sqrt(1 + P / P_knee); None: linear",
    )

    @model_validator(mode="after")
    def _check(self) -> AccumulatorModel:
        q = self.symbols_quantiles
        if q is not None and (len(q) < 2 or np.any(np.diff(q) < 0) or q[0] < 1):
            raise InvalidValueError(f"accumulator.symbols_quantiles must be >= 2 non-decreasing values >= 1, got {q}")
        for name in ("noise_filter", "self_noise_filter"):
            re, im = getattr(self, f"{name}_re"), getattr(self, f"{name}_im")
            if im and len(im) != len(re):
                raise InvalidValueError(f"accumulator.{name}_im must have as many taps as {name}_re (or be empty)")
            if re and not np.any(np.asarray(re + im)):
                raise InvalidValueError(f"accumulator.{name}_re is all zeros")
        return self

    def noise_filter(self, which: str = "thermal") -> np.ndarray | None:
        """A colouring FIR (``"thermal"`` or ``"self"``) as complex128 with unit power gain, or
        None (white)."""
        name = {"thermal": "noise_filter", "self": "self_noise_filter"}[which]
        re, im = getattr(self, f"{name}_re"), getattr(self, f"{name}_im")
        if not re:
            return None
        h = np.asarray(re, dtype=float).astype(np.complex128)
        if im:
            h = h + 1j * np.asarray(im, dtype=float)
        return h / np.sqrt(np.sum(np.abs(h) ** 2))


class DeviceProfile(_Frozen):
    """Everything the framework knows about one UWB chip model."""

    id: str = Field(pattern=r"^[a-z0-9_]+$")
    name: str
    vendor: str
    phy: Literal["hrp", "lrp", "proprietary"]
    receiver: Literal["coherent", "energy_detection", "rf_sampling"]
    modulation: str
    centre_freq_hz: float = Field(gt=1e9)
    alt_centre_freqs_hz: tuple[float, ...] = ()
    pulse_bandwidth_hz: float = Field(gt=1e7)
    bandwidth_definition_db: float = Field(gt=0, description="the bandwidth is the -X dB width")
    fsk_tone_offsets_hz: tuple[float, ...] = Field(
        default=(), description="non-coherent BFSK: tone offsets from the centre, averaged in energy"
    )
    cir_period_ns: float = Field(gt=0)
    cir_taps: int = Field(gt=8, description="default buffer length")
    cir_taps_allowed: tuple[int, ...] = Field(description="all buffer lengths this chip reports")
    cir_complex: bool
    cir_kind: Literal["complex_baseband", "energy", "rf_real"]
    cir_native_scale: float = Field(
        gt=0, description="native CIR amplitude units per sqrt(mW) of first-path peak"
    )
    toa: ToaEstimatorConfig
    link: LinkBudget
    diagnostics: tuple[DiagnosticSpec, ...]
    power_formula: PowerFormula | None = None
    pulse_template: PulseTemplate | None = Field(
        default=None, description="measured pulse shape replacing the Gaussian envelope; None: Gaussian"
    )
    accumulator: AccumulatorModel | None = Field(
        default=None, description="CIR-dump model (saturation, native noise, DC, quantisation); None: off"
    )
    antenna_delay_mean_s: float = Field(description="nominal antenna delay (per unit, TX+RX)")
    antenna_delay_spread_s: float = Field(ge=0, description="std of antenna delay across units")
    crystal_ppm: float = Field(ge=0, description="crystal tolerance, +- ppm")
    timestamp_lsb_s: float = Field(gt=0)
    twr_schemes: tuple[str, ...]
    default_twr: str
    modes: dict[str, RadioMode]
    default_mode: str
    sources: tuple[str, ...] = ()
    notes: str = ""

    @model_validator(mode="after")
    def _consistent(self) -> DeviceProfile:
        if self.cir_taps not in self.cir_taps_allowed:
            raise InvalidValueError(f"cir_taps={self.cir_taps} not in cir_taps_allowed={self.cir_taps_allowed}")
        if self.default_mode not in self.modes:
            raise InvalidValueError(f"default_mode {self.default_mode!r} not in modes {sorted(self.modes)}")
        if self.default_twr not in self.twr_schemes:
            raise InvalidValueError(f"default_twr {self.default_twr!r} not in twr_schemes {self.twr_schemes}")
        if self.cir_complex != (self.cir_kind == "complex_baseband"):
            raise InvalidValueError("cir_complex must be true exactly when cir_kind is complex_baseband")
        hi = self.toa.first_path_index[1]
        if hi >= self.cir_taps - 4:
            raise InvalidValueError(f"toa.first_path_index {self.toa.first_path_index} leaves no room in {self.cir_taps} taps")
        q = self.toa.first_path_index_quantiles
        if q is not None and (q[0] < 0 or q[-1] >= self.cir_taps - 4):
            raise InvalidValueError(f"toa.first_path_index_quantiles span {q[0]}..{q[-1]}: outside 0..{self.cir_taps - 4} taps")
        if self.accumulator is not None and (self.power_formula is None or self.cir_kind != "complex_baseband"):
            raise InvalidValueError(
                f"device {self.id!r}: accumulator needs a power_formula (A, RXPACC) and cir_kind complex_baseband"
            )
        if self.pulse_template is not None and self.cir_kind == "rf_real":
            raise InvalidValueError(f"device {self.id!r}: pulse_template is a baseband pulse; cir_kind rf_real renders the RF waveform")
        return self

    # ---- derived quantities -------------------------------------------------
    @property
    def cir_period_s(self) -> float:
        return self.cir_period_ns * 1e-9

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT_M_S / self.centre_freq_hz

    @property
    def noise_floor_dbm(self) -> float:
        """Thermal noise over the pulse bandwidth plus the noise figure (dBm)."""
        return -174.0 + 10.0 * np.log10(self.pulse_bandwidth_hz) + self.link.noise_figure_db

    def snr_per_tap_db(self, rx_power_dbm):
        """CIR peak SNR (amplitude^2 / noise variance) for a received power in dBm."""
        return np.asarray(rx_power_dbm) - self.noise_floor_dbm + self.link.processing_gain_db

    def energy_per_exchange_j(self, scheme: str = "ss_twr", mode: str | None = None, role: str = "initiator") -> float:
        """Radio energy one node spends per ranging exchange (J), TX + RX only.

        SS-TWR initiator: one TX (poll) + one RX (response); DS-TWR initiator:
        two TX + one RX (poll, final; response).  Idle time between exchanges
        is not included (thesis sec. 3.2.3 convention).
        """
        m = self.modes[mode or self.default_mode]
        counts = {
            ("ss_twr", "initiator"): (1, 1),
            ("ss_twr", "responder"): (1, 1),
            ("ds_twr", "initiator"): (2, 1),
            ("ds_twr", "responder"): (1, 2),
            ("alt_ds_twr", "initiator"): (2, 1),
            ("alt_ds_twr", "responder"): (1, 2),
        }
        key = (scheme, role)
        if key not in counts:
            raise InvalidValueError(f"unknown (scheme, role) {key}; expected one of {sorted(counts)}")
        n_tx, n_rx = counts[key]
        if m.tx_w is None or m.rx_w is None:
            raise InvalidValueError(
                f"device {self.id!r} mode {mode or self.default_mode!r} has no published TX/RX power; "
                "energy per exchange is unknown"
            )
        return m.packet_s * (n_tx * m.tx_w + n_rx * m.rx_w)

    def check_cir_period(self, period_ns: float) -> bool:
        return bool(np.isclose(period_ns, self.cir_period_ns, rtol=CIR_PERIOD_RTOL))

    @property
    def pulse_sigma_s(self) -> float:
        """Std of the Gaussian pulse envelope whose X-dB bandwidth is ``pulse_bandwidth_hz``.

        Amplitude spectrum ``exp(-f^2 / (2 s_f^2))`` is X dB down at half the
        bandwidth: ``s_f = (B/2) / sqrt(X ln(10) / 10)``; ``s_t = 1 / (2 pi s_f)``.
        """
        x = self.bandwidth_definition_db
        s_f = 0.5 * self.pulse_bandwidth_hz / np.sqrt(x * np.log(10.0) / 10.0)
        return 1.0 / (2.0 * np.pi * s_f)
