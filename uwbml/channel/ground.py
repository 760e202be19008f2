"""Ground reflection (two-ray) geometry and Fresnel reflection coefficients."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidValueError
from .pathloss import SPEED_OF_LIGHT_M_S

__all__ = ["ground_reflection", "ground_excess_delay_s", "fresnel_reflection", "roughness_factor"]


def ground_excess_delay_s(horizontal_distance_m, height_a_m, height_b_m) -> np.ndarray:
    """Excess delay of the ground-reflected path over the direct one (s).

    ``(sqrt(dh^2 + (ha + hb)^2) - sqrt(dh^2 + (ha - hb)^2)) / c``, evaluated as
    ``4 ha hb / (r_refl + r_dir) / c`` to avoid cancellation at long range.
    """
    dh = np.asarray(horizontal_distance_m, dtype=float)
    ha = np.asarray(height_a_m, dtype=float)
    hb = np.asarray(height_b_m, dtype=float)
    return 4.0 * ha * hb / (np.hypot(dh, ha + hb) + np.hypot(dh, ha - hb)) / SPEED_OF_LIGHT_M_S


def fresnel_reflection(grazing_angle_rad, eps_r: complex, polarisation: str = "vertical") -> np.ndarray:
    """Fresnel reflection coefficient of a half-space for a grazing angle psi.

    ``Gamma_v = (eps sin psi - sqrt(eps - cos^2 psi)) / (eps sin psi + sqrt(eps - cos^2 psi))``,
    ``Gamma_h = (sin psi - sqrt(eps - cos^2 psi)) / (sin psi + sqrt(eps - cos^2 psi))``
    (e.g. Rappaport, Wireless Communications, sec. 4.5).  At grazing incidence both tend to -1.

    Real for a real (lossless) ``eps_r > 1``, complex for a lossy one.

    >>> float(fresnel_reflection(0.0, 5.0))
    -1.0
    """
    if np.isrealobj(eps_r) and not eps_r > 1:
        raise InvalidValueError(f"eps_r must be > 1 (relative permittivity of the ground), got {eps_r}")
    psi = np.asarray(grazing_angle_rad, dtype=float)
    s, c2 = np.sin(psi), np.cos(psi) ** 2
    root = np.sqrt(eps_r - c2) if np.isrealobj(eps_r) else np.sqrt(eps_r - c2 + 0j)
    if polarisation == "vertical":
        return (eps_r * s - root) / (eps_r * s + root)
    if polarisation == "horizontal":
        return (s - root) / (s + root)
    raise InvalidValueError(f"polarisation must be 'vertical' or 'horizontal', got {polarisation!r}")


def roughness_factor(grazing_angle_rad, roughness_m: float, centre_freq_hz: float) -> np.ndarray:
    """Share of the specular (coherent) reflection a rough surface keeps.

    ``rho = exp(-8 (pi h sin psi / lambda)^2)`` for irregularities of rms height ``h`` at grazing
    angle ``psi`` (the Ament / Rayleigh scattering-loss factor of a Gaussian rough surface, e.g.
    Rappaport, *Wireless Communications*, 2nd ed., sec. 4.7.1, eq. 4.60).  1 for a smooth floor,
    towards 0 where ``h sin psi`` approaches the wavelength.

    >>> float(roughness_factor(0.0, 0.1, 6.5e9))
    1.0
    """
    if roughness_m < 0:
        raise InvalidValueError(f"roughness_m must be >= 0, got {roughness_m}")
    lam = SPEED_OF_LIGHT_M_S / float(centre_freq_hz)
    psi = np.asarray(grazing_angle_rad, dtype=float)
    return np.exp(-8.0 * (np.pi * roughness_m * np.sin(psi) / lam) ** 2)


def ground_reflection(
    horizontal_distance_m,
    height_a_m,
    height_b_m,
    *,
    eps_r: complex = 5.0,
    polarisation: str = "vertical",
):
    """Excess delay (s), amplitude ratio and grazing angle of the ground-reflected ray.

    Returns
    -------
    excess_delay_s : ndarray
        ``(sqrt(dh^2 + (ha+hb)^2) - sqrt(dh^2 + (ha-hb)^2)) / c``
    gain : ndarray of complex
        Reflected amplitude relative to the direct path: Fresnel coefficient
        times the spreading ratio ``d_direct / d_reflected``.
    grazing_angle_rad : ndarray
    """
    dh = np.asarray(horizontal_distance_m, dtype=float)
    ha = np.asarray(height_a_m, dtype=float)
    hb = np.asarray(height_b_m, dtype=float)
    d_dir = np.hypot(dh, ha - hb)
    d_ref = np.hypot(dh, ha + hb)
    psi = np.arctan2(ha + hb, dh)
    gam = fresnel_reflection(psi, eps_r, polarisation)
    return ground_excess_delay_s(dh, ha, hb), gam * d_dir / np.maximum(d_ref, 1e-9), psi
