"""The safety layer's projection QP, solved exactly by enumerating active sets (safety_layer.py).

For ``K`` problems at once, with ``A`` variables and ``R`` linear inequalities each::

    d* = argmin_d 1/2 ||d||^2   s.t.   G d >= e

is the point of the polyhedron ``{d : G d >= e}`` nearest the origin. Its active rows ``S`` determine it:
``d*`` lies in the span of ``G_S`` (stationarity, ``d* = G_S^T lambda``) and satisfies ``G_S d = e_S``, so it
is the minimum-norm solution ``d_S = G_S^T (G_S G_S^T)^+ e_S`` of those equations. The solver therefore
forms ``d_S`` for the empty set and every set of at most ``min(A, R)`` rows (at most ``2^R`` candidates: the
layer passes few rows, one per constraint of the spec) and returns the feasible candidate of smallest
norm. ``d*`` is one of the candidates and no feasible point is shorter, so the answer is exact (up to
``tol``, in the units of the unit-scaled rows). With one row this is Dalal et al.'s closed form
``d = max(0, e / ||g||^2) g``. ``found`` is False where no candidate is feasible, which for at most ``A``
active rows means the rows have no common solution.

Rows to be ignored are zero rows with ``e <= 0`` (they hold at every ``d``).
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import torch

__all__ = ["MinNorm", "min_norm_point"]


class MinNorm(NamedTuple):
    d: torch.Tensor  # (K, A): the nearest feasible point (0 where nothing is feasible)
    found: torch.Tensor  # (K,) bool: a feasible point was found


def min_norm_point(g: torch.Tensor, e: torch.Tensor, tol: float = 1e-9) -> MinNorm:
    """``argmin ||d|| s.t. g d >= e`` per problem; ``g`` is ``(K, R, A)``, ``e`` is ``(K, R)``. The row sets
    of one size are solved in one batch; ties keep the first candidate (the empty set, then the sets in
    ``itertools.combinations`` order)."""
    g, e = g.detach().to(torch.float64), e.detach().to(torch.float64)
    k, r, a = g.shape
    norm = g.norm(dim=-1)
    live = norm > 0
    scale = torch.where(live, norm, torch.ones_like(norm))
    gs, es = g / scale.unsqueeze(-1), e / scale  # unit rows: a violation is a distance
    cands = [torch.zeros(k, 1, a, dtype=torch.float64)]  # (K, M, A), the empty set first: d = 0
    norms = [torch.where((es <= tol).all(1), 0.0, torch.inf).to(torch.float64).unsqueeze(1)]
    for size in range(1, min(a, r) + 1):
        sets = _row_sets(r, size)  # (S, size)
        m = sets.shape[0]
        d, valid = _equality_point(
            gs[:, sets].reshape(k * m, size, a), es[:, sets].reshape(k * m, size)
        )
        d, valid = d.reshape(k, m, a), valid.reshape(k, m)
        ok = valid & ((d @ gs.transpose(1, 2)) >= es.unsqueeze(1) - tol).all(-1)  # (K, S)
        cands.append(d)
        norms.append(torch.where(ok, d.norm(dim=-1), torch.inf))
    n = torch.cat(norms, 1)
    best = n.argmin(1)  # the first of the least norms
    pick = torch.arange(k)
    found = torch.isfinite(n[pick, best])
    d = torch.where(found.unsqueeze(-1), torch.cat(cands, 1)[pick, best], 0.0)
    return MinNorm(d, found)


@functools.cache
def _row_sets(rows: int, size: int) -> torch.Tensor:
    """``(S, size)``: every set of ``size`` of the ``rows`` rows, in ``itertools.combinations`` order (one
    tensor per shape, built once: the layer solves these problems on most steps)."""
    return torch.tensor(list(itertools.combinations(range(rows), size)))


def _equality_point(g: torch.Tensor, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The minimum-norm ``d`` with ``g d = e`` for unit rows ``g`` (``(K, s, A)``), and where it is
    defined. One row: ``e g``. Two: the 2 x 2 inverse of the Gram matrix ``[[1, c], [c, 1]]``; (nearly)
    parallel rows add no candidate beyond their single rows, so they are marked undefined. More: the
    pseudo-inverse."""
    s = g.shape[1]
    if s == 1:
        return e * g[:, 0], torch.ones(g.shape[0], dtype=torch.bool)
    if s == 2:
        c = (g[:, 0] * g[:, 1]).sum(-1)
        det = 1.0 - c * c
        valid = det > 1e-12
        inv = 1.0 / torch.where(valid, det, 1.0)
        lam0 = (e[:, 0] - c * e[:, 1]) * inv
        lam1 = (e[:, 1] - c * e[:, 0]) * inv
        return lam0.unsqueeze(-1) * g[:, 0] + lam1.unsqueeze(-1) * g[:, 1], valid
    lam = torch.linalg.pinv(g @ g.transpose(1, 2)) @ e.unsqueeze(-1)
    return (g.transpose(1, 2) @ lam).squeeze(-1), torch.ones(g.shape[0], dtype=torch.bool)
