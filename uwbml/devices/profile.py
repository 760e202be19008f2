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

__all__ = [
    "DeviceProfile",
    "ToaEstimatorConfig",
    "LinkBudget",
    "RadioMode",
    "DiagnosticSpec",
    "PowerFormula",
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

    @field_validator("first_path_index")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] > v[1]:
            raise ValueError(f"first_path_index must be (low, high), got {v}")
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
            raise ValueError(f"unknown diagnostic quantity {v!r}; expected one of {DIAGNOSTIC_QUANTITIES}")
        return v


class PowerFormula(_Frozen):
    """Decawave-style power estimate ``10 log10(C 2^Q / N^2) - A`` (DW1000 UM 4.7)."""

    a_db: float = Field(description="A: 121.74 (DW1000 PRF64), 113.77 (PRF16), 121.7 (DW3000)")
    quant_bits: int = Field(description="Q: 17 (DW1000), 21 (DW3000 C0)")
    rxpacc: int = Field(gt=0, description="nominal preamble symbols accumulated (N)")
    rxpacc_jitter: int = Field(default=0, ge=0, description="N varies uniformly by +- this")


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
            raise ValueError(f"cir_taps={self.cir_taps} not in cir_taps_allowed={self.cir_taps_allowed}")
        if self.default_mode not in self.modes:
            raise ValueError(f"default_mode {self.default_mode!r} not in modes {sorted(self.modes)}")
        if self.default_twr not in self.twr_schemes:
            raise ValueError(f"default_twr {self.default_twr!r} not in twr_schemes {self.twr_schemes}")
        if self.cir_complex != (self.cir_kind == "complex_baseband"):
            raise ValueError("cir_complex must be true exactly when cir_kind is complex_baseband")
        hi = self.toa.first_path_index[1]
        if hi >= self.cir_taps - 4:
            raise ValueError(f"toa.first_path_index {self.toa.first_path_index} leaves no room in {self.cir_taps} taps")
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
            raise ValueError(f"unknown (scheme, role) {key}; expected one of {sorted(counts)}")
        n_tx, n_rx = counts[key]
        if m.tx_w is None or m.rx_w is None:
            raise ValueError(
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
