"""What the distance of one formula needs, prepared once: its coordinates and box, and per layout shape
(the sets' sizes) the expanded, lifted formula with its atoms classified and its DNF.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch

from s3formal.distance.atoms import AffineReader, AtomShape, Geom, classify, constant_coefficients, selection
from s3formal.distance.bnb import Tree, build_tree
from s3formal.distance.convex import ConvexDisjunct, NotConvex
from s3formal.distance.lift import lift
from s3formal.distance.verify import exact_truth, has_strict
from s3formal.eval.compiler import FormulaCompiler
from s3formal.eval.inputs import Batch
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.normal import Disjunct, NormalFormTooLarge, dnf, expand
from s3formal.lang.resolve import Spec


def not_convex() -> tuple[type[Exception], ...]:
    """What building a cvxpy problem raises for a disjunct that is not convex (or not translatable) in the
    state: our :class:`NotConvex`, the curvature rules' own errors, and cvxpy's ValueError for an
    unsupported shape (cvxpy is imported on first use)."""
    import cvxpy as cp

    return (NotConvex, cp.error.DCPError, cp.error.DPPError, ValueError)


def _static(e: ir.Expr | None) -> bool:
    """No layout value in ``e`` (then its numbers are the same for every state)."""
    if e is None:
        return True
    if isinstance(e, ir.ObjectRef | ir.ElemRef | ir.VarRef):
        return False
    return all(_static(c) for c in ir.children(e))


class Target:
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
        contiguous = bool(self.cols) and self.cols == list(range(self.cols[0], self.cols[0] + len(self.cols)))
        self.index: slice | list[int] = slice(self.cols[0], self.cols[-1] + 1) if contiguous else self.cols
        """How to take the coordinates from ``obs`` (a slice, a view, where they are contiguous)."""
        self.lo = torch.tensor([lo for lo, _ in self.bounds], dtype=dtype)
        self.hi = torch.tensor([hi for _, hi in self.bounds], dtype=dtype)
        self.reader = AffineReader(self.cols, dtype)
        # candidates are verified against the whole formula, quantifiers vectorised (one pass for all atoms)
        self.truth_fn = exact_truth(formula, dtype)
        self.strict = has_strict(formula)
        self.margin_fn = FormulaCompiler(dtype).margin(formula)
        self.sets = list(spec.sets)
        self._groups: dict[tuple[int, ...], GroupPlan] = {}

    def box(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        return self.lo, self.hi

    def plans(self, sizes: tuple[int, ...], dnf_limit: int) -> GroupPlan:
        """The plan for a layout with these set sizes."""
        if sizes not in self._groups:
            size_map = {s.name: n for s, n in zip(self.sets, sizes, strict=True)}
            dims = {s.name: s.type.dim for s in self.sets}
            self._groups[sizes] = GroupPlan(lift(nnf(expand(self.formula, size_map, dims))), self, dnf_limit)
        return self._groups[sizes]


class GroupPlan:
    """The lifted formula for one layout shape: its distinct atoms (classified) and, when it is small
    enough, its DNF (``disjuncts`` is None past ``dnf_limit``)."""

    def __init__(self, formula: ir.Formula, target: Target, dnf_limit: int) -> None:
        self.formula = formula
        self.target = target
        self.index: dict[ir.Compare, int] = {}
        self.tree: Tree = build_tree(formula, self.index)
        self.atoms = list(self.index)
        self.shapes = [classify(a) for a in self.atoms]
        # the branch and bound takes halfspaces and 2-norm balls (closed or open)
        self.polyhedral = all(
            sh.kind == "halfspace" or (sh.kind == "ball" and sh.p == 2.0) for sh in self.shapes
        )
        try:
            disjuncts: list[Disjunct] | None = dnf(formula, dnf_limit)
        except NormalFormTooLarge:
            disjuncts = None
        self.disjuncts = (
            None
            if disjuncts is None
            else [DisjunctPlan(d, target, [self.index[_key(a)] for a in d]) for d in disjuncts]
        )
        comp = FormulaCompiler(target.dtype)
        self.affine_fns = [
            target.reader.compile(sh.affine) if sh.affine is not None else None for sh in self.shapes
        ]
        self.bound_fns = [
            comp.expr(sh.bound, ())[0] if sh.bound is not None and sh.kind != "cone" else None
            for sh in self.shapes
        ]
        # a cone's level is affine in the state: read like a halfspace
        self.level_fns = [
            target.reader.compile(sh.bound) if sh.kind == "cone" and sh.bound is not None else None
            for sh in self.shapes
        ]
        self.static = [_static(sh.affine) and _static(sh.bound) for sh in self.shapes]
        self.constant = [sh.affine is not None and constant_coefficients(sh.affine) for sh in self.shapes]
        self._static_geoms: dict[int, Geom | None] = {}
        self._fixed: dict[int, tuple[torch.Tensor, torch.Tensor | None]] = {}

    def geoms(self, b: Batch) -> list[Geom | None]:
        """Each atom's numbers for this batch (None: no closed form); static atoms are read once."""
        out: list[Geom | None] = []
        for i, sh in enumerate(self.shapes):
            if self.affine_fns[i] is None:
                out.append(None)
            elif self.static[i]:
                if i not in self._static_geoms:
                    probe = Batch(torch.zeros(1, b.obs.shape[1], dtype=b.obs.dtype), b.objects, b.sets)
                    self._static_geoms[i] = self._read(i, sh, probe)
                out.append(self._static_geoms[i])  # batch 1: broadcast, or expanded by expand()
            else:
                out.append(self._read(i, sh, b))
        return out

    def _read(self, i: int, sh: AtomShape, b: Batch) -> Geom | None:
        fn, bfn = self.affine_fns[i], self.bound_fns[i]
        assert fn is not None
        fixed = self._fixed.get(i)
        mat, off = self.target.reader.read(fn, b, fixed[0] if fixed else None)
        if sh.kind == "halfspace":
            if self.constant[i] and fixed is None:
                self._fixed[i] = (mat[:1].clone(), None)
            return Geom("halfspace", w=mat[:, 0, :], c=off[:, 0], strict=sh.strict)
        n = b.size
        if fixed is not None:
            idx = None if fixed[1] is None else fixed[1].expand(n, -1)
        else:
            idx = selection(mat)
            if self.constant[i]:
                self._fixed[i] = (mat[:1].clone(), None if idx is None else idx[:1].clone())
        if idx is None:
            return None
        level = self.level_fns[i]
        if level is not None:
            w, c = self.target.reader.read(level, b)
            return Geom("cone", w=w[:, 0, :], c=c[:, 0], idx=idx, off=off, p=2.0, strict=sh.strict)
        assert bfn is not None  # ball and outside atoms always have a bound
        bound = torch.broadcast_to(bfn(b), (n,)).to(self.target.dtype)
        return Geom(sh.kind, idx=idx, off=off, bound=bound, p=sh.p, strict=sh.strict)


def expand_geoms(geoms: list[Geom | None], n: int) -> list[Geom | None]:
    """Geoms with a batch of 1 (static atoms) repeated to ``n`` states."""
    return [None if g is None else _expand(g, n) for g in geoms]


def _key(a: ir.Compare) -> ir.Compare:
    return ir.Compare(a.ops, a.args)


def _expand(g: Geom, n: int) -> Geom:
    def ex(t: torch.Tensor | None) -> torch.Tensor | None:
        return None if t is None else t.expand((n,) + tuple(t.shape[1:]))

    return Geom(g.kind, ex(g.w), ex(g.c), ex(g.idx), ex(g.off), ex(g.bound), g.p, g.strict)


class DisjunctPlan:
    """One disjunct of a group's DNF: its atoms (and their indices among the group's atoms)."""

    def __init__(self, atoms: Disjunct, target: Target, which: list[int]) -> None:
        self.atoms = atoms
        self.which = which
        self.target = target
        self.shapes = [classify(a) for a in atoms]
        conj: ir.Formula = (
            ir.And(tuple(atoms)) if len(atoms) > 1 else (atoms[0] if atoms else ir.BoolConst(True))
        )
        self.margin_fn: Callable[[Batch], torch.Tensor] = FormulaCompiler(target.dtype).margin(conj)
        self.truth_fn: Callable[[Batch], torch.Tensor] = exact_truth(conj, target.dtype)
        self.strict = any(sh.strict for sh in self.shapes)
        self.fast_cache: dict[str, Any] = {}  # the merged box of a disjunct of static coordinate bounds
        self.recognised_convex = all(sh.kind in ("halfspace", "ball") for sh in self.shapes)
        self._convex: ConvexDisjunct | None | bool = False  # False: not built yet
        self._convex_part: ConvexDisjunct | None | bool = False
        self._part_margin: Callable[[Batch], torch.Tensor] | None = None

    def part_margin_fn(self) -> Callable[[Batch], torch.Tensor]:
        """The margin of the atoms in :attr:`convex_part` (their conjunction)."""
        part = self.convex_part
        if self._part_margin is None:
            atoms = part.atoms if part is not None else ()
            conj: ir.Formula = (
                ir.And(tuple(atoms)) if len(atoms) > 1 else (atoms[0] if atoms else ir.BoolConst(True))
            )
            self._part_margin = FormulaCompiler(self.target.dtype).margin(conj)
        return self._part_margin

    @property
    def convex_part(self) -> ConvexDisjunct | None:
        """For a non-convex disjunct: the cvxpy problem of its atoms that are convex on their own (None
        when there are none), built on first use."""
        if self._convex_part is False:
            unbounded = [(-math.inf, math.inf)] * len(self.target.cols)
            keep = []
            for a in self.atoms:
                try:
                    ConvexDisjunct((a,), self.target.cols, unbounded, chunk=1)
                except not_convex():
                    continue
                keep.append(a)
            self._convex_part = None
            if keep and len(keep) < len(self.atoms):
                try:
                    self._convex_part = ConvexDisjunct(
                        keep, self.target.cols, self.target.bounds, label=self.target.label
                    )
                except not_convex():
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
            except not_convex():
                self._convex = None
        return self._convex  # type: ignore[return-value]
