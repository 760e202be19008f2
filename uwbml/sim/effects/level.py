"""Received-level-dependent range bias (Decawave APS011 Table 2)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ...config_files import format_validation_error
from ...devices.profile import DeviceProfile
from ...errors import ConfigError, DataValidationError, InvalidValueError, SimulationError
from ...paths import config_dir
from ..twr import SPEED_OF_LIGHT_M_S
from .base import (
    EffectParams,
    RangeEffect,
    register_effect,
)

__all__ = ["RangeBiasTable", "RslBias", "load_range_bias_table", "rsl_range_bias_m"]

C = SPEED_OF_LIGHT_M_S
Scheme = Literal["ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr"]


# ---- received-level bias ------------------------------------------------------
class RangeBiasTable(BaseModel):
    """Range bias vs RSL rows (APS011 Table 2 layout), keyed ``prf<16|64>_bw<500|900>``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    source: str
    units: dict[str, str]
    rsl_dbm: tuple[float, ...]
    bias_cm: dict[str, tuple[float, ...]]

    @model_validator(mode="after")
    def _consistent(self) -> RangeBiasTable:
        if self.units != {"rsl": "dBm", "bias": "cm"}:
            raise InvalidValueError(f"units must be {{rsl: dBm, bias: cm}}, got {self.units}")
        r = np.asarray(self.rsl_dbm)
        if len(r) < 2 or not (np.all(np.diff(r) > 0) or np.all(np.diff(r) < 0)):
            raise InvalidValueError("rsl_dbm must be strictly monotonic with at least 2 points")
        for key, row in self.bias_cm.items():
            if len(row) != len(r):
                raise InvalidValueError(f"bias_cm.{key} has {len(row)} values, rsl_dbm has {len(r)}")
        return self

    def row_m(self, key: str) -> np.ndarray:
        if key not in self.bias_cm:
            raise ConfigError(f"range-bias table has no row {key!r}; rows: {sorted(self.bias_cm)}")
        return np.asarray(self.bias_cm[key], dtype=float) / 100.0


def load_range_bias_table(path: str | Path | None = None) -> RangeBiasTable:
    """Load ``configs/effects/aps011_range_bias.yaml`` (or ``path``)."""
    path = Path(path) if path is not None else config_dir("effects") / "aps011_range_bias.yaml"
    return _load_bias_table(str(Path(path).resolve()))


@lru_cache(maxsize=8)
def _load_bias_table(path: str) -> RangeBiasTable:
    try:
        raw = yaml.safe_load(Path(path).read_text())
        return RangeBiasTable.model_validate(raw)
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read range-bias table {path}: {exc}") from exc
    except ValidationError as exc:
        raise ConfigError(f"invalid range-bias table {path}: {format_validation_error(exc)}") from exc


def rsl_range_bias_m(rsl_dbm, rsl_points_dbm, bias_points_m) -> np.ndarray:
    """Linear interpolation of a bias table, clamped at its ends (m).

    The three open-source DW1000 drivers that carry APS011 Table 2 interpolate
    this way (reference ``dw1000_range_bias.yaml``, notes).
    """
    x = np.asarray(rsl_points_dbm, dtype=float)
    y = np.asarray(bias_points_m, dtype=float)
    order = np.argsort(x)
    return np.interp(np.asarray(rsl_dbm, dtype=float), x[order], y[order])


@register_effect
class RslBias(RangeEffect):
    """Received-level-dependent range bias of the DW1000 (APS011 Table 2).

    Sign: APS011 p.12 states ``actual = reported - bias``, so this effect adds
    ``offset_m = scale * bias(RSL)``: negative (too short) at strong signal,
    positive (too long) at weak signal.  The table is a *range* bias: an RX
    timestamp bias ``b`` enters SS-TWR as ``(b_init + b_resp) / 2`` and the
    symmetric DS-TWR eq. (2.3) as ``(b_2 + 2 b_4 + b_6) / 4``; when both
    directions see the same level both equal ``b``, so no factor 1/2 applies
    for either scheme (correcting each RX timestamp by the full table value,
    as thotro/arduino-dw1000 does, is the same thing).  Decawave's mynewt
    driver subtracts ``2 * bias`` (factor unexplained); ``scale=2`` mimics it.

    The row is chosen by PRF (default: the device's default mode) and
    bandwidth group (500 MHz for channels 1/2/3/5, 900 MHz for 4/7; default:
    900 when ``device.pulse_bandwidth_hz > 700 MHz``).  Needs
    ``links.rx_power_dbm``.  Do not combine with the CIR leading-edge
    simulation, which produces its own level-dependent bias.
    """

    name = "rsl_bias"

    class Params(EffectParams):
        table: str | None = Field(
            default=None, description="YAML path; None: configs/effects/aps011_range_bias.yaml"
        )
        prf_mhz: Literal[16, 64] | None = None
        bandwidth_mhz: Literal[500, 900] | None = None
        scale: float = 1.0

    def row_key(self, device: DeviceProfile) -> str:
        prf = self.params.prf_mhz
        if prf is None:
            prf = device.modes[device.default_mode].prf_mhz
            if prf not in (16, 64):
                raise ConfigError(
                    f"rsl_bias: device {device.id!r} mode {device.default_mode!r} has prf_mhz={prf}; "
                    "APS011 Table 2 covers 16 and 64 MHz -- set params.prf_mhz explicitly"
                )
        bw = self.params.bandwidth_mhz
        if bw is None:
            bw = 900 if device.pulse_bandwidth_hz > 700e6 else 500
        return f"prf{int(prf)}_bw{bw}"

    def apply(self, links, device, rng=None, *, state=None):
        if links.rx_power_dbm is None:
            raise SimulationError(
                "rsl_bias needs links.rx_power_dbm (received power per link) but it is None; "
                "run the channel/link-budget stage first or disable the effect"
            )
        rsl = np.asarray(links.rx_power_dbm, dtype=float)
        if np.any(~np.isfinite(rsl)):
            raise DataValidationError(
                f"rsl_bias: rx_power_dbm has {int(np.sum(~np.isfinite(rsl)))} non-finite rows"
            )
        table = load_range_bias_table(self.params.table)
        key = self.row_key(device)
        bias = rsl_range_bias_m(rsl, table.rsl_dbm, table.row_m(key))
        return self.result(self.params.scale * bias, row=np.full(len(links), key, dtype=object))
