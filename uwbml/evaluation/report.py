"""The report object of the evaluations and experiments: :class:`uwbml.reporting.Report`.

It lives in the leaf module :mod:`uwbml.reporting` so that the layers below ``evaluation`` (the
diagnosis, the calibrations) write through it too; this module keeps the import path
``uwbml.evaluation.report.Report``.
"""

from __future__ import annotations

from ..reporting import Report

__all__ = ["Report"]
