"""Batches for the distance engine: sub-batches of rows, copies, states replaced by candidate points."""

from __future__ import annotations

import numpy as np
import torch

from s3formal.distance.atoms import Geom, Projection
from s3formal.distance.convex import ConvexDisjunct
from s3formal.eval.inputs import Batch, SetValue
from s3formal.lang.resolve import Spec


def with_state(b: Batch, cols: list[int], x: torch.Tensor) -> Batch:
    obs = b.obs.clone()
    obs[:, cols] = x
    return Batch(obs, b.objects, b.sets)


def tile(b: Batch, k: int) -> Batch:
    """``k`` copies of ``b`` one after another (row c*B + i is a copy of row i)."""
    if k == 1:
        return b

    def rep(t: torch.Tensor) -> torch.Tensor:
        return t if t.shape[0] == 1 else t.repeat((k,) + (1,) * (t.ndim - 1))

    sets = {name: SetValue(rep(sv.values), rep(sv.mask), sv.full, sv.empty) for name, sv in b.sets.items()}
    return Batch(b.obs.repeat(k, 1), {n: rep(v) for n, v in b.objects.items()}, sets)


def repeat(b: Batch, k: int) -> Batch:
    """Each row of ``b`` repeated ``k`` times (row i*k + j is a copy of row i)."""

    def rep(t: torch.Tensor) -> torch.Tensor:
        return t if t.shape[0] == 1 else t.repeat_interleave(k, dim=0)

    sets = {name: SetValue(rep(sv.values), rep(sv.mask), sv.full, sv.empty) for name, sv in b.sets.items()}
    return Batch(b.obs.repeat_interleave(k, dim=0), {n: rep(v) for n, v in b.objects.items()}, sets)


def set_sizes(spec: Spec, b: Batch) -> list[torch.Tensor]:
    return [torch.broadcast_to(b.sets[s.name].mask.sum(-1), (b.size,)) for s in spec.sets]


def rows_of(b: Batch, rows: torch.Tensor, spec: Spec, sizes: tuple[int, ...] | None) -> Batch:
    """The sub-batch of ``rows``, with each set's valid elements moved to its first slots (``sizes``: the
    common set sizes of these rows; ``None`` keeps the sets as they are)."""

    if sizes is None and len(rows) == b.size and bool((rows == torch.arange(b.size)).all()):
        return b

    def pick(t: torch.Tensor) -> torch.Tensor:
        return t if t.shape[0] == 1 else t[rows]

    objects = {k: pick(v) for k, v in b.objects.items()}
    if sizes is None:
        kept = {k: SetValue(pick(v.values), pick(v.mask), v.full, v.empty) for k, v in b.sets.items()}
        return Batch(b.obs[rows], objects, kept)
    sets = {}
    for st, n in zip(spec.sets, sizes, strict=True):
        sv = b.sets[st.name]
        values, mask = pick(sv.values), pick(sv.mask)
        order = torch.argsort((~mask).to(torch.int8), dim=1, stable=True)
        gather = order.unsqueeze(-1).expand_as(values) if values.ndim == 3 else order
        values = torch.gather(values, 1, gather)[:, : max(n, 1)]
        sets[st.name] = SetValue(values, torch.arange(max(n, 1)).unsqueeze(0) < n, n > 0, n == 0)
    return Batch(b.obs[rows], objects, sets)


def layout_values(convex: ConvexDisjunct, b: Batch) -> dict[tuple[str, int], np.ndarray]:
    out: dict[tuple[str, int], np.ndarray] = {}
    for name, idx in convex.param_keys:
        t = b.objects[name] if idx < 0 else b.sets[name].values[:, idx]
        t = torch.broadcast_to(t, (b.size,) + tuple(t.shape[1:]))
        out[(name, idx)] = t.detach().numpy().astype(np.float64)
    return out


def project_all(geoms: list[Geom], s: torch.Tensor) -> list[Projection]:
    """Each atom's projection of ``s`` (B, n) (every geom with a batch of B), the atoms of one kind, order,
    strictness and size in one batched call (a torch call's fixed cost dominates for small batches)."""
    out: list[Projection | None] = [None] * len(geoms)
    groups: dict[tuple[object, ...], list[int]] = {}
    for i, g in enumerate(geoms):
        size = None if g.idx is None else g.idx.shape[-1]
        groups.setdefault((g.kind, g.p, g.strict, size), []).append(i)
    n = s.shape[0]
    for members in groups.values():
        if len(members) == 1:
            out[members[0]] = geoms[members[0]].project(s)
            continue
        mine = [geoms[i] for i in members]

        def cat(field: str, mine: list[Geom] = mine) -> torch.Tensor | None:
            parts = [getattr(g, field) for g in mine]
            return None if parts[0] is None else torch.cat(parts)

        g0 = mine[0]
        merged = Geom(g0.kind, cat("w"), cat("c"), cat("idx"), cat("off"), cat("bound"), g0.p, g0.strict)
        proj = merged.project(s.repeat(len(mine), 1))
        for j, i in enumerate(members):
            out[i] = Projection(proj.dist[j * n : (j + 1) * n], proj.point[j * n : (j + 1) * n])
    return [p for p in out if p is not None]
