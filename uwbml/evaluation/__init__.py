"""Metrics, harnesses, reports and plots."""

from .demo import run_demo

__all__ = ["run_demo"]
