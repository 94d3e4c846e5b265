"""Walkers over the IR, dispatched by node type (in the manner of pysmt's walkers).

A walker is a class with one method per node type it handles, named ``walk_<NodeClass>``
(``walk_Compare``, ``walk_BinOp``, ...). :meth:`Walker.walk` calls the method of the node's exact type; a
node the walker has no method for is an error (:class:`~s3formal.errors.UnknownNode`), never passed
through silently. Several node types can share one rule (``walk_StateRef = walk_ObjectRef = _leaf``), and a
subclass inherits and overrides rules like any methods. Extra positional arguments of :meth:`Walker.walk`
(a polarity, a scope) are handed to the rule.

:class:`DagWalker` memoises on the node's identity (and the extra arguments), so that a shared subformula is
visited once and stays shared in the result. :class:`Rebuild` is the identity transformer over expressions
and formulas (:class:`FormulaRebuild` over the connectives only): subclass it and override the rules of the
nodes to change (a substitution, an expansion).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar, Generic, TypeVar, cast

from s3formal.errors import UnknownNode
from s3formal.lang import ir

__all__ = ["NODE_TYPES", "DagWalker", "FormulaRebuild", "Rebuild", "Walker", "comparisons"]

R = TypeVar("R")

NODE_TYPES: dict[str, type] = {
    name: cls
    for name, cls in vars(ir).items()
    if isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__module__ == ir.__name__
}
"""Every IR class by name (``walk_<name>`` methods refer to these)."""

_PREFIX = "walk_"


class Walker(Generic[R]):
    """Base of the walkers: ``walk(node, *args)`` calls the rule ``walk_<type(node).__name__>``."""

    _rules: ClassVar[dict[type, Callable[..., Any]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        rules: dict[type, Callable[..., Any]] = {}
        for klass in reversed(cls.__mro__):
            for name, fn in vars(klass).items():
                if not name.startswith(_PREFIX) or not callable(fn):
                    continue
                node = NODE_TYPES.get(name[len(_PREFIX) :])
                if node is None:
                    raise TypeError(f"{cls.__name__}.{name}: there is no IR node {name[len(_PREFIX) :]}")
                rules[node] = fn
        cls._rules = rules

    def handles(self, node: object) -> bool:
        """Whether this walker has a rule for ``type(node)``."""
        return type(node) in self._rules

    def walk(self, node: object, *args: Any) -> R:
        """The rule of ``type(node)`` applied to ``node`` (and ``args``)."""
        rule = self._rules.get(type(node))
        if rule is None:
            raise UnknownNode(f"{type(self).__name__} has no rule for the IR node {type(node).__name__}")
        return cast(R, rule(self, node, *args))


class DagWalker(Walker[R]):
    """A walker that visits each node object once per argument tuple (shared nodes stay shared)."""

    def __init__(self) -> None:
        self._memo: dict[tuple[Any, ...], R] = {}
        self._keep: list[object] = []  # keeps the memo's nodes alive, so that their ids stay unique

    def walk(self, node: object, *args: Any) -> R:
        key = (id(node), *args)
        if key in self._memo:
            return self._memo[key]
        out = super().walk(node, *args)
        self._memo[key] = out
        self._keep.append(node)
        return out


class FormulaRebuild(Walker[Any]):
    """The identity on the connectives: ``true``/``false`` kept, ``not and or -> <->`` and quantifiers
    rebuilt from their rebuilt arguments (spans kept). It has no rule for comparisons: a subclass says
    what becomes of them (:class:`Rebuild` rebuilds them, the resolver resolves them)."""

    def formula(self, f: ir.Formula) -> ir.Formula:
        return cast(ir.Formula, self.walk(f))

    def walk_BoolConst(self, f: ir.BoolConst) -> ir.Formula:
        return f

    def walk_Not(self, f: ir.Not) -> ir.Formula:
        return ir.Not(self.formula(f.arg), f.span)

    def walk_And(self, f: ir.And) -> ir.Formula:
        return ir.And(tuple(self.formula(a) for a in f.args), f.span)

    def walk_Or(self, f: ir.Or) -> ir.Formula:
        return ir.Or(tuple(self.formula(a) for a in f.args), f.span)

    def walk_Implies(self, f: ir.Implies) -> ir.Formula:
        return ir.Implies(self.formula(f.lhs), self.formula(f.rhs), f.span)

    def walk_Iff(self, f: ir.Iff) -> ir.Formula:
        return ir.Iff(self.formula(f.lhs), self.formula(f.rhs), f.span)

    def walk_Quant(self, f: ir.Quant) -> ir.Formula:
        return dataclasses.replace(f, body=self.formula(f.body))


class Rebuild(FormulaRebuild):
    """The identity transformer: every expression and formula node rebuilt from its rebuilt children.

    Leaves are returned as they are; spans are kept. Subclasses override the rules they change.
    """

    def expr(self, e: ir.Expr) -> ir.Expr:
        return cast(ir.Expr, self.walk(e))

    def _leaf(self, e: Any) -> Any:
        return e

    walk_Num = walk_Inf = walk_Name = walk_StateRef = walk_ObjectRef = walk_VarRef = walk_ElemRef = _leaf

    def walk_Vector(self, e: ir.Vector) -> ir.Expr:
        return ir.Vector(tuple(self.expr(x) for x in e.items), e.span)

    def walk_Index(self, e: ir.Index) -> ir.Expr:
        return ir.Index(self.expr(e.base), e.index, e.span)

    def walk_Neg(self, e: ir.Neg) -> ir.Expr:
        return ir.Neg(self.expr(e.arg), e.span)

    def walk_Pow(self, e: ir.Pow) -> ir.Expr:
        return ir.Pow(self.expr(e.base), e.exp, e.span)

    def walk_BinOp(self, e: ir.BinOp) -> ir.Expr:
        return ir.BinOp(e.op, self.expr(e.lhs), self.expr(e.rhs), e.span)

    def walk_Call(self, e: ir.Call) -> ir.Expr:
        return ir.Call(e.func, tuple(self.expr(a) for a in e.args), e.span)

    def walk_Compare(self, f: ir.Compare) -> ir.Formula:
        return ir.Compare(f.ops, tuple(self.expr(a) for a in f.args), f.span)


class _Comparisons(Walker[list[ir.Compare]]):
    def walk_BoolConst(self, f: ir.BoolConst) -> list[ir.Compare]:
        return []

    def walk_Compare(self, f: ir.Compare) -> list[ir.Compare]:
        return [f]

    def walk_Not(self, f: ir.Not) -> list[ir.Compare]:
        return self.walk(f.arg)

    def walk_And(self, f: ir.And | ir.Or) -> list[ir.Compare]:
        return [c for a in f.args for c in self.walk(a)]

    walk_Or = walk_And

    def walk_Implies(self, f: ir.Implies | ir.Iff) -> list[ir.Compare]:
        return self.walk(f.lhs) + self.walk(f.rhs)

    walk_Iff = walk_Implies


def comparisons(f: ir.Formula) -> list[ir.Compare]:
    """The comparison chains of a quantifier-free formula, left to right (a quantifier is an error)."""
    return _Comparisons().walk(f)
