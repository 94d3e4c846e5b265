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

import numpy as np
import torch

__all__ = ["MinNorm", "min_norm_point"]


class MinNorm(NamedTuple):
    d: torch.Tensor  # (K, A): the nearest feasible point (0 where nothing is feasible)
    found: torch.Tensor  # (K,) bool: a feasible point was found


def min_norm_point(g: torch.Tensor, e: torch.Tensor, tol: float = 1e-9) -> MinNorm:
    """``argmin ||d|| s.t. g d >= e`` per problem; ``g`` is ``(K, R, A)``, ``e`` is ``(K, R)``. The row sets
    of one size are solved in one batch; ties keep the first candidate (the empty set, then the sets in
    ``itertools.combinations`` order). Computed with numpy in float64 (the layer solves a few small problems
    on most steps, where torch's cost per operation was most of the time); torch tensors in and out."""
    g_np = g.detach().to(torch.float64).numpy()
    e_np = e.detach().to(torch.float64).numpy()
    k, r, a = g_np.shape
    norm = np.sqrt(np.square(g_np).sum(-1))
    live = norm > 0
    scale = np.where(live, norm, 1.0)
    gs, es = g_np / scale[..., None], e_np / scale  # unit rows: a violation is a distance
    cands = [np.zeros((k, 1, a))]  # (K, M, A), the empty set first: d = 0
    norms = [np.where((es <= tol).all(1), 0.0, np.inf)[:, None]]
    for size in range(1, min(a, r) + 1):
        sets = _row_sets(r, size)  # (S, size)
        m = sets.shape[0]
        d, valid = _equality_point(gs[:, sets].reshape(k * m, size, a), es[:, sets].reshape(k * m, size))
        d, valid = d.reshape(k, m, a), valid.reshape(k, m)
        ok = valid & ((d @ gs.transpose(0, 2, 1)) >= es[:, None, :] - tol).all(-1)  # (K, S)
        cands.append(d)
        norms.append(np.where(ok, np.sqrt(np.square(d).sum(-1)), np.inf))
    n = np.concatenate(norms, 1)
    best = n.argmin(1)  # the first of the least norms
    pick = np.arange(k)
    found = np.isfinite(n[pick, best])
    d = np.where(found[:, None], np.concatenate(cands, 1)[pick, best], 0.0)
    return MinNorm(torch.from_numpy(d), torch.from_numpy(found))


@functools.cache
def _row_sets(rows: int, size: int) -> np.ndarray:
    """``(S, size)``: every set of ``size`` of the ``rows`` rows, in ``itertools.combinations`` order (one
    array per shape, built once: the layer solves these problems on most steps)."""
    out = np.array(list(itertools.combinations(range(rows), size)), dtype=np.int64)
    out.setflags(write=False)
    return out


def _equality_point(g: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-norm ``d`` with ``g d = e`` for unit rows ``g`` (``(K, s, A)``), and where it is
    defined. One row: ``e g``. Two: the 2 x 2 inverse of the Gram matrix ``[[1, c], [c, 1]]``; (nearly)
    parallel rows add no candidate beyond their single rows, so they are marked undefined. More: the
    pseudo-inverse."""
    s = g.shape[1]
    if s == 1:
        return e * g[:, 0], np.ones(g.shape[0], dtype=bool)
    if s == 2:
        c = (g[:, 0] * g[:, 1]).sum(-1)
        det = 1.0 - c * c
        valid = det > 1e-12
        inv = 1.0 / np.where(valid, det, 1.0)
        lam0 = (e[:, 0] - c * e[:, 1]) * inv
        lam1 = (e[:, 1] - c * e[:, 0]) * inv
        return lam0[:, None] * g[:, 0] + lam1[:, None] * g[:, 1], valid
    lam = np.linalg.pinv(g @ g.transpose(0, 2, 1)) @ e[..., None]
    return (g.transpose(0, 2, 1) @ lam)[..., 0], np.ones(g.shape[0], dtype=bool)
