"""Typed, field-naming access to the tables of a level file (used by :mod:`s3formal.envs.world.level`)."""

from __future__ import annotations

import math
from typing import Any

from s3formal.errors import DataFileError

__all__ = ["Area", "LevelError", "Point2", "Reader", "area", "show"]

Area = tuple[float, float, float, float]
Point2 = tuple[float, float]


LevelError = DataFileError
"""A level file is missing, unreadable or malformed (the one :class:`DataFileError`)."""


class Reader:
    """Typed access to one TOML table that reports the dotted field name on any mistake."""

    def __init__(self, source: str, table: Any, prefix: str = "") -> None:
        self.source = source
        self.prefix = prefix
        if not isinstance(table, dict):
            raise LevelError(source, prefix or None, f"must be a table, got {show(table)}")
        self.table: dict[str, Any] = table

    def path(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def fail(self, key: str, problem: str) -> LevelError:
        return LevelError(self.source, self.path(key), problem)

    def check_keys(self, allowed: set[str]) -> None:
        for key in self.table:
            if key not in allowed:
                known = ", ".join(sorted(allowed))
                raise self.fail(key, f"unknown field (known here: {known})")

    def sub(self, key: str) -> Reader:
        return Reader(self.source, self.table.get(key, {}), self.path(key))

    def num(
        self,
        key: str,
        default: float,
        lo: float = -math.inf,
        hi: float = math.inf,
        *,
        strict: bool = False,
    ) -> float:
        value = self.table.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.fail(key, f"must be a finite number, got {show(value)}")
        if value < lo or value > hi or (strict and value == lo):
            rel = ">" if strict else ">="
            bound = f"{rel} {lo}" + (f" and <= {hi}" if hi < math.inf else "")
            raise self.fail(key, f"must be {bound}, got {value!r}")
        return float(value)

    def integer(self, key: str, default: int, lo: int = 0, hi: int | None = None) -> int:
        value = self.table.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {show(value)}")
        if value < lo or (hi is not None and value > hi):
            raise self.fail(
                key, f"must be an integer >= {lo}" + (f" and <= {hi}" if hi else "") + f", got {value}"
            )
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self.table.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {show(value)}")
        return value

    def choice(self, key: str, default: str | None, options: tuple[str, ...]) -> str:
        value = self.table.get(key, default)
        if value is None:
            raise self.fail(key, f"is required (one of {', '.join(options)})")
        if value not in options:
            raise self.fail(key, f"must be one of {', '.join(repr(o) for o in options)}, got {show(value)}")
        return str(value)

    def point(self, key: str) -> Point2 | None:
        if key not in self.table:
            return None
        return _point(self, key, self.table[key], self.path(key))

    def points(self, key: str) -> tuple[Point2, ...]:
        value = self.table.get(key, [])
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list of [x, y] pairs, got {show(value)}")
        return tuple(_point(self, key, v, f"{self.path(key)}[{i}]") for i, v in enumerate(value))

    def areas(self, key: str) -> tuple[Area, ...] | None:
        if key not in self.table:
            return None
        value = self.table[key]
        if not isinstance(value, list) or not value:
            raise self.fail(key, f"must be a non-empty list of [xmin, ymin, xmax, ymax], got {show(value)}")
        return tuple(area(self.source, v, f"{self.path(key)}[{i}]") for i, v in enumerate(value))


def show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _floats(source: str, value: Any, n: int, where: str, what: str) -> tuple[float, ...]:
    ok = (
        isinstance(value, list)
        and len(value) == n
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    )
    if not ok:
        raise LevelError(source, where, f"must be {what}, got {show(value)}")
    return tuple(float(v) for v in value)


def _point(reader: Reader, key: str, value: Any, where: str) -> Point2:
    x, y = _floats(reader.source, value, 2, where, "an [x, y] pair of numbers")
    return (x, y)


def area(source: str, value: Any, where: str) -> Area:
    x0, y0, x1, y1 = _floats(source, value, 4, where, "[xmin, ymin, xmax, ymax] (four numbers)")
    if x1 <= x0 or y1 <= y0:
        raise LevelError(source, where, f"needs xmin < xmax and ymin < ymax, got {list(value)}")
    return (x0, y0, x1, y1)
