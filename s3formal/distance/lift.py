"""Exact rewrites of atoms into simpler ones, before the DNF: piecewise-linear functions become connectives.

``max(a, b) <= c`` is ``a <= c and b <= c``, ``min(a, b) <= c`` is ``a <= c or b <= c``; ``abs(e)`` is
``max(e, -e)``, ``norm(e, inf)`` is the max of ``+-e[i]``, and ``norm(e, 1)`` (up to three components) the
max of ``sigma . e`` over the sign vectors. A min or max is pulled out through ``+``, ``-``, unary minus
and products or quotients by a number. Each rewrite keeps the truth of the atom exactly (and its
strictness), so the distance is unchanged; the point is that the new atoms are halfspaces far more often,
whose distances have closed forms or exact polyhedral solvers. Rewriting stops after ``MAX_ATOMS`` atoms
per original atom (the rest is left as written).
"""

from __future__ import annotations

import itertools
import math

from s3formal.lang import ir

MAX_ATOMS = 64
_FLIP_KIND = {"min": "max", "max": "min"}


def dim_of(e: ir.Expr) -> int:
    """The number of components of ``e`` (0 for a real)."""
    if isinstance(e, ir.StateRef):
        return 0 if e.stop is None else e.stop - e.start
    if isinstance(e, ir.ObjectRef | ir.ElemRef | ir.VarRef):
        return e.dim
    if isinstance(e, ir.Vector):
        return len(e.items)
    if isinstance(e, ir.Neg):
        return dim_of(e.arg)
    if isinstance(e, ir.BinOp):
        return max(dim_of(e.lhs), dim_of(e.rhs))
    return 0


def _component(e: ir.Expr, i: int) -> ir.Expr:
    return e.items[i] if isinstance(e, ir.Vector) else ir.Index(e, i)


def _order(e: ir.Call) -> float:
    if len(e.args) < 2:
        return 2.0
    order = e.args[1]
    return math.inf if isinstance(order, ir.Inf) else float(order.value)  # type: ignore[attr-defined]


def split(e: ir.Expr) -> tuple[str, list[ir.Expr]] | None:
    """``(kind, items)`` with ``e == kind(items)`` (kind ``min`` or ``max``), or None."""
    if isinstance(e, ir.Call):
        if e.func in ("min", "max"):
            return e.func, list(e.args)
        if e.func == "abs":
            return "max", [e.args[0], ir.Neg(e.args[0])]
        if e.func == "norm":
            k, p = dim_of(e.args[0]), _order(e)
            if k == 0:
                return "max", [e.args[0], ir.Neg(e.args[0])]
            comps = [_component(e.args[0], i) for i in range(k)]
            if math.isinf(p):
                return "max", [c for x in comps for c in (x, ir.Neg(x))]
            if p == 1.0 and k <= 3:
                return "max", [_signed_sum(comps, signs) for signs in itertools.product((1, -1), repeat=k)]
        return None
    if isinstance(e, ir.Neg):
        inner = split(e.arg)
        return None if inner is None else (_FLIP_KIND[inner[0]], [ir.Neg(x) for x in inner[1]])
    if isinstance(e, ir.BinOp):
        return _split_binop(e)
    return None


def _signed_sum(comps: list[ir.Expr], signs: tuple[int, ...]) -> ir.Expr:
    acc: ir.Expr = comps[0] if signs[0] > 0 else ir.Neg(comps[0])
    for c, sg in zip(comps[1:], signs[1:], strict=True):
        acc = ir.BinOp("+" if sg > 0 else "-", acc, c)
    return acc


def _split_binop(e: ir.BinOp) -> tuple[str, list[ir.Expr]] | None:
    if e.op in "+-":
        left = split(e.lhs)
        if left is not None:
            return left[0], [ir.BinOp(e.op, x, e.rhs) for x in left[1]]
        right = split(e.rhs)
        if right is None:
            return None
        kind = right[0] if e.op == "+" else _FLIP_KIND[right[0]]
        return kind, [ir.BinOp(e.op, e.lhs, x) for x in right[1]]
    if e.op in "*/":
        for inner_side, num in ((e.lhs, e.rhs), (e.rhs, e.lhs)) if e.op == "*" else ((e.lhs, e.rhs),):
            if not isinstance(num, ir.Num) or num.value == 0 or math.isnan(num.value):
                continue
            inner = split(inner_side)
            if inner is None:
                continue
            kind = inner[0] if num.value > 0 else _FLIP_KIND[inner[0]]
            if e.op == "/":
                return kind, [ir.BinOp("/", x, num) for x in inner[1]]
            return kind, [ir.BinOp("*", num, x) for x in inner[1]]
    return None


def _nonnegative(e: ir.Expr) -> bool:
    return isinstance(e, ir.Call) and e.func in ("norm", "abs")


def _sign_decides(lo: ir.Expr, hi: ir.Expr, op: str) -> bool | None:
    """A norm or abs compared with a number its sign decides: ``norm(v) >= -1`` is true, ``abs(e) < 0``
    false (None otherwise)."""
    strict = op == "<"
    num_hi, num_lo = _number(hi), _number(lo)
    if _nonnegative(lo) and num_hi is not None and (num_hi.value < 0 or (strict and num_hi.value == 0)):
        return False  # |e| <= negative
    if _nonnegative(hi) and num_lo is not None and (num_lo.value < 0 or (not strict and num_lo.value == 0)):
        return True  # negative <= |e|
    return None


def _number(e: ir.Expr) -> ir.Num | None:
    """``e`` as a number when it is one, possibly negated."""
    if isinstance(e, ir.Num):
        return e
    if isinstance(e, ir.Neg):
        inner = _number(e.arg)
        return None if inner is None else ir.Num(-inner.value)
    return None


def _power_atom(lo: ir.Expr, hi: ir.Expr, op: str) -> ir.Formula | None:
    """``e^n <= c`` / ``c <= e^n`` (also ``e * e``) with ``c`` a number, as a comparison of ``e`` itself:
    an odd power keeps its sign (``v^3 <= -1`` is ``v <= -1``), an even one is ``|e|^n``."""
    for side, number, pow_left in ((lo, hi, True), (hi, lo, False)):
        num = _number(number)
        if num is None or not math.isfinite(num.value):
            continue
        if isinstance(side, ir.BinOp) and side.op == "*" and side.lhs == side.rhs and dim_of(side.lhs) == 0:
            side = ir.Pow(side.lhs, 2)
        if not isinstance(side, ir.Pow) or side.exp < 2:
            continue
        base, n, c = side.base, side.exp, num.value
        if n % 2 == 1:
            root = math.copysign(abs(c) ** (1.0 / n), c)
            if root**n != c:  # the root is not exact in floating point: keep the atom as written
                return None
            args = (base, ir.Num(root)) if pow_left else (ir.Num(root), base)
            return ir.Compare((op,), args)
        strict = op == "<"
        if pow_left:  # |e|^n <= c
            if c < 0 or (c == 0 and strict):
                return ir.BoolConst(False)
        elif c < 0 or (c == 0 and not strict):  # c <= |e|^n always
            return ir.BoolConst(True)
        root = abs(c) ** (1.0 / n)
        if root**n != abs(c):
            return None
        absolute = ir.Call("abs", (base,))
        return ir.Compare((op,), (absolute, ir.Num(root)) if pow_left else (ir.Num(root), absolute))
    return None


def lift_atom(a: ir.Compare, budget: list[int]) -> ir.Formula:
    """An equivalent formula for the single comparison ``a`` with min/max/abs/inf- and 1-norms made into
    connectives (``budget[0]``: how many more atoms may be produced)."""
    lo, hi = a.args if a.ops[0] in ("<", "<=") else (a.args[1], a.args[0])
    op = "<" if a.ops[0] in ("<", ">") else "<="
    trivial = _sign_decides(lo, hi, op)
    if trivial is not None:
        return ir.BoolConst(trivial)
    powered = _power_atom(lo, hi, op)
    if powered is not None:
        return lift_atom(powered, budget) if isinstance(powered, ir.Compare) else powered
    for side, other, on_left in ((lo, hi, True), (hi, lo, False)):
        parts = split(side)
        if parts is None or budget[0] < len(parts[1]):
            continue
        budget[0] -= len(parts[1])
        kind, items = parts
        atoms = [ir.Compare((op,), (x, other) if on_left else (other, x), a.span) for x in items]
        subs = tuple(lift_atom(x, budget) for x in atoms)
        conj = (kind == "max") == on_left  # max(..) <= c, c <= min(..): every item; else some item
        return ir.And(subs, a.span) if conj else ir.Or(subs, a.span)
    return a


def lift(f: ir.Formula) -> ir.Formula:
    """``f`` (quantifier-free, in NNF) with every atom lifted by :func:`lift_atom`; chains are split."""
    if isinstance(f, ir.Compare):
        links = [ir.Compare((op,), (f.args[i], f.args[i + 1]), f.span) for i, op in enumerate(f.ops)]
        lifted = [lift_atom(x, [MAX_ATOMS]) for x in links]
        return lifted[0] if len(lifted) == 1 else ir.And(tuple(lifted), f.span)
    if isinstance(f, ir.And | ir.Or):
        return type(f)(tuple(lift(x) for x in f.args), f.span)
    return f
