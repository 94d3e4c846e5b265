"""What a constraint reads, and which of those reads reach its margin by NaN propagation.

The compiled margin propagates NaN (see :mod:`s3formal.eval.compiler`); an input whose NaN may not reach an
atom gets an explicit check, and :func:`unpropagated_reads` decides statically which inputs need one.
"""

from __future__ import annotations

from typing import Any

from s3formal.lang import ir
from s3formal.lang.resolve import Constraint, Spec
from s3formal.lang.walk import Walker


class _Reads(Walker[None]):
    """The components of each input that the atoms read in full, outside any guard.

    Expression rules take ``(partial, comp)``: ``partial`` when under an index of a compound vector
    expression, which reads one component of each value below it (so no value below counts as read in
    full: each keeps its explicit check); ``comp`` the component read when directly under an index.
    """

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.stack: list[tuple[str, bool]] = []  # enclosing quantifiers: (variable, its set may be empty)
        self.used: dict[str, set[int] | None] = {}  # key -> components used (None: the whole value)

    def guarded(self, after_var: str | None = None) -> bool:
        """Whether a quantifier that may range over an empty set encloses this point (inside the
        binding of ``after_var``, when given)."""
        start = 0
        if after_var is not None:
            start = max(i for i, (v, _) in enumerate(self.stack) if v == after_var) + 1
        return any(maybe_empty for _, maybe_empty in self.stack[start:])

    def note(self, key: str, comp: int | None) -> None:
        if comp is None or self.used.get(key, set()) is None:
            self.used[key] = None
        else:
            self.used.setdefault(key, set()).add(comp)  # type: ignore[union-attr]

    def read(self, key: str, partial: bool, comp: int | None, var: str | None = None) -> None:
        # a variable's own set being empty is harmless: then it has no elements to be NaN
        if self.guarded(var):
            return
        if partial:
            self.used.setdefault(key, set())
        else:
            self.note(key, comp)

    # -- expressions ----------------------------------------------------------------------------------
    def walk_StateRef(self, e: ir.StateRef, partial: bool, comp: int | None) -> None:
        self.read("s:" + e.name, partial, comp)

    def walk_ObjectRef(self, e: ir.ObjectRef, partial: bool, comp: int | None) -> None:
        self.read("o:" + e.name, partial, comp)

    def walk_VarRef(self, e: ir.VarRef, partial: bool, comp: int | None) -> None:
        self.read("v:" + e.set_name, partial, comp, e.name)

    def walk_Index(self, e: ir.Index, partial: bool, comp: int | None) -> None:
        self.walk(e.base, partial or comp is not None, e.index)

    def walk_Pow(self, e: ir.Pow, partial: bool, comp: int | None) -> None:
        if e.exp != 0:  # x^0 reads nothing
            self.below(e, partial, comp)

    def below(self, e: ir.Expr, partial: bool, comp: int | None) -> None:
        for child in ir.children(e):
            self.walk(child, partial or comp is not None, None)

    walk_Vector = walk_Neg = walk_BinOp = walk_Call = below

    def nothing(self, e: Any, *args: Any) -> None:
        return None

    walk_Num = walk_Inf = walk_ElemRef = walk_BoolConst = nothing

    # -- formulas -------------------------------------------------------------------------------------
    def walk_Compare(self, f: ir.Compare) -> None:
        for a in f.args:
            self.walk(a, False, None)

    def walk_Not(self, f: ir.Not) -> None:
        self.walk(f.arg)

    def walk_And(self, f: ir.And | ir.Or) -> None:
        for sub in f.args:
            self.walk(sub)

    walk_Or = walk_And

    def walk_Implies(self, f: ir.Implies | ir.Iff) -> None:
        self.walk(f.lhs)
        self.walk(f.rhs)

    walk_Iff = walk_Implies

    def walk_Quant(self, f: ir.Quant) -> None:
        self.stack.append((f.var, not self.spec.object_set(f.set_name).count))
        self.walk(f.body)
        self.stack.pop()


def unpropagated_reads(c: Constraint, spec: Spec) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """The (states, objects, sets) that ``c`` reads but whose NaN may not reach its margin.

    A read reaches the margin when some atom uses the whole value, or every component of it, outside
    ``^0`` and outside the body of a quantifier over a set that may be empty at runtime: every operation
    on the way to the margin (arithmetic, ``min``/``max``, norms, the connectives, and the quantifiers
    over their valid elements) propagates NaN. A set's own elements reach it whenever it is non-empty.
    """
    reads = _Reads(spec)
    reads.walk(c.formula)
    used = reads.used

    def full(key: str, size: int) -> bool:
        comps = used.get(key, set())
        return comps is None or len(comps) >= max(size, 1)

    states = tuple(s for s in c.states if not full("s:" + s, spec.state(s).size))
    objects = tuple(
        o.name for o in spec.objects if o.name in c.objects and not full("o:" + o.name, o.type.dim)
    )
    sets = tuple(s for s in c.sets if not full("v:" + s, spec.object_set(s).type.dim))
    return states, objects, sets
