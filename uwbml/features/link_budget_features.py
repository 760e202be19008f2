"""Any representation plus the link budget of each range relative to its chip's LOS calibration
(the cross-platform harness's ``augment: link_budget``; the columns: :mod:`uwbml.features.link_budget`)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import InvalidValueError
from .link_budget import link_loss_columns, los_link_budget
from .representation import make_representation

__all__ = ["LinkBudgetFeatures"]


class LinkBudgetFeatures:
    """A representation plus the link budget of each range, calibrated per device.

    A material on the direct path attenuates it (``configs/obstacles/materials.yaml``:
    drywall ~0.2 dB, concrete ~5 dB, metal / human ~35-40 dB) and that attenuation is a
    property of the channel, not of the chip -- but it is invisible in a CIR shape
    normalised to its own noise floor or peak, and a raw power is in chip units.  The
    LOS calibration that fixes the antenna delay (known distances, LOS) also gives each
    chip's LOS link budget: ``b_fp = median(fp_snr_db + 20 log10 d)`` over its
    calibration rows (``fp_snr_db`` = first-path power over the CIR's own noise floor on
    the agnostic grid, :data:`uwbml.features.representation.AGNOSTIC_FEATURES`; free-space
    ``20 log10 d`` of the direct path), likewise ``b_peak``.  Appended features:

    * ``measured_distance_m`` (metres on every chip);
    * ``fp_loss_db = b_fp - (fp_snr_db + 20 log10 d_meas)``: first-path loss beyond free
      space, dB (about 0 in LOS, the obstruction's attenuation otherwise);
    * ``peak_loss_db`` likewise for the strongest path.

    Parameters
    ----------
    base : Representation
        From :func:`uwbml.features.representation.make_representation`.
    budget : dict
        Device -> ``{"fp": b_fp, "peak": b_peak}`` (dB), see :meth:`calibrate`.
    """

    kind = "vector"

    def __init__(self, base, budget: dict[str, dict[str, float]]):

        self.base = base
        self.budget = {str(k): {kk: float(vv) for kk, vv in v.items()} for k, v in budget.items()}
        self._snr = make_representation("agnostic_features")
        self.name = f"{base.name}+link_budget"

    @staticmethod
    def calibrate(cal_frame: pd.DataFrame) -> dict[str, dict[str, float]]:
        """Per-device LOS link budget from LOS rows at known distances (``true_distance_m``)."""

        rep = make_representation("agnostic_features")
        names = list(rep.feature_names)
        los = cal_frame[cal_frame["condition"].astype(str) == "los"]
        f = rep.transform(los)
        devices = [str(d) for d in cal_frame.groupby("device").groups]
        return los_link_budget(f[:, names.index("fp_snr_db")], f[:, names.index("peak_snr_db")],
                               los["true_distance_m"].to_numpy(float), los["device"].astype(str).to_numpy(), devices)

    @property
    def feature_names(self) -> list[str]:
        return [*self.base.feature_names, "measured_distance_m", "fp_loss_db", "peak_loss_db"]

    def fit(self, frame: pd.DataFrame, y=None):  # noqa: ARG002
        self.base.fit(frame)
        return self

    def transform(self, frame: pd.DataFrame) -> np.ndarray:
        X = np.asarray(self.base.transform(frame), dtype=np.float32)
        dev = frame["device"].astype(str).to_numpy()
        unknown = sorted(set(dev) - set(self.budget))
        if unknown:
            raise InvalidValueError(f"link_budget: no LOS calibration for device(s) {unknown}; calibrated: {sorted(self.budget)}")
        f = self._snr.transform(frame)
        names = list(self._snr.feature_names)
        b_fp = np.array([self.budget[x]["fp"] for x in dev])
        b_pk = np.array([self.budget[x]["peak"] for x in dev])
        extra = link_loss_columns(f[:, names.index("fp_snr_db")], f[:, names.index("peak_snr_db")],
                                  frame["measured_distance_m"].to_numpy(float), b_fp, b_pk)
        return np.hstack([X, extra.astype(np.float32)])

    def get_state(self) -> dict:
        return {"name": self.name, "base": self.base.get_state(), "budget": self.budget}
