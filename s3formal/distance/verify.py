"""Verification of candidate points: does a point satisfy the formula (so that its distance bounds ``dist``)?

The test is the exact truth of the formula in NNF, except that a non-strict comparison ``a <= b`` also
accepts ``b - a >= -VERIFY_TOL (1 + |a| + |b|)`` (a projection lands on a boundary up to rounding). A
strict comparison ``a < b`` is tested exactly: a point on the boundary of a strict set is not in it, and
may not even be in its closure (``x > 1`` with ``x in [-1, 1]``). Candidates on such boundaries are
therefore also tried :func:`nudged` a little further from the state, which is inside the set whenever the
set reaches that boundary point from the far side.
"""

from __future__ import annotations

import torch

from s3formal.eval.compiler import Fn, FormulaCompiler
from s3formal.lang import ir
from s3formal.lang.nnf import nnf

VERIFY_TOL = 1e-12
NUDGE = 2e-11


class _TolerantCompiler(FormulaCompiler):
    def truth(self, f: ir.Formula, scope: tuple[str, ...] = ()) -> Fn:
        if not isinstance(f, ir.Compare):
            return super().truth(f, scope)
        links = []
        for i, op in enumerate(f.ops):
            a, _ = self.expr(f.args[i], scope)
            c, _ = self.expr(f.args[i + 1], scope)
            lo, hi = (a, c) if op in ("<", "<=") else (c, a)
            links.append(_link(lo, hi, op in ("<", ">")))
        out = links[0]
        for extra in links[1:]:
            out = _and(out, extra)
        return out


def _link(lo: Fn, hi: Fn, strict: bool) -> Fn:
    if strict:
        return lambda b: torch.lt(lo(b), hi(b))

    def tolerant(b: object) -> torch.Tensor:
        x, y = lo(b), hi(b)  # type: ignore[arg-type]
        return (y - x) >= -VERIFY_TOL * (1 + x.abs() + y.abs())

    return tolerant  # type: ignore[return-value]


def _and(f: Fn, g: Fn) -> Fn:
    return lambda b: torch.logical_and(f(b), g(b))


def tolerant_truth(f: ir.Formula, dtype: torch.dtype) -> Fn:
    """The truth of ``f`` with non-strict comparisons tolerant to rounding (see the module)."""
    return _TolerantCompiler(dtype).truth(nnf(f))


def has_strict(f: ir.Formula) -> bool:
    """Whether the NNF of ``f`` has a strict comparison (then candidates are also tried nudged)."""

    def go(g: ir.Formula) -> bool:
        if isinstance(g, ir.Compare):
            return any(op in ("<", ">") for op in g.ops)
        if isinstance(g, ir.And | ir.Or):
            return any(go(a) for a in g.args)
        if isinstance(g, ir.Quant):
            return go(g.body)
        return False

    return go(nnf(f))


def nudged(s: torch.Tensor, x: torch.Tensor, scale: float = NUDGE) -> torch.Tensor:
    """``x`` moved by ``scale (1 + ||x - s||)`` further along the direction from ``s`` to ``x``."""
    step = x - s
    n = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
    unit = torch.where(n > 0, step / torch.where(n > 0, n, 1.0), 0.0)
    return x + scale * (1 + n + x.abs().amax(-1, keepdim=True)) * unit
