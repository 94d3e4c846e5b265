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


def _expand_box(box: Box, n: int) -> Box:
    lo, hi, slo, shi = (x.expand(n, -1) for x in (box.lo, box.hi, box.slo, box.shi))
    return Box(lo, hi, slo, shi, box.void.expand(n))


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
    """The domain box (1 or B, n) with coordinate-bound halfspaces (each with its coordinate per state)."""
    slo = torch.zeros_like(lo, dtype=torch.bool)
    shi = torch.zeros_like(hi, dtype=torch.bool)
    void = torch.zeros(lo.shape[0], dtype=torch.bool)
    cols = torch.arange(lo.shape[-1])
    for g, j in bounds:
        assert g.w is not None and g.c is not None
        flat = j < 0
        if bool(flat.any()):
            void = void | (flat & ((g.c >= 0) if g.strict else (g.c > 0)))
        onehot = (cols == j.unsqueeze(-1)) & ~flat.unsqueeze(-1)  # (B, n)
        wj = (g.w * onehot).sum(-1, keepdim=True)
        value = -g.c.unsqueeze(-1) / torch.where(wj == 0, 1.0, wj)
        upper, lower = onehot & (wj > 0), onehot & (wj < 0)
        tight_hi, same_hi = upper & (value < hi), upper & (value == hi)
        tight_lo, same_lo = lower & (value > lo), lower & (value == lo)
        hi = torch.where(tight_hi, value, hi)
        lo = torch.where(tight_lo, value, lo)
        if g.strict:
            shi = shi | tight_hi | same_hi
            slo = slo | tight_lo | same_lo
        else:
            shi = shi & ~tight_hi
            slo = slo & ~tight_lo
    return Box(lo, hi, slo, shi, void)


def _batch_of_one(g: Geom) -> bool:
    """Whether every number of ``g`` has a batch of 1 (a static atom: the same for every state)."""
    return all(t is None or t.shape[0] == 1 for t in (g.w, g.c, g.idx, g.off, g.bound))


@dataclass(frozen=True)
class _Split:
    """A disjunct's atoms split into the box (the domain and the coordinate bounds) and the rest."""

    box: Box
    other: list[Geom]
    bounds_used: bool
    free: bool
    """No box at all (no domain bound, no coordinate bound, nothing strict): the other shape alone."""
    empty: torch.Tensor


def _split(lo: torch.Tensor, hi: torch.Tensor, geoms: list[Geom]) -> _Split | None:
    bounds: list[tuple[Geom, torch.Tensor]] = []
    other: list[Geom] = []
    for g in geoms:
        j = coordinate(g) if g.kind == "halfspace" else None
        if j is not None:
            bounds.append((g, j))
        else:
            other.append(g)
    if len(other) > 1:
        return None
    box = merge(lo.unsqueeze(0), hi.unsqueeze(0), bounds)
    free_box = bool(torch.isinf(lo).all() and torch.isinf(hi).all())
    free = bool(other) and not bounds and free_box and not box.strict
    return _Split(box, other, bool(bounds), free, box.empty)


def fast_disjunct(
    s: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    geoms: list[Geom | None],
    cache: dict[str, _Split | None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(distance, exact) of the disjunct with these atoms, or None when it is not a box cut by at most one
    closed-form shape. Geoms may have a batch of 1 (static atoms); with ``cache``, the split of a
    disjunct of static atoms (its box merged) is made once."""
    if any(g is None for g in geoms):
        return None
    n = s.shape[0]
    atoms = [g for g in geoms if g is not None]
    static = cache is not None and all(_batch_of_one(g) for g in atoms)
    if static and cache is not None and "split" in cache:
        split = cache["split"]
    else:
        split = _split(lo, hi, atoms)
        if static and cache is not None:
            cache["split"] = split
    if split is None:
        return None
    if split.free:  # no box at all: the shape's own closed form (its strict emptiness included), broadcast
        return split.other[0].distance(s), torch.ones(n, dtype=torch.bool)
    box, other = split.box, split.other
    if not other:
        d, _ = project_box(s, box.lo, box.hi)
        empty = split.empty
        if empty.shape[0] == 1:
            return (torch.full_like(d, math.inf) if bool(empty[0]) else d), torch.ones(n, dtype=torch.bool)
        return torch.where(empty, math.inf, d), torch.ones(n, dtype=torch.bool)
    n_other = other[0].bound.shape[0] if other[0].bound is not None else other[0].c.shape[0]  # type: ignore[union-attr]
    if n_other != n:
        from s3formal.distance.plan import expand_geoms

        other = [g for g in expand_geoms(list(other), n) if g is not None]
    if box.lo.shape[0] != n:
        box = _expand_box(box, n)
    empty = box.empty
    exact = torch.ones(n, dtype=torch.bool)
    if box.strict:
        return None  # an open box side with another shape: the general machinery decides emptiness
    g = other[0]
    if g.kind == "halfspace":
        assert g.w is not None and g.c is not None
        neg = torch.full_like(g.c, -math.inf)
        d, _, void = project_slab_box(s, g.w, neg, -g.c, box.lo, box.hi, (False, g.strict))
    elif g.p != 2.0 or g.kind == "cone":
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
