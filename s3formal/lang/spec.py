"""A checked spec: its states, objects, sets and resolved constraints (what :mod:`s3formal.lang.resolve`
returns)."""

from __future__ import annotations

from dataclasses import dataclass, field

from s3formal.lang import ir

__all__ = ["Constraint", "ObjectSet", "ObjectVar", "Spec", "StateVar"]


@dataclass(frozen=True)
class StateVar:
    """A state variable read from the observation vector, with its per-component domain."""

    name: str
    start: int
    stop: int | None
    lo: float
    hi: float
    span: ir.Span = field(compare=False)

    @property
    def type(self) -> ir.Type:
        return ir.REAL if self.stop is None else ir.Type(self.stop - self.start)

    @property
    def size(self) -> int:
        return 1 if self.stop is None else self.stop - self.start

    @property
    def end(self) -> int:
        """One past the last observation index read."""
        return self.start + self.size


@dataclass(frozen=True)
class ObjectVar:
    """One object supplied at runtime (``real`` or ``vecK``)."""

    name: str
    type: ir.Type
    lo: float
    hi: float
    span: ir.Span = field(compare=False)


@dataclass(frozen=True)
class ObjectSet:
    """A finite set of objects; ``count is None`` means sized at runtime (``[*]``)."""

    name: str
    type: ir.Type
    count: int | None
    lo: float
    hi: float
    span: ir.Span = field(compare=False)


@dataclass(frozen=True)
class Constraint:
    """A named constraint: its resolved formula, the source formula, and what it reads."""

    name: str
    formula: ir.Formula
    source: ir.Formula
    span: ir.Span = field(compare=False)
    states: tuple[str, ...] = ()
    objects: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()


@dataclass(frozen=True)
class Spec:
    """A checked spec: the conjunction of its constraints over its states and objects."""

    name: str
    filename: str
    source: str = field(repr=False, compare=False)
    module: ir.Module = field(repr=False)
    consts: tuple[tuple[str, float], ...]
    states: tuple[StateVar, ...]
    objects: tuple[ObjectVar, ...]
    sets: tuple[ObjectSet, ...]
    constraints: tuple[Constraint, ...]

    @property
    def obs_size(self) -> int:
        """The least observation length the spec can read."""
        return max((s.end for s in self.states), default=0)

    def state(self, name: str) -> StateVar:
        return next(s for s in self.states if s.name == name)

    def object_set(self, name: str) -> ObjectSet:
        return next(s for s in self.sets if s.name == name)

    def constraint(self, name: str) -> Constraint:
        for c in self.constraints:
            if c.name == name:
                return c
        raise KeyError(name)

    def source_line(self, line: int) -> str:
        lines = self.source.splitlines()
        return lines[line - 1] if 0 < line <= len(lines) else ""
