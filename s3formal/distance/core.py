"""``dist(F, s, L)``: the distance from a state to the set of states that satisfy F, batched.

For each state that does not satisfy F, the quantifiers are expanded over the layout's set sizes, F is put
in NNF and its atoms lifted (:mod:`s3formal.distance.lift`: min, max, abs, inf- and 1-norms become
connectives). Then, per group of states with the same set sizes:

1. **Fast path** (:mod:`s3formal.distance.fast`): when every disjunct of the DNF is a box (the domain and
   coordinate bounds) cut by at most one halfspace, 2-norm ball or outside of a 2-norm ball, each disjunct
   has a closed form, batched, and ``dist`` is their minimum: exact.
2. **Polyhedral formulas** (every atom a halfspace) otherwise go to the exact branch and bound
   (:mod:`s3formal.distance.bnb`), state by state, with no DNF listed.
3. **The rest** (DNF of at most ``dnf_limit`` disjuncts): per disjunct a lower bound ``LB`` (its atoms'
   and the box's closed-form distances, the convex part's optimum) and an upper bound ``UB`` (a verified
   candidate point, or the exact convex optimum) (:mod:`s3formal.distance.general`). ``dist = min UB`` is
   exact when no disjunct's ``LB`` lies below it.

Whatever path, a value reported with ``exact = false`` is the distance to a point that satisfies F (or
``inf``): never below the true distance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from s3formal.distance import bnb, polytope
from s3formal.distance.batching import rows_of, set_sizes
from s3formal.distance.fast import fast_disjunct
from s3formal.distance.general import Stages
from s3formal.distance.ops import all_finite, any_true, count_true
from s3formal.distance.plan import GroupPlan, Target, expand_geoms
from s3formal.eval.evaluator import CompiledSpec, spec_holds
from s3formal.eval.inputs import Batch
from s3formal.lang import ir
from s3formal.lang.resolve import Spec

FAST_DISJUNCTS = 64
"""The fast path is taken for DNFs of at most this many disjuncts (beyond, polyhedral formulas go to the
branch and bound, which builds only the nodes it needs)."""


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


class DistanceEvaluator:
    """Distances of a spec's constraints (and of the whole spec) for batches of states and layouts."""

    def __init__(
        self,
        spec: Spec,
        dtype: torch.dtype = torch.float64,
        dnf_limit: int = 256,
        compiled: CompiledSpec | None = None,
    ) -> None:
        """``compiled``: the spec's :class:`CompiledSpec` of ``dtype`` when the caller has it (compiled once
        per run); else the evaluator compiles its own."""
        self.spec = spec
        self.dtype = dtype
        self.dnf_limit = dnf_limit
        self.node_budget = bnb.NODE_BUDGET
        reuse = compiled is not None and compiled.spec is spec and compiled.dtype == dtype
        self.compiled = compiled if compiled is not None and reuse else CompiledSpec(spec, dtype)
        self._stages = Stages(spec, dtype)
        self._targets = {
            c.name: Target(spec, c.formula, c.states, dtype, f"constraint '{c.name}' (line {c.span.line})")
            for c in spec.constraints
        }
        all_states = [s.name for s in spec.states if any(s.name in c.states for c in spec.constraints)]
        whole: ir.Formula = (
            ir.And(tuple(c.formula for c in spec.constraints))
            if len(spec.constraints) > 1
            else (spec.constraints[0].formula if spec.constraints else ir.BoolConst(True))
        )
        self._whole = Target(spec, whole, all_states, dtype, f"spec '{spec.name}'")
        self._direct: dict[str, float | None] = {}

    def _direct_scale(self, t: Target) -> float | None:
        """For a formula that is one static atom with a closed form and no box (no domain bound, no set
        in the spec): the factor ``k`` with ``dist = max(0, -k * margin)`` (``1 / ||w||`` for a halfspace,
        1 for a 2-norm ball or its outside), so that the distance is read off the margin that the
        verdicts computed already. None otherwise. Decided once per formula."""
        if t.label in self._direct:
            return self._direct[t.label]
        k: float | None = None
        f = t.formula
        free = bool(torch.isinf(t.lo).all() and torch.isinf(t.hi).all())
        if isinstance(f, ir.Compare) and len(f.ops) == 1 and free and not self.spec.sets and t.cols:
            gp = t.plans((), self.dnf_limit)
            probe = Batch(torch.zeros(1, self.spec.obs_size, dtype=self.dtype), {}, {})
            geom = gp.geoms(probe)[0] if gp.formula == f and len(gp.shapes) == 1 and gp.static[0] else None
            if geom is not None and geom.kind == "halfspace" and geom.w is not None:
                wn = float(torch.linalg.vector_norm(geom.w[0]))
                k = 1.0 / wn if wn > 0 else None
            elif geom is not None and geom.p == 2.0 and geom.bound is not None:
                t0 = float(geom.bound[0])
                k = 1.0 if geom.kind == "outside" or t0 > 0 or (t0 == 0 and not geom.strict) else None
        self._direct[t.label] = k
        return k

    def distance(
        self, obs: Any, objects: Mapping[str, Any] | None = None, per_constraint: bool = True
    ) -> DistanceResult:
        """The spec's distance for each state; with ``per_constraint`` also each constraint's (else
        ``constraints`` is empty, and only the conjunction is solved: a reward needs no more)."""
        self._stages.warnings = []
        b = self.compiled.batch(obs, objects)
        margins: dict[str, torch.Tensor] = {}
        verdicts = self.compiled.verdicts(b, margins)
        per: dict[str, Distances] = {}
        single = len(self.spec.constraints) == 1
        for c in self.spec.constraints if per_constraint or single else ():
            holds, bad = verdicts[c.name]
            per[c.name] = self._distance(self._targets[c.name], b, holds, bad, margins[c.name])
        holds = spec_holds(verdicts, b.size)
        if single:  # the spec is its one constraint (over the same states)
            whole = next(iter(per.values()))
        else:
            bad = torch.zeros(b.size, dtype=torch.bool)
            for _, x in verdicts.values():
                bad = bad | x
            whole = self._distance(self._whole, b, holds, bad)
            if per:
                # the conjunction is at least as far as each conjunct: an exact conjunct's distance is a
                # lower bound, so rounding in the two computations never puts the whole below a part
                floor = torch.stack([torch.where(p.exact, p.distance, 0.0) for p in per.values()]).amax(0)
                whole = Distances(torch.maximum(whole.distance, floor), whole.exact)
        warnings = tuple(dict.fromkeys(self._stages.warnings))
        return DistanceResult(whole.distance, whole.exact, per, holds, warnings)

    # ------------------------------------------------------------------------------------------------
    def _distance(
        self, t: Target, b: Batch, holds: torch.Tensor, bad: torch.Tensor, margin: torch.Tensor | None = None
    ) -> Distances:
        n = b.size
        exact = torch.ones(n, dtype=torch.bool)
        if not t.cols:  # the formula reads no state: no state satisfies it where it is false
            return Distances(torch.where(holds & ~bad, 0.0, math.inf).to(self.dtype), exact)
        s = b.obs[:, t.index]
        # an infinite coordinate is infinitely far from every (finite) satisfying state
        clean = not any_true(bad) and all_finite(b.obs if b.obs.is_contiguous() else s)
        far = None if clean else bad | ~torch.isfinite(s).all(-1)
        k = self._direct_scale(t) if margin is not None else None
        if k is not None and margin is not None:
            # max(0, -k * margin), written 0 - k * margin so that a margin of +0 gives +0 (not -0)
            d = torch.rsub(margin, 0.0, alpha=k).clamp_(min=0.0).to(self.dtype)
            return Distances(d if far is None else torch.where(far & ~holds, math.inf, d), exact)
        todo_mask = ~holds if far is None else ~holds & ~far
        count = count_true(todo_mask)
        if count == 0:
            return Distances(self._base(holds, far, n), exact)
        sizes = set_sizes(self.spec, b)
        if not sizes and count == n:  # every state: no sub-batch to gather
            d, e = self._group(t, b, ())
            return Distances(d, e)
        if not sizes and 4 * count >= n:
            # many states: the closed forms for all of them (no gather and scatter), kept where needed
            gp = t.plans((), self.dnf_limit)
            fast = self._fast(t, gp, s, gp.geoms(b))
            if fast is not None:
                d = torch.where(todo_mask, fast[0], self._base(holds, far, n))
                return Distances(d, fast[1] | ~todo_mask)
        dist = self._base(holds, far, n)
        todo = todo_mask.nonzero().flatten()
        if sizes:  # group the states by the sizes of their sets (the DNF depends on them)
            table = torch.stack(sizes, dim=-1)[todo]
            keys, which = torch.unique(table, dim=0, return_inverse=True)
            groups = [(tuple(keys[g].tolist()), todo[which == g]) for g in range(keys.shape[0])]
        else:
            groups = [((), todo)]
        for key, rows in groups:
            sub = rows_of(b, rows, self.spec, key)
            d, e = self._group(t, sub, key)
            dist[rows] = d
            exact[rows] = e
        return Distances(dist, exact)

    def _base(self, holds: torch.Tensor, far: torch.Tensor | None, n: int) -> torch.Tensor:
        """The distance of the states that need no solve: 0, or inf where a state is far (a NaN read or
        an infinite coordinate) and violated."""
        if far is None:
            return torch.zeros(n, dtype=self.dtype)
        return torch.where(far & ~holds, math.inf, 0.0).to(self.dtype)

    def _fast(
        self, t: Target, gp: GroupPlan, s: torch.Tensor, geoms: list[Any]
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The closed forms of every disjunct (their min), or None when some disjunct has none."""
        n = s.shape[0]
        if gp.disjuncts is None or len(gp.disjuncts) > FAST_DISJUNCTS:
            return None
        if not gp.disjuncts:  # F is false for this layout
            return torch.full((n,), math.inf, dtype=self.dtype), torch.ones(n, dtype=torch.bool)
        fast = []
        for plan in gp.disjuncts:
            r = fast_disjunct(s, t.lo, t.hi, [geoms[i] for i in plan.which], plan.fast_cache)
            if r is None:
                return None
            fast.append(r)
        if len(fast) == 1:
            return fast[0]
        d = torch.stack([x for x, _ in fast]).amin(0)
        return d, torch.stack([e for _, e in fast]).all(0)

    def _group(self, t: Target, b: Batch, key: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        n = b.size
        gp = t.plans(key, self.dnf_limit)
        s = b.obs[:, t.index]
        geoms = gp.geoms(b)
        fast = self._fast(t, gp, s, geoms)
        if fast is not None:
            return fast
        geoms = expand_geoms(geoms, n)
        if gp.polyhedral:
            searched = self._branch_and_bound(gp, t, s, geoms)
            if searched is not None:
                return searched
        if gp.disjuncts is None:  # too large to normalise: no bound beyond the trivial one
            return torch.full((n,), math.inf, dtype=self.dtype), torch.zeros(n, dtype=torch.bool)
        ubs, lbs = [], []
        for plan in gp.disjuncts:
            mine = [geoms[i] for i in plan.which]
            closed = fast_disjunct(s, t.lo, t.hi, mine)
            if closed is not None:
                ub, lb = closed[0], torch.where(closed[1], closed[0], 0.0)
            elif mine and all(g is not None and g.kind == "halfspace" for g in mine):
                ub = lb = self._polytope(mine, t, s)
            else:
                ub, lb = self._stages.bounds(plan, t, b, s, mine)
            ubs.append(ub)
            lbs.append(lb)
        ub_all = torch.stack(ubs).amin(0)
        lb_all = torch.stack(lbs).amin(0)
        tol = 1e-9 * (1 + ub_all.abs())
        exact = (lb_all >= ub_all - tol) | (torch.isinf(ub_all) & torch.isinf(lb_all))
        return ub_all, exact

    def _polytope(self, geoms: list[Any], t: Target, s: torch.Tensor) -> torch.Tensor:
        """The exact distance to a disjunct of halfspaces (with the box), state by state."""
        w = torch.stack([g.w for g in geoms], dim=1).numpy()
        c = torch.stack([g.c for g in geoms], dim=1).numpy()
        strict = np.array([g.strict for g in geoms], dtype=bool)
        lo, hi = t.lo.numpy(), t.hi.numpy()
        eye = np.eye(len(lo))
        box_a = np.vstack([eye[np.isfinite(hi)], -eye[np.isfinite(lo)]])
        box_b = np.concatenate([hi[np.isfinite(hi)], -lo[np.isfinite(lo)]])
        flags = np.concatenate([strict, np.zeros(len(box_b), dtype=bool)])
        s_np = s.numpy()
        out = torch.empty(s.shape[0], dtype=self.dtype)
        for r in range(s.shape[0]):
            a = np.vstack([w[r], box_a])
            b = np.concatenate([-c[r], box_b])
            out[r] = polytope.project(s_np[r], a, b, flags)[0]
        return out

    def _branch_and_bound(
        self, gp: GroupPlan, t: Target, s: torch.Tensor, geoms: list[Any]
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The exact search state by state (None when a ball atom has no closed form here)."""
        n, k = s.shape
        m = len(geoms)
        w = torch.zeros(n, m, k, dtype=self.dtype)
        c = torch.zeros(n, m, dtype=self.dtype)
        balls: list[tuple[int, Any]] = []
        for i, g in enumerate(geoms):
            if g is None:
                return None
            if g.kind == "halfspace":
                w[:, i] = g.w
                c[:, i] = g.c
            else:
                balls.append((i, g))
        strict = np.array([g.strict for g in geoms], dtype=bool)
        lo, hi = t.lo.numpy(), t.hi.numpy()
        s_np, w_np, c_np = s.numpy(), w.numpy(), c.numpy()
        ball_np = [(i, g.idx.numpy(), (-g.off).numpy(), g.bound.numpy()) for i, g in balls]
        dist = torch.empty(n, dtype=self.dtype)
        exact = torch.empty(n, dtype=torch.bool)
        for r in range(n):
            own = {i: (idx[r], centre[r], float(bound[r])) for i, idx, centre, bound in ball_np}
            p = bnb.Problem(s_np[r], w_np[r], c_np[r], strict, lo, hi, own)
            ub, lb, failed = bnb.distance(gp.tree, p, self.node_budget)
            if failed:
                state = np.array2string(s_np[r], precision=6, separator=", ")
                self._stages.warnings.append(
                    f"{t.label}: distance of the state {state}: no solver could solve a node of the search; "
                    "reporting a verified upper bound instead"
                )
            dist[r] = ub
            closed = ub <= lb + 1e-9 * (1 + abs(lb)) or (ub == math.inf and lb == math.inf)
            exact[r] = closed and not failed
        return dist, exact
