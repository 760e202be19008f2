"""Shared test helpers.

``require_data(*parts)`` is the one place tests look for measured data: the path
``<data root>/<parts...>`` (``UWBML_DATA`` or ``../shared/datasets``, see
:func:`uwbml.paths.data_root`), or a skip that names what is missing and how to provide
it.  Helper functions call it directly (``from conftest import require_data``); tests can
take the ``shared_data`` fixture instead.
"""

from __future__ import annotations

from pathlib import Path

import pytest


def require_data(*parts: str, what: str | None = None) -> Path:
    """``<data root>/<parts>`` if it exists, else skip the calling test.

    Parameters
    ----------
    *parts : str
        Path below the data root (a dataset folder, a file in it).
    what : str, optional
        What the path holds, for the skip message (default: the path).
    """
    from uwbml.paths import data_root

    root = data_root(required=False)
    label = what or "/".join(parts) or "the data root"
    if root is None:
        pytest.skip(f"{label}: no data root (set UWBML_DATA or provide ../shared/datasets)")
    path = root.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{label}: {path} is not in the data root (set UWBML_DATA to the shared datasets)")
    return path


@pytest.fixture
def shared_data():
    """:func:`require_data` as a fixture: ``shared_data("hanyang2025")``."""
    return require_data
