"""Simple offsets: constant per device/anchor/tag, range scale error, empirical error draw."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from ...rng import as_generator
from ..empirical import draw_range_errors, load_error_table
from ..twr import SPEED_OF_LIGHT_M_S
from .base import (
    EffectParams,
    RangeEffect,
    register_effect,
)

__all__ = ["ConstantOffset", "EmpiricalError", "ScaleError"]

C = SPEED_OF_LIGHT_M_S
Scheme = Literal["ss_twr", "ds_twr", "alt_ds_twr", "4m_alt_ds_twr"]


# ---- simple offsets -------------------------------------------------------------
@register_effect
class ConstantOffset(RangeEffect):
    """Constant range offsets (m): global + per device id + per anchor id + per tag id."""

    name = "constant_offset"

    class Params(EffectParams):
        offset_m: float = 0.0
        per_device_m: dict[str, float] = Field(default_factory=dict)
        per_anchor_m: dict[str, float] = Field(default_factory=dict)
        per_tag_m: dict[str, float] = Field(default_factory=dict)

    def apply(self, links, device, rng=None, *, state=None):
        p = self.params
        off = np.full(len(links), p.offset_m + p.per_device_m.get(device.id, 0.0))
        off += np.array(
            [p.per_anchor_m.get(a, 0.0) for a in np.asarray(links.anchor_id).astype(str)]
        )
        off += np.array([p.per_tag_m.get(t, 0.0) for t in np.asarray(links.tag_id).astype(str)])
        return self.result(off)


@register_effect
class ScaleError(RangeEffect):
    """Range scale error: ``measured = factor * true``, i.e. ``offset = (factor - 1) * d``.

    ``per_device`` overrides ``factor`` for the listed device ids.
    """

    name = "scale_error"

    class Params(EffectParams):
        factor: float = Field(default=1.0, gt=0)
        per_device: dict[str, float] = Field(default_factory=dict)

    def apply(self, links, device, rng=None, *, state=None):
        factor = self.params.per_device.get(device.id, self.params.factor)
        return self.result((factor - 1.0) * links.true_distance_m)


@register_effect
class EmpiricalError(RangeEffect):
    """Range error drawn per link from P2 TABLE VII by ``links.condition``
    (:func:`uwbml.sim.empirical.draw_range_errors`).  This *is* the fast
    empirical mode: do not combine it with the physical channel simulation."""

    name = "empirical_error"

    class Params(EffectParams):
        family: Literal["burr", "lognormal"] = "burr"
        table: str | None = Field(
            default=None, description="YAML path; None: configs/empirical/p2_table_vii.yaml"
        )

    def apply(self, links, device, rng=None, *, state=None):
        table = load_error_table(self.params.table)
        err = draw_range_errors(
            links.condition, as_generator(rng), family=self.params.family, table=table
        )
        return self.result(err)
