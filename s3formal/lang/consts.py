"""Constant expressions of a spec: folded to numbers (bounds, constants, divisors, norm orders).

A constant expression uses numbers, earlier constants, ``+ - * / ^``, unary minus, ``abs``, ``min``, ``max``
and ``norm`` of a real; anything else is a :class:`~s3formal.errors.SpecError` at its position.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from s3formal.errors import SpecError
from s3formal.fmt import did_you_mean
from s3formal.lang import ir
from s3formal.lang.walk import Walker

__all__ = ["ConstFolder"]

ErrorAt = Callable[[str, ir.Span], SpecError]


class _IsConstant(Walker[bool]):
    """Whether an expression is constant (numbers and declared constants only)."""

    def __init__(self, consts: Mapping[str, float]) -> None:
        self.consts = consts

    def walk_Num(self, e: ir.Num) -> bool:
        return True

    def walk_Name(self, e: ir.Name) -> bool:
        return e.id in self.consts

    def walk_Neg(self, e: ir.Neg) -> bool:
        return self.walk(e.arg)

    def walk_Pow(self, e: ir.Pow) -> bool:
        return self.walk(e.base)

    def walk_BinOp(self, e: ir.BinOp) -> bool:
        return self.walk(e.lhs) and self.walk(e.rhs)

    def walk_Call(self, e: ir.Call) -> bool:
        return e.func in ("abs", "min", "max") and all(self.walk(a) for a in e.args)

    def _no(self, e: ir.Expr) -> bool:
        return False

    walk_Inf = walk_Vector = walk_Index = walk_StateRef = walk_ObjectRef = walk_VarRef = walk_ElemRef = _no


class ConstFolder(Walker[float]):
    """``walk(e, what)``: the value of the constant expression ``e`` (``what`` names it in errors)."""

    def __init__(self, consts: Mapping[str, float], declared: Mapping[str, ir.Span], error: ErrorAt) -> None:
        self.consts, self.declared, self.error = consts, declared, error
        self._is_constant = _IsConstant(consts)

    def is_constant(self, e: ir.Expr) -> bool:
        return self._is_constant.walk(e)

    def value(self, e: ir.Expr, what: str, allow_inf: bool = False) -> float:
        """The finite value of a constant expression (``inf``/``-inf`` allowed as written with
        ``allow_inf``)."""
        if allow_inf and isinstance(e, ir.Inf):
            return math.inf
        if allow_inf and isinstance(e, ir.Neg) and isinstance(e.arg, ir.Inf):
            return -math.inf
        value = self.walk(e, what)
        if not math.isfinite(value):
            raise self.error(f"{what} must be a finite number, but this evaluates to {value}", e.span)  # type: ignore[attr-defined]
        return value

    def walk_Num(self, e: ir.Num, what: str) -> float:
        return e.value

    def walk_Name(self, e: ir.Name, what: str) -> float:
        if e.id in self.consts:
            return self.consts[e.id]
        if e.id in self.declared:
            raise self.error(f"{what} may use only numbers and constants, not '{e.id}'", e.span)
        hint = did_you_mean(e.id, self.consts)
        raise self.error(f"unknown name '{e.id}' (constants must be declared before use){hint}", e.span)

    def walk_Inf(self, e: ir.Inf, what: str) -> float:
        raise self.error("'inf' may only be used as a norm order or a domain bound", e.span)

    def walk_Neg(self, e: ir.Neg, what: str) -> float:
        return -self.walk(e.arg, what)

    def walk_Pow(self, e: ir.Pow, what: str) -> float:
        return self.checked(lambda: self.walk(e.base, what) ** e.exp, e.span)

    def walk_BinOp(self, e: ir.BinOp, what: str) -> float:
        a, b = self.walk(e.lhs, what), self.walk(e.rhs, what)
        if e.op == "/" and b == 0:
            raise self.error("division by zero", e.rhs.span)  # type: ignore[attr-defined]
        ops: dict[str, Callable[[], float]] = {
            "+": lambda: a + b,
            "-": lambda: a - b,
            "*": lambda: a * b,
            "/": lambda: a / b,
        }
        return self.checked(ops[e.op], e.span)

    def walk_Call(self, e: ir.Call, what: str) -> float:
        if e.func in ("abs", "norm") and len(e.args) >= 1:
            return abs(self.walk(e.args[0], what))
        if e.func in ("min", "max") and len(e.args) >= 2:
            vals = [self.walk(a, what) for a in e.args]
            return min(vals) if e.func == "min" else max(vals)
        return self._not_constant(e, what)

    def _not_constant(self, e: ir.Expr, what: str) -> float:
        raise self.error(f"{what} must be a constant real expression", e.span)  # type: ignore[attr-defined]

    walk_Vector = walk_Index = walk_StateRef = walk_ObjectRef = walk_VarRef = walk_ElemRef = _not_constant

    def checked(self, f: Callable[[], float], span: ir.Span) -> float:
        try:
            value = f()
        except (OverflowError, ZeroDivisionError):
            value = math.inf
        if isinstance(value, complex) or not math.isfinite(value):
            raise self.error("constant expression overflows", span)
        return value
