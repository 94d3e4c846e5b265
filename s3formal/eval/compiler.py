"""Compile resolved formulas to batched PyTorch functions: exact truth, the margin ``rho``, and the sound
smooth margin.

Every value is a tensor of shape ``(Bx, q_0, ..., q_{d-1}[, K])``: the batch (``Bx`` is ``B``, or 1 for a
layout shared by the batch), one axis per enclosing quantifier (the set's size at that quantifier's own
axis, 1 elsewhere) and, for vectors, the component axis. Broadcasting then evaluates a quantifier body for
every element at once; the quantifier reduces its own (last) axis, with the set's mask.

NaN: ``rho`` is computed with NaN-propagating operations (``minimum``, ``amax``, ...), so a NaN that reaches
an atom makes the constraint's margin NaN, which :func:`finish` turns into ``-inf`` (violated). Inputs whose
NaN might not reach an atom (a component never used, a set whose variable the body ignores, ``x^0``) get an
explicit check, decided statically by :func:`s3formal.eval.reads.unpropagated_reads`.

The compilers are walkers (:mod:`s3formal.lang.walk`): one rule per node type, run once per spec; an unknown
node is an error (:class:`~s3formal.errors.UnknownNode`). What they return are closures over the batch, and
evaluation runs only these.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from s3formal.eval.inputs import Batch
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.resolve import Constraint
from s3formal.lang.walk import Walker

Fn = Callable[[Batch], torch.Tensor]
Scope = tuple[str, ...]
_ALL = slice(None)


def _const(value: float, dtype: torch.dtype) -> Fn:
    t = torch.tensor(value, dtype=dtype)
    return lambda b: t


class _Literal(Walker[float]):
    """The value of a literal: a norm order (``inf`` or a number) or a divisor (a number)."""

    def walk_Num(self, e: ir.Num) -> float:
        return e.value

    def walk_Inf(self, e: ir.Inf) -> float:
        return math.inf


_LITERAL = _Literal()


class ExprCompiler(Walker[tuple[Fn, int]]):
    """Compiles expressions; ``scope`` is the tuple of quantified variables in nesting order."""

    def __init__(self, dtype: torch.dtype) -> None:
        self.dtype = dtype

    def expr(self, e: ir.Expr, scope: Scope) -> tuple[Fn, int]:
        """A function computing ``e`` and the type's dim (0 for real); constant parts are folded."""
        fn, dim = self.walk(e, scope)
        if ir.children(e) and ir.is_ground(e):  # a number (a leaf) is a constant already
            value = fn(None)  # type: ignore[arg-type]  # a constant reads no input
            return (lambda b: value), dim
        return fn, dim

    def links(self, f: ir.Compare, scope: Scope) -> list[tuple[str, Fn, Fn]]:
        """The links of the chain ``f`` (:func:`~s3formal.lang.ir.links`): each one's operator and the
        functions of its two sides."""
        out = []
        for link in ir.links(f):
            (op,), (lhs, rhs) = link.ops, link.args
            out.append((op, self.expr(lhs, scope)[0], self.expr(rhs, scope)[0]))
        return out

    def walk_Num(self, e: ir.Num, scope: Scope) -> tuple[Fn, int]:
        return _const(e.value, self.dtype), 0

    def walk_StateRef(self, e: ir.StateRef, scope: Scope) -> tuple[Fn, int]:
        col: slice | int = e.start if e.stop is None else slice(e.start, e.stop)
        idx = (_ALL,) + (None,) * len(scope) + (col,)
        return (lambda b: b.obs[idx]), (0 if e.stop is None else e.stop - e.start)

    def walk_ObjectRef(self, e: ir.ObjectRef, scope: Scope) -> tuple[Fn, int]:
        idx = (_ALL,) + (None,) * len(scope)
        name = e.name
        return (lambda b: b.objects[name][idx]), e.dim

    def walk_VarRef(self, e: ir.VarRef, scope: Scope) -> tuple[Fn, int]:
        j = scope.index(e.name)
        idx = (_ALL,) + (None,) * j + (_ALL,) + (None,) * (len(scope) - j - 1)
        set_name = e.set_name
        return (lambda b: b.sets[set_name].values[idx]), e.dim

    def walk_ElemRef(self, e: ir.ElemRef, scope: Scope) -> tuple[Fn, int]:
        """Element ``e.index`` of a set, in an expanded formula."""
        idx = (_ALL, e.index) + (None,) * len(scope)
        set_name = e.set_name
        return (lambda b: b.sets[set_name].values[idx]), e.dim

    def walk_Vector(self, e: ir.Vector, scope: Scope) -> tuple[Fn, int]:
        items = [self.expr(x, scope)[0] for x in e.items]
        return (lambda b: torch.stack(torch.broadcast_tensors(*[f(b) for f in items]), dim=-1)), len(items)

    def walk_Index(self, e: ir.Index, scope: Scope) -> tuple[Fn, int]:
        base, _ = self.expr(e.base, scope)
        i = e.index
        return (lambda b: base(b)[..., i]), 0

    def walk_Neg(self, e: ir.Neg, scope: Scope) -> tuple[Fn, int]:
        arg, t = self.expr(e.arg, scope)
        return (lambda b: -arg(b)), t

    def walk_Pow(self, e: ir.Pow, scope: Scope) -> tuple[Fn, int]:
        base, _ = self.expr(e.base, scope)
        n = e.exp
        if n == 0:
            one = torch.tensor(1.0, dtype=self.dtype)
            return (lambda b: one), 0
        if n == 1:
            return base, 0
        if n == 2:
            return (lambda b: torch.square(base(b))), 0
        return (lambda b: torch.pow(base(b), n)), 0

    def walk_BinOp(self, e: ir.BinOp, scope: Scope) -> tuple[Fn, int]:
        lhs, lt = self.expr(e.lhs, scope)
        if e.op == "/":  # the resolver leaves a number as the divisor
            c = torch.tensor(_LITERAL.walk(e.rhs), dtype=self.dtype)
            return (lambda b: lhs(b) / c), lt
        rhs, rt = self.expr(e.rhs, scope)
        if e.op == "+":
            return (lambda b: lhs(b) + rhs(b)), lt
        if e.op == "-":
            return (lambda b: lhs(b) - rhs(b)), lt
        if lt == rt:  # real * real
            return (lambda b: lhs(b) * rhs(b)), 0
        if lt == 0:  # real * vector: the real gets a component axis
            return (lambda b: lhs(b).unsqueeze(-1) * rhs(b)), rt
        return (lambda b: lhs(b) * rhs(b).unsqueeze(-1)), lt

    def walk_Call(self, e: ir.Call, scope: Scope) -> tuple[Fn, int]:
        if e.func == "norm":
            arg, t = self.expr(e.args[0], scope)
            p = _LITERAL.walk(e.args[1])
            if t == 0:
                return (lambda b: torch.abs(arg(b))), 0
            if math.isinf(p):
                return (lambda b: torch.abs(arg(b)).amax(dim=-1)), 0
            if p == 1:
                return (lambda b: torch.abs(arg(b)).sum(dim=-1)), 0
            return (lambda b: torch.linalg.vector_norm(arg(b), ord=p, dim=-1)), 0
        args = [self.expr(a, scope)[0] for a in e.args]
        if e.func == "abs":
            a0 = args[0]
            return (lambda b: torch.abs(a0(b))), 0
        if e.func == "dot":
            u, v = args
            return (lambda b: (u(b) * v(b)).sum(dim=-1)), 0
        op = torch.minimum if e.func == "min" else torch.maximum
        return _fold(op, args), 0


def _fold(op: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], fns: list[Fn]) -> Fn:
    if len(fns) == 1:
        return fns[0]
    if len(fns) == 2:
        f0, f1 = fns
        return lambda b: op(f0(b), f1(b))

    def run(b: Batch) -> torch.Tensor:
        acc = op(fns[0](b), fns[1](b))
        for f in fns[2:]:
            acc = op(acc, f(b))
        return acc

    return run


def _mask_index(j: int) -> tuple[slice | None, ...]:
    return (_ALL,) + (None,) * j + (_ALL,)


class FormulaCompiler(ExprCompiler):
    """Compiles formulas to their margin, their truth, or (``tau`` given, on NNF) their smooth margin."""

    def __init__(self, dtype: torch.dtype, tau: float | None = None) -> None:
        super().__init__(dtype)
        self.tau = tau
        self._margin = _Margin(self, tau)
        self._truth = _Truth(self)

    def margin(self, f: ir.Formula, scope: Scope = ()) -> Fn:
        """The margin ``rho`` of ``f`` (the smooth margin when ``tau`` is given)."""
        return self._margin.walk(f, scope)

    def truth(self, f: ir.Formula, scope: Scope = ()) -> Fn:
        """The exact truth of ``f`` (a bool tensor)."""
        return self._truth.walk(f, scope)


class _Margin(Walker[Fn]):
    """The margin rules: ``rho``, or with ``tau`` its sound smooth lower bound."""

    def __init__(self, exprs: ExprCompiler, tau: float | None) -> None:
        self.exprs = exprs
        self.dtype = exprs.dtype
        self.tau = tau
        self.pos_inf = torch.tensor(math.inf, dtype=exprs.dtype)
        self.neg_inf = torch.tensor(-math.inf, dtype=exprs.dtype)

    def walk_BoolConst(self, f: ir.BoolConst, scope: Scope) -> Fn:
        return _const(math.inf if f.value else -math.inf, self.dtype)

    def walk_Compare(self, f: ir.Compare, scope: Scope) -> Fn:
        links = [_diff(c, a) if op in ("<", "<=") else _diff(a, c) for op, a, c in self.exprs.links(f, scope)]
        return _fold(torch.minimum, links)

    def walk_Not(self, f: ir.Not, scope: Scope) -> Fn:
        g = self.walk(f.arg, scope)
        return lambda b: -g(b)

    def walk_And(self, f: ir.And, scope: Scope) -> Fn:
        return self.soft_fold(True, [self.walk(a, scope) for a in f.args])

    def walk_Or(self, f: ir.Or, scope: Scope) -> Fn:
        return self.soft_fold(False, [self.walk(a, scope) for a in f.args])

    def walk_Implies(self, f: ir.Implies, scope: Scope) -> Fn:
        lhs, rhs = self.walk(f.lhs, scope), self.walk(f.rhs, scope)
        return lambda b: torch.maximum(-lhs(b), rhs(b))

    def walk_Iff(self, f: ir.Iff, scope: Scope) -> Fn:
        lhs, rhs = self.walk(f.lhs, scope), self.walk(f.rhs, scope)

        def iff(b: Batch) -> torch.Tensor:
            x, y = lhs(b), rhs(b)
            return torch.minimum(torch.maximum(-x, y), torch.maximum(x, -y))

        return iff

    def soft_fold(self, conj: bool, fns: list[Fn]) -> Fn:
        if self.tau is None or len(fns) == 1:
            return _fold(torch.minimum if conj else torch.maximum, fns)
        tau = self.tau
        n_log = math.log(len(fns))
        if conj:  # soft-min: -tau * logsumexp(-x / tau) <= min(x)
            return lambda b: (
                -tau * torch.logsumexp(-torch.stack(torch.broadcast_tensors(*[f(b) for f in fns])) / tau, 0)
            )
        # lower soft-max: tau * (logsumexp(x / tau) - log n) <= max(x)
        return lambda b: (
            tau
            * (torch.logsumexp(torch.stack(torch.broadcast_tensors(*[f(b) for f in fns])) / tau, 0) - n_log)
        )

    def walk_Quant(self, f: ir.Quant, scope: Scope) -> Fn:
        body = self.walk(f.body, scope + (f.var,))
        midx = _mask_index(len(scope))
        name, tau = f.set_name, self.tau
        fill = self.pos_inf if f.universal else self.neg_inf
        if tau is None:

            def exact(b: Batch) -> torch.Tensor:
                sv = b.sets[name]
                if sv.empty:  # no element in any state: the neutral value, broadcast by the caller
                    return fill
                m = body(b)
                mask = sv.mask[midx]
                if not sv.full:
                    m = torch.where(mask, m, fill)
                elif m.ndim < mask.ndim or m.shape[-1] != mask.shape[-1]:  # the body ignores the variable
                    m = torch.broadcast_to(m, torch.broadcast_shapes(m.shape, mask.shape))
                return m.amin(dim=-1) if f.universal else m.amax(dim=-1)

            return exact

        def smooth(b: Batch) -> torch.Tensor:
            sv = b.sets[name]
            mask = sv.mask[midx]
            m = torch.where(mask, body(b), fill)
            if f.universal:
                return -tau * torch.logsumexp(-m / tau, dim=-1)
            n = mask.sum(dim=-1)
            out = tau * (torch.logsumexp(m / tau, dim=-1) - torch.log(n.clamp(min=1).to(m.dtype)))
            return torch.where(n > 0, out, self.neg_inf)

        return smooth


_CMP = {"<=": torch.le, "<": torch.lt, ">=": torch.ge, ">": torch.gt}


class _Truth(Walker[Fn]):
    """The exact truth rules."""

    def __init__(self, exprs: ExprCompiler) -> None:
        self.exprs = exprs

    def walk_BoolConst(self, f: ir.BoolConst, scope: Scope) -> Fn:
        t = torch.tensor(f.value)
        return lambda b: t

    def walk_Compare(self, f: ir.Compare, scope: Scope) -> Fn:
        links = [_cmp(_CMP[op], a, c) for op, a, c in self.exprs.links(f, scope)]
        return _fold(torch.logical_and, links)

    def walk_Not(self, f: ir.Not, scope: Scope) -> Fn:
        g = self.walk(f.arg, scope)
        return lambda b: torch.logical_not(g(b))

    def walk_And(self, f: ir.And, scope: Scope) -> Fn:
        return _fold(torch.logical_and, [self.walk(a, scope) for a in f.args])

    def walk_Or(self, f: ir.Or, scope: Scope) -> Fn:
        return _fold(torch.logical_or, [self.walk(a, scope) for a in f.args])

    def walk_Implies(self, f: ir.Implies, scope: Scope) -> Fn:
        lhs, rhs = self.walk(f.lhs, scope), self.walk(f.rhs, scope)
        return lambda b: torch.logical_or(torch.logical_not(lhs(b)), rhs(b))

    def walk_Iff(self, f: ir.Iff, scope: Scope) -> Fn:
        lhs, rhs = self.walk(f.lhs, scope), self.walk(f.rhs, scope)
        return lambda b: torch.eq(lhs(b), rhs(b))

    def walk_Quant(self, f: ir.Quant, scope: Scope) -> Fn:
        body = self.walk(f.body, scope + (f.var,))
        midx = _mask_index(len(scope))
        name = f.set_name
        neutral = torch.tensor(f.universal)

        def quant(b: Batch) -> torch.Tensor:
            sv = b.sets[name]
            if sv.empty:  # no element in any state: true for forall, false for exists
                return neutral
            t = torch.where(sv.mask[midx], body(b), neutral)
            return t.all(dim=-1) if f.universal else t.any(dim=-1)

        return quant


def _diff(x: Fn, y: Fn) -> Fn:
    return lambda b: x(b) - y(b)


def _cmp(op: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x: Fn, y: Fn) -> Fn:
    return lambda b: op(x(b), y(b))


def smooth_source(c: Constraint) -> ir.Formula:
    """The formula the smooth margin is computed on: the constraint's NNF."""
    return nnf(c.formula)
