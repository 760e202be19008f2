"""One exception hierarchy (issue 17): every error the package raises on bad input is a
:class:`uwbml.errors.UwbmlError` and the matching built-in, so callers catch either."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import numpy as np
import pytest

import uwbml
from uwbml.errors import InvalidTypeError, InvalidValueError, UwbmlError

SRC = Path(uwbml.__file__).parent


def test_no_plain_value_error_is_raised_in_the_package():
    plain = [f"{p.relative_to(SRC.parent)}:{i}" for p in SRC.rglob("*.py") for i, line in enumerate(p.read_text().splitlines(), 1)
             if re.search(r"\braise ValueError\(", line)]
    assert plain == [], f"raise InvalidValueError (uwbml.errors) instead: {plain[:10]}"


def test_no_plain_type_error_is_raised_in_the_package():
    plain = [f"{p.relative_to(SRC.parent)}:{i}" for p in SRC.rglob("*.py") for i, line in enumerate(p.read_text().splitlines(), 1)
             if re.search(r"\braise TypeError\(", line)]
    assert plain == [], f"raise InvalidTypeError (uwbml.errors) instead: {plain[:10]}"


def test_every_package_exception_derives_from_uwbml_error():
    classes = set()
    for m in pkgutil.walk_packages(uwbml.__path__, "uwbml."):
        mod = importlib.import_module(m.name)
        for _, obj in inspect.getmembers(mod, inspect.isclass):
            if obj.__module__.startswith("uwbml") and issubclass(obj, BaseException) and not issubclass(obj, Warning):
                classes.add(obj)
    assert len(classes) >= 12
    assert [c.__qualname__ for c in classes if not issubclass(c, UwbmlError)] == []


def test_a_bad_argument_is_both_a_value_error_and_a_uwbml_error():
    from uwbml.localization import localize

    with pytest.raises(InvalidValueError, match=r"ranges must have shape \(B, N\)") as info:
        localize(np.zeros((4, 2)), np.zeros(4))
    assert isinstance(info.value, ValueError) and isinstance(info.value, UwbmlError)


def test_a_wrong_type_is_both_a_type_error_and_a_uwbml_error():
    from uwbml.features.cir_shape import cir_level_features
    from uwbml.rng import as_generator

    with pytest.raises(InvalidTypeError, match="must be a pandas DataFrame.*got list") as info:
        cir_level_features([[1.0, 2.0]])
    assert isinstance(info.value, TypeError) and isinstance(info.value, UwbmlError)
    with pytest.raises(InvalidTypeError, match="str"):
        as_generator("seven")
