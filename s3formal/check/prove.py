"""Proof obligations about a spec, discharged by Z3 over its whole domain.

* :func:`margin` encodes the margin ``rho`` of a resolved formula (the contract's section 6) as a Z3 real
  term, with ``min``/``max`` as ``If`` terms and the infinities of ``true``/``false`` and of empty sets
  folded away symbolically (``min(x, +inf) = x``, ...); a margin that is infinite is the Python float.
* :func:`encode_normal_form` encodes an NNF, a CNF, a DNF or a Tseitin CNF of :mod:`s3formal.lang.normal`
  with the same :class:`~s3formal.check.encode.Encoder` as the input, so that the same atom is the same Z3
  term on both sides.
* :class:`Prover` asks the questions: ``rho > 0 -> F`` and ``rho < 0 -> not F`` (sign soundness),
  ``not (F <-> G)`` unsat (equivalence of a normal form ``G``), and for a Tseitin CNF ``T(x, t)`` the two
  halves of ``F(x) <-> exists t. T(x, t)`` (``T and not F`` unsat; the definitions, ``F`` and the negated
  root unsat), which makes it equisatisfiable with ``F`` inside the domain.

Every question is a fresh solver (Z3 picks ``nlsat`` for nonlinear ones) holding the domain bounds and the
norm definitions; its answer is ``proved`` (unsat), ``failed`` with a counterexample (sat), or ``unknown``
with Z3's reason.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Union

import z3

from s3formal.check.encode import Domain, Encoder, Unsupported, build_domain, solver
from s3formal.fmt import count
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.normal import (
    Clause,
    DefLit,
    Disjunct,
    NormalFormTooLarge,
    TseitinCNF,
    cnf,
    dnf,
    expand,
    fold_constants,
    tseitin,
)
from s3formal.lang.resolve import Constraint, Spec
from s3formal.lang.walk import Walker, comparisons

Margin = Union[z3.ArithRef, float]  # noqa: UP007 - a runtime alias; a float is +inf or -inf
INF = math.inf


def _min(a: Margin, b: Margin) -> Margin:
    if isinstance(a, float):
        return b if a > 0 else a
    if isinstance(b, float):
        return a if b > 0 else b
    return z3.If(a <= b, a, b)


def _max(a: Margin, b: Margin) -> Margin:
    if isinstance(a, float):
        return a if a > 0 else b
    if isinstance(b, float):
        return b if b > 0 else a
    return z3.If(a >= b, a, b)


def _neg(a: Margin) -> Margin:
    return -a


def _fold(op: str, xs: Sequence[Margin], empty: float) -> Margin:
    acc: Margin = empty
    for x in xs:
        acc = _min(acc, x) if op == "min" else _max(acc, x)
    return acc


class _Margin(Walker[Margin]):
    """``rho`` of an expanded formula, by the table of the contract's section 6."""

    def __init__(self, enc: Encoder) -> None:
        self.enc = enc

    def walk_BoolConst(self, f: ir.BoolConst) -> Margin:
        return INF if f.value else -INF

    def walk_Compare(self, f: ir.Compare) -> Margin:
        links: list[Margin] = []
        for c in ir.links(f):
            a, b = self.enc.scalar(c.args[0]), self.enc.scalar(c.args[1])
            links.append(b - a if c.ops[0] in ("<=", "<") else a - b)
        return _fold("min", links, INF)

    def walk_Not(self, f: ir.Not) -> Margin:
        return _neg(self.walk(f.arg))

    def walk_And(self, f: ir.And) -> Margin:
        return _fold("min", [self.walk(a) for a in f.args], INF)

    def walk_Or(self, f: ir.Or) -> Margin:
        return _fold("max", [self.walk(a) for a in f.args], -INF)

    def walk_Implies(self, f: ir.Implies) -> Margin:
        return _max(_neg(self.walk(f.lhs)), self.walk(f.rhs))

    def walk_Iff(self, f: ir.Iff) -> Margin:
        a, b = self.walk(f.lhs), self.walk(f.rhs)
        return _min(_max(_neg(a), b), _max(a, _neg(b)))

    def walk_Quant(self, f: ir.Quant) -> Margin:
        raise TypeError("margin expects an expanded formula (use s3formal.lang.normal.expand)")


def margin(enc: Encoder, f: ir.Formula) -> Margin:
    """``rho(f)`` as a Z3 term (or ``+inf``/``-inf``), by the table of the contract's section 6."""
    return _Margin(enc).walk(f)


# -- normal forms as Z3 formulas -----------------------------------------------------------------------------
def _defvar(index: int) -> z3.BoolRef:
    return z3.Bool(f"_t{index}")


def _literal(enc: Encoder, lit: ir.Compare | DefLit) -> z3.BoolRef:
    if isinstance(lit, DefLit):
        v = _defvar(lit.index)
        return v if lit.positive else z3.Not(v)
    return enc.formula(lit)


def encode_normal_form(
    enc: Encoder, form: str, value: ir.Formula | list[Clause] | list[Disjunct] | TseitinCNF
) -> z3.BoolRef:
    """The Z3 formula of a normal form: ``form`` is ``nnf``, ``cnf``, ``dnf`` or ``tseitin``."""
    if form == "nnf":
        assert isinstance(value, ir.Formula)
        return enc.formula(value)
    if form == "tseitin":
        assert isinstance(value, TseitinCNF)
        return _clauses(enc, list(value.clauses))
    assert isinstance(value, list)
    if form == "cnf":
        return _clauses(enc, value)
    if form == "dnf":
        return z3.Or(*[z3.And(*[enc.formula(a) for a in d]) for d in value]) if value else z3.BoolVal(False)
    raise ValueError(f"unknown normal form {form!r}")


def _clauses(enc: Encoder, clauses: Sequence[Sequence[ir.Compare | DefLit]]) -> z3.BoolRef:
    if not clauses:
        return z3.BoolVal(True)
    return z3.And(*[z3.Or(*[_literal(enc, x) for x in c]) if c else z3.BoolVal(False) for c in clauses])


def _bare_norm(e: ir.Expr) -> bool:
    """``e`` is a norm of integer order >= 2 (the encoder compares it without a root)."""
    if not isinstance(e, ir.Call) or e.func != "norm":
        return False
    order = e.args[1] if len(e.args) > 1 else ir.Num(2.0)
    return isinstance(order, ir.Num) and order.value == int(order.value) and order.value >= 2


def _norm_atoms(f: ir.Formula) -> list[ir.Compare]:
    """The distinct single comparisons of a quantifier-free formula with a bare norm on one side."""
    links = (a for c in comparisons(f) for a in ir.links(c))
    return list(dict.fromkeys(a for a in links if _bare_norm(a.args[0]) or _bare_norm(a.args[1])))


# -- the questions ----------------------------------------------------------------------------------------
@dataclass
class Outcome:
    """The answer to one obligation: ``proved``, ``failed`` (with ``counterexample``) or ``unknown``."""

    constraint: str
    obligation: str
    status: str
    detail: str = ""
    counterexample: dict[str, str] = field(default_factory=dict)

    def line(self) -> str:
        text = f"{self.constraint}: {self.obligation}: {self.status}"
        if self.detail:
            text += f" ({self.detail})"
        if self.counterexample:
            text += "; counterexample: " + ", ".join(f"{k}={v}" for k, v in self.counterexample.items())
        return text


class Prover:
    """Fresh-solver questions over a spec's domain; ``counts`` sizes the ``[*]`` sets."""

    def __init__(self, spec: Spec, counts: Mapping[str, int] | None = None, timeout_s: float = 10.0) -> None:
        self.spec = spec
        self.timeout_s = timeout_s
        self.domain: Domain = build_domain(spec, dict(counts or {}))
        self.enc = Encoder(self.domain)
        self.sizes = {s.name: len(self.domain.sets[s.name]) for s in spec.sets}
        self.dims = {s.name: s.type.dim for s in spec.sets}

    def expanded(self, c: Constraint) -> ir.Formula:
        return expand(c.formula, self.sizes, self.dims)

    def unsat(
        self, name: str, what: str, *facts: z3.BoolRef, detail: str = "", bare: bool = False
    ) -> Outcome:
        """``proved`` when ``domain and facts`` is unsat (``bare``: ``facts`` alone, a stronger claim)."""
        s = solver(self.timeout_s)
        if not bare:
            s.add(*self.domain.state_bounds(), *self.domain.layout_bounds(), *self.enc.aux_defs)
        s.add(*facts)
        r = s.check()
        if r == z3.unsat:
            return Outcome(name, what, "proved", detail)
        if r == z3.sat:
            return Outcome(name, what, "failed", detail, self._point(s.model()))
        return Outcome(name, what, "unknown", s.reason_unknown() or "unknown")

    def _point(self, model: z3.ModelRef) -> dict[str, str]:
        out: dict[str, str] = {}
        for v in [*self.domain.state_vars(), *self.domain.layout_vars()]:
            val = model.eval(v, model_completion=True)
            key = re.sub(r"#(\d+)", r"[\1]", str(v))
            out[key] = val.as_decimal(6) if z3.is_algebraic_value(val) else str(val)
        return out

    def equivalent(self, name: str, what: str, f: z3.BoolRef, g: z3.BoolRef) -> Outcome:
        return self.unsat(name, what, z3.Not(f == g))

    def conservative(self, name: str, what: str, f: z3.BoolRef, t: TseitinCNF) -> list[Outcome]:
        """``F(x) <-> exists t. T(x, t)`` in two unsat questions (hence equisatisfiable with ``F``)."""
        whole = _clauses(self.enc, list(t.clauses))
        if t.root is None:
            return [self.equivalent(name, what, f, whole)]
        defs = _clauses(self.enc, list(t.clauses[:-1]))
        root = _literal(self.enc, t.root)
        return [
            self.unsat(name, f"{what}: every model of it satisfies the input", whole, z3.Not(f)),
            self.unsat(name, f"{what}: every model of the input extends to one", defs, f, z3.Not(root)),
        ]

    def _aux_formula(self, f: ir.Formula) -> z3.BoolRef:
        self.enc.aux_norms = True
        try:
            return self.enc.formula(f)
        finally:
            self.enc.aux_norms = False

    def soundness(self, c: Constraint) -> list[Outcome]:
        """``rho > 0 -> F`` and ``rho < 0 -> not F`` over the domain.

        Each is first asked of the formula with every bare norm comparison written over the norm's
        auxiliary real (``t <= e``, as the margin is) and *without* the domain or the norm definitions: that
        question is a statement about all real values of the atoms' terms (a stronger claim, and a linear one
        when the terms are). It carries over to the exact encoding once each such atom is proved equal to its
        root-free rewrite over the domain (the ``norm atoms`` obligation). If the short route does not
        prove it, the question is asked directly of the exact encoding, domain and definitions included.
        """
        g = self.expanded(c)
        f = self.enc.formula(g)
        fa = self._aux_formula(g)
        rho = margin(self.enc, g)
        if isinstance(rho, float):  # an infinite margin: the formula folds to a constant
            pos, neg = z3.BoolVal(rho > 0), z3.BoolVal(rho < 0)
        else:
            pos, neg = rho > 0, rho < 0
        out: list[Outcome] = []
        atoms = _norm_atoms(g)
        atoms_ok = True
        if atoms:
            parts = [
                self.unsat(c.name, "norm atoms", z3.Not(self.enc.formula(a) == self._aux_formula(a)))
                for a in atoms
            ]
            bad = next((o for o in parts if o.status != "proved"), None)
            what = f"norm atoms: the root-free encoding of {count(len(atoms), 'comparison')} equals t op e"
            if bad is None:
                out.append(Outcome(c.name, what, "proved"))
            else:
                atoms_ok = False
                out.append(Outcome(c.name, what, bad.status, bad.detail, bad.counterexample))
        for what, hyp, concl, concl_aux in (
            ("margin sign: rho > 0 -> holds", pos, z3.Not(f), z3.Not(fa)),
            ("margin sign: rho < 0 -> fails", neg, f, fa),
        ):
            short = None
            if atoms_ok:
                short = self.unsat(c.name, what, hyp, concl_aux, bare=True)
            if short is not None and short.status == "proved":
                out.append(short)
            else:
                out.append(self.unsat(c.name, what, hyp, concl))
        return out

    def normal_forms(self, c: Constraint, limit: int = 256) -> list[Outcome]:
        f = self.enc.formula(c.formula)
        g = self.expanded(c)
        n = fold_constants(nnf(g))
        out = [self.equivalent(c.name, "nnf equivalent", f, encode_normal_form(self.enc, "nnf", n))]
        try:
            clauses = cnf(g, limit)
            out.append(
                self.equivalent(c.name, "cnf equivalent", f, encode_normal_form(self.enc, "cnf", clauses))
            )
        except NormalFormTooLarge:
            out += self.conservative(c.name, "tseitin cnf equisatisfiable", f, tseitin(g))
        try:
            d = dnf(g, limit, simplify=True)
        except NormalFormTooLarge:
            too_big = f"the DNF has more than {limit} disjuncts"
            out.append(Outcome(c.name, "dnf equivalent", "unknown", too_big))
        else:
            out.append(self.equivalent(c.name, "dnf equivalent", f, encode_normal_form(self.enc, "dnf", d)))
        return out

    def prove(self, limit: int = 256) -> list[Outcome]:
        out: list[Outcome] = []
        for c in self.spec.constraints:
            try:
                out += self.soundness(c)
                out += self.normal_forms(c, limit)
            except Unsupported as err:
                out.append(Outcome(c.name, "encoding", "unknown", err.reason))
        return out


def prove_spec(
    spec: Spec, counts: Mapping[str, int] | None = None, timeout_s: float = 10.0, limit: int = 256
) -> list[Outcome]:
    """Every obligation of every constraint of ``spec`` (see the module docstring)."""
    return Prover(spec, counts, timeout_s).prove(limit)
