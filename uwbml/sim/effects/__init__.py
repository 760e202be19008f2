"""A declared, seeded, switchable registry of range-domain effects.

An effect reads a :class:`~uwbml.sim.links.LinkBatch` and the device profile
and returns a range offset per link (metres, added to the measured distance)
plus ``truth_<effect>_*`` columns recording what it applied.  A new effect is
one class::

    @register_effect
    class MyEffect(RangeEffect):
        name = "my_effect"

        class Params(EffectParams):
            amplitude_m: float = 0.01

        def apply(self, links, device, rng=None, *, state=None):
            offset = np.full(len(links), self.params.amplitude_m)
            return self.result(offset)

Configuration is a list of mappings (from YAML)::

    effects:
      - {name: antenna_delay, params: {unit_seed: 7}}
      - {name: rsl_bias, enabled: false}
      - name: clock_drift
        params: {scheme: ds_twr, reply_resp_s: 3.0e-4}

Offsets are additive and every effect sees the true geometry (no chaining).
Per-unit quantities (antenna delay, crystal error) are drawn from
``(unit_seed, effect, device id, node id)`` with :func:`uwbml.rng.child_seed`,
so the same node id always gets the same value, in any batch, in any order.
Per-measurement randomness comes from the ``rng`` argument;
:func:`apply_effects` gives each effect its own stream keyed by the effect's
name, so switching one effect off does not change the draws of the others.
"""

from __future__ import annotations

from ...channel.ground import ground_excess_delay_s
from .base import (
    EFFECTS,
    EffectParams,
    EffectResult,
    EffectSpec,
    RangeEffect,
    apply_effects,
    build_effects,
    load_effects_config,
    per_unit_values,
    register_effect,
    unregister_effect,
)
from .fitted import (
    AnchorPositionError,
    ConditionBias,
    LevelBias,
    TabulatedBias,
    TimeDrift,
    link_covariate,
)
from .ground import (
    GroundTwoRay,
    fresnel_reflection_coefficient,
    gaussian_pulse_sigma_s,
    leading_edge_shift_s,
)
from .level import RangeBiasTable, RslBias, load_range_bias_table, rsl_range_bias_m
from .offsets import ConstantOffset, EmpiricalError, ScaleError
from .scoped import (
    GROUP_SCOPES,
    MECHANISMS,
    ScopedBias,
    mechanism_basis,
    n_basis,
    region_levels,
    scope_levels,
)
from .timing import AntennaDelay, ClockDrift, TimestampQuantisation

__all__ = [
    "EffectResult",
    "EffectParams",
    "RangeEffect",
    "EFFECTS",
    "register_effect",
    "unregister_effect",
    "EffectSpec",
    "build_effects",
    "load_effects_config",
    "apply_effects",
    "per_unit_values",
    "AntennaDelay",
    "RslBias",
    "RangeBiasTable",
    "load_range_bias_table",
    "rsl_range_bias_m",
    "ClockDrift",
    "TimestampQuantisation",
    "GroundTwoRay",
    "ground_excess_delay_s",
    "fresnel_reflection_coefficient",
    "gaussian_pulse_sigma_s",
    "leading_edge_shift_s",
    "ConstantOffset",
    "ScaleError",
    "EmpiricalError",
    "LevelBias",
    "ConditionBias",
    "TimeDrift",
    "AnchorPositionError",
    "TabulatedBias",
    "link_covariate",
    "ScopedBias",
    "MECHANISMS",
    "GROUP_SCOPES",
    "mechanism_basis",
    "n_basis",
    "region_levels",
    "scope_levels",
]
