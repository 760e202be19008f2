"""What every report of the package is written with: JSON-safe values and figures.

A leaf module (it imports nothing else from ``uwbml`` but :mod:`uwbml.extras`), so any
layer can use it: the diagnosis and calibration reports, the evaluations, the experiments.

* :func:`jsonable` turns numpy scalars and arrays, tuples and non-string keys into JSON
  types, and non-finite floats into ``null`` (strict JSON has no NaN);
* :func:`write_json` writes that, indented, and refuses anything else;
* :class:`Report` is one report (the numbers, the markdown and the figures), written as
  ``report.json`` / ``report.md`` / ``figures/*.png``: what a registered experiment returns
  and what the diagnosis, demo and evaluations write through;
* :func:`subplots` makes a :class:`matplotlib.figure.Figure` with axes, object-oriented:
  no pyplot state and no switch of the user's backend (``fig.savefig`` renders with Agg).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Report", "jsonable", "subplots", "write_json"]


def jsonable(x: Any) -> Any:
    """``x`` with every value a JSON type.

    Mappings become dicts with ``str`` keys; lists, tuples, sets and arrays become lists;
    numpy booleans, integers and floats become Python ones; NaN and infinities become
    ``None``.  Anything else is returned as it is (``json`` then decides).

    Examples
    --------
    >>> jsonable({1: np.float32(0.5), "x": (np.int64(2), float("nan")), "ok": np.bool_(True)})
    {'1': 0.5, 'x': [2, None], 'ok': True}
    """
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return [jsonable(v) for v in x.tolist()]
    if isinstance(x, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.str_):
        return str(x)
    return x


def write_json(path: str | Path, obj: Any) -> Path:
    """Write :func:`jsonable` ``(obj)`` to ``path`` (indented, strict JSON, trailing newline)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")
    return path


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=None, what: str = "the figures", **kw):
    """``(Figure, axes)`` like ``pyplot.subplots``, without pyplot.

    The figure belongs to no pyplot window list (nothing to close, no leak over many
    figures) and the user's matplotlib backend is left alone.

    Parameters
    ----------
    nrows, ncols : int
    figsize : (float, float), optional
        Inches.
    what : str
        Named in the error when matplotlib is not installed.
    **kw
        Passed to :meth:`matplotlib.figure.Figure.subplots` (``sharex``, ``squeeze``, ...).
    """
    from .extras import require

    require("matplotlib", what)
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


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
