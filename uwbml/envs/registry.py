"""Policies by their report names: ``make_policy("gdop_k", k=6)``.

Its own module so that :mod:`.policies` never imports :mod:`.imitation` (which builds on
the baselines): no import cycle.
"""

from __future__ import annotations

from ..errors import InvalidValueError
from .imitation import ImitationPolicy
from .observation import Policy
from .policies import (
    AllAnchors,
    GdopK,
    HindsightOracle,
    LaggedOracle,
    NlosFilter,
    RandomK,
    StrongestK,
    TdoaScheme,
)

__all__ = ["ANCHOR_POLICIES", "TDOA_POLICIES", "make_policy"]

#: name -> factory for AnchorSelection-v0
ANCHOR_POLICIES = {
    "all": AllAnchors,
    "random_k": RandomK,
    "strongest_k": StrongestK,
    "gdop_k": GdopK,
    "nlos_filter": NlosFilter,
    "oracle": HindsightOracle,
    "oracle_lagged": LaggedOracle,
    "learned": ImitationPolicy,
}

#: name -> factory for TdoaScheduling-v0
TDOA_POLICIES = {s: (lambda s=s, **kw: TdoaScheme(s, **kw)) for s in TdoaScheme.SCHEMES}


def make_policy(name: str, env_kind: str = "anchor", **kwargs) -> Policy:
    """Policy by its report name (``env_kind``: ``"anchor"`` or ``"tdoa"``)."""
    table = ANCHOR_POLICIES if env_kind == "anchor" else TDOA_POLICIES
    if name not in table:
        raise InvalidValueError(f"unknown {env_kind} policy {name!r}; choose from {sorted(table)}")
    return table[name](**kwargs)
