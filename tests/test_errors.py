"""One exception hierarchy: every exception class s3formal defines derives from ``S3FormalError``."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import s3formal
from s3formal.errors import ConfigError, DataFileError, InputError, NormalFormTooLarge, S3FormalError

# Control flow inside one module, never raised to a caller.
_INTERNAL = {"s3formal.lang.parser._Failure", "s3formal.distance.convex.NotConvex"}


def _modules() -> list[str]:
    names = [m.name for m in pkgutil.walk_packages(s3formal.__path__, "s3formal.")]
    return [n for n in names if not n.endswith("__main__") and "._envdata" not in n]


@pytest.mark.parametrize("name", _modules())
def test_every_exception_class_is_in_the_hierarchy(name: str) -> None:
    try:
        module = importlib.import_module(name)
    except ImportError as err:  # an optional dependency (stable-baselines3, ray) that is not installed
        pytest.skip(f"{name}: {err}")
    for _, cls in inspect.getmembers(module, inspect.isclass):
        if cls.__module__ != name or not issubclass(cls, BaseException):
            continue
        if f"{name}.{cls.__qualname__}" in _INTERNAL:
            continue
        assert issubclass(cls, S3FormalError), f"{name}.{cls.__qualname__} is outside s3formal.errors"


def test_the_folded_outliers() -> None:
    from s3formal.envs.classic import LayoutError
    from s3formal.envs.world import LevelError
    from s3formal.jsonio import ValueShapeError, to_number
    from s3formal.lang.normal import NormalFormTooLarge as FromNormal

    assert LayoutError is LevelError is DataFileError and issubclass(DataFileError, ConfigError)
    assert FromNormal is NormalFormTooLarge and issubclass(NormalFormTooLarge, S3FormalError)
    with pytest.raises(InputError, match="x: expected a number"):
        to_number(True, "x")
    assert not issubclass(ValueShapeError, ValueError)
    err = DataFileError("f.toml", "map", "missing")
    assert str(err) == "f.toml: field 'map': missing"
    assert (err.source, err.field, err.problem) == ("f.toml", "map", "missing")
