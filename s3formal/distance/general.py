"""The general machinery for one disjunct, batched: lower bounds from its atoms and the box, the exact
optimum of a convex disjunct (closed form or cvxpy), and verified candidate points (projections, boundary
points, alternating projections, local search) for the rest.

A candidate counts only when it satisfies the whole formula (:mod:`s3formal.distance.verify`: strict
comparisons exactly), so every upper bound is the distance to a satisfying point.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from s3formal.distance.atoms import Geom, Projection, circle_intersections, outside_directions
from s3formal.distance.batching import layout_values, project_all, repeat, rows_of, tile, with_state
from s3formal.distance.plan import DisjunctPlan, Target
from s3formal.distance.verify import VERIFY_TOL, nudged
from s3formal.errors import SolverError
from s3formal.eval.inputs import Batch
from s3formal.lang.resolve import Spec

ALTERNATING_ROUNDS = 8
SEARCH_SAMPLES = 512
REFINE_ROUNDS = 20
SOLVER_TOL = 1e-8
"""A cvxpy optimum is trusted (exact) when it satisfies its atoms to this relative margin."""
VERIFY_ROWS = 65536
"""How many (candidate, state) rows one verification call may hold."""


class Stages:
    """The stages of one disjunct's bounds (see the module)."""

    def __init__(self, spec: Spec, dtype: torch.dtype) -> None:
        self.spec = spec
        self.dtype = dtype
        self.warnings: list[str] = []

    def bounds(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, geoms: list[Geom | None]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(UB, LB) of one disjunct for every state of the group, in stages: the atoms' own projections
        (enough for most states: their UB meets their LB), then boundary points and alternating
        projections, then a local search, each stage only for the states still uncertain."""
        have = [g for g in geoms if g is not None]
        projected = iter(project_all(have, s))
        atom_proj = [next(projected) if g is not None else None for g in geoms]
        box = self._box_projection(t, s)
        known = [p for p in atom_proj if p is not None] + [box]
        lb = torch.stack([p.dist for p in known]).amax(0)
        if plan.convex is not None:
            try:
                ub_c, lb_c, solid = self._convex(plan, t, b, s, atom_proj)
            except SolverError as err:  # reported, and the rows get the verified bounds below instead
                self.warnings.append(f"{err}; reporting a verified upper bound instead")
            else:
                if bool(solid.all()):
                    return ub_c, lb_c
                # the solver's point misses the set (a degenerate cone, say): those rows get the stages
                ub, lb = self._stages(plan, t, b, s, geoms, atom_proj, known, lb)
                return torch.where(solid, ub_c, ub), torch.where(solid, lb_c, lb)
        return self._stages(plan, t, b, s, geoms, atom_proj, known, lb)

    def _stages(
        self,
        plan: DisjunctPlan,
        t: Target,
        b: Batch,
        s: torch.Tensor,
        geoms: list[Geom | None],
        atom_proj: list[Projection | None],
        known: list[Projection],
        lb: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if len(geoms) == 1 and atom_proj[0] is not None:
            # one atom: its own nearest point is the answer wherever that point lies in the domain
            inside = self._lands(plan, t, b, s, atom_proj[0].point)
            ub = torch.where(inside, atom_proj[0].dist, math.inf)
            if bool(inside.all()):
                return ub, ub
            ub = torch.minimum(ub, self._verified(plan, t, b, s, [p.point for p in known]))
        else:
            ub = self._verified(plan, t, b, s, [p.point for p in known])
        rest = (ub > lb + 1e-9 * (1 + lb.abs())).nonzero().flatten()
        if len(rest):
            sub, s2 = rows_of(b, rest, self.spec, None), s[rest]
            g2 = [g.take(rest) if g is not None else None for g in geoms]
            cands = self._boundary_candidates(plan, g2, s2, ub[rest]) + self._alternating(g2, t, s2)
            ub[rest] = torch.minimum(ub[rest], self._verified(plan, t, sub, s2, cands))
        rest = (ub > lb + 1e-9 * (1 + lb.abs())).nonzero().flatten()
        part = plan.convex_part if len(rest) else None
        if part is not None and len(rest):
            # the convex atoms alone: their distance is a lower bound, and where their nearest point
            # satisfies the other atoms too, it is the answer
            sub, s2 = rows_of(b, rest, self.spec, None), s[rest]
            layout = layout_values(part, sub)
            try:
                solved = (
                    part.solve_certified(s2.detach().numpy().astype(np.float64), layout)
                    if all(np.isfinite(v).all() for v in layout.values())
                    else None
                )
            except SolverError as err:  # reported; these rows keep the other stages' bounds
                self.warnings.append(f"{err}; reporting a verified upper bound instead")
                solved = None
            if solved is not None:
                d_np, x_np, tight = solved
                d_c = torch.as_tensor(d_np, dtype=self.dtype)
                x_c = torch.as_tensor(x_np, dtype=self.dtype)
                ok = self._feasible(plan, t, sub, x_c)
                x_safe = torch.where(torch.isnan(x_c), s2, x_c)
                m = torch.broadcast_to(part_margin(plan, sub, t, x_safe), (len(rest),))
                accurate = (m >= -SOLVER_TOL * (1 + x_safe.abs().amax(-1))) | torch.isinf(d_c)
                accurate &= torch.as_tensor(tight)
                lb[rest] = torch.where(accurate, torch.maximum(lb[rest], d_c), lb[rest])
                ub[rest] = torch.where(ok, torch.minimum(ub[rest], d_c), ub[rest])
        general = any(g is None for g in geoms)
        rest = ((ub > lb + 1e-9 * (1 + lb.abs())) & (general | ~torch.isfinite(ub))).nonzero().flatten()
        if len(rest):
            sub = rows_of(b, rest, self.spec, None)
            ub[rest] = torch.minimum(ub[rest], self._search(plan, t, sub, s[rest], ub[rest]))
        return ub, lb

    def _convex(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, atom_proj: list[Projection | None]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A convex disjunct: exact, by the closed form where it applies, else by cvxpy; the third tensor
        says where the solver's point satisfies the disjunct to ``SOLVER_TOL`` (else the rows need the
        other stages)."""
        assert plan.convex is not None
        ub = torch.full((b.size,), math.inf, dtype=self.dtype)
        if plan.recognised_convex and len(atom_proj) == 1 and atom_proj[0] is not None:
            # the projection onto the atom's set (a superset of the disjunct's) is the projection onto
            # the disjunct when it lands in the domain
            inside = self._lands(plan, t, b, s, atom_proj[0].point)
            ub = torch.where(inside, atom_proj[0].dist, math.inf)
        rest = (~torch.isfinite(ub)).nonzero().flatten()
        lb = ub.clone()
        solid = torch.ones(b.size, dtype=torch.bool)
        if len(rest):
            sub = rows_of(b, rest, self.spec, None)
            layout = layout_values(plan.convex, sub)
            finite = np.ones(len(rest), dtype=bool)
            for v in layout.values():
                finite &= np.isfinite(v.reshape(len(rest), -1)).all(-1)
            s_np = s[rest].detach().numpy().astype(np.float64)
            solved = np.full(len(rest), math.inf)
            points = np.full(s_np.shape, math.nan)
            certified = np.zeros(len(rest), dtype=bool)
            if finite.any():  # a solver cannot take infinite data: those rows keep the bound inf
                finite_layout = {k: v[finite] for k, v in layout.items()}
                solved[finite], points[finite], tight = plan.convex.solve_certified(
                    s_np[finite], finite_layout
                )
                certified[finite] = tight
            d = torch.as_tensor(solved, dtype=self.dtype)
            ub[rest] = d
            x_all = torch.as_tensor(points, dtype=self.dtype)
            x_safe = torch.where(torch.isnan(x_all), s[rest], x_all)
            m = torch.broadcast_to(plan.margin_fn(with_state(sub, t.cols, x_safe)), (len(rest),))
            accurate = (m >= -SOLVER_TOL * (1 + x_safe.abs().amax(-1))) | torch.isinf(d)
            solid[rest] = accurate & torch.as_tensor(finite & certified)
            if plan.strict:
                # the closed set's optimum is the strict set's infimum when the strict set is not empty
                # (convexity): a point near the optimum, further from the state, must satisfy it
                x = torch.as_tensor(points, dtype=self.dtype)
                there = self._feasible(
                    plan, t, sub, nudged(s[rest], torch.where(torch.isnan(x), s[rest], x), 1e-6), own=True
                )
                ub[rest] = torch.where(there, d, math.inf)
            lb[rest] = torch.where(torch.as_tensor(finite), d, 0.0)
        return ub, lb, solid

    def _search(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, ub: torch.Tensor
    ) -> torch.Tensor:
        """For atoms without a closed form: Newton steps onto the disjunct's margin from the state and
        random points around it (a fixed seed: evaluation stays pure); the best feasible point is then
        refined (pulled toward the state, feasibility restored by Newton steps). All verified."""
        lo, hi = t.box(self.dtype)
        cands = self._newton(plan, t, b, s, s.clone(), 12)
        best, where = self._best(plan, t, b, s, cands) if cands else (ub, torch.full_like(s, math.nan))
        gen = torch.Generator().manual_seed(0)
        n, k = s.shape[1], SEARCH_SAMPLES
        radius = torch.where(torch.isfinite(best), best, 4.0 * (1 + s.abs().amax(-1)))
        u = torch.randn(k, n, generator=gen, dtype=self.dtype)
        u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True).clamp(min=1e-12)
        r = torch.rand(k, 1, generator=gen, dtype=self.dtype) ** (1.0 / max(n, 1))
        pts = s.unsqueeze(1) + radius.view(-1, 1, 1) * (r * u).unsqueeze(0)  # (B, k, n)
        pts = torch.maximum(torch.minimum(pts, hi), lo)
        flat = pts.reshape(-1, n)
        ok = self._feasible(plan, t, repeat(b, k), flat).reshape(-1, k)
        d = torch.where(ok, torch.linalg.vector_norm(pts - s.unsqueeze(1), dim=-1), math.inf)
        sampled = pts[torch.arange(b.size), d.argmin(-1)]
        better = d.amin(-1) < best
        where = torch.where(better.unsqueeze(-1), sampled, where)
        best = torch.where(better, d.amin(-1), best)
        # refine: pull the best point toward the state, restore feasibility, keep what verifies
        x = where
        for _ in range(REFINE_ROUNDS):
            have = ~torch.isnan(x).any(-1)
            if not bool(have.any()):
                break
            y = s + 0.7 * (torch.where(have.unsqueeze(-1), x, s) - s)
            steps = self._newton(plan, t, b, s, y, 4)
            y = steps[-1] if steps else y
            ok = self._feasible(plan, t, b, y) & have
            dy = torch.linalg.vector_norm(y - s, dim=-1)
            take = ok & (dy < best)
            best = torch.where(take, dy, best)
            x = torch.where(take.unsqueeze(-1), y, x)
        return torch.minimum(torch.minimum(best, ub), self._shrink(plan, t, b, s, x))

    def _newton(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, x: torch.Tensor, rounds: int
    ) -> list[torch.Tensor]:
        """Newton steps ``x <- x - min(rho, 0) grad rho / ||grad rho||^2`` on the disjunct's margin, kept in
        the domain box; every iterate is returned (to be verified)."""
        lo, hi = t.box(self.dtype)
        out = []
        for _ in range(rounds):
            x = x.detach().requires_grad_(True)
            m = torch.broadcast_to(plan.margin_fn(with_state(b, t.cols, x)), (b.size,))
            if not m.requires_grad or not bool(torch.isfinite(m).any()):
                break  # the margin does not depend on the state (or is infinite everywhere)
            (g,) = torch.autograd.grad(m.clamp(max=0).sum(), x, allow_unused=True)
            if g is None:
                break
            gn = (g * g).sum(-1)
            step = torch.where((m < 0) & (gn > 0) & torch.isfinite(m), -m / gn.clamp(min=1e-300), 0.0)
            x = (x + step.detach().unsqueeze(-1) * g).detach()
            x = torch.maximum(torch.minimum(torch.where(torch.isfinite(x), x, s), hi), lo)
            out.append(x)
        return out

    def _box_projection(self, t: Target, s: torch.Tensor) -> Projection:
        lo, hi = t.box(self.dtype)
        clamped = torch.maximum(torch.minimum(s, hi), lo)
        return Projection(torch.linalg.vector_norm(clamped - s, dim=-1), clamped)

    def _boundary_candidates(
        self, plan: DisjunctPlan, geoms: list[Geom | None], s: torch.Tensor, ub: torch.Tensor
    ) -> list[torch.Tensor]:
        """Points on the boundaries of the outside-of-ball atoms that could matter (their ball comes within
        the current upper bound ``ub`` of some state): along fixed directions, and where two circles in the
        same coordinates cross."""
        out: list[torch.Tensor] = []
        near = []
        outside = [g for g in geoms if g is not None and g.kind == "outside"]
        if not outside:
            return out
        # candidates are only heuristics (each is verified), so a cut-off is sound: where no upper bound
        # is known yet, the balls within twice the largest radius
        widest = torch.stack([g.bound for g in outside]).amax(0)  # type: ignore[misc]
        reach = torch.where(torch.isfinite(ub), ub, 2 * widest)
        for g in outside:
            assert g.idx is not None and g.off is not None and g.bound is not None
            y = torch.gather(s, 1, g.idx) + g.off
            if bool((torch.linalg.vector_norm(y, ord=g.p, dim=-1) < g.bound + reach).any()):
                near.append(g)
        for g in near:
            out += outside_directions(s, g.idx, g.off, g.bound, g.p)  # type: ignore[arg-type]
        round2 = [g for g in near if g.p == 2.0 and g.idx.shape[-1] == 2]  # type: ignore[union-attr]
        # circles in the same coordinates, all pairs at once
        groups: dict[bytes, list[Geom]] = {}
        for g in round2:
            groups.setdefault(g.idx.numpy().tobytes(), []).append(g)  # type: ignore[union-attr]
        for same in groups.values():
            if len(same) < 2:
                continue
            off = torch.stack([g.off for g in same])  # type: ignore[misc]  # (A, B, 2)
            rad = torch.stack([g.bound for g in same])  # type: ignore[misc]  # (A, B)
            i, j = torch.triu_indices(len(same), len(same), offset=1)
            idx = same[0].idx
            for pts in circle_intersections(
                s.expand(len(i), -1, -1).reshape(-1, s.shape[1]),
                idx.repeat(len(i), 1),  # type: ignore[union-attr]
                off[i].reshape(-1, 2),
                rad[i].reshape(-1),
                off[j].reshape(-1, 2),
                rad[j].reshape(-1),
            ):
                out += list(pts.reshape(len(i), s.shape[0], s.shape[1]).unbind(0))
        return out

    def _alternating(self, geoms: list[Geom | None], t: Target, s: torch.Tensor) -> list[torch.Tensor]:
        """Candidates from projecting, in turn, onto the farthest atom set or the box (a few rounds)."""
        out = []
        point = s
        rows = torch.arange(s.shape[0])
        known = [g for g in geoms if g is not None]
        for _ in range(ALTERNATING_ROUNDS):
            projs = project_all(known, point) + [self._box_projection(t, point)]
            d = torch.stack([p.dist for p in projs])  # (sets, B)
            if not bool((d.nan_to_num(nan=1.0) > 0).any()):  # in every set already: no later round moves
                out.append(point)
                break
            pts = torch.stack([p.point for p in projs])  # (sets, B, n)
            pick = pts[d.nan_to_num(nan=-1.0).argmax(0), rows]
            point = torch.where(torch.isnan(pick), point, pick)
            out.append(point)
        return out

    def _verified(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, cands: list[torch.Tensor]
    ) -> torch.Tensor:
        """Distance to the nearest candidate that satisfies every atom and the domain (inf if none)."""
        return self._best(plan, t, b, s, cands)[0]

    def _feasible(
        self, plan: DisjunctPlan, t: Target, b: Batch, x: torch.Tensor, own: bool = False
    ) -> torch.Tensor:
        """Whether each point (a row of ``x``, NaN: none) lies in the domain and satisfies the formula
        (with ``own``: the disjunct itself)."""
        lo, hi = t.box(self.dtype)
        ok = ~torch.isnan(x).any(-1)
        ok &= ((x >= lo) & (x <= hi)).all(
            -1
        )  # exactly: just outside, a strict atom may hold that never does inside
        xb = torch.where(torch.isnan(x), 0.0, x)
        fn = plan.truth_fn if own else t.truth_fn
        return ok & torch.broadcast_to(fn(with_state(b, t.cols, xb)), (b.size,))

    def _lands(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, x: torch.Tensor
    ) -> torch.Tensor:
        """Whether the nearest point ``x`` of one convex atom's closure is the disjunct's answer: it lies
        in the domain, and for a strict atom the set is really there (the point nudged away from the state
        satisfies the formula)."""
        lo, hi = t.box(self.dtype)
        ok = ~torch.isnan(x).any(-1) & ((x >= lo - VERIFY_TOL) & (x <= hi + VERIFY_TOL)).all(-1)
        if plan.strict:
            ok &= self._feasible(plan, t, b, nudged(s, torch.where(torch.isnan(x), s, x)), own=True)
        return ok

    def _best(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, cands: list[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The nearest verified candidate per state (distance inf and a NaN point where none is).

        Verified against the whole formula (a point that satisfies it bounds its distance, whichever
        disjunct it satisfies), many candidates per torch call."""
        best = torch.full((b.size,), math.inf, dtype=self.dtype)
        point = torch.full_like(s, math.nan)
        lo, hi = t.box(self.dtype)
        # a point on a boundary may miss the set by rounding, and a point on a strict atom's boundary is
        # not in its set, which may be just beyond it: each candidate is taken a little further on
        # (about 2e-11 relative: far inside the exactness tolerance)
        if not cands:
            return best, point
        stacked = torch.stack(cands)  # (K, B, n): nudged all at once
        missing = torch.isnan(stacked)
        stacked = torch.where(missing, stacked, nudged(s, torch.where(missing, s, stacked)))
        stacked = torch.maximum(torch.minimum(stacked, hi), lo)  # into the domain (NaN stays NaN)
        per_call = max(1, VERIFY_ROWS // max(b.size, 1))
        for start in range(0, len(cands), per_call):
            chunk = stacked[start : start + per_call]  # (k, B, n)
            k = chunk.shape[0]
            ok = self._feasible(plan, t, tile(b, k), chunk.reshape(k * b.size, -1)).reshape(k, b.size)
            d = torch.linalg.vector_norm(torch.where(torch.isnan(chunk), s, chunk) - s, dim=-1)
            d = torch.where(ok, d, math.inf)
            j = d.argmin(0)
            dj = d[j, torch.arange(b.size)]
            better = dj < best
            best = torch.where(better, dj, best)
            point = torch.where(better.unsqueeze(-1), chunk[j, torch.arange(b.size)], point)
        return best, point

    def _shrink(
        self, plan: DisjunctPlan, t: Target, b: Batch, s: torch.Tensor, x: torch.Tensor
    ) -> torch.Tensor:
        """Bisection on the segment from the state to a feasible point ``x``: the nearest feasible point
        found on it (distances of rows without a feasible ``x`` are inf)."""
        have = ~torch.isnan(x).any(-1)
        xs = torch.where(have.unsqueeze(-1), x, s)
        lo = torch.zeros(b.size, dtype=self.dtype)
        hi = torch.ones(b.size, dtype=self.dtype)
        for _ in range(40):
            mid = (lo + hi) / 2
            ok = self._feasible(plan, t, b, s + mid.unsqueeze(-1) * (xs - s))
            hi = torch.where(ok, mid, hi)
            lo = torch.where(ok, lo, mid)
        d = hi * torch.linalg.vector_norm(xs - s, dim=-1)
        end = self._feasible(plan, t, b, s + hi.unsqueeze(-1) * (xs - s))  # only a verified point counts
        return torch.where(have & end, d, math.inf)


def part_margin(plan: DisjunctPlan, b: Batch, t: Target, x: torch.Tensor) -> torch.Tensor:
    """The margin of the convex part's atoms at ``x`` (compiled once per disjunct)."""
    return plan.part_margin_fn()(with_state(b, t.cols, x))
