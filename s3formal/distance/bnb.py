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
runs out, a dive from the best open node (always to the nearest child) gives an upper bound (or ``inf``),
reported as not exact.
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
BALL_MARGIN = 1e-6
"""With a ball in a node, its open set counts as empty unless its strict rows and balls can all be met
with this much slack (relative): above the ball solver's accuracy (about 1e-8), so a set thinner than this
counts as empty."""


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


_Node = tuple[float, int, frozenset[int], tuple["Tree", ...]]
"""(lower bound, tie-breaker, committed atoms, pending subformulas)."""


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
        self.counter = itertools.count()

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
            # with a ball, a strict row or ball may leave the set empty though its closure is not
            opened = any(self.p.strict[i] for i in committed if i in self.p.balls) or bool(strict.any())
            if (
                balls
                and opened
                and hit[1] is not None
                and not self._open_meets(hit[1], a, b, strict, committed)
            ):
                hit = (math.inf, None)
            self.cache[committed] = hit
        return hit

    def _open_meets(
        self, x: np.ndarray, a: np.ndarray, b: np.ndarray, strict: np.ndarray, committed: frozenset[int]
    ) -> bool:
        """Whether the node's set (its strict rows and balls open) is not empty, given the nearest point
        ``x`` of its closure: then its distance is the closure's (a convex set). ``x`` itself may lie in
        it; else the deepest point of the set must meet its strict rows and balls with a slack above
        ``BALL_MARGIN`` (:func:`s3formal.distance.polytope.interior_margin`)."""
        mine = [i for i in sorted(committed) if i in self.p.balls]
        if self._inside(x, a, b, strict, mine):
            return True
        balls = [(*self.p.balls[i], bool(self.p.strict[i])) for i in mine]
        tau = polytope.interior_margin(a, b, strict, balls)
        if math.isnan(tau):  # unsolved: the node is dropped, and nothing is exact
            self.failed = True
            return False
        size = 1.0 + max((abs(t) for _, _, t, _ in balls), default=0.0)
        return tau > BALL_MARGIN * size

    def _inside(
        self, x: np.ndarray, a: np.ndarray, b: np.ndarray, strict: np.ndarray, mine: list[int]
    ) -> bool:
        """Whether ``x`` satisfies the rows and the balls ``mine`` exactly (strict ones strictly)."""
        rows = a @ x
        if not bool(np.where(strict, rows < b, rows <= b).all()):
            return False
        for i in mine:
            j, c, t = self.p.balls[i]
            r = float(np.linalg.norm(x[j] - c))
            if not (r < t if self.p.strict[i] else r <= t):
                return False
        return True

    def run(self, budget: int) -> tuple[float, float]:
        """(upper bound, lower bound) of the distance."""
        d0, x0 = self.solve(frozenset())
        heap: list[_Node] = [(d0, next(self.counter), frozenset(), (self.tree,))] if x0 is not None else []
        seen: set[tuple[frozenset[int], tuple[int, ...]]] = set()
        while heap:
            if self.nodes > budget:  # out of budget: a dive from the best open node for an upper bound
                return self._dive(heap[0]), heap[0][0]
            node = heapq.heappop(heap)
            key = (node[2], tuple(sorted(id(t) for t in node[3])))
            if key in seen:
                continue
            seen.add(key)
            children = self._expand(node)
            if children is None:  # a leaf, taken best first: the optimum
                return node[0], (-math.inf if self.failed else node[0])
            for child in children:
                heapq.heappush(heap, child)
        return math.inf, (-math.inf if self.failed else math.inf)

    def _expand(self, node: _Node) -> list[_Node] | None:
        """The children of a node (their sets cover its set), or None when it is a leaf."""
        d, _, committed, pending = node
        _, x = self.solve(committed)
        assert x is not None
        v = self.p.values(x)
        scale = TIGHT * (1 + np.abs(self.p.c) + np.abs(self.p.w).sum(-1) * float(np.abs(x).max(initial=0)))
        member = np.zeros(len(v), dtype=bool)
        member[list(committed)] = True
        # the committed atoms: x is in the closure of their (nonempty) set
        sat = np.where(self.p.strict, v < 0, v <= scale) | member
        slack = (v < -scale) | member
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
            return None
        phi = pending[violated]
        rest = pending[:violated] + pending[violated + 1 :]
        if phi.kind == "false":
            return []
        if phi.kind == "and":
            return [(d, next(self.counter), committed, rest + phi.args)]
        alternatives = (phi,) if phi.kind == "atom" else phi.args
        out: list[_Node] = []
        for alt in alternatives:
            if alt.kind == "atom":
                grown = committed | {alt.atom}
                d_alt, x_alt = self.solve(grown)
                if x_alt is not None:
                    out.append((d_alt, next(self.counter), grown, rest))
            else:
                out.append((d, next(self.counter), committed, rest + (alt,)))
        return out

    def _dive(self, node: _Node, steps: int = 200) -> float:
        """Down from ``node``, always to the nearest child: the distance of the leaf reached (a point of
        the set: an upper bound), or inf."""
        for _ in range(steps):
            children = self._expand(node)
            if children is None:
                return node[0]
            if not children:
                return math.inf
            node = min(children)
        return math.inf


def distance(tree: Tree, p: Problem, budget: int = NODE_BUDGET) -> tuple[float, float, bool]:
    """(upper bound, lower bound) of the distance from ``p.s`` to the set of ``tree`` within the box (equal
    when the search closed the gap), and whether a solver failed on some node (then nothing is exact)."""
    search = _Search(tree, p)
    ub, lb = search.run(budget)
    return ub, lb, search.failed
