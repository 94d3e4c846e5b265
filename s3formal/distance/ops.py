"""Batched primitives that are fast on the CPU for the shapes the distance engine has (many states, a few
coordinates each).

On a (B, n) tensor with small ``n``, torch's reductions over the last dimension (``sum(-1)``,
``vector_norm(dim=-1)``, ``all(-1)``) and its reductions of bool tensors to one value (``any()``,
``all()``) cost 5 to 50 times an elementwise operation; a matrix-vector product and a reduction of the
same bytes read as ``uint8`` do not. The results are the same (the sums have the same terms; a bool is
stored as 0 or 1).
"""

from __future__ import annotations

import math

import torch


def any_true(b: torch.Tensor) -> bool:
    """``bool(b.any())`` for a bool tensor."""
    return b.numel() > 0 and bool(b.view(torch.uint8).max())


def all_true(b: torch.Tensor) -> bool:
    """``bool(b.all())`` for a bool tensor."""
    return b.numel() == 0 or bool(b.view(torch.uint8).min())


def count_true(b: torch.Tensor) -> int:
    """``int(b.sum())`` for a bool tensor."""
    return int(torch.count_nonzero(b))


def all_finite(x: torch.Tensor) -> bool:
    """Whether every entry of ``x`` is finite: a finite sum says so (a NaN or an infinity makes the sum
    NaN or infinite); otherwise (or when the sum overflows) each entry is tested."""
    if x.numel() == 0:
        return True
    if x.is_contiguous() and math.isfinite(float(x.sum())):
        return True
    return all_true(torch.isfinite(x))


def row_sum(x: torch.Tensor) -> torch.Tensor:
    """``x.sum(-1)`` for a (B, n) tensor, as a matrix-vector product."""
    if x.shape[-1] == 1:
        return x[..., 0]
    return torch.mv(x, torch.ones(x.shape[-1], dtype=x.dtype))


def row_dot(s: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``(s * w).sum(-1)`` for ``s`` (B, n) and ``w`` (B, n) or (1, n)."""
    if w.shape[0] == 1 and s.ndim == 2:
        return torch.mv(s, w[0])
    return row_sum(s * w)


def row_norm(x: torch.Tensor) -> torch.Tensor:
    """``torch.linalg.vector_norm(x, dim=-1)`` (the 2-norm of each row) of a (B, n) tensor."""
    if x.ndim != 2:
        return torch.linalg.vector_norm(x, dim=-1)
    if x.shape[-1] == 1:
        return x[:, 0].abs()
    return torch.sqrt(row_sum(x * x))
