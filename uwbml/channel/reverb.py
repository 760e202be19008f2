"""A room's reverberant (diffuse) tail: dense multipath with an exponential power-delay profile.

In a closed room the late part of the impulse response is a diffuse field: many
weak paths whose power-delay profile decays exponentially with the room's
reverberation time and whose level hardly depends on where the two nodes are in
the room (room electromagnetics: J. B. Andersen, J. O. Nielsen, G. F. Pedersen
et al., "Room electromagnetics", IEEE Antennas Propag. Mag. 49(2):27-33, 2007;
G. Steinboeck et al., "Model for the path loss of in-room reverberant
channels", IEEE VTC Spring 2011).  The 802.15.4a Saleh-Valenzuela model
(:mod:`uwbml.channel.sv`) draws clusters instead, whose late power varies a lot
from one link to the next; :class:`DiffuseTail` adds the steady room tail.

The tail starts at the direct path's delay (the geometric time of flight) and is
drawn as rays every ``spacing_ns`` (a uniform jitter inside each slot) with
complex Gaussian amplitudes whose mean power follows
``G0 spacing exp(-(tau - tof) / decay)``, ``G0`` the power-gain density at the
onset (relative to the transmitted power, per ns).

Real rooms are not perfectly diffuse: furniture, the nodes' surroundings and
their antennas' patterns give every link its own late level and decay.  With
``gain_spread_db`` / ``decay_spread`` each link draws its own ``10 log10 G0``
(normal, that std in dB) and ``ln decay`` (normal, that std), correlated by
``spread_correlation``; both 0 (the default) is the single room tail above.
A tail whose level follows the link's own direct path (the late power of a
small, furnished room seen from nodes close to each other) has
``distance_exponent`` ``n``: ``G0 (d / 1 m)^-n`` at link distance ``d`` (0:
the same level everywhere, as in a reverberant room; 2: a fixed ratio to the
free-space direct path).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .pathloss import SPEED_OF_LIGHT_M_S

__all__ = ["DiffuseTail", "diffuse_tail_rays"]


class DiffuseTail(BaseModel):
    """The reverberant tail of a room (module docstring).

    Attributes
    ----------
    gain_db_per_ns : float
        Power-gain density at the onset, dB re 1 per ns (relative to the
        transmitted power): ``10 log10 G0``.
    decay_ns : float
        Power decay time constant (reverberation time), ns.
    spacing_ns : float
        Ray spacing, ns (denser than the pulse width, so the tail is diffuse).
    extent_decays : float
        The tail is drawn up to ``extent_decays * decay_ns`` after the onset
        (the link's own decay where it has one).
    gain_spread_db : float
        Link-to-link std of the onset level ``10 log10 G0``, dB (0: every link
        has ``gain_db_per_ns``).
    decay_spread : float
        Link-to-link std of ``ln decay`` (0: every link has ``decay_ns``).
    spread_correlation : float
        Correlation of the two draws, in [-1, 1].
    distance_exponent : float
        ``G0`` is the level at 1 m; a link at ``d`` metres gets ``G0 d^-n``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    gain_db_per_ns: float = Field(description="power-gain density at the onset, dB re 1/ns")
    decay_ns: float = Field(gt=0, description="power decay time constant, ns")
    spacing_ns: float = Field(default=1.0, gt=0)
    extent_decays: float = Field(default=6.0, gt=0)
    gain_spread_db: float = Field(default=0.0, ge=0, description="link-to-link std of 10 log10 G0, dB")
    decay_spread: float = Field(default=0.0, ge=0, description="link-to-link std of ln decay")
    spread_correlation: float = Field(default=0.0, ge=-1.0, le=1.0)
    distance_exponent: float = Field(default=0.0, ge=0, le=6, description="onset level ~ (d / 1 m)^-n")

    def link_parameters(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Onset power-gain density (linear, per ns) and decay (ns) of ``n`` links, shape (n,) each.

        Without spread no random numbers are drawn (a setup without it keeps its stream).
        """
        g_db = np.full(n, self.gain_db_per_ns)
        decay = np.full(n, self.decay_ns)
        if self.gain_spread_db > 0 or self.decay_spread > 0:
            z = rng.standard_normal((2, n))
            r = self.spread_correlation
            g_db = g_db + self.gain_spread_db * z[0]
            decay = decay * np.exp(self.decay_spread * (r * z[0] + np.sqrt(1.0 - r * r) * z[1]))
        return 10.0 ** (g_db / 10.0), decay


def diffuse_tail_rays(
    tail: DiffuseTail,
    tof_s: np.ndarray,
    rng: np.random.Generator,
    *,
    max_excess_delay_ns: float,
    min_gain: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays of the tail of every link.

    Parameters
    ----------
    tail : DiffuseTail
    tof_s : ndarray of shape (n,)
        Time of flight of each link, s (the tail's onset).
    rng : Generator
    max_excess_delay_ns : float
        No ray later than this after the onset.
    min_gain : float or ndarray of shape (n,), optional
        Rays whose mean power gain is below this are not drawn (the receiver
        does not see them).

    Returns
    -------
    row : ndarray of int64, shape (n_rays,)
    delay_s : ndarray, shape (n_rays,)
        Absolute delays.
    gain : ndarray of complex128, shape (n_rays,)
        Complex amplitude gains (power gain ``|gain|^2``).
    """
    n = len(tof_s)
    g0, decay = tail.link_parameters(n, rng)
    if tail.distance_exponent:
        g0 = g0 * (np.asarray(tof_s, dtype=float) * SPEED_OF_LIGHT_M_S) ** -tail.distance_exponent
    extent = min(tail.extent_decays * float(decay.max(initial=tail.decay_ns)), max_excess_delay_ns)
    slots = int(np.ceil(extent / tail.spacing_ns))
    tau_ns = (np.arange(slots)[None, :] + rng.random((n, slots))) * tail.spacing_ns
    mean = (g0 * tail.spacing_ns)[:, None] * np.exp(-tau_ns / decay[:, None])
    keep = np.ones_like(mean, dtype=bool)
    if tail.gain_spread_db > 0 or tail.decay_spread > 0:  # each link's own extent
        keep = tau_ns <= tail.extent_decays * decay[:, None]
    if min_gain is not None:
        keep &= mean >= np.broadcast_to(np.asarray(min_gain, dtype=float), (n,))[:, None]
    # complex Gaussian amplitude of that mean power (Rayleigh magnitude, uniform phase)
    z = (rng.standard_normal((n, slots)) + 1j * rng.standard_normal((n, slots))) * np.sqrt(mean / 2.0)
    row = np.broadcast_to(np.arange(n)[:, None], (n, slots))[keep]
    delay = (np.asarray(tof_s, dtype=float)[:, None] + tau_ns * 1e-9)[keep]
    return row.astype(np.int64), delay, z[keep]
