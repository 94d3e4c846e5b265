"""JSON conventions of the contract: infinities as the strings "inf"/"-inf", NaN as null.

Inputs accept numbers, the bare tokens NaN/Infinity/-Infinity (as Python's json writes them) and the
strings "nan", "inf", "-inf".
"""

from __future__ import annotations

import json
import math
from typing import Any

from s3formal.errors import ValueShapeError

_SPECIAL = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "+inf": math.inf}


def to_number(x: Any, where: str) -> float:
    """A JSON value as a float; raises :class:`ValueShapeError` naming ``where``."""
    if isinstance(x, bool):
        raise ValueShapeError(f"{where}: expected a number, got {json.dumps(x)}")
    if isinstance(x, int | float):
        return float(x)
    if isinstance(x, str) and x.strip().lower() in _SPECIAL:
        return _SPECIAL[x.strip().lower()]
    raise ValueShapeError(f"{where}: expected a number, got {_short(x)}")


def to_vector(x: Any, k: int, where: str) -> list[float]:
    if not isinstance(x, list):
        raise ValueShapeError(f"{where}: expected a list of {k} numbers, got {_short(x)}")
    if len(x) != k:
        raise ValueShapeError(f"{where}: expected {k} numbers, got {len(x)}")
    return [to_number(v, f"{where}[{i}]") for i, v in enumerate(x)]


def _short(x: Any) -> str:
    text = json.dumps(x, allow_nan=True)
    return text if len(text) <= 40 else text[:37] + "..."


def encode_float(x: float) -> float | str | None:
    """A float for output: finite as is, infinities as strings, NaN as null."""
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def encode(obj: Any) -> Any:
    """``obj`` (nested dicts, lists and scalars) with the contract's encoding of non-finite floats, for
    ``json.dumps(..., allow_nan=False)``: standard JSON, as other tools read it."""
    return _clean(obj)


def dumps(obj: Any) -> str:
    """Compact JSON with the contract's encoding of non-finite floats (never bare NaN/Infinity)."""
    return json.dumps(_clean(obj), allow_nan=False, separators=(", ", ": "))


def _clean(obj: Any) -> Any:
    if isinstance(obj, float):
        return encode_float(obj)
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj
