"""``dist(F, s, L)``: the distance from a state to the set of states that satisfy F, batched.

For each state that does not satisfy F, the quantifiers are expanded over the layout's set sizes and F is
put in DNF. For each disjunct (a conjunction of atoms, plus the domain box) the evaluator keeps a lower
bound ``LB`` and an upper bound ``UB`` of the distance:

* ``LB`` = the largest closed-form distance to one of its atoms (each atom's set contains the disjunct's);
* ``UB`` = the distance to the best *verified* candidate point: the exact optimum of a convex disjunct
  (closed form for a single atom whose projection stays in the domain, cvxpy otherwise), else the
  projections onto the atoms and short sequences of alternating projections, each checked against every
  atom and the domain.

The distance is ``min UB`` over disjuncts; it is reported exact when no disjunct's ``LB`` lies below it
(then nothing can be closer). Otherwise it is a sound upper bound, reported with ``exact = false``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from s3formal.distance.atoms import (
    AffineReader,
    Geom,
    Projection,
    circle_intersections,
    classify,
    constant_coefficients,
    outside_directions,
    selection,
)
from s3formal.distance.convex import ConvexDisjunct, NotConvex
from s3formal.errors import SolverError
from s3formal.eval.compiler import FormulaCompiler
from s3formal.eval.evaluator import CompiledSpec, spec_holds
from s3formal.eval.inputs import Batch, SetValue
from s3formal.lang import ir
from s3formal.lang.normal import Disjunct, NormalFormTooLarge, dnf, expand
from s3formal.lang.resolve import Spec

VERIFY_TOL = 1e-9
"""A candidate counts as feasible when every atom's margin is >= -VERIFY_TOL (it lies in the closure)."""
ALTERNATING_ROUNDS = 8
SEARCH_SAMPLES = 512
REFINE_ROUNDS = 20
VERIFY_ROWS = 65536
"""How many (candidate, state) rows one verification call may hold."""


@dataclass(frozen=True)
class Distances:
    """Per state: the distance and whether it is exact (else a sound upper bound)."""

    distance: torch.Tensor
    exact: torch.Tensor


@dataclass(frozen=True)
class DistanceResult:
    """The spec's distance (of the conjunction of its constraints) and each constraint's."""

    distance: torch.Tensor
    exact: torch.Tensor
    constraints: Mapping[str, Distances]
    holds: torch.Tensor
    """Whether each state satisfies the spec: the exact truth (a state on the boundary of a strict
    inequality is at distance about 0 and does not hold)."""
    warnings: tuple[str, ...] = ()
    """Solver failures that were recovered from (the affected distances are upper bounds, not exact)."""


class _Target:
    """One formula (a constraint, or the conjunction of all) over its state coordinates."""

    def __init__(
        self, spec: Spec, formula: ir.Formula, states: Sequence[str], dtype: torch.dtype, label: str
    ) -> None:
        self.label = label
        self.spec = spec
        self.formula = formula
        self.dtype = dtype
        self.cols: list[int] = []
        self.bounds: list[tuple[float, float]] = []
        for name in states:
            sv = spec.state(name)
            for k in range(sv.start, sv.end):
                self.cols.append(k)
                self.bounds.append((sv.lo, sv.hi))
        self.reader = AffineReader(self.cols, dtype)
        # candidates are verified against the whole formula, quantifiers vectorised (one pass for all atoms)
        self.margin_fn = FormulaCompiler(dtype).margin(formula)
        self.sets = [s for s in spec.sets]
        self._groups: dict[tuple[int, ...], list[_DisjunctPlan] | None] = {}

    def box(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        lo = torch.tensor([lo for lo, _ in self.bounds], dtype=dtype)
        hi = torch.tensor([hi for _, hi in self.bounds], dtype=dtype)
        return lo, hi

    def plans(self, sizes: tuple[int, ...], dnf_limit: int) -> list[_DisjunctPlan] | None:
        """The disjunct plans for a layout with these set sizes (``None``: the DNF is too large)."""
        if sizes not in self._groups:
            size_map = {s.name: n for s, n in zip(self.sets, sizes, strict=True)}
            dims = {s.name: s.type.dim for s in self.sets}
            try:
                disjuncts = dnf(expand(self.formula, size_map, dims), dnf_limit)
            except NormalFormTooLarge:
                self._groups[sizes] = None
            else:
                self._groups[sizes] = [_DisjunctPlan(d, self) for d in disjuncts]
        return self._groups[sizes]


class _DisjunctPlan:
    def __init__(self, atoms: Disjunct, target: _Target) -> None:
        self.atoms = atoms
        self.target = target
        self.shapes = [classify(a) for a in atoms]
        self.affine_fns = [
            target.reader.compile(sh.affine) if sh.affine is not None else None for sh in self.shapes
        ]
        comp = FormulaCompiler(target.dtype)
        self.bound_fns = [comp.expr(sh.bound, ())[0] if sh.bound is not None else None for sh in self.shapes]
        conj: ir.Formula = (
            ir.And(tuple(atoms)) if len(atoms) > 1 else (atoms[0] if atoms else ir.BoolConst(True))
        )
        self.margin_fn = comp.margin(conj)
        self.recognised_convex = all(sh.kind in ("halfspace", "ball") for sh in self.shapes)
        self._convex: ConvexDisjunct | None | bool = False  # False: not built yet
        self._convex_part: ConvexDisjunct | None | bool = False
        # atoms whose coefficient matrix is the same for every state: (A, selection) read once
        self.constant = [sh.affine is not None and constant_coefficients(sh.affine) for sh in self.shapes]
        self.fixed: dict[int, tuple[torch.Tensor, torch.Tensor | None]] = {}

    @property
    def convex_part(self) -> ConvexDisjunct | None:
        """For a non-convex disjunct: the cvxpy problem of its atoms that are convex on their own (None
        when there are none), built on first use."""
        if self._convex_part is False:
            keep = []
            for a in self.atoms:
                try:
                    ConvexDisjunct(
                        (a,), self.target.cols, [(-math.inf, math.inf)] * len(self.target.cols), chunk=1
                    )
                except Exception:  # noqa: BLE001 - not DCP (or not translatable): left to the other stages
                    continue
                keep.append(a)
            self._convex_part = None
            if keep and len(keep) < len(self.atoms):
                try:
                    self._convex_part = ConvexDisjunct(
                        keep, self.target.cols, self.target.bounds, label=self.target.label
                    )
                except Exception:  # noqa: BLE001
                    self._convex_part = None
        return self._convex_part  # type: ignore[return-value]

    @property
    def convex(self) -> ConvexDisjunct | None:
        """The cvxpy problem of this disjunct, built on first use; None when it is not convex (DCP/DPP)."""
        if self._convex is False:
            try:
                self._convex = ConvexDisjunct(
                    self.atoms, self.target.cols, self.target.bounds, label=self.target.label
                )
            except NotConvex:
                self._convex = None
            except Exception:  # noqa: BLE001 - a translation cvxpy rejects is simply not convex for us
                self._convex = None
        return self._convex  # type: ignore[return-value]


class DistanceEvaluator:
    """Distances of a spec's constraints (and of the whole spec) for batches of states and layouts."""

    def __init__(self, spec: Spec, dtype: torch.dtype = torch.float64, dnf_limit: int = 256) -> None:
        self.spec = spec
        self.dtype = dtype
        self.dnf_limit = dnf_limit
        self._warnings: list[str] = []
        self.compiled = CompiledSpec(spec, dtype)
        self._targets = {
            c.name: _Target(spec, c.formula, c.states, dtype, f"constraint '{c.name}' (line {c.span.line})")
            for c in spec.constraints
        }
        all_states = [s.name for s in spec.states if any(s.name in c.states for c in spec.constraints)]
        whole: ir.Formula = (
            ir.And(tuple(c.formula for c in spec.constraints))
            if len(spec.constraints) > 1
            else (spec.constraints[0].formula if spec.constraints else ir.BoolConst(True))
        )
        self._whole = _Target(spec, whole, all_states, dtype, f"spec '{spec.name}'")

    def distance(
        self, obs: Any, objects: Mapping[str, Any] | None = None, per_constraint: bool = True
    ) -> DistanceResult:
        """The spec's distance for each state; with ``per_constraint`` also each constraint's (else
        ``constraints`` is empty, and only the conjunction is solved: a reward needs no more)."""
        self._warnings = []
        b = self.compiled.batch(obs, objects)
        verdicts = self.compiled.verdicts(b)
        per: dict[str, Distances] = {}
        single = len(self.spec.constraints) == 1
        for c in self.spec.constraints if per_constraint or single else ():
            holds, bad = verdicts[c.name]
            per[c.name] = self._distance(self._targets[c.name], b, holds, bad)
        holds = spec_holds(verdicts, b.size)
        if single:  # the spec is its one constraint (over the same states)
            whole = next(iter(per.values()))
        else:
            bad = (
                torch.stack([x for _, x in verdicts.values()]).any(0)
                if verdicts
                else torch.zeros(b.size, dtype=torch.bool)
            )
            whole = self._distance(self._whole, b, holds, bad)
        return DistanceResult(whole.distance, whole.exact, per, holds, tuple(dict.fromkeys(self._warnings)))

    # ------------------------------------------------------------------------------------------------
    def _distance(self, t: _Target, b: Batch, holds: torch.Tensor, bad: torch.Tensor) -> Distances:
        n = b.size
        dist = torch.zeros(n, dtype=self.dtype)
        exact = torch.ones(n, dtype=torch.bool)
        dist[bad] = math.inf
        todo = (~holds & ~bad).nonzero().flatten()
        if len(todo) == 0:
            return Distances(dist, exact)
        if not t.cols:  # the formula reads no state: no state satisfies it where it is false
            dist[todo] = math.inf
            return Distances(dist, exact)
        # an infinite coordinate is infinitely far from every (finite) satisfying state
        far = ~torch.isfinite(b.obs[todo][:, t.cols]).all(-1)
        dist[todo[far]] = math.inf
        todo = todo[~far]
        if len(todo) == 0:
            return Distances(dist, exact)
        sizes = _set_sizes(self.spec, b)
        if sizes:  # group the states by the sizes of their sets (the DNF depends on them)
            table = torch.stack(sizes, dim=-1)[todo]
            keys, which = torch.unique(table, dim=0, return_inverse=True)
            groups = [(tuple(keys[g].tolist()), todo[which == g]) for g in range(keys.shape[0])]
        else:
            groups = [((), todo)]
        for key, rows in groups:
            sub = _rows(b, rows, self.spec, key)
            d, e = self._group(t, sub, key)
            dist[rows] = d
            exact[rows] = e
        return Distances(dist, exact)

    def _group(self, t: _Target, b: Batch, key: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        n = b.size
        plans = t.plans(key, self.dnf_limit)
        if plans is None:  # too large to normalise: no bound beyond the trivial one
            return torch.full((n,), math.inf, dtype=self.dtype), torch.zeros(n, dtype=torch.bool)
        if not plans:  # F is false for this layout
            return torch.full((n,), math.inf, dtype=self.dtype), torch.ones(n, dtype=torch.bool)
        s = b.obs[:, t.cols]
        ubs, lbs = [], []
        for plan in plans:
            ub, lb = self._disjunct(plan, t, b, s)
            ubs.append(ub)
            lbs.append(lb)
        ub_all = torch.stack(ubs).amin(0)
        lb_all = torch.stack(lbs).amin(0)
        tol = 1e-9 * (1 + ub_all.abs())
        exact = (lb_all >= ub_all - tol) | (torch.isinf(ub_all) & torch.isinf(lb_all))
        return ub_all, exact

    def _disjunct(
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(UB, LB) of one disjunct for every state of the group, in stages: the atoms' own projections
        (enough for most states: their UB meets their LB), then boundary points and alternating
        projections, then a local search, each stage only for the states still uncertain."""
        geoms = self._geoms(plan, t, b)
        atom_proj = [g.project(s) if g is not None else None for g in geoms]
        box = self._box_projection(t, s)
        known = [p for p in atom_proj if p is not None] + [box]
        lb = torch.stack([p.dist for p in known]).amax(0)
        if plan.convex is not None:
            try:
                return self._convex(plan, t, b, s, atom_proj)
            except SolverError as err:  # reported, and the rows get the verified bounds below instead
                self._warnings.append(f"{err}; reporting a verified upper bound instead")
        if len(geoms) == 1 and atom_proj[0] is not None:
            # one atom: its own nearest point is the answer wherever that point lies in the domain
            lo, hi = t.box(self.dtype)
            x = atom_proj[0].point
            inside = ((x >= lo - VERIFY_TOL) & (x <= hi + VERIFY_TOL)).all(-1)
            ub = torch.where(inside, atom_proj[0].dist, math.inf)
            if bool(inside.all()):
                return ub, ub
            ub = torch.minimum(ub, self._verified(plan, t, b, s, [p.point for p in known]))
        else:
            ub = self._verified(plan, t, b, s, [p.point for p in known])
        rest = (ub > lb + 1e-9 * (1 + lb.abs())).nonzero().flatten()
        if len(rest):
            sub, s2 = _rows(b, rest, self.spec, None), s[rest]
            g2 = [g.take(rest) if g is not None else None for g in geoms]
            cands = self._boundary_candidates(plan, g2, s2, ub[rest]) + self._alternating(g2, t, s2)
            ub[rest] = torch.minimum(ub[rest], self._verified(plan, t, sub, s2, cands))
        rest = (ub > lb + 1e-9 * (1 + lb.abs())).nonzero().flatten()
        part = plan.convex_part if len(rest) else None
        if part is not None and len(rest):
            # the convex atoms alone: their distance is a lower bound, and where their nearest point
            # satisfies the other atoms too, it is the answer
            sub, s2 = _rows(b, rest, self.spec, None), s[rest]
            layout = _layout_values(part, sub)
            if all(np.isfinite(v).all() for v in layout.values()):
                d_np, x_np = part.solve_points(s2.detach().numpy().astype(np.float64), layout)
                d_c = torch.as_tensor(d_np, dtype=self.dtype)
                x_c = torch.as_tensor(x_np, dtype=self.dtype)
                lb[rest] = torch.maximum(lb[rest], d_c)
                ok = self._feasible(plan, t, sub, x_c)
                ub[rest] = torch.where(ok, torch.minimum(ub[rest], d_c), ub[rest])
        general = any(g is None for g in geoms)
        rest = ((ub > lb + 1e-9 * (1 + lb.abs())) & (general | ~torch.isfinite(ub))).nonzero().flatten()
        if len(rest):
            sub = _rows(b, rest, self.spec, None)
            ub[rest] = torch.minimum(ub[rest], self._search(plan, t, sub, s[rest], ub[rest]))
        return ub, lb

    def _convex(
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor, atom_proj: list[Projection | None]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A convex disjunct: exact, by the closed form where it applies, else by cvxpy."""
        assert plan.convex is not None
        ub = torch.full((b.size,), math.inf, dtype=self.dtype)
        if plan.recognised_convex and len(atom_proj) == 1 and atom_proj[0] is not None:
            # the projection onto the atom's set (a superset of the disjunct's) is the projection onto
            # the disjunct when it lands in the domain
            lo, hi = t.box(self.dtype)
            x = atom_proj[0].point
            inside = ((x >= lo - VERIFY_TOL) & (x <= hi + VERIFY_TOL)).all(-1)
            ub = torch.where(inside, atom_proj[0].dist, math.inf)
        rest = (~torch.isfinite(ub)).nonzero().flatten()
        lb = ub.clone()
        if len(rest):
            sub = _rows(b, rest, self.spec, None)
            layout = _layout_values(plan.convex, sub)
            finite = np.ones(len(rest), dtype=bool)
            for v in layout.values():
                finite &= np.isfinite(v.reshape(len(rest), -1)).all(-1)
            s_np = s[rest].detach().numpy().astype(np.float64)
            solved = np.full(len(rest), math.inf)
            if finite.any():  # a solver cannot take infinite data: those rows keep the bound inf
                finite_layout = {k: v[finite] for k, v in layout.items()}
                solved[finite] = plan.convex.solve(s_np[finite], finite_layout)
            ub[rest] = torch.as_tensor(solved, dtype=self.dtype)
            lb[rest] = torch.where(torch.as_tensor(finite), ub[rest], 0.0)
        return ub, lb

    def _search(
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor, ub: torch.Tensor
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
        m = torch.broadcast_to(plan.margin_fn(_with(_repeat(b, k), t.cols, flat)), (flat.shape[0],)).reshape(
            -1, k
        )
        d = torch.where(m >= 0, torch.linalg.vector_norm(pts - s.unsqueeze(1), dim=-1), math.inf)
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
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor, x: torch.Tensor, rounds: int
    ) -> list[torch.Tensor]:
        """Newton steps ``x <- x - min(rho, 0) grad rho / ||grad rho||^2`` on the disjunct's margin, kept in
        the domain box; every iterate is returned (to be verified)."""
        lo, hi = t.box(self.dtype)
        out = []
        for _ in range(rounds):
            x = x.detach().requires_grad_(True)
            m = torch.broadcast_to(plan.margin_fn(_with(b, t.cols, x)), (b.size,))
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

    def _box_projection(self, t: _Target, s: torch.Tensor) -> Projection:
        lo, hi = t.box(self.dtype)
        clamped = torch.maximum(torch.minimum(s, hi), lo)
        return Projection(torch.linalg.vector_norm(clamped - s, dim=-1), clamped)

    def _geoms(self, plan: _DisjunctPlan, t: _Target, b: Batch) -> list[Geom | None]:
        """Each atom's numbers for this batch (None: no closed form), read once per disjunct and group."""
        out: list[Geom | None] = []
        n = b.size
        for i, (sh, fn, bfn) in enumerate(zip(plan.shapes, plan.affine_fns, plan.bound_fns, strict=True)):
            if fn is None:
                out.append(None)
                continue
            fixed = plan.fixed.get(i)
            mat, off = t.reader.read(fn, b, fixed[0] if fixed else None)
            if plan.constant[i] and fixed is None and sh.kind == "halfspace":
                plan.fixed[i] = (mat[:1].clone(), None)
            if sh.kind == "halfspace":
                out.append(Geom("halfspace", w=mat[:, 0, :], c=off[:, 0]))
                continue
            if fixed is not None:
                idx = None if fixed[1] is None else fixed[1].expand(n, -1)
            else:
                idx = selection(mat)
                if plan.constant[i]:
                    plan.fixed[i] = (mat[:1].clone(), None if idx is None else idx[:1].clone())
            if idx is None:
                out.append(None)
                continue
            assert bfn is not None  # ball and outside atoms always have a bound
            bound = torch.broadcast_to(bfn(b), (n,)).to(self.dtype)
            out.append(Geom(sh.kind, idx=idx, off=off, bound=bound, p=sh.p))
        return out

    def _boundary_candidates(
        self, plan: _DisjunctPlan, geoms: list[Geom | None], s: torch.Tensor, ub: torch.Tensor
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

    def _alternating(self, geoms: list[Geom | None], t: _Target, s: torch.Tensor) -> list[torch.Tensor]:
        """Candidates from projecting, in turn, onto the farthest atom set or the box (a few rounds)."""
        out = []
        point = s
        rows = torch.arange(s.shape[0])
        known = [g for g in geoms if g is not None]
        for _ in range(ALTERNATING_ROUNDS):
            projs = [g.project(point) for g in known] + [self._box_projection(t, point)]
            d = torch.stack([p.dist for p in projs])  # (sets, B)
            pts = torch.stack([p.point for p in projs])  # (sets, B, n)
            pick = pts[d.nan_to_num(nan=-1.0).argmax(0), rows]
            point = torch.where(torch.isnan(pick), point, pick)
            out.append(point)
        return out

    def _verified(
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor, cands: list[torch.Tensor]
    ) -> torch.Tensor:
        """Distance to the nearest candidate that satisfies every atom and the domain (inf if none)."""
        return self._best(plan, t, b, s, cands)[0]

    def _feasible(self, plan: _DisjunctPlan, t: _Target, b: Batch, x: torch.Tensor) -> torch.Tensor:
        lo, hi = t.box(self.dtype)
        ok = ~torch.isnan(x).any(-1)
        ok &= ((x >= lo - VERIFY_TOL) & (x <= hi + VERIFY_TOL)).all(-1)
        xb = torch.where(torch.isnan(x), 0.0, x)
        m = torch.broadcast_to(t.margin_fn(_with(b, t.cols, xb)), (b.size,))
        return ok & (m >= -VERIFY_TOL * (1 + xb.abs().amax(-1)))

    def _best(
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor, cands: list[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The nearest verified candidate per state (distance inf and a NaN point where none is).

        Verified against the whole formula (a point that satisfies it bounds its distance, whichever
        disjunct it satisfies), many candidates per torch call."""
        best = torch.full((b.size,), math.inf, dtype=self.dtype)
        point = torch.full_like(s, math.nan)
        per_call = max(1, VERIFY_ROWS // max(b.size, 1))
        for start in range(0, len(cands), per_call):
            chunk = torch.stack(cands[start : start + per_call])  # (k, B, n)
            k = chunk.shape[0]
            ok = self._feasible(plan, t, _tile(b, k), chunk.reshape(k * b.size, -1)).reshape(k, b.size)
            d = torch.linalg.vector_norm(torch.where(torch.isnan(chunk), s, chunk) - s, dim=-1)
            d = torch.where(ok, d, math.inf)
            j = d.argmin(0)
            dj = d[j, torch.arange(b.size)]
            better = dj < best
            best = torch.where(better, dj, best)
            point = torch.where(better.unsqueeze(-1), chunk[j, torch.arange(b.size)], point)
        return best, point

    def _shrink(
        self, plan: _DisjunctPlan, t: _Target, b: Batch, s: torch.Tensor, x: torch.Tensor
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
        return torch.where(have, d, math.inf)


def _with(b: Batch, cols: list[int], x: torch.Tensor) -> Batch:
    obs = b.obs.clone()
    obs[:, cols] = x
    return Batch(obs, b.objects, b.sets)


def _tile(b: Batch, k: int) -> Batch:
    """``k`` copies of ``b`` one after another (row c*B + i is a copy of row i)."""
    if k == 1:
        return b

    def rep(t: torch.Tensor) -> torch.Tensor:
        return t if t.shape[0] == 1 else t.repeat((k,) + (1,) * (t.ndim - 1))

    sets = {name: SetValue(rep(sv.values), rep(sv.mask), sv.full, sv.empty) for name, sv in b.sets.items()}
    return Batch(b.obs.repeat(k, 1), {n: rep(v) for n, v in b.objects.items()}, sets)


def _repeat(b: Batch, k: int) -> Batch:
    """Each row of ``b`` repeated ``k`` times (row i*k + j is a copy of row i)."""

    def rep(t: torch.Tensor) -> torch.Tensor:
        return t if t.shape[0] == 1 else t.repeat_interleave(k, dim=0)

    sets = {name: SetValue(rep(sv.values), rep(sv.mask), sv.full, sv.empty) for name, sv in b.sets.items()}
    return Batch(b.obs.repeat_interleave(k, dim=0), {n: rep(v) for n, v in b.objects.items()}, sets)


def _set_sizes(spec: Spec, b: Batch) -> list[torch.Tensor]:
    return [torch.broadcast_to(b.sets[s.name].mask.sum(-1), (b.size,)) for s in spec.sets]


def _rows(b: Batch, rows: torch.Tensor, spec: Spec, sizes: tuple[int, ...] | None) -> Batch:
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


def _layout_values(convex: ConvexDisjunct, b: Batch) -> dict[tuple[str, int], np.ndarray]:
    out: dict[tuple[str, int], np.ndarray] = {}
    for name, idx in convex.param_keys:
        t = b.objects[name] if idx < 0 else b.sets[name].values[:, idx]
        t = torch.broadcast_to(t, (b.size,) + tuple(t.shape[1:]))
        out[(name, idx)] = t.detach().numpy().astype(np.float64)
    return out
