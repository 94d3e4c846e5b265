"""Compile resolved formulas to batched PyTorch functions: exact truth, the margin ``rho``, and the sound
smooth margin.

Every value is a tensor of shape ``(Bx, q_0, ..., q_{d-1}[, K])``: the batch (``Bx`` is ``B``, or 1 for a
layout shared by the batch), one axis per enclosing quantifier (the set's size at that quantifier's own
axis, 1 elsewhere) and, for vectors, the component axis. Broadcasting then evaluates a quantifier body for
every element at once; the quantifier reduces its own (last) axis, with the set's mask.

NaN: ``rho`` is computed with NaN-propagating operations (``minimum``, ``amax``, ...), so a NaN that reaches
an atom makes the constraint's margin NaN, which :func:`finish` turns into ``-inf`` (violated). Inputs whose
NaN might not reach an atom (a component never used, a set whose variable the body ignores, ``x^0``) get an
explicit check, decided statically by :func:`unpropagated_reads`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from s3formal.eval.inputs import Batch
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.resolve import Constraint, Spec

Fn = Callable[[Batch], torch.Tensor]
_ALL = slice(None)


def _const(value: float, dtype: torch.dtype) -> Fn:
    t = torch.tensor(value, dtype=dtype)
    return lambda b: t


class ExprCompiler:
    """Compiles expressions; ``scope`` is the tuple of quantified variables in nesting order."""

    def __init__(self, dtype: torch.dtype) -> None:
        self.dtype = dtype

    def expr(self, e: ir.Expr, scope: tuple[str, ...]) -> tuple[Fn, int]:
        """A function computing ``e`` and the type's dim (0 for real); constant parts are folded."""
        fn, dim = self._expr(e, scope)
        if not isinstance(e, ir.Num) and ir.is_ground(e):
            value = fn(None)  # type: ignore[arg-type]  # a constant reads no input
            return (lambda b: value), dim
        return fn, dim

    def _expr(self, e: ir.Expr, scope: tuple[str, ...]) -> tuple[Fn, int]:  # noqa: C901 - one dispatch
        d = len(scope)
        if isinstance(e, ir.Num):
            return _const(e.value, self.dtype), 0
        if isinstance(e, ir.StateRef):
            col: slice | int = e.start if e.stop is None else slice(e.start, e.stop)
            idx = (_ALL,) + (None,) * d + (col,)
            return (lambda b: b.obs[idx]), (0 if e.stop is None else e.stop - e.start)
        if isinstance(e, ir.ObjectRef):
            idx_o = (_ALL,) + (None,) * d
            name = e.name
            return (lambda b: b.objects[name][idx_o]), e.dim
        if isinstance(e, ir.VarRef):
            j = scope.index(e.name)
            idx_v = (_ALL,) + (None,) * j + (_ALL,) + (None,) * (d - j - 1)
            set_name = e.set_name
            return (lambda b: b.sets[set_name].values[idx_v]), e.dim
        if isinstance(e, ir.ElemRef):  # element j of a set, in an expanded formula
            idx_e = (_ALL, e.index) + (None,) * d
            set_e = e.set_name
            return (lambda b: b.sets[set_e].values[idx_e]), e.dim
        if isinstance(e, ir.Vector):
            items = [self.expr(x, scope)[0] for x in e.items]
            return (lambda b: torch.stack(torch.broadcast_tensors(*[f(b) for f in items]), dim=-1)), len(
                items
            )
        if isinstance(e, ir.Index):
            base, _ = self.expr(e.base, scope)
            i = e.index
            return (lambda b: base(b)[..., i]), 0
        if isinstance(e, ir.Neg):
            arg, t = self.expr(e.arg, scope)
            return (lambda b: -arg(b)), t
        if isinstance(e, ir.Pow):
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
        if isinstance(e, ir.BinOp):
            return self.binop(e, scope)
        if isinstance(e, ir.Call):
            return self.call(e, scope)
        raise TypeError(f"cannot compile expression node {type(e).__name__}")

    def binop(self, e: ir.BinOp, scope: tuple[str, ...]) -> tuple[Fn, int]:
        lhs, lt = self.expr(e.lhs, scope)
        if e.op == "/":
            assert isinstance(e.rhs, ir.Num)
            c = torch.tensor(e.rhs.value, dtype=self.dtype)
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

    def call(self, e: ir.Call, scope: tuple[str, ...]) -> tuple[Fn, int]:
        if e.func == "norm":
            arg, t = self.expr(e.args[0], scope)
            p = math.inf if isinstance(e.args[1], ir.Inf) else e.args[1].value  # type: ignore[attr-defined]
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
    """Compiles formulas to their margin, their truth, or their smooth margin (on NNF)."""

    def __init__(self, dtype: torch.dtype, tau: float | None = None) -> None:
        super().__init__(dtype)
        self.tau = tau
        self.pos_inf = torch.tensor(math.inf, dtype=dtype)
        self.neg_inf = torch.tensor(-math.inf, dtype=dtype)

    # -- margin rho -----------------------------------------------------------------------------------
    def margin(self, f: ir.Formula, scope: tuple[str, ...] = ()) -> Fn:  # noqa: C901 - one dispatch
        if isinstance(f, ir.BoolConst):
            return _const(math.inf if f.value else -math.inf, self.dtype)
        if isinstance(f, ir.Compare):
            links = []
            for i, op in enumerate(f.ops):
                a, _ = self.expr(f.args[i], scope)
                c, _ = self.expr(f.args[i + 1], scope)
                links.append(_diff(c, a) if op in ("<", "<=") else _diff(a, c))
            return _fold(torch.minimum, links)
        if isinstance(f, ir.Not):
            g = self.margin(f.arg, scope)
            return lambda b: -g(b)
        if isinstance(f, ir.And):
            return self.soft_fold(True, [self.margin(a, scope) for a in f.args])
        if isinstance(f, ir.Or):
            return self.soft_fold(False, [self.margin(a, scope) for a in f.args])
        if isinstance(f, ir.Implies):
            lhs, rhs = self.margin(f.lhs, scope), self.margin(f.rhs, scope)
            return lambda b: torch.maximum(-lhs(b), rhs(b))
        if isinstance(f, ir.Iff):
            lhs, rhs = self.margin(f.lhs, scope), self.margin(f.rhs, scope)

            def iff(b: Batch) -> torch.Tensor:
                x, y = lhs(b), rhs(b)
                return torch.minimum(torch.maximum(-x, y), torch.maximum(x, -y))

            return iff
        if isinstance(f, ir.Quant):
            return self.quant_margin(f, scope)
        raise TypeError(f"cannot compile formula node {type(f).__name__}")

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

    def quant_margin(self, f: ir.Quant, scope: tuple[str, ...]) -> Fn:
        body = self.margin(f.body, scope + (f.var,))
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

    # -- exact truth ------------------------------------------------------------------------------------
    def truth(self, f: ir.Formula, scope: tuple[str, ...] = ()) -> Fn:  # noqa: C901 - one dispatch
        if isinstance(f, ir.BoolConst):
            t = torch.tensor(f.value)
            return lambda b: t
        if isinstance(f, ir.Compare):
            cmp = {"<=": torch.le, "<": torch.lt, ">=": torch.ge, ">": torch.gt}
            links = []
            for i, op in enumerate(f.ops):
                a, _ = self.expr(f.args[i], scope)
                c, _ = self.expr(f.args[i + 1], scope)
                links.append(_cmp(cmp[op], a, c))
            return _fold(torch.logical_and, links)
        if isinstance(f, ir.Not):
            g = self.truth(f.arg, scope)
            return lambda b: torch.logical_not(g(b))
        if isinstance(f, ir.And):
            return _fold(torch.logical_and, [self.truth(a, scope) for a in f.args])
        if isinstance(f, ir.Or):
            return _fold(torch.logical_or, [self.truth(a, scope) for a in f.args])
        if isinstance(f, ir.Implies):
            lhs, rhs = self.truth(f.lhs, scope), self.truth(f.rhs, scope)
            return lambda b: torch.logical_or(torch.logical_not(lhs(b)), rhs(b))
        if isinstance(f, ir.Iff):
            lhs, rhs = self.truth(f.lhs, scope), self.truth(f.rhs, scope)
            return lambda b: torch.eq(lhs(b), rhs(b))
        if isinstance(f, ir.Quant):
            body = self.truth(f.body, scope + (f.var,))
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
        raise TypeError(f"cannot compile formula node {type(f).__name__}")


def _diff(x: Fn, y: Fn) -> Fn:
    return lambda b: x(b) - y(b)


def _cmp(op: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x: Fn, y: Fn) -> Fn:
    return lambda b: op(x(b), y(b))


# ---------------------------------------------------------------------------------------------------------
# What a constraint reads, and which of those reads reach the margin by NaN propagation
# ---------------------------------------------------------------------------------------------------------


def unpropagated_reads(c: Constraint, spec: Spec) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """The (states, objects, sets) that ``c`` reads but whose NaN may not reach its margin.

    A read reaches the margin when some atom uses the whole value, or every component of it, outside
    ``^0`` and outside the body of a quantifier over a set that may be empty at runtime: every operation
    on the way to the margin (arithmetic, ``min``/``max``, norms, the connectives, and the quantifiers
    over their valid elements) propagates NaN. A set's own elements reach it whenever it is non-empty.
    """
    stack: list[tuple[str, bool]] = []  # enclosing quantifiers: (variable, its set may be empty)

    def guarded(after_var: str | None = None) -> bool:
        """Whether a quantifier that may range over an empty set encloses this point (inside the
        binding of ``after_var``, when given)."""
        start = 0
        if after_var is not None:
            start = max(i for i, (v, _) in enumerate(stack) if v == after_var) + 1
        return any(maybe_empty for _, maybe_empty in stack[start:])

    used: dict[str, set[int] | None] = {}  # name -> components used (None: the whole value)

    def note(name: str, comp: int | None) -> None:
        if comp is None or used.get(name, set()) is None:
            used[name] = None
        else:
            used.setdefault(name, set()).add(comp)  # type: ignore[union-attr]

    def walk_e(e: ir.Expr, partial: bool = False) -> None:
        """``partial``: under an index of a compound vector expression, which reads one component of
        each value below it (so no value below counts as read in full: each keeps its explicit check)."""
        if isinstance(e, ir.Pow) and e.exp == 0:
            return
        ref, comp = (e.base, e.index) if isinstance(e, ir.Index) else (e, None)
        if isinstance(ref, ir.StateRef | ir.ObjectRef | ir.VarRef):
            # a variable's own set being empty is harmless: then it has no elements to be NaN
            if not guarded(ref.name if isinstance(ref, ir.VarRef) else None):
                if partial:
                    used.setdefault(_ref_key(ref), set())
                else:
                    note(_ref_key(ref), comp)
            return
        below = partial or isinstance(e, ir.Index)
        for child in ir.children(e):
            walk_e(child, below)

    def walk_f(f: ir.Formula) -> None:
        if isinstance(f, ir.Compare):
            for a in f.args:
                walk_e(a)
        elif isinstance(f, ir.Not):
            walk_f(f.arg)
        elif isinstance(f, ir.And | ir.Or):
            for sub in f.args:
                walk_f(sub)
        elif isinstance(f, ir.Implies | ir.Iff):
            walk_f(f.lhs)
            walk_f(f.rhs)
        elif isinstance(f, ir.Quant):
            stack.append((f.var, not spec.object_set(f.set_name).count))
            walk_f(f.body)
            stack.pop()

    walk_f(c.formula)

    def full(key: str, size: int) -> bool:
        comps = used.get(key, set())
        return comps is None or len(comps) >= max(size, 1)

    states = tuple(s for s in c.states if not full("s:" + s, spec.state(s).size))
    objects = tuple(
        o.name for o in spec.objects if o.name in c.objects and not full("o:" + o.name, o.type.dim)
    )
    sets = tuple(s for s in c.sets if not full("v:" + s, spec.object_set(s).type.dim))
    return states, objects, sets


def _ref_key(e: ir.Expr) -> str:
    if isinstance(e, ir.StateRef):
        return "s:" + e.name
    if isinstance(e, ir.ObjectRef):
        return "o:" + e.name
    assert isinstance(e, ir.VarRef)
    return "v:" + e.set_name


def smooth_source(c: Constraint) -> ir.Formula:
    """The formula the smooth margin is computed on: the constraint's NNF."""
    return nnf(c.formula)
