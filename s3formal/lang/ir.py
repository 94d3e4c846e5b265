"""The immutable intermediate representation of s3formal specs.

One frozen dataclass per construct, structural equality (source spans are carried on every node but take
no part in equality or hashing), no hidden global state. The parser builds this IR directly; the resolver
(:mod:`s3formal.lang.resolve`) checks names and types and returns a :class:`~s3formal.lang.resolve.Spec`
over the same nodes. Algorithms over the IR are walkers dispatched on the node type.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from s3formal.errors import UnknownNode


@dataclass(frozen=True)
class Span:
    """1-based line and column of the first character of the construct in the source."""

    line: int
    col: int


NOSPAN = Span(0, 0)


def _span() -> Span:
    return field(default=NOSPAN, compare=False, hash=False, repr=False)  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------------------
# Expressions
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Expr:
    """Base class of expressions (real- or vector-valued)."""


@dataclass(frozen=True)
class Num(Expr):
    """A numeric literal. ``integer`` is true for literals written without ``.`` and exponent."""

    value: float
    integer: bool = False
    span: Span = _span()


@dataclass(frozen=True)
class Inf(Expr):
    """The literal ``inf`` (positive infinity); only allowed as a norm order or a domain bound."""

    span: Span = _span()


@dataclass(frozen=True)
class Name(Expr):
    """A reference to a declared constant, state, object, or quantified variable."""

    id: str
    span: Span = _span()


@dataclass(frozen=True)
class Vector(Expr):
    """A vector literal ``[e1, ..., eK]`` of K reals."""

    items: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Index(Expr):
    """``base[index]``: component ``index`` (0-based) of a vector expression."""

    base: Expr
    index: int
    span: Span = _span()


@dataclass(frozen=True)
class BinOp(Expr):
    """``lhs op rhs`` for op in ``+ - * /``."""

    op: str
    lhs: Expr
    rhs: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Neg(Expr):
    """Unary minus."""

    arg: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Pow(Expr):
    """``base ^ exp`` with ``exp`` a non-negative integer literal."""

    base: Expr
    exp: int
    span: Span = _span()


@dataclass(frozen=True)
class Call(Expr):
    """A built-in function: ``abs``, ``min``, ``max``, ``dot`` or ``norm``.

    For ``norm`` the optional second argument (the order ``p``) is kept in ``args`` as written.
    """

    func: str
    args: tuple[Expr, ...]
    span: Span = _span()


# Resolved references: the resolver replaces every :class:`Name` by one of these (and constants by
# :class:`Num`), so that backends need no symbol table.


@dataclass(frozen=True)
class StateRef(Expr):
    """A state variable: ``obs[start]`` (``stop is None``) or ``obs[start:stop]``."""

    name: str
    start: int
    stop: int | None
    span: Span = _span()


@dataclass(frozen=True)
class ObjectRef(Expr):
    """A single object of type ``real`` (``dim == 0``) or ``vecK``."""

    name: str
    dim: int
    span: Span = _span()


@dataclass(frozen=True)
class VarRef(Expr):
    """A quantified variable bound to the elements of ``set_name``."""

    name: str
    set_name: str
    dim: int
    span: Span = _span()


@dataclass(frozen=True)
class ElemRef(Expr):
    """Element ``index`` of the set ``set_name`` (what a quantified variable becomes once the
    quantifier is expanded over a set of known size)."""

    set_name: str
    index: int
    dim: int
    span: Span = _span()


# ---------------------------------------------------------------------------------------------------------
# Formulas
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Formula:
    """Base class of formulas (truth-valued)."""


@dataclass(frozen=True)
class BoolConst(Formula):
    value: bool
    span: Span = _span()


@dataclass(frozen=True)
class Compare(Formula):
    """A comparison chain ``args[0] ops[0] args[1] ops[1] ... args[n]`` (all ops point the same way).

    ``len(args) == len(ops) + 1``; a plain comparison is a chain of length one.
    """

    ops: tuple[str, ...]
    args: tuple[Expr, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Not(Formula):
    arg: Formula
    span: Span = _span()


@dataclass(frozen=True)
class And(Formula):
    """n-ary conjunction (``a and b and c`` as written is one node with three arguments)."""

    args: tuple[Formula, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Or(Formula):
    """n-ary disjunction."""

    args: tuple[Formula, ...]
    span: Span = _span()


@dataclass(frozen=True)
class Implies(Formula):
    lhs: Formula
    rhs: Formula
    span: Span = _span()


@dataclass(frozen=True)
class Iff(Formula):
    lhs: Formula
    rhs: Formula
    span: Span = _span()


@dataclass(frozen=True)
class Quant(Formula):
    """``forall var in set: body`` (``universal``) or ``exists var in set: body``."""

    universal: bool
    var: str
    set_name: str
    body: Formula
    span: Span = _span()
    var_span: Span = _span()
    set_span: Span = _span()


# ---------------------------------------------------------------------------------------------------------
# Types and declarations
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Type:
    """``real`` (dim 0) or ``vecK`` (dim K >= 1)."""

    dim: int

    @property
    def is_real(self) -> bool:
        return self.dim == 0

    def __str__(self) -> str:
        return "real" if self.dim == 0 else f"vec{self.dim}"


REAL = Type(0)


@dataclass(frozen=True)
class Bounds:
    """A domain ``in [lo, hi]``; ``lo``/``hi`` are constant expressions (``-inf``/``inf`` allowed)."""

    lo: Expr
    hi: Expr
    span: Span = _span()


@dataclass(frozen=True)
class Decl:
    """Base class of declarations."""

    name: str


@dataclass(frozen=True)
class ConstDecl(Decl):
    expr: Expr
    span: Span = _span()


@dataclass(frozen=True)
class StateDecl(Decl):
    """``state NAME = obs[start]`` (``stop is None``: a scalar) or ``obs[start:stop]`` (a vector)."""

    start: int
    stop: int | None
    bounds: Bounds | None = None
    span: Span = _span()

    @property
    def type(self) -> Type:
        return REAL if self.stop is None else Type(self.stop - self.start)


@dataclass(frozen=True)
class ObjectDecl(Decl):
    type: Type
    bounds: Bounds | None = None
    span: Span = _span()


@dataclass(frozen=True)
class ObjectSetDecl(Decl):
    """``objects NAME : T[N]`` (``count`` an int) or ``T[*]`` (``count is None``: sized at runtime)."""

    type: Type
    count: int | None
    bounds: Bounds | None = None
    span: Span = _span()


@dataclass(frozen=True)
class ConstraintDecl(Decl):
    formula: Formula
    span: Span = _span()


@dataclass(frozen=True)
class Module:
    """A parsed spec file: an optional header name and the declarations in source order."""

    name: str | None
    decls: tuple[Decl, ...]
    span: Span = _span()


def links(c: Compare) -> tuple[Compare, ...]:
    """The links of a comparison chain, each a single comparison ``args[i] ops[i] args[i + 1]`` (with the
    chain's span); the chain holds exactly when all its links do."""
    return tuple(Compare((op,), (c.args[i], c.args[i + 1]), c.span) for i, op in enumerate(c.ops))


_NONE: tuple[Expr, ...] = ()
_CHILDREN: dict[type, Callable[[Any], tuple[Expr, ...]]] = {
    **dict.fromkeys((Num, Inf, Name, StateRef, ObjectRef, VarRef, ElemRef), lambda e: _NONE),
    Vector: lambda e: e.items,
    Index: lambda e: (e.base,),
    Neg: lambda e: (e.arg,),
    Pow: lambda e: (e.base,),
    BinOp: lambda e: (e.lhs, e.rhs),
    Call: lambda e: e.args,
}


def children(e: Expr) -> tuple[Expr, ...]:
    """The sub-expressions of ``e`` (none for numbers and references); not an expression node is an error."""
    get = _CHILDREN.get(type(e))
    if get is None:
        raise UnknownNode(f"children: {type(e).__name__} is not an expression node")
    return get(e)


def is_ground(e: Expr) -> bool:
    """True when ``e`` reads no state, object or set element: a number, whatever the inputs."""
    if isinstance(e, StateRef | ObjectRef | VarRef | ElemRef | Name):
        return False
    return all(is_ground(c) for c in children(e))


def format_number(value: float, integer: bool = False) -> str:
    """The shortest literal that reads back as ``value`` (an integer literal when ``integer``)."""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if integer:
        return str(int(value))
    text = repr(float(value))
    if "e" in text or "E" in text:
        mant, _, exp = text.partition("e")
        if "." not in mant:
            mant += ".0"
        return f"{mant}e{exp}"
    return text
