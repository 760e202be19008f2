"""A batch of radio links: the unit of work that flows through the simulator.

Scenes produce a :class:`LinkBatch` (geometry + condition per link); the channel
and device stages add propagation and receiver quantities; range-domain effects
read it and return offsets.  All arrays have shape ``(n_links,)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from ..errors import InvalidValueError

__all__ = ["LinkBatch"]


@dataclass(frozen=True)
class LinkBatch:
    """Geometry and per-link state of ``n`` anchor-tag links (SI units).

    Attributes
    ----------
    anchor_pos_m, tag_pos_m : ndarray of shape (n, 3)
    anchor_id, tag_id : ndarray of str, shape (n,)
    condition : ndarray of str, shape (n,)
        Data-contract condition (``los``, ``drywall``, ``concrete``, ``human``,
        ``metal``, ``ndp``, ...).
    session : ndarray of str, shape (n,)
    epoch : ndarray of int64, shape (n,)
    time_s : ndarray of float64, shape (n,)
    rx_power_dbm, fp_power_dbm : ndarray of float64, shape (n,) or None
        Filled by the channel/device stage (None before it ran).
    """

    anchor_pos_m: np.ndarray
    tag_pos_m: np.ndarray
    anchor_id: np.ndarray
    tag_id: np.ndarray
    condition: np.ndarray
    session: np.ndarray
    epoch: np.ndarray
    time_s: np.ndarray
    rx_power_dbm: np.ndarray | None = None
    fp_power_dbm: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.anchor_id)
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray) and v.shape[0] != n:
                raise InvalidValueError(f"LinkBatch.{f.name} has {v.shape[0]} rows, expected {n}")

    def __len__(self) -> int:
        return len(self.anchor_id)

    @property
    def true_distance_m(self) -> np.ndarray:
        return np.linalg.norm(self.anchor_pos_m - self.tag_pos_m, axis=1)

    @property
    def horizontal_distance_m(self) -> np.ndarray:
        return np.linalg.norm(self.anchor_pos_m[:, :2] - self.tag_pos_m[:, :2], axis=1)

    @property
    def anchor_height_m(self) -> np.ndarray:
        return self.anchor_pos_m[:, 2]

    @property
    def tag_height_m(self) -> np.ndarray:
        return self.tag_pos_m[:, 2]

    def with_(self, **changes) -> LinkBatch:
        """Copy with some fields replaced."""
        return replace(self, **changes)

    def take(self, index: np.ndarray) -> LinkBatch:
        """Subset of the links (boolean mask or integer index)."""
        changes = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                changes[f.name] = v[index]
        changes["extra"] = {k: (v[index] if isinstance(v, np.ndarray) else v) for k, v in self.extra.items()}
        return replace(self, **changes)

    @classmethod
    def from_positions(
        cls,
        anchor_pos_m,
        tag_pos_m,
        *,
        condition="los",
        anchor_id=None,
        tag_id="T0",
        session="s0",
        epoch=None,
        time_s=None,
    ) -> LinkBatch:
        """Convenience constructor broadcasting scalars to ``n`` links."""
        a = np.atleast_2d(np.asarray(anchor_pos_m, dtype=float))
        t = np.atleast_2d(np.asarray(tag_pos_m, dtype=float))
        n = max(len(a), len(t))
        a = np.broadcast_to(a, (n, 3)).copy()
        t = np.broadcast_to(t, (n, 3)).copy()

        def _s(v, default):
            v = default if v is None else v
            return np.broadcast_to(np.asarray(v), (n,)).copy()

        return cls(
            anchor_pos_m=a,
            tag_pos_m=t,
            anchor_id=_s(anchor_id, np.array([f"A{i}" for i in range(n)])).astype(str),
            tag_id=_s(tag_id, "T0").astype(str),
            condition=_s(condition, "los").astype(str),
            session=_s(session, "s0").astype(str),
            epoch=_s(epoch, np.arange(n)).astype(np.int64),
            time_s=_s(time_s, np.zeros(n)).astype(np.float64),
        )
