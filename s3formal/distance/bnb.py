"""An exact global solver for polyhedral formulas: best-first branch and bound over the DNF, built lazily.

The formula (quantifiers expanded, in NNF, lifted so that every atom is a halfspace ``w . x + c <= 0`` or
``< 0``) is a tree of ``and`` / ``or`` over atoms. A node of the search holds the atoms it has committed to
(a polytope, with the domain box) and the subformulas that must still hold. Its lower bound is the exact
distance to its polytope (:func:`s3formal.distance.polytope.project`, which also decides emptiness with
strict rows), and its polytope's nearest point ``x`` decides what happens next:

* every pending subformula holds at ``x``, with each atom that witnesses it either committed or holding
  with slack: ``x`` is the nearest point of the node's set, and the node is a leaf of value ``d(x)``;
* else the first pending subformula that fails at ``x`` (or holds only through an atom on its boundary) is
  expanded: an atom is committed (one child), an ``and`` is opened in place, an ``or`` gives one child per
  alternative. The children's sets cover the node's set.

Nodes are taken best first (smallest lower bound), so the first leaf taken is the global optimum: every
other open node has a lower bound at least as large. Disjuncts are never listed, so there is no cliff in
their number: only the nodes the search reaches are built. A node budget bounds the work per state; when it
runs out, the best leaf found so far (or ``inf``) is reported as an upper bound, not exact.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from s3formal.distance import polytope
from s3formal.lang import ir

NODE_BUDGET = 4000
TIGHT = 1e-9


@dataclass(frozen=True)
class Tree:
    """The formula as a tree over atom indices: ``kind`` is ``atom`` (``atom`` set), ``and``, ``or``,
    ``true`` or ``false``."""

    kind: str
    atom: int = -1
    args: tuple[Tree, ...] = ()


def build_tree(f: ir.Formula, index: dict[ir.Compare, int]) -> Tree:
    """``f`` (quantifier-free NNF, single comparisons) as a :class:`Tree`; atoms are numbered in ``index``."""
    if isinstance(f, ir.BoolConst):
        return Tree("true" if f.value else "false")
    if isinstance(f, ir.Compare):
        key = ir.Compare(f.ops, f.args)
        return Tree("atom", index.setdefault(key, len(index)))
    assert isinstance(f, ir.And | ir.Or)
    return Tree("and" if isinstance(f, ir.And) else "or", args=tuple(build_tree(a, index) for a in f.args))


@dataclass(frozen=True)
class Problem:
    """One state's numbers: atom ``i`` is ``w[i] . x + c[i] <= 0`` (``< 0`` where ``strict[i]``)."""

    s: np.ndarray
    w: np.ndarray
    c: np.ndarray
    strict: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    balls: dict[int, tuple[np.ndarray, np.ndarray, float]] = field(default_factory=dict)
    """Atoms that are 2-norm balls ``||x[idx] - centre|| <= t`` instead: atom -> (idx, centre, t)."""

    def values(self, x: np.ndarray) -> np.ndarray:
        """Each atom's ``g(x)`` (``<= 0`` where it holds)."""
        v = self.w @ x + self.c
        for i, (idx, centre, t) in self.balls.items():
            v[i] = float(np.linalg.norm(x[idx] - centre)) - t
        return v


def _witness(t: Tree, sat: np.ndarray, slack: np.ndarray, out: list[int]) -> bool:
    """Whether ``t`` holds given the atoms' truth ``sat``; the atoms that make it hold are added to
    ``out`` (for an ``or``, a satisfied alternative, preferring one whose atoms all have slack)."""
    if t.kind == "atom":
        if sat[t.atom]:
            out.append(t.atom)
            return True
        return False
    if t.kind in ("true", "false"):
        return t.kind == "true"
    if t.kind == "and":
        return all(_witness(a, sat, slack, out) for a in t.args)
    best: list[int] | None = None
    for a in t.args:
        trial: list[int] = []
        if _witness(a, sat, slack, trial):
            if all(slack[i] for i in trial):
                out.extend(trial)
                return True
            best = trial if best is None else best
    if best is not None:
        out.extend(best)
        return True
    return False


class _Search:
    def __init__(self, tree: Tree, p: Problem) -> None:
        self.p = p
        self.tree = tree
        self.cache: dict[frozenset[int], tuple[float, np.ndarray | None]] = {}
        box_a, box_b = [], []
        n = p.s.shape[0]
        for j in range(n):
            if math.isfinite(p.lo[j]):
                row = np.zeros(n)
                row[j] = -1.0
                box_a.append(row)
                box_b.append(-p.lo[j])
            if math.isfinite(p.hi[j]):
                row = np.zeros(n)
                row[j] = 1.0
                box_a.append(row)
                box_b.append(p.hi[j])
        self.box_a = np.array(box_a).reshape(-1, n)
        self.box_b = np.array(box_b)
        self.nodes = 0
        self.failed = False

    def solve(self, committed: frozenset[int]) -> tuple[float, np.ndarray | None]:
        hit = self.cache.get(committed)
        if hit is None:
            self.nodes += 1
            rows = sorted(i for i in committed if i not in self.p.balls)
            a = np.vstack([self.p.w[rows], self.box_a]) if rows else self.box_a
            b = np.concatenate([-self.p.c[rows], self.box_b]) if rows else self.box_b
            strict = np.concatenate([self.p.strict[rows], np.zeros(len(self.box_b), dtype=bool)])
            hit = polytope.project(self.p.s, a, b, strict)
            balls = [self.p.balls[i] for i in sorted(committed) if i in self.p.balls]
            x = hit[1]
            if (
                balls
                and x is not None
                and any(np.linalg.norm(x[j] - c) > t * (1 + 1e-12) for j, c, t in balls)
            ):
                hit = polytope.project_with_balls(self.p.s, a, b, balls)
                if math.isnan(hit[0]):  # the solver failed: the node is dropped, and nothing is exact
                    self.failed = True
                    hit = (math.inf, None)
            self.cache[committed] = hit
        return hit

    def run(self, budget: int) -> tuple[float, float]:
        """(upper bound, lower bound) of the distance."""
        counter = itertools.count()
        start = frozenset[int]()
        d0, x0 = self.solve(start)
        heap: list[tuple[float, int, frozenset[int], tuple[Tree, ...]]] = []
        if x0 is not None:
            heap.append((d0, next(counter), start, (self.tree,)))
        seen: set[tuple[frozenset[int], tuple[int, ...]]] = set()
        while heap:
            if self.nodes > budget:
                return math.inf, heap[0][0]
            d, _, committed, pending = heapq.heappop(heap)
            key = (committed, tuple(sorted(id(t) for t in pending)))
            if key in seen:
                continue
            seen.add(key)
            _, x = self.solve(committed)
            assert x is not None
            v = self.p.values(x)
            scale = TIGHT * (
                1 + np.abs(self.p.c) + np.abs(self.p.w).sum(-1) * float(np.abs(x).max(initial=0))
            )
            sat = np.where(self.p.strict, v < 0, v <= scale)
            slack = v < -scale
            member = np.zeros_like(sat)
            member[list(committed)] = True
            sat = sat | member  # the committed atoms: x is in the closure of their (nonempty) set
            slack = slack | member
            # the first pending subformula that fails at x, or holds only through an atom on its boundary
            # (points of the node's set near x may fail it): that one is expanded, which keeps every
            # point of the node's set in some child
            violated = None
            for i, t in enumerate(pending):
                witnesses: list[int] = []
                if not _witness(t, sat, slack, witnesses) or not all(slack[j] for j in witnesses):
                    violated = i
                    break
            if violated is None:  # x is the nearest point of the node's set
                return d, (-math.inf if self.failed else d)
            phi = pending[violated]
            rest = pending[:violated] + pending[violated + 1 :]
            if phi.kind == "false":
                continue
            if phi.kind == "atom":
                self._push(heap, counter, committed | {phi.atom}, rest)
            elif phi.kind == "and":
                heapq.heappush(heap, (d, next(counter), committed, rest + phi.args))
            else:
                for alt in phi.args:
                    if alt.kind == "atom":
                        self._push(heap, counter, committed | {alt.atom}, rest)
                    else:
                        heapq.heappush(heap, (d, next(counter), committed, rest + (alt,)))
        return math.inf, (-math.inf if self.failed else math.inf)

    def _push(
        self,
        heap: list[tuple[float, int, frozenset[int], tuple[Tree, ...]]],
        counter: itertools.count[int],
        committed: frozenset[int],
        pending: tuple[Tree, ...],
    ) -> None:
        d, x = self.solve(committed)
        if x is not None:
            heapq.heappush(heap, (d, next(counter), committed, pending))


def distance(tree: Tree, p: Problem, budget: int = NODE_BUDGET) -> tuple[float, float, bool]:
    """(upper bound, lower bound) of the distance from ``p.s`` to the set of ``tree`` within the box (equal
    when the search closed the gap), and whether a solver failed on some node (then nothing is exact)."""
    search = _Search(tree, p)
    ub, lb = search.run(budget)
    return ub, lb, search.failed
