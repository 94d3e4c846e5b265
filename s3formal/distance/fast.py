"""The fast path: a disjunct that is a box (the domain and coordinate bounds) cut by at most one more shape
(a halfspace, a 2-norm ball, or the outside of a 2-norm ball), solved exactly by a closed form, batched.

:func:`fast_disjunct` returns None when the disjunct is not of that form for every state of the batch (the
caller then uses the general machinery).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from s3formal.distance.atoms import Geom
from s3formal.distance.closed import project_ball_box, project_box, project_outside_box, project_slab_box

MAX_OUTSIDE_DIM = 4
"""The outside of a ball in up to this many coordinates (3^K face patterns)."""


@dataclass(frozen=True)
class Box:
    """Per state: bounds (B, n), whether each bound is strict, and whether a flat atom empties the set."""

    lo: torch.Tensor
    hi: torch.Tensor
    slo: torch.Tensor
    shi: torch.Tensor
    void: torch.Tensor

    @property
    def empty(self) -> torch.Tensor:
        strict_side = self.slo | self.shi
        return self.void | (self.lo > self.hi).any(-1) | ((self.lo == self.hi) & strict_side).any(-1)

    @property
    def strict(self) -> bool:
        return bool((self.slo | self.shi).any())


def coordinate(g: Geom) -> torch.Tensor | None:
    """For a halfspace: the (B,) coordinate it bounds when ``w`` has one nonzero entry in every state; -1
    where ``w = 0`` (a flat atom); None otherwise."""
    assert g.w is not None
    nz = g.w != 0
    count = nz.sum(-1)
    if not bool((count <= 1).all()):
        return None
    return torch.where(count == 1, nz.to(torch.int8).argmax(-1), -1)


def merge(lo: torch.Tensor, hi: torch.Tensor, bounds: list[tuple[Geom, torch.Tensor]]) -> Box:
    """The domain box (B, n) with coordinate-bound halfspaces (each with its coordinate per state)."""
    slo = torch.zeros_like(lo, dtype=torch.bool)
    shi = torch.zeros_like(hi, dtype=torch.bool)
    void = torch.zeros(lo.shape[0], dtype=torch.bool)
    rows = torch.arange(lo.shape[0])
    for g, j in bounds:
        assert g.w is not None and g.c is not None
        flat = j < 0
        if bool(flat.any()):
            void |= flat & ((g.c >= 0) if g.strict else (g.c > 0))
        jj = j.clamp(min=0)
        wj = g.w[rows, jj]
        safe = torch.where(flat, 1.0, wj)
        value = -g.c / safe
        upper = (wj > 0) & ~flat
        lower = (wj < 0) & ~flat
        for side, cur, flags, tighter in ((upper, hi, shi, torch.lt), (lower, lo, slo, torch.gt)):
            if not bool(side.any()):
                continue
            old = cur[rows, jj]
            new_tight = side & tighter(value, old)
            same = side & (value == old)
            cur[rows, jj] = torch.where(new_tight, value, old)
            flags[rows, jj] = torch.where(new_tight, g.strict, flags[rows, jj] | (same & g.strict))
    return Box(lo, hi, slo, shi, void)


def fast_disjunct(
    s: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, geoms: list[Geom | None]
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(distance, exact) of the disjunct with these atoms, or None when it is not a box cut by at most one
    closed-form shape."""
    if any(g is None for g in geoms):
        return None
    bounds: list[tuple[Geom, torch.Tensor]] = []
    other: list[Geom] = []
    for g in geoms:
        assert g is not None
        j = coordinate(g) if g.kind == "halfspace" else None
        if j is not None:
            bounds.append((g, j))
        else:
            other.append(g)
    if len(other) > 1:
        return None
    n = s.shape[0]
    box = merge(lo.expand(n, -1).clone(), hi.expand(n, -1).clone(), bounds)
    empty = box.empty
    exact = torch.ones(n, dtype=torch.bool)
    if not other:
        d, _ = project_box(s, box.lo, box.hi)
        return torch.where(empty, math.inf, d), exact
    if box.strict:
        return None  # an open box side with another shape: the general machinery decides emptiness
    g = other[0]
    if g.kind == "halfspace":
        assert g.w is not None and g.c is not None
        neg = torch.full_like(g.c, -math.inf)
        d, _, void = project_slab_box(s, g.w, neg, -g.c, box.lo, box.hi, (False, g.strict))
    elif g.p != 2.0:
        return None
    elif g.kind == "ball":
        assert g.idx is not None and g.off is not None and g.bound is not None
        d, _, void = project_ball_box(s, g.idx, -g.off, g.bound, box.lo, box.hi, g.strict)
    else:
        assert g.idx is not None and g.off is not None and g.bound is not None
        if g.idx.shape[-1] > MAX_OUTSIDE_DIM:
            return None
        d, _, void, exact = project_outside_box(s, g.idx, -g.off, g.bound, box.lo, box.hi, g.strict)
    return torch.where(empty | void, math.inf, d), exact | empty
