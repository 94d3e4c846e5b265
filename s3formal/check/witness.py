"""An exact evaluator of resolved formulas, to re-check the solver's models (no torch, no numpy).

Numbers are :class:`~fractions.Fraction` wherever the arithmetic is rational (everything but the roots of
``p``-norms, which are exact when the root is rational); anything irrational is a float. A comparison of
two exact values is exact; one involving a float is decided only when the two sides differ by more than a
relative tolerance, and is *undetermined* (``None``) otherwise. Truth is three-valued accordingly (Kleene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, TypeAlias, Union, cast

from s3formal.lang import ir
from s3formal.lang.walk import Walker

Number: TypeAlias = Union[Fraction, float]  # noqa: UP007 - a runtime alias
Value: TypeAlias = Union[Number, list[Number]]  # noqa: UP007
TOL = 1e-9


@dataclass
class Point:
    """A state and a layout: each name maps to a number or a list of components; a set to its elements."""

    states: dict[str, Value] = field(default_factory=dict)
    objects: dict[str, Value] = field(default_factory=dict)
    sets: dict[str, list[Value]] = field(default_factory=dict)


def number(value: float) -> Fraction:
    return Fraction(repr(float(value)))


def holds(f: ir.Formula, pt: Point, env: dict[str, Value] | None = None) -> bool | None:
    """The truth of ``f`` at ``pt``: True, False, or None when inexact arithmetic cannot decide it."""
    return cast(bool | None, _Exact(pt).walk(f, env or {}))


def _not(a: bool | None) -> bool | None:
    return None if a is None else not a


def _and(parts: object) -> bool | None:
    vals = list(parts)  # type: ignore[call-overload]
    return False if False in vals else (None if None in vals else True)


def _or(parts: object) -> bool | None:
    vals = list(parts)  # type: ignore[call-overload]
    return True if True in vals else (None if None in vals else False)


def _compare(op: str, x: Number, y: Number) -> bool | None:
    if isinstance(x, float) or isinstance(y, float):
        diff = float(x) - float(y)
        if abs(diff) <= TOL * (1.0 + max(abs(float(x)), abs(float(y)))):
            return None
    d = x - y
    return {"<=": d <= 0, "<": d < 0, ">=": d >= 0, ">": d > 0}[op]


def value(e: ir.Expr, pt: Point, env: dict[str, Value]) -> Value:
    """The value of a resolved expression at ``pt`` (quantified variables from ``env``)."""
    return cast(Value, _Exact(pt).walk(e, env))


Env = dict[str, Value]


class _Exact(Walker[Any]):
    """``walk(node, env)``: the truth of a formula or the value of an expression at ``pt``."""

    def __init__(self, pt: Point) -> None:
        self.pt = pt

    # -- formulas
    def walk_BoolConst(self, f: ir.BoolConst, env: Env) -> bool | None:
        return f.value

    def walk_Compare(self, f: ir.Compare, env: Env) -> bool | None:
        vals = [self.scalar(a, env) for a in f.args]
        return _and(_compare(c.ops[0], vals[i], vals[i + 1]) for i, c in enumerate(ir.links(f)))

    def walk_Not(self, f: ir.Not, env: Env) -> bool | None:
        return _not(self.walk(f.arg, env))

    def walk_And(self, f: ir.And, env: Env) -> bool | None:
        return _and(self.walk(a, env) for a in f.args)

    def walk_Or(self, f: ir.Or, env: Env) -> bool | None:
        return _or(self.walk(a, env) for a in f.args)

    def walk_Implies(self, f: ir.Implies, env: Env) -> bool | None:
        return _or([_not(self.walk(f.lhs, env)), self.walk(f.rhs, env)])

    def walk_Iff(self, f: ir.Iff, env: Env) -> bool | None:
        a, b = self.walk(f.lhs, env), self.walk(f.rhs, env)
        return None if a is None or b is None else a == b

    def walk_Quant(self, f: ir.Quant, env: Env) -> bool | None:
        parts = [self.walk(f.body, {**env, f.var: el}) for el in self.pt.sets[f.set_name]]
        return _and(parts) if f.universal else _or(parts)

    # -- expressions
    def scalar(self, e: ir.Expr, env: Env) -> Number:
        v = self.walk(e, env)
        assert not isinstance(v, list)
        return cast(Number, v)

    def vec(self, e: ir.Expr, env: Env) -> list[Number]:
        v = self.walk(e, env)
        return v if isinstance(v, list) else [v]

    def walk_Num(self, e: ir.Num, env: Env) -> Value:
        return number(e.value)

    def walk_StateRef(self, e: ir.StateRef, env: Env) -> Value:
        return self.pt.states[e.name]

    def walk_ObjectRef(self, e: ir.ObjectRef, env: Env) -> Value:
        return self.pt.objects[e.name]

    def walk_VarRef(self, e: ir.VarRef, env: Env) -> Value:
        return env[e.name]

    def walk_ElemRef(self, e: ir.ElemRef, env: Env) -> Value:  # once a quantifier is expanded
        return self.pt.sets[e.set_name][e.index]

    def walk_Vector(self, e: ir.Vector, env: Env) -> Value:
        return [self.scalar(i, env) for i in e.items]

    def walk_Index(self, e: ir.Index, env: Env) -> Value:
        return self.vec(e.base, env)[e.index]

    def walk_Neg(self, e: ir.Neg, env: Env) -> Value:
        v = self.walk(e.arg, env)
        return [-x for x in v] if isinstance(v, list) else -v

    def walk_Pow(self, e: ir.Pow, env: Env) -> Value:
        return self.scalar(e.base, env) ** e.exp

    def walk_BinOp(self, e: ir.BinOp, env: Env) -> Value:
        a, b = self.walk(e.lhs, env), self.walk(e.rhs, env)
        if e.op == "/":
            assert not isinstance(b, list)
            return [x / b for x in a] if isinstance(a, list) else a / b
        if e.op in "+-":
            sign = 1 if e.op == "+" else -1
            if isinstance(a, list) and isinstance(b, list):
                return [x + sign * y for x, y in zip(a, b, strict=True)]
            assert not isinstance(a, list) and not isinstance(b, list)
            return a + sign * b
        if isinstance(a, list):
            assert not isinstance(b, list)
            return [x * b for x in a]
        return [a * y for y in b] if isinstance(b, list) else a * b

    def walk_Call(self, e: ir.Call, env: Env) -> Value:
        if e.func == "abs":
            return _abs(self.scalar(e.args[0], env))
        if e.func in ("min", "max"):
            args = [self.scalar(a, env) for a in e.args]
            return min(args) if e.func == "min" else max(args)
        if e.func == "dot":
            u, v = self.vec(e.args[0], env), self.vec(e.args[1], env)
            return sum((x * y for x, y in zip(u, v, strict=True)), Fraction(0))
        if e.func == "norm":
            return self._norm(e, env)
        raise TypeError(f"unknown function '{e.func}'")

    def _norm(self, e: ir.Call, env: Env) -> Value:
        comps = [_abs(x) for x in self.vec(e.args[0], env)]
        order = e.args[1] if len(e.args) > 1 else ir.Num(2.0)
        if isinstance(order, ir.Inf) or len(comps) == 1:
            return max(comps)
        p = order.value if isinstance(order, ir.Num) else 2.0
        if p == 1:
            return sum(comps, Fraction(0))
        if p == int(p):
            return _root(sum((x ** int(p) for x in comps), Fraction(0)), p)
        return _root(sum((float(x) ** p for x in comps), 0.0), p)


def _abs(x: Number) -> Number:
    return -x if x < 0 else x


def _root(s: Number, p: float) -> Number:
    """``s ** (1/p)``, a Fraction when it is rational, else a float."""
    if isinstance(s, Fraction) and p == int(p):
        n = int(p)
        num, den = _int_root(s.numerator, n), _int_root(s.denominator, n)
        if num is not None and den is not None:
            return Fraction(num, den)
    return float(s) ** (1.0 / p)


def _int_root(a: int, n: int) -> int | None:
    if a < 0:
        return None
    try:
        r = math.isqrt(a) if n == 2 else round(a ** (1.0 / n))
    except OverflowError:
        return None
    for c in (r - 1, r, r + 1):
        if c >= 0 and c**n == a:
            return c
    return None


def in_domain(x: Value, lo: float, hi: float) -> bool:
    """Every component of ``x`` within ``[lo, hi]`` (exactly, for Fractions)."""
    comps = x if isinstance(x, list) else [x]
    lo_ok = (not math.isfinite(lo) or c >= number(lo) for c in comps)
    hi_ok = (not math.isfinite(hi) or c <= number(hi) for c in comps)
    return all(lo_ok) and all(hi_ok)
