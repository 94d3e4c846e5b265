"""Quantifier expansion and disjunctive normal form.

:func:`expand` replaces every quantifier over a set of known size by the conjunction (``forall``) or the
disjunction (``exists``) of its body over the set's elements, each quantified variable becoming an
:class:`~s3formal.lang.ir.ElemRef`. :func:`dnf` turns a quantifier-free formula into a list of disjuncts,
each a tuple of single comparisons (``a op b``), with a size limit instead of an exponential blow-up.
:func:`cnf` is the dual (clauses of single comparisons), and :func:`tseitin` the linear-size CNF with fresh
definition variables (equisatisfiable, not equivalent) for when the plain CNF is too large.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Union

from s3formal.errors import NormalFormTooLarge
from s3formal.lang import ir
from s3formal.lang.nnf import nnf

Atom = ir.Compare
"""A single comparison ``args[0] ops[0] args[1]``."""
Disjunct = tuple[Atom, ...]


def substitute(e: ir.Expr, var: str, by: ir.Expr) -> ir.Expr:
    """``e`` with the quantified variable ``var`` replaced by ``by``."""
    if isinstance(e, ir.VarRef):
        return by if e.name == var else e
    if isinstance(e, ir.Vector):
        return ir.Vector(tuple(substitute(x, var, by) for x in e.items), e.span)
    if isinstance(e, ir.Index):
        return ir.Index(substitute(e.base, var, by), e.index, e.span)
    if isinstance(e, ir.Neg):
        return ir.Neg(substitute(e.arg, var, by), e.span)
    if isinstance(e, ir.Pow):
        return ir.Pow(substitute(e.base, var, by), e.exp, e.span)
    if isinstance(e, ir.BinOp):
        return ir.BinOp(e.op, substitute(e.lhs, var, by), substitute(e.rhs, var, by), e.span)
    if isinstance(e, ir.Call):
        return ir.Call(e.func, tuple(substitute(a, var, by) for a in e.args), e.span)
    return e


def _subst_f(f: ir.Formula, var: str, by: ir.Expr) -> ir.Formula:
    if isinstance(f, ir.Compare):
        return ir.Compare(f.ops, tuple(substitute(a, var, by) for a in f.args), f.span)
    if isinstance(f, ir.Not):
        return ir.Not(_subst_f(f.arg, var, by), f.span)
    if isinstance(f, ir.And | ir.Or):
        return type(f)(tuple(_subst_f(a, var, by) for a in f.args), f.span)
    if isinstance(f, ir.Implies | ir.Iff):
        return type(f)(_subst_f(f.lhs, var, by), _subst_f(f.rhs, var, by), f.span)
    if isinstance(f, ir.Quant):
        body = f.body if f.var == var else _subst_f(f.body, var, by)
        return ir.Quant(f.universal, f.var, f.set_name, body, f.span, f.var_span, f.set_span)
    return f


def expand(f: ir.Formula, sizes: Mapping[str, int], dims: Mapping[str, int]) -> ir.Formula:
    """``f`` with every quantifier expanded over ``sizes[set]`` elements of dimension ``dims[set]``."""
    if isinstance(f, ir.Quant):
        n = sizes[f.set_name]
        if n == 0:
            return ir.BoolConst(f.universal, f.span)
        parts = tuple(
            expand(_subst_f(f.body, f.var, ir.ElemRef(f.set_name, j, dims[f.set_name])), sizes, dims)
            for j in range(n)
        )
        if n == 1:
            return parts[0]
        return ir.And(parts, f.span) if f.universal else ir.Or(parts, f.span)
    if isinstance(f, ir.Not):
        return ir.Not(expand(f.arg, sizes, dims), f.span)
    if isinstance(f, ir.And | ir.Or):
        return type(f)(tuple(expand(a, sizes, dims) for a in f.args), f.span)
    if isinstance(f, ir.Implies | ir.Iff):
        return type(f)(expand(f.lhs, sizes, dims), expand(f.rhs, sizes, dims), f.span)
    return f


def dnf(f: ir.Formula, limit: int = 256, simplify: bool = False) -> list[Disjunct]:
    """The DNF of a quantifier-free formula: a list of conjunctions of single comparisons.

    ``[]`` is ``false``; ``[()]`` is ``true``. Raises :class:`NormalFormTooLarge` past ``limit`` disjuncts.
    With ``simplify`` the result goes through :func:`simplify_dnf` (off by default: the distance backend
    relies on the plain expansion's disjuncts).
    """
    out = _dnf(nnf(f), limit)
    return simplify_dnf(out) if simplify else out


def _dnf(f: ir.Formula, limit: int) -> list[Disjunct]:
    if isinstance(f, ir.BoolConst):
        return [()] if f.value else []
    if isinstance(f, ir.Compare):
        return [tuple(ir.Compare((op,), (f.args[i], f.args[i + 1]), f.span) for i, op in enumerate(f.ops))]
    if isinstance(f, ir.Or):
        out: list[Disjunct] = []
        for a in f.args:
            out += _dnf(a, limit)
            if len(out) > limit:
                raise NormalFormTooLarge(f"the DNF has more than {limit} disjuncts")
        return _dedupe(out)
    if isinstance(f, ir.And):
        acc: list[Disjunct] = [()]
        for a in f.args:
            part = _dnf(a, limit)
            if len(acc) * len(part) > limit:
                raise NormalFormTooLarge(f"the DNF has more than {limit} disjuncts")
            acc = _dedupe([x + y for x in acc for y in part])
        return acc
    raise TypeError(f"dnf expects a quantifier-free NNF formula, got {type(f).__name__}")


def _dedupe(ds: list[Disjunct]) -> list[Disjunct]:
    seen: set[Disjunct] = set()
    out = []
    for d in ds:
        key = tuple(dict.fromkeys(d))  # drop repeated atoms, keep order
        if key not in seen:
            seen.add(key)
            out.append(key)
    return out


# ---------------------------------------------------------------------------------------------------------
# Conjunctive normal form, simplification, and the Tseitin CNF
# ---------------------------------------------------------------------------------------------------------

Clause = tuple[Atom, ...]
"""A disjunction of single comparisons."""

_FLIP = {"<=": ">", "<": ">=", ">=": "<", ">": "<="}


def flip(a: Atom) -> Atom:
    """The exact negation of a single comparison (``a <= b`` is ``a > b``): negated truth and margin."""
    return ir.Compare((_FLIP[a.ops[0]],), a.args, a.span)


def _links(f: ir.Compare) -> list[Atom]:
    return [ir.Compare((op,), (f.args[i], f.args[i + 1]), f.span) for i, op in enumerate(f.ops)]


def cnf(f: ir.Formula, limit: int = 256, simplify: bool = True) -> list[Clause]:
    """The CNF of a quantifier-free formula: a list of clauses (disjunctions of single comparisons).

    The conventions mirror :func:`dnf`: ``[]`` is ``true`` (no clause), ``[()]`` is ``false`` (the empty
    clause). With ``simplify`` (the default) the result goes through :func:`simplify_cnf`. Raises
    :class:`NormalFormTooLarge` past ``limit`` clauses (then :func:`tseitin` is the linear-size
    alternative).
    """
    out = _cnf(nnf(f), limit)
    return simplify_cnf(out) if simplify else out


def _cnf(f: ir.Formula, limit: int) -> list[Clause]:
    if isinstance(f, ir.BoolConst):
        return [] if f.value else [()]
    if isinstance(f, ir.Compare):
        return [(a,) for a in _links(f)]
    if isinstance(f, ir.And):
        out: list[Clause] = []
        for a in f.args:
            out += _cnf(a, limit)
            if len(out) > limit:
                raise NormalFormTooLarge(f"the CNF has more than {limit} clauses")
        return _dedupe(out)
    if isinstance(f, ir.Or):
        acc: list[Clause] = [()]
        for a in f.args:
            part = _cnf(a, limit)
            if len(acc) * len(part) > limit:
                raise NormalFormTooLarge(f"the CNF has more than {limit} clauses")
            acc = simplify_cnf(_dedupe([x + y for x in acc for y in part]))
        return acc
    raise TypeError(f"cnf expects a quantifier-free NNF formula, got {type(f).__name__}")


def _simplify(groups: list[tuple[Atom, ...]]) -> list[tuple[Atom, ...]]:
    """Shared by CNF and DNF: drop repeated atoms, groups with an atom and its flip, absorbed groups."""
    kept: list[tuple[Atom, ...]] = []
    for g in groups:
        g = tuple(dict.fromkeys(g))
        atoms = set(g)
        if any(flip(a) in atoms for a in g):
            continue  # a clause with a and not a is true; a disjunct with both is false: drop it either way
        kept.append(g)
    kept = list(dict.fromkeys(kept))
    sets = [frozenset(g) for g in kept]
    out = []
    for i, g in enumerate(kept):
        # absorbed: a strict superset of another group, or an equal set seen earlier (a reordering)
        if any(j != i and (sets[j] < sets[i] or (sets[j] == sets[i] and j < i)) for j in range(len(kept))):
            continue
        out.append(g)
    return out


def simplify_cnf(clauses: list[Clause]) -> list[Clause]:
    """An equivalent, smaller CNF: no repeated atom in a clause, no clause holding an atom and its exact
    flip (it is ``true``), no clause that is a superset of another (absorption). ``true``/``false`` units
    never occur (the NNF's constants are folded while the clauses are built); the empty clause absorbs all.
    """
    return _simplify(clauses)


def simplify_dnf(disjuncts: list[Disjunct]) -> list[Disjunct]:
    """An equivalent, smaller DNF: the dual of :func:`simplify_cnf` (a disjunct holding an atom and its
    exact flip is ``false`` and dropped; a disjunct that is a superset of another is absorbed)."""
    return _simplify(disjuncts)


@dataclass(frozen=True)
class DefLit:
    """A Tseitin definition variable ``_t<index>`` (``positive``) or its negation."""

    index: int
    positive: bool = True

    def negate(self) -> DefLit:
        return DefLit(self.index, not self.positive)


Literal = Union[Atom, DefLit]  # noqa: UP007 - a runtime alias
TClause = tuple[Literal, ...]


@dataclass(frozen=True)
class TseitinCNF:
    """A Tseitin CNF: fresh boolean variables ``_t1 .. _tn`` name the ``and``/``or`` subformulas of the NNF.

    ``clauses`` are the definitions ``_tk <-> (l1 and ...)`` / ``_tk <-> (l1 or ...)`` written as clauses
    (over comparisons and definition literals), followed by the unit clause of the root. It is
    **equisatisfiable** with the input, not equivalent to it (it mentions the ``_tk``): each assignment of
    the original variables extends to exactly one assignment of the ``_tk`` satisfying the definitions,
    and the input holds iff that extension makes the root true, i.e. ``F(x) <-> exists t. CNF(x, t)``.
    ``definitions`` is the number of ``_tk``; ``root`` is the root literal (an atom when the input is one).
    """

    clauses: tuple[TClause, ...]
    definitions: int
    root: Literal | None  # None: the input folded to a constant (``clauses`` is then [] or [()])


def tseitin(f: ir.Formula) -> TseitinCNF:
    """The Tseitin CNF of a quantifier-free formula, linear in the size of its NNF (shared nodes once)."""
    g = nnf(f)
    clauses: list[TClause] = []
    memo: dict[int, Literal | bool] = {}
    keep: list[ir.Formula] = []
    count = 0

    def neg(lit: Literal) -> Literal:
        return lit.negate() if isinstance(lit, DefLit) else flip(lit)

    def go(h: ir.Formula) -> Literal | bool:
        nonlocal count
        hit = memo.get(id(h))
        if hit is not None:
            return hit
        out: Literal | bool
        if isinstance(h, ir.BoolConst):
            out = h.value
        elif isinstance(h, ir.Compare):
            links = _links(h)
            out = links[0] if len(links) == 1 else go(ir.And(tuple(links), h.span))
        elif isinstance(h, ir.And | ir.Or):
            conj = isinstance(h, ir.And)
            lits: list[Literal] = []
            out = None  # type: ignore[assignment]
            for a in h.args:
                la = go(a)
                if isinstance(la, bool):
                    if la != conj:  # a false conjunct / a true disjunct decides the node
                        out = la
                        break
                    continue
                if la not in lits:
                    lits.append(la)
            if out is None:
                if not lits:
                    out = conj
                elif len(lits) == 1:
                    out = lits[0]
                else:
                    count += 1
                    t = DefLit(count)
                    if conj:  # t -> l_i ; (l_1 and ...) -> t
                        clauses.extend((t.negate(), li) for li in lits)
                        clauses.append((t, *[neg(li) for li in lits]))
                    else:  # t -> (l_1 or ...) ; l_i -> t
                        clauses.append((t.negate(), *lits))
                        clauses.extend((neg(li), t) for li in lits)
                    out = t
        else:
            raise TypeError(f"tseitin expects a quantifier-free formula, got {type(h).__name__}")
        memo[id(h)] = out
        keep.append(h)
        return out

    root = go(g)
    if isinstance(root, bool):
        return TseitinCNF(() if root else ((),), 0, None)
    return TseitinCNF((*clauses, (root,)), count, root)


def fold_constants(f: ir.Formula) -> ir.Formula:
    """An equivalent formula without ``true``/``false`` inside ``and``/``or`` (a ``false`` conjunct or a
    ``true`` disjunct decides the node; the neutral ones are dropped), nested ``and``/``or`` of the same kind
    flattened, and repeated arguments dropped. Meant for quantifier-free NNF; shared nodes stay shared."""
    memo: dict[int, ir.Formula] = {}
    keep: list[ir.Formula] = []

    def go(g: ir.Formula) -> ir.Formula:
        hit = memo.get(id(g))
        if hit is not None:
            return hit
        out = g
        if isinstance(g, ir.And | ir.Or):
            conj = isinstance(g, ir.And)
            args: list[ir.Formula] = []
            decided = False
            for a in g.args:
                b = go(a)
                if isinstance(b, ir.BoolConst):
                    if b.value != conj:
                        decided = True
                        break
                    continue
                for c in b.args if type(b) is type(g) else (b,):  # type: ignore[attr-defined]
                    if c not in args:
                        args.append(c)
            if decided:
                out = ir.BoolConst(not conj, g.span)
            elif not args:
                out = ir.BoolConst(conj, g.span)
            elif len(args) == 1:
                out = args[0]
            else:
                out = type(g)(tuple(args), g.span)
        memo[id(g)] = out
        keep.append(g)
        return out

    return go(f)
