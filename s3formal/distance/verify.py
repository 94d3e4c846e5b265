"""Verification of candidate points: does a point satisfy the formula (so that its distance bounds ``dist``)?

The test is the exact truth of the formula (and the domain, exactly): no tolerance, since a tolerance
accepts points of sets that are empty (``x > x * y and x * y >= x``, or bounds 1e-13 apart). A candidate
on a boundary (a projection lands there up to rounding, and a point on the boundary of a strict set is not
in it) is therefore also tried :func:`nudged` a little further from the state, which is inside the set
whenever the set reaches that boundary point from the far side.
"""

from __future__ import annotations

import torch

from s3formal.eval.compiler import Fn, FormulaCompiler
from s3formal.lang import ir
from s3formal.lang.nnf import nnf

VERIFY_TOL = 1e-12
"""The tolerance of the box test of one convex atom's own nearest point (not of candidate points)."""
NUDGE = 2e-11


def exact_truth(f: ir.Formula, dtype: torch.dtype) -> Fn:
    """The exact truth of ``f`` (batched): the verification of candidate points."""
    return FormulaCompiler(dtype).truth(f)


def has_strict(f: ir.Formula) -> bool:
    """Whether the NNF of ``f`` has a strict comparison."""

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
    """``x`` moved by ``scale (1 + ||x - s|| + max |x_i|)`` further along the direction from ``s`` to
    ``x``."""
    step = x - s
    n = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
    unit = torch.where(n > 0, step / torch.where(n > 0, n, 1.0), 0.0)
    return x + scale * (1 + n + x.abs().amax(-1, keepdim=True)) * unit
