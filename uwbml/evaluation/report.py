"""One report object: ``report.json``, ``report.md`` and figures, written the same way everywhere.

:class:`Report` is what a registered experiment returns (:mod:`uwbml.experiments`): the
numbers (``data``, written as strict JSON through :func:`uwbml.reporting.jsonable`), the
markdown text and the figures (object-oriented matplotlib figures from
:func:`uwbml.reporting.subplots`; the user's backend is never switched).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..reporting import write_json

__all__ = ["Report"]


@dataclass
class Report:
    """A written or writable report.

    Attributes
    ----------
    name : str
        What produced it (an experiment's registered name).
    data : dict
        The numbers, JSON-able after :func:`uwbml.reporting.jsonable`.
    markdown : str
        The human-readable report.
    figures : dict of str -> matplotlib.figure.Figure
        File stem -> figure, saved as ``figures/<stem>.png``.
    """

    name: str
    data: dict[str, Any]
    markdown: str = ""
    figures: dict[str, Any] = field(default_factory=dict)

    def write(self, out: str | Path, *, dpi: int = 110) -> Path:
        """Write ``report.json``, ``report.md`` and the figures into ``out``; returns the JSON path."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        if self.figures:
            (out / "figures").mkdir(exist_ok=True)
            for stem, fig in self.figures.items():
                fig.savefig(out / "figures" / f"{stem}.png", dpi=dpi)
                written.append(f"figures/{stem}.png")
        data = dict(self.data)
        if written:
            data.setdefault("figures", written)
        path = write_json(out / "report.json", data)
        (out / "report.md").write_text(self.markdown if self.markdown.endswith("\n") or not self.markdown else self.markdown + "\n")
        return path
