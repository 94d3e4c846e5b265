"""Atoms of a disjunct and their closed-form geometry, batched in torch.

Each single comparison becomes ``g(s) <= 0`` over the state coordinates ``s`` (the state components the
formula mentions). Local rules recognise four shapes, for which the distance to the atom's set and the
nearest point have closed forms:

* halfspace ``w . s + c <= 0`` (``g`` affine in ``s``);
* ball ``||A s + b||_p <= t`` and outside of a ball ``||A s + b||_p >= t``, for ``p`` in {1, 2, inf} (ball:
  {2, inf}), where ``A`` selects distinct coordinates (as ``pos - h`` does) and ``b``, ``t`` may depend on the
  layout (a 2-norm plus or minus a parameter is moved to ``t``: ``norm(a) - 1 >= 0.5``);
* outside of a cone ``||A s + b||_2 >= w . s + c`` (``1.75 * w < norm(a) - 1``;
  :mod:`s3formal.distance.cone`).

Every other atom is *general*: its distance is bounded below by 0 only, and no candidate point comes from it.
The numbers (``w``, ``c``, ``A``, ``b``, ``t``) are read off by evaluating the affine parts at ``s = 0``
and at
the unit vectors, batched, so that layout-dependent coefficients need no symbolic algebra.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from s3formal.distance.cone import project_outside_cone
from s3formal.distance.ops import row_dot, row_norm
from s3formal.eval.compiler import ExprCompiler
from s3formal.eval.inputs import Batch
from s3formal.lang import ir

_REFS = (ir.ObjectRef, ir.ElemRef, ir.VarRef)


def is_param(e: ir.Expr) -> bool:
    """No state in ``e`` (numbers, objects, set elements): a parameter of the distance problem."""
    if isinstance(e, ir.StateRef):
        return False
    if isinstance(e, (ir.Num, ir.Inf, *_REFS)):
        return True
    return all(is_param(c) for c in ir.children(e))


def is_affine(e: ir.Expr) -> bool:
    """Affine in the state (curvature rule: sums, negation, products with a parameter, indexing)."""
    if is_param(e) or isinstance(e, ir.StateRef):
        return True
    if isinstance(e, ir.BinOp):
        if e.op in "+-":
            return is_affine(e.lhs) and is_affine(e.rhs)
        if e.op == "*":
            return (is_param(e.lhs) and is_affine(e.rhs)) or (is_param(e.rhs) and is_affine(e.lhs))
        return is_affine(e.lhs)  # '/' by a constant
    if isinstance(e, ir.Neg | ir.Index):
        return is_affine(ir.children(e)[0])
    if isinstance(e, ir.Vector):
        return all(is_affine(x) for x in e.items)
    if isinstance(e, ir.Call) and e.func == "dot":
        u, v = e.args
        return (is_param(u) and is_affine(v)) or (is_param(v) and is_affine(u))
    return False


def constant_coefficients(e: ir.Expr) -> bool:
    """For an affine ``e``: whether its coefficients on the state are numbers (no object multiplies a
    state), so that ``A`` is the same for every state and layout and can be read once."""
    if isinstance(e, ir.BinOp) and e.op == "*":
        const = [x for x in (e.lhs, e.rhs) if is_param(x)]
        return all(ir.is_ground(x) for x in const) and all(constant_coefficients(x) for x in (e.lhs, e.rhs))
    if isinstance(e, ir.Call) and e.func == "dot":
        return all(ir.is_ground(x) or not is_param(x) for x in e.args) and all(
            constant_coefficients(x) for x in e.args
        )
    return all(constant_coefficients(c) for c in ir.children(e))


@dataclass(frozen=True)
class AtomShape:
    """An atom ``g(s) <= 0`` classified by the local rules.

    ``kind`` is ``"halfspace"`` (``affine`` is g), ``"ball"`` / ``"outside"`` (``affine`` is the vector
    ``A s + b`` inside the norm, ``bound`` is ``t``, ``p`` the order), ``"cone"`` (``affine`` as for a ball,
    ``bound`` the affine level ``w . s + c`` that the 2-norm is at least) or ``"general"``.
    """

    kind: str
    atom: ir.Compare
    affine: ir.Expr | None = None
    bound: ir.Expr | None = None
    p: float = 2.0

    @property
    def strict(self) -> bool:
        """A strict comparison: its set is open, and may be empty where its closure is not."""
        return self.atom.ops[0] in ("<", ">")


def _sides(a: ir.Compare) -> tuple[ir.Expr, ir.Expr]:
    """(lo, hi) with the atom meaning ``lo <= hi`` (or ``lo < hi``: see :attr:`AtomShape.strict`)."""
    lhs, rhs = a.args
    return (lhs, rhs) if a.ops[0] in ("<", "<=") else (rhs, lhs)


def _norm_parts(e: ir.Expr) -> tuple[ir.Expr, float] | None:
    if isinstance(e, ir.Call) and e.func == "norm" and is_affine(e.args[0]):
        order = e.args[1]
        p = math.inf if isinstance(order, ir.Inf) else order.value  # type: ignore[attr-defined]
        return e.args[0], p
    if isinstance(e, ir.Call) and e.func == "abs" and is_affine(e.args[0]):
        return e.args[0], 2.0
    return None


def _norm_plus(e: ir.Expr) -> tuple[ir.Expr, ir.Expr | None] | None:
    """``e = norm(u) + r`` (the 2-norm of an affine ``u``, ``r`` affine, or None for no ``r``):
    ``(u, r)``."""
    if isinstance(e, ir.Call) and e.func == "norm":
        parts = _norm_parts(e)
        return (parts[0], None) if parts is not None and parts[1] == 2.0 else None
    if isinstance(e, ir.BinOp) and e.op in "+-":
        inner = _norm_plus(e.lhs)
        if inner is not None and inner[1] is None and is_affine(e.rhs):
            return inner[0], (e.rhs if e.op == "+" else ir.Neg(e.rhs))
        inner = _norm_plus(e.rhs) if e.op == "+" else None
        if inner is not None and inner[1] is None and is_affine(e.lhs):
            return inner[0], e.lhs
    return None


def classify(a: ir.Compare) -> AtomShape:
    lo, hi = _sides(a)
    if is_affine(lo) and is_affine(hi):
        return AtomShape("halfspace", a, ir.BinOp("-", lo, hi))
    n_lo, n_hi = _norm_parts(lo), _norm_parts(hi)
    if n_lo is not None and is_param(hi) and n_lo[1] in (2.0, math.inf):
        return AtomShape("ball", a, n_lo[0], hi, n_lo[1])
    if n_hi is not None and is_param(lo) and n_hi[1] in (1.0, 2.0, math.inf):
        return AtomShape("outside", a, n_hi[0], lo, n_hi[1])
    plus = _norm_plus(hi)
    if plus is not None and is_affine(lo):
        # norm(u) + r >= lo: norm(u) >= lo - r, the outside of a ball (lo - r a parameter) or of a cone
        level = lo if plus[1] is None else ir.BinOp("-", lo, plus[1])
        return AtomShape("outside" if is_param(level) else "cone", a, plus[0], level, 2.0)
    plus = _norm_plus(lo)
    if plus is not None and plus[1] is not None and is_param(hi) and is_param(plus[1]):
        return AtomShape("ball", a, plus[0], ir.BinOp("-", hi, plus[1]), 2.0)
    return AtomShape("general", a)


class AffineReader:
    """Reads ``A`` and ``b`` of an affine expression ``u(s) = A s + b`` by batched evaluation."""

    def __init__(self, cols: list[int], dtype: torch.dtype) -> None:
        self.cols = cols
        self.comp = ExprCompiler(dtype)

    def compile(self, e: ir.Expr) -> Callable[[Batch], torch.Tensor]:
        fn, dim = self.comp.expr(e, ())
        return (lambda b: fn(b).unsqueeze(-1)) if dim == 0 else fn

    def read(
        self, fn: Callable[[Batch], torch.Tensor], b: Batch, known: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(A, b): A is (B, K, n), b is (B, K); K = 1 for a real-valued expression. ``known``: an A
        (1, K, n) that holds for every state (constant coefficients), so only b is evaluated."""
        n = b.size
        base = b.obs.clone()
        base[:, self.cols] = 0.0
        probe = Batch(base, b.objects, b.sets)
        # results may be views of ``base``, which is changed in place below: take copies
        offset = torch.broadcast_to(fn(probe), (n, -1)).clone()
        if known is not None:
            return known.expand(n, -1, -1), offset
        columns = []
        for c in self.cols:
            base[:, c] = 1.0
            columns.append(torch.broadcast_to(fn(probe), (n, offset.shape[-1])) - offset)
            base[:, c] = 0.0
        return torch.stack(columns, dim=-1), offset


@dataclass(frozen=True)
class Geom:
    """The numbers of one atom for a batch: ``kind`` halfspace (``w`` (B, n), ``c`` (B,)), ball/outside
    (``idx`` (B, K) selected coordinates, ``off`` (B, K), ``bound`` (B,), order ``p``) or cone (``idx``,
    ``off`` and the level ``w . s + c``)."""

    kind: str
    w: torch.Tensor | None = None
    c: torch.Tensor | None = None
    idx: torch.Tensor | None = None
    off: torch.Tensor | None = None
    bound: torch.Tensor | None = None
    p: float = 2.0
    strict: bool = False

    def take(self, rows: torch.Tensor) -> Geom:
        def pick(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t[rows]

        w, c, idx, off, bound = (pick(x) for x in (self.w, self.c, self.idx, self.off, self.bound))
        return Geom(self.kind, w, c, idx, off, bound, self.p, self.strict)

    def distance(self, s: torch.Tensor) -> torch.Tensor:
        """The distance to the atom's closure alone (the fast path's answer with no box), without the
        nearest point: a few batched operations."""
        if self.kind == "halfspace":
            assert self.w is not None and self.c is not None
            wn = torch.linalg.vector_norm(self.w, dim=-1)
            if self.w.shape[0] == 1 and float(wn[0]) > 0:  # static: one matrix-vector product
                return torch.addmv(self.c / wn, s, self.w[0] / wn).clamp_(min=0)
            viol = row_dot(s, self.w) + self.c
            if bool((wn > 0).all()):
                return viol.clamp(min=0) / wn
            return self.project(s).dist
        if self.kind == "cone":
            return self.project(s).dist
        assert self.idx is not None and self.off is not None and self.bound is not None
        if self.p != 2.0:
            return self.project(s).dist
        if self.idx.shape[-1] == s.shape[-1] and _identity(self.idx):
            sel = s
        else:
            sel = torch.gather(s, 1, self.idx.expand(s.shape[0], -1))
        r = row_norm(sel + self.off)
        if self.kind == "ball":
            empty = (self.bound <= 0) if self.strict else (self.bound < 0)
            d = (r - self.bound).clamp(min=0)
            return torch.where(empty, math.inf, d) if bool(empty.any()) else d
        return (self.bound - r).clamp(min=0)

    def project(self, s: torch.Tensor) -> Projection:
        """The nearest point of the atom's closure (for a strict atom whose set is empty: none)."""
        if self.kind == "halfspace":
            return project_halfspace(s, self.w, self.c, self.strict)  # type: ignore[arg-type]
        if self.kind == "ball":
            return project_ball(s, self.idx, self.off, self.bound, self.p, self.strict)  # type: ignore[arg-type]
        if self.kind == "cone":
            return Projection(*project_outside_cone(s, self.idx, self.off, self.w, self.c, self.strict))  # type: ignore[arg-type]
        return project_outside(s, self.idx, self.off, self.bound, self.p)  # type: ignore[arg-type]


def _identity(idx: torch.Tensor) -> bool:
    """Whether every row of ``idx`` selects all coordinates in order (then no gather is needed)."""
    return bool((idx == torch.arange(idx.shape[-1])).all())


def selection(mat: torch.Tensor) -> torch.Tensor | None:
    """If every row of every A (B, K, n) is a distinct unit basis vector: the (B, K) column indices."""
    if mat.shape[1] > mat.shape[2]:
        return None
    ones = torch.isclose(mat, torch.ones((), dtype=mat.dtype))
    zeros = mat == 0
    if not bool((ones | zeros).all()) or not bool((ones.sum(-1) == 1).all()):
        return None
    idx = ones.to(torch.int64).argmax(-1)
    if mat.shape[1] > 1 and bool((idx.sort(-1).values.diff(dim=-1) == 0).any()):
        return None
    return idx


@dataclass(frozen=True)
class Projection:
    """Per state: the distance to an atom's set (a lower bound for any conjunction containing it) and a
    nearest point of that set (``inf`` distance and NaN point where the set is empty)."""

    dist: torch.Tensor
    point: torch.Tensor


def project_halfspace(s: torch.Tensor, w: torch.Tensor, c: torch.Tensor, strict: bool = False) -> Projection:
    """Onto ``w . s + c <= 0`` (``< 0`` when ``strict``); ``s`` (B, n), ``w`` (B, n), ``c`` (B,)."""
    viol = (w * s).sum(-1) + c
    wn = torch.linalg.vector_norm(w, dim=-1)
    flat = wn == 0
    step = torch.where(flat, 0.0, viol.clamp(min=0) / torch.where(flat, 1.0, wn) ** 2)
    point = s - step.unsqueeze(-1) * w
    empty = flat & ((c >= 0) if strict else (c > 0))
    dist = torch.where(
        flat, torch.where(empty, math.inf, 0.0), viol.clamp(min=0) / torch.where(flat, 1.0, wn)
    )
    point = torch.where(empty.unsqueeze(-1), math.nan, point)
    return Projection(dist, point)


def project_ball(
    s: torch.Tensor, idx: torch.Tensor, off: torch.Tensor, t: torch.Tensor, p: float, strict: bool = False
) -> Projection:
    """Onto ``||s[idx] + off||_p <= t`` (p = 2 or inf; ``< t`` when ``strict``: empty for ``t <= 0``)."""
    y = torch.gather(s, 1, idx) + off
    if p == 2.0:
        r = torch.linalg.vector_norm(y, dim=-1)
        scale = torch.where(r > t, t / torch.where(r > 0, r, 1.0), 1.0)
        y2 = y * scale.unsqueeze(-1)
    else:
        y2 = torch.maximum(torch.minimum(y, t.unsqueeze(-1)), -t.unsqueeze(-1))
    point = s.scatter(1, idx, y2 - off)
    dist = torch.linalg.vector_norm(y2 - y, dim=-1)
    empty = (t <= 0) if strict else (t < 0)
    return Projection(torch.where(empty, math.inf, dist), torch.where(empty.unsqueeze(-1), math.nan, point))


def project_outside(
    s: torch.Tensor, idx: torch.Tensor, off: torch.Tensor, t: torch.Tensor, p: float
) -> Projection:
    """Onto ``||s[idx] + off||_p >= t`` (p = 1, 2 or inf): the nearest point of the ball's boundary."""
    y = torch.gather(s, 1, idx) + off
    k = y.shape[-1]
    if p == 2.0:
        r = torch.linalg.vector_norm(y, dim=-1)
        e0 = torch.zeros_like(y)
        e0[:, 0] = 1.0
        direction = torch.where((r > 0).unsqueeze(-1), y / torch.where(r > 0, r, 1.0).unsqueeze(-1), e0)
        y2 = torch.where((r < t).unsqueeze(-1), direction * t.unsqueeze(-1), y)
    elif math.isinf(p):
        r = y.abs().amax(-1)
        i = y.abs().argmax(-1, keepdim=True)
        sign = torch.where(torch.gather(y, 1, i) >= 0, 1.0, -1.0)
        y2 = torch.where((r < t).unsqueeze(-1), y.scatter(1, i, sign * t.unsqueeze(-1)), y)
    else:  # p == 1: the facet of the orthant of y
        r = y.abs().sum(-1)
        sigma = torch.where(y >= 0, 1.0, -1.0)
        y2 = torch.where((r < t).unsqueeze(-1), y + ((t - r) / k).unsqueeze(-1) * sigma, y)
    point = s.scatter(1, idx, y2 - off)
    dist = torch.linalg.vector_norm(y2 - y, dim=-1)
    return Projection(dist, point)


def outside_directions(
    s: torch.Tensor, idx: torch.Tensor, off: torch.Tensor, t: torch.Tensor, p: float
) -> list[torch.Tensor]:
    """Extra candidates on the boundary of ``||s[idx] + off||_p >= t``: the points at norm ``t`` along the
    coordinate axes and (in 2D) the diagonals, for when the radial direction is blocked by another atom."""
    k = idx.shape[-1]
    dirs = []
    for i in range(k):
        for sign in (1.0, -1.0):
            e = torch.zeros(k, dtype=s.dtype)
            e[i] = sign
            dirs.append(e)
    if k == 2:
        for a, c in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            v = torch.tensor([a, c], dtype=s.dtype)
            dirs.append(v / torch.linalg.vector_norm(v, ord=p))
    out = []
    for d in dirs:
        y2 = d.unsqueeze(0) * t.unsqueeze(-1)
        out.append(s.scatter(1, idx, y2 - off))
    return out


def circle_intersections(
    s: torch.Tensor,
    idx: torch.Tensor,
    off1: torch.Tensor,
    t1: torch.Tensor,
    off2: torch.Tensor,
    t2: torch.Tensor,
) -> list[torch.Tensor]:
    """The (up to two) points where two circles ``||s[idx] + off_j|| = t_j`` in the same 2D coordinates meet
    (NaN where they do not): candidates for the nearest point outside both disks."""
    c1, c2 = -off1, -off2  # centres in the selected coordinates
    d_vec = c2 - c1
    d = torch.linalg.vector_norm(d_vec, dim=-1)
    ok = (d > 0) & (d <= t1 + t2) & (d >= (t1 - t2).abs())
    safe = torch.where(ok, d, 1.0)
    a = (t1**2 - t2**2 + safe**2) / (2 * safe)
    h = torch.sqrt((t1**2 - a**2).clamp(min=0))
    base = c1 + (a / safe).unsqueeze(-1) * d_vec
    perp = torch.stack([-d_vec[:, 1], d_vec[:, 0]], dim=-1) / safe.unsqueeze(-1)
    out = []
    for sign in (1.0, -1.0):
        y2 = base + sign * h.unsqueeze(-1) * perp
        y2 = torch.where(ok.unsqueeze(-1), y2, math.nan)
        out.append(s.scatter(1, idx, y2))
    return out
