"""The Z3 encoding of resolved formulas inside the declared domain.

Every state and object component is a Z3 ``Real`` with the bounds of its declaration; a set of ``N``
objects is ``N`` such elements (a ``[*]`` set is checked with a count chosen by the caller), and quantifiers
expand to ``And``/``Or`` over the elements. Arithmetic is exact: numbers become the rationals of their
shortest decimal form (``0.35`` is ``7/20``), ``+ - * / ^`` are polynomials, ``abs``/``min``/``max`` are
``If`` terms, ``norm(., 1)`` and ``norm(., inf)`` are piecewise linear.

``norm(v, p)`` for an integer ``p >= 2`` is exact and nonlinear. A comparison with a bare norm on one side
is rewritten without roots (``norm(v) <= e`` iff ``e >= 0 and sum v_i^2 <= e^2``); a norm anywhere else
is an auxiliary real ``t >= 0`` with ``t^p == sum |v_i|^p`` (the absolute values are dropped for even
``p``). Auxiliary reals are defined uniquely by their definition, so the definitions may be asserted
globally, whatever the polarity the norm occurs in. A non-integer order raises :class:`Unsupported`: there is
no silent approximation.
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from typing import Any, cast

import z3

from s3formal.check.domain import (
    DEFAULT_COUNT,
    Domain,
    Scalar,
    Unsupported,
    Value,
    build_domain,
    const,
    power,
    rational,
    solver,
    zabs,
)
from s3formal.lang import ir
from s3formal.lang.walk import Walker

__all__ = [
    "DEFAULT_COUNT",
    "Domain",
    "Encoder",
    "Scalar",
    "Unsupported",
    "Value",
    "build_domain",
    "const",
    "power",
    "rational",
    "solver",
    "zabs",
]


class Encoder(Walker[Any]):
    """Encodes resolved formulas over a :class:`Domain`; norm auxiliaries go to ``aux_vars``/``aux_defs``."""

    def __init__(self, domain: Domain) -> None:
        self.domain = domain
        self.aux_vars: list[Scalar] = []
        self.aux_defs: list[z3.BoolRef] = []
        self._env: dict[str, Value] = {}
        self._memo: dict[str, Scalar] = {}
        # When set, every comparison is strengthened by this slack (``a <= b`` becomes ``a + slack <= b``):
        # on a formula in negation normal form, the result implies the formula.
        self.slack: Scalar | None = None
        # When set, a comparison with a bare norm on one side compares the norm's auxiliary real
        # (``t <= e``) instead of using the root-free rewrite; ``s3formal prove`` uses both forms and proves
        # them equal atom by atom.
        self.aux_norms = False

    # -- formulas -----------------------------------------------------------------------------------------
    def formula(self, f: ir.Formula) -> z3.BoolRef:
        return cast(z3.BoolRef, self.walk(f))

    def walk_BoolConst(self, f: ir.BoolConst) -> z3.BoolRef:
        return z3.BoolVal(f.value)

    def walk_Compare(self, f: ir.Compare) -> z3.BoolRef:
        links = [self.compare(c.ops[0], c.args[0], c.args[1]) for c in ir.links(f)]
        return links[0] if len(links) == 1 else z3.And(*links)

    def walk_Not(self, f: ir.Not) -> z3.BoolRef:
        return z3.Not(self.formula(f.arg))

    def walk_And(self, f: ir.And) -> z3.BoolRef:
        return z3.And(*[self.formula(a) for a in f.args]) if f.args else z3.BoolVal(True)

    def walk_Or(self, f: ir.Or) -> z3.BoolRef:
        return z3.Or(*[self.formula(a) for a in f.args]) if f.args else z3.BoolVal(False)

    def walk_Implies(self, f: ir.Implies) -> z3.BoolRef:
        return z3.Implies(self.formula(f.lhs), self.formula(f.rhs))

    def walk_Iff(self, f: ir.Iff) -> z3.BoolRef:
        return self.formula(f.lhs) == self.formula(f.rhs)

    def walk_Quant(self, f: ir.Quant) -> z3.BoolRef:
        parts = []
        saved = self._env.get(f.var)
        for el in self.domain.sets[f.set_name]:
            self._env[f.var] = list(el)
            parts.append(self.formula(f.body))
        if saved is None:
            self._env.pop(f.var, None)
        else:
            self._env[f.var] = saved
        if not parts:
            return z3.BoolVal(f.universal)
        return z3.And(*parts) if f.universal else z3.Or(*parts)

    def compare(self, op: str, a: ir.Expr, b: ir.Expr) -> z3.BoolRef:
        """One link ``a op b``; a bare integer-order norm on one side is compared without a root."""
        for lhs, rhs, o in ((a, b, op), (b, a, _MIRROR[op])):
            order = None if self.aux_norms else _bare_norm_order(lhs)
            if order is not None:
                e = self.scalar(rhs)
                if self.slack is not None:
                    e = e - self.slack if o in ("<=", "<") else e + self.slack
                return self._norm_compare(lhs, o, e, order)
        x, y = self.scalar(a), self.scalar(b)
        if self.slack is not None:
            if op in ("<=", "<"):
                x = x + self.slack
            else:
                y = y + self.slack
        return _CMP[op](x, y)

    def _norm_compare(self, n: ir.Expr, op: str, e: Scalar, p: int) -> z3.BoolRef:
        assert isinstance(n, ir.Call)
        s = self._power_sum(self.value(n.args[0]), p)
        ep = power(e, p)
        zero = const(0)
        if z3.is_rational_value(e):  # the sign guard is known: keep the formula small
            sign = Fraction(e.numerator_as_long(), e.denominator_as_long())
            if op in ("<=", "<"):
                ok = sign >= 0 if op == "<=" else sign > 0
                return (s <= ep if op == "<=" else s < ep) if ok else z3.BoolVal(False)
            trivial = sign <= 0 if op == ">=" else sign < 0
            return z3.BoolVal(True) if trivial else (s >= ep if op == ">=" else s > ep)
        if op == "<=":
            return z3.And(e >= zero, s <= ep)
        if op == "<":
            return z3.And(e > zero, s < ep)
        if op == ">=":
            return z3.Or(e <= zero, s >= ep)
        return z3.Or(e < zero, s > ep)

    # -- expressions --------------------------------------------------------------------------------------
    def scalar(self, e: ir.Expr) -> Scalar:
        v = self.value(e)
        if isinstance(v, list):
            raise TypeError("expected a real, got a vector")
        return v

    def value(self, e: ir.Expr) -> Value:
        if not self.handles(e):
            raise Unsupported(f"cannot encode the expression node {type(e).__name__}")
        return cast(Value, self.walk(e))

    def walk_Num(self, e: ir.Num) -> Value:
        return const(e.value)

    def walk_StateRef(self, e: ir.StateRef) -> Value:
        comps = self.domain.states[e.name]
        return comps[0] if e.stop is None else list(comps)

    def walk_ObjectRef(self, e: ir.ObjectRef) -> Value:
        comps = self.domain.objects[e.name]
        return comps[0] if e.dim == 0 else list(comps)

    def walk_VarRef(self, e: ir.VarRef) -> Value:
        el = self._env[e.name]
        assert isinstance(el, list)
        return el[0] if e.dim == 0 else list(el)

    def walk_ElemRef(self, e: ir.ElemRef) -> Value:  # an element of a set, once a quantifier is expanded
        el = self.domain.sets[e.set_name][e.index]
        return el[0] if e.dim == 0 else list(el)

    def walk_Vector(self, e: ir.Vector) -> Value:
        return [self.scalar(i) for i in e.items]

    def walk_Index(self, e: ir.Index) -> Value:
        base = self.value(e.base)
        assert isinstance(base, list)
        return base[e.index]

    def walk_Neg(self, e: ir.Neg) -> Value:
        return _map(lambda x: _fold(-x), self.value(e.arg))

    def walk_Pow(self, e: ir.Pow) -> Value:
        return _fold(power(self.scalar(e.base), e.exp))

    def walk_BinOp(self, e: ir.BinOp) -> Value:
        return _map(_fold, self._binop(e))

    def walk_Call(self, e: ir.Call) -> Value:
        return self._call(e)

    def _binop(self, e: ir.BinOp) -> Value:
        lhs = self.value(e.lhs)
        if e.op == "/":
            assert isinstance(e.rhs, ir.Num)
            inv = const(1 / rational(e.rhs.value))
            return _map(lambda x: x * inv, lhs)
        rhs = self.value(e.rhs)
        if e.op in "+-":
            if isinstance(lhs, list) and isinstance(rhs, list):
                return [x + y if e.op == "+" else x - y for x, y in zip(lhs, rhs, strict=True)]
            assert not isinstance(lhs, list) and not isinstance(rhs, list)
            return lhs + rhs if e.op == "+" else lhs - rhs
        if isinstance(lhs, list):
            assert not isinstance(rhs, list)
            return [x * rhs for x in lhs]
        if isinstance(rhs, list):
            return [lhs * y for y in rhs]
        return lhs * rhs

    def _call(self, e: ir.Call) -> Value:
        if e.func == "abs":
            return zabs(self.scalar(e.args[0]))
        if e.func in ("min", "max"):
            args = [self.scalar(a) for a in e.args]
            acc = args[0]
            for x in args[1:]:
                acc = z3.If(x < acc, x, acc) if e.func == "min" else z3.If(x > acc, x, acc)
            return acc
        if e.func == "dot":
            u, v = self.value(e.args[0]), self.value(e.args[1])
            assert isinstance(u, list) and isinstance(v, list)
            return z3.Sum(*[x * y for x, y in zip(u, v, strict=True)])
        if e.func == "norm":
            return self._norm(e)
        raise Unsupported(f"unknown function '{e.func}'")

    def _norm(self, e: ir.Call) -> Scalar:
        v = self.value(e.args[0])
        comps = v if isinstance(v, list) else [v]
        order = e.args[1] if len(e.args) > 1 else ir.Num(2.0)
        if len(comps) == 1:
            return zabs(comps[0])  # every p-norm of one component is its absolute value
        if isinstance(order, ir.Inf):
            acc = zabs(comps[0])
            for x in comps[1:]:
                ax = zabs(x)
                acc = z3.If(ax > acc, ax, acc)
            return acc
        p = _integer_order(order)
        if p == 1:
            return z3.Sum(*[zabs(x) for x in comps])
        key = f"{p}:{[str(x) for x in comps]}"
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        t = z3.Real(f"_norm{len(self.aux_vars)}")
        self.aux_vars.append(t)
        self.aux_defs.append(t >= 0)
        self.aux_defs.append(power(t, p) == self._power_sum(v, p))
        self._memo[key] = t
        return t

    def _power_sum(self, v: Value, p: int) -> Scalar:
        comps = v if isinstance(v, list) else [v]
        if p % 2 == 0:
            return z3.Sum(*[power(x, p) for x in comps]) if len(comps) > 1 else power(comps[0], p)
        terms = [power(zabs(x), p) for x in comps]
        return z3.Sum(*terms) if len(terms) > 1 else terms[0]


_CMP = {
    "<=": lambda x, y: x <= y,
    "<": lambda x, y: x < y,
    ">=": lambda x, y: x >= y,
    ">": lambda x, y: x > y,
}
_MIRROR = {"<=": ">=", "<": ">", ">=": "<=", ">": "<"}


def _map(f: Callable[[Scalar], Scalar], v: Value) -> Value:
    return [f(x) for x in v] if isinstance(v, list) else f(v)


def _fold(x: Scalar) -> Scalar:
    """``x`` as one numeral when all its leaves are numerals (constants stay readable and small)."""
    if z3.is_rational_value(x) or not all(z3.is_rational_value(c) for c in x.children()):
        return x
    return z3.simplify(x)


def _integer_order(order: ir.Expr) -> int:
    assert isinstance(order, ir.Num)
    p = order.value
    if p != int(p):
        raise Unsupported(
            f"norm of order {p:g}: only integer orders and inf are encoded exactly (no approximation is made)"
        )
    return int(p)


def _bare_norm_order(e: ir.Expr) -> int | None:
    """The integer order ``p >= 2`` of ``e`` when ``e`` is ``norm(v, p)`` of a vector, else None."""
    if not isinstance(e, ir.Call) or e.func != "norm":
        return None
    order = e.args[1] if len(e.args) > 1 else ir.Num(2.0)
    if isinstance(order, ir.Inf):
        return None
    p = _integer_order(order)
    return p if p >= 2 else None
