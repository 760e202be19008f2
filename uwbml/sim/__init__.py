"""Scenes, range-domain effects and the measurement simulator."""

from .links import LinkBatch

__all__ = ["LinkBatch"]
