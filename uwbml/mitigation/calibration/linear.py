"""Linear range calibration of P2 (thesis, P2 appendix A, eqs. (16)-(17)).

Per device pair (and channel) the measured distance is modelled as
``y = p0 * x + p1`` with ``x`` the true distance, fitted by least squares on LOS
measurements at a few known distances (P2: 2, 5 and 10 m, ~3000 measurements
each); a raw measurement is corrected by ``x_c = (x_m - p1) / p0``.  It removes
a constant offset (antenna delay) and the part of the received-level bias that
is linear in distance, and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import InvalidValueError

__all__ = ["LinearRangeCalibration"]


@dataclass
class LinearRangeCalibration:
    """``measured = p0 * true + p1`` (P2 eq. (16)), inverted by eq. (17).

    Attributes
    ----------
    p0_, p1_ : float
        Fitted slope (dimensionless) and intercept (m); set by :meth:`fit`.

    Examples
    --------
    >>> cal = LinearRangeCalibration().fit([2.0, 5.0, 10.0], [2.11, 5.14, 10.19])
    >>> round(float(cal.transform([5.14])[0]), 3)
    5.0
    """

    p0_: float | None = None
    p1_: float | None = None

    def fit(self, true_distance_m, measured_distance_m) -> LinearRangeCalibration:
        x = np.asarray(true_distance_m, dtype=float).ravel()
        y = np.asarray(measured_distance_m, dtype=float).ravel()
        if x.shape != y.shape:
            raise InvalidValueError(f"true and measured distances differ in length: {x.shape} vs {y.shape}")
        good = np.isfinite(x) & np.isfinite(y)
        if np.unique(x[good]).size < 2:
            raise InvalidValueError("the linear calibration needs measurements at two or more distinct true distances")
        A = np.c_[x[good], np.ones(good.sum())]
        (p0, p1), *_ = np.linalg.lstsq(A, y[good], rcond=None)
        if not p0 > 0:
            raise InvalidValueError(f"fitted slope p0={p0:.4f} is not positive; the calibration data are degenerate")
        self.p0_, self.p1_ = float(p0), float(p1)
        return self

    def transform(self, measured_distance_m) -> np.ndarray:
        if self.p0_ is None:
            raise RuntimeError("LinearRangeCalibration is not fitted; call fit() first")
        return (np.asarray(measured_distance_m, dtype=float) - self.p1_) / self.p0_
