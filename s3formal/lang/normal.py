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
from s3formal.lang.walk import DagWalker, FormulaRebuild, Rebuild, Walker

Atom = ir.Compare
"""A single comparison ``args[0] ops[0] args[1]``."""
Disjunct = tuple[Atom, ...]


class _Substitute(Rebuild):
    """Replaces the quantified variable ``var`` by ``by`` (not under a quantifier that rebinds ``var``)."""

    def __init__(self, var: str, by: ir.Expr) -> None:
        self.var, self.by = var, by

    def walk_VarRef(self, e: ir.VarRef) -> ir.Expr:
        return self.by if e.name == self.var else e

    def walk_Quant(self, f: ir.Quant) -> ir.Formula:
        return f if f.var == self.var else super().walk_Quant(f)


def substitute(e: ir.Expr, var: str, by: ir.Expr) -> ir.Expr:
    """``e`` with the quantified variable ``var`` replaced by ``by``."""
    return _Substitute(var, by).expr(e)


def _subst_f(f: ir.Formula, var: str, by: ir.Expr) -> ir.Formula:
    return _Substitute(var, by).formula(f)


class _Expand(FormulaRebuild):
    """Each quantifier over a set of known size expanded over its elements (expressions are kept)."""

    def __init__(self, sizes: Mapping[str, int], dims: Mapping[str, int]) -> None:
        self.sizes, self.dims = sizes, dims

    def walk_Compare(self, f: ir.Compare) -> ir.Formula:
        return f

    def walk_Quant(self, f: ir.Quant) -> ir.Formula:
        n = self.sizes[f.set_name]
        if n == 0:
            return ir.BoolConst(f.universal, f.span)
        dim = self.dims[f.set_name]
        parts = tuple(self.formula(_subst_f(f.body, f.var, ir.ElemRef(f.set_name, j, dim))) for j in range(n))
        if n == 1:
            return parts[0]
        return ir.And(parts, f.span) if f.universal else ir.Or(parts, f.span)


def expand(f: ir.Formula, sizes: Mapping[str, int], dims: Mapping[str, int]) -> ir.Formula:
    """``f`` with every quantifier expanded over ``sizes[set]`` elements of dimension ``dims[set]``."""
    return _Expand(sizes, dims).formula(f)


def dnf(f: ir.Formula, limit: int = 256, simplify: bool = False) -> list[Disjunct]:
    """The DNF of a quantifier-free formula: a list of conjunctions of single comparisons.

    ``[]`` is ``false``; ``[()]`` is ``true``. Raises :class:`NormalFormTooLarge` past ``limit`` disjuncts.
    With ``simplify`` the result goes through :func:`simplify_dnf` (off by default: the distance backend
    relies on the plain expansion's disjuncts).
    """
    out = _dnf(nnf(f), limit)
    return simplify_dnf(out) if simplify else out


class _DNF(Walker[list[Disjunct]]):
    """The DNF of a quantifier-free NNF formula (``and``, ``or``, comparisons, constants)."""

    def __init__(self, limit: int) -> None:
        self.limit = limit

    def walk_BoolConst(self, f: ir.BoolConst) -> list[Disjunct]:
        return [()] if f.value else []

    def walk_Compare(self, f: ir.Compare) -> list[Disjunct]:
        return [ir.links(f)]

    def walk_Or(self, f: ir.Or) -> list[Disjunct]:
        out: list[Disjunct] = []
        for a in f.args:
            out += self.walk(a)
            if len(out) > self.limit:
                raise NormalFormTooLarge(f"the DNF has more than {self.limit} disjuncts")
        return _dedupe(out)

    def walk_And(self, f: ir.And) -> list[Disjunct]:
        acc: list[Disjunct] = [()]
        for a in f.args:
            part = self.walk(a)
            if len(acc) * len(part) > self.limit:
                raise NormalFormTooLarge(f"the DNF has more than {self.limit} disjuncts")
            acc = _dedupe([x + y for x in acc for y in part])
        return acc


def _dnf(f: ir.Formula, limit: int) -> list[Disjunct]:
    return _DNF(limit).walk(f)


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


def cnf(f: ir.Formula, limit: int = 256, simplify: bool = True) -> list[Clause]:
    """The CNF of a quantifier-free formula: a list of clauses (disjunctions of single comparisons).

    The conventions mirror :func:`dnf`: ``[]`` is ``true`` (no clause), ``[()]`` is ``false`` (the empty
    clause). With ``simplify`` (the default) the result goes through :func:`simplify_cnf`. Raises
    :class:`NormalFormTooLarge` past ``limit`` clauses (then :func:`tseitin` is the linear-size
    alternative).
    """
    out = _cnf(nnf(f), limit)
    return simplify_cnf(out) if simplify else out


class _CNF(Walker[list[Clause]]):
    """The CNF of a quantifier-free NNF formula: the dual of :class:`_DNF`."""

    def __init__(self, limit: int) -> None:
        self.limit = limit

    def walk_BoolConst(self, f: ir.BoolConst) -> list[Clause]:
        return [] if f.value else [()]

    def walk_Compare(self, f: ir.Compare) -> list[Clause]:
        return [(a,) for a in ir.links(f)]

    def walk_And(self, f: ir.And) -> list[Clause]:
        out: list[Clause] = []
        for a in f.args:
            out += self.walk(a)
            if len(out) > self.limit:
                raise NormalFormTooLarge(f"the CNF has more than {self.limit} clauses")
        return _dedupe(out)

    def walk_Or(self, f: ir.Or) -> list[Clause]:
        acc: list[Clause] = [()]
        for a in f.args:
            part = self.walk(a)
            if len(acc) * len(part) > self.limit:
                raise NormalFormTooLarge(f"the CNF has more than {self.limit} clauses")
            acc = simplify_cnf(_dedupe([x + y for x in acc for y in part]))
        return acc


def _cnf(f: ir.Formula, limit: int) -> list[Clause]:
    return _CNF(limit).walk(f)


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


def _neg(lit: Literal) -> Literal:
    return lit.negate() if isinstance(lit, DefLit) else flip(lit)


class _Tseitin(DagWalker[Literal | bool]):
    """Each ``and``/``or`` node of a quantifier-free NNF (once per node object) named by a definition."""

    def __init__(self) -> None:
        super().__init__()
        self.clauses: list[TClause] = []
        self.count = 0

    def walk_BoolConst(self, h: ir.BoolConst) -> Literal | bool:
        return h.value

    def walk_Compare(self, h: ir.Compare) -> Literal | bool:
        links = ir.links(h)
        return links[0] if len(links) == 1 else self.walk(ir.And(links, h.span))

    def walk_And(self, h: ir.And) -> Literal | bool:
        return self._junction(h.args, conj=True)

    def walk_Or(self, h: ir.Or) -> Literal | bool:
        return self._junction(h.args, conj=False)

    def _junction(self, args: tuple[ir.Formula, ...], conj: bool) -> Literal | bool:
        lits: list[Literal] = []
        for a in args:
            la = self.walk(a)
            if isinstance(la, bool):
                if la != conj:  # a false conjunct / a true disjunct decides the node
                    return la
                continue
            if la not in lits:
                lits.append(la)
        if not lits:
            return conj
        if len(lits) == 1:
            return lits[0]
        self.count += 1
        t = DefLit(self.count)
        if conj:  # t -> l_i ; (l_1 and ...) -> t
            self.clauses.extend((t.negate(), li) for li in lits)
            self.clauses.append((t, *[_neg(li) for li in lits]))
        else:  # t -> (l_1 or ...) ; l_i -> t
            self.clauses.append((t.negate(), *lits))
            self.clauses.extend((_neg(li), t) for li in lits)
        return t


def tseitin(f: ir.Formula) -> TseitinCNF:
    """The Tseitin CNF of a quantifier-free formula, linear in the size of its NNF (shared nodes once)."""
    w = _Tseitin()
    root = w.walk(nnf(f))
    if isinstance(root, bool):
        return TseitinCNF(() if root else ((),), 0, None)
    return TseitinCNF((*w.clauses, (root,)), w.count, root)


class _Fold(DagWalker[ir.Formula]):
    def _leaf(self, g: ir.Formula) -> ir.Formula:
        return g

    walk_BoolConst = walk_Compare = _leaf

    def walk_And(self, g: ir.And) -> ir.Formula:
        return self._junction(g, conj=True)

    def walk_Or(self, g: ir.Or) -> ir.Formula:
        return self._junction(g, conj=False)

    def _junction(self, g: ir.And | ir.Or, conj: bool) -> ir.Formula:
        args: list[ir.Formula] = []
        for a in g.args:
            b = self.walk(a)
            if isinstance(b, ir.BoolConst):
                if b.value != conj:
                    return ir.BoolConst(not conj, g.span)
                continue
            for c in b.args if type(b) is type(g) else (b,):  # type: ignore[attr-defined]
                if c not in args:
                    args.append(c)
        if not args:
            return ir.BoolConst(conj, g.span)
        if len(args) == 1:
            return args[0]
        return type(g)(tuple(args), g.span)


def fold_constants(f: ir.Formula) -> ir.Formula:
    """An equivalent formula without ``true``/``false`` inside ``and``/``or`` (a ``false`` conjunct or a
    ``true`` disjunct decides the node; the neutral ones are dropped), nested ``and``/``or`` of the same kind
    flattened, and repeated arguments dropped. For quantifier-free NNF; shared nodes stay shared."""
    return _Fold().walk(f)
