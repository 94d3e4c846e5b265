"""Negation normal form: negations pushed down to the atoms, ``->`` and ``<->`` expanded.

In NNF every connective is monotone in its arguments (``and``/``forall`` are min, ``or``/``exists`` are
max), which is what the smooth margin needs to stay a lower bound of ``rho``. A negated comparison is
replaced by the flipped comparison (``not a <= b`` is ``a > b``), which has exactly the negated margin, and a
negated chain by the disjunction of its flipped links. Shared subformulas stay shared: the result is a DAG
whose size is linear in the input, even for nested ``<->``.
"""

from __future__ import annotations

from s3formal.lang import ir
from s3formal.lang.walk import DagWalker, Walker

FLIP = {"<=": ">", "<": ">=", ">=": "<", ">": "<="}


class _NNF(DagWalker[ir.Formula]):
    """``walk(g, positive)``: the NNF of ``g`` (``positive``) or of ``not g``."""

    def walk_BoolConst(self, g: ir.BoolConst, pos: bool) -> ir.Formula:
        return g if pos else ir.BoolConst(not g.value, g.span)

    def walk_Compare(self, g: ir.Compare, pos: bool) -> ir.Formula:
        if pos:
            return g
        links = [ir.Compare((FLIP[c.ops[0]],), c.args, c.span) for c in ir.links(g)]
        return links[0] if len(links) == 1 else ir.Or(tuple(links), g.span)

    def walk_Not(self, g: ir.Not, pos: bool) -> ir.Formula:
        return self.walk(g.arg, not pos)

    def walk_And(self, g: ir.And, pos: bool) -> ir.Formula:
        args = tuple(self.walk(a, pos) for a in g.args)
        return ir.And(args, g.span) if pos else ir.Or(args, g.span)

    def walk_Or(self, g: ir.Or, pos: bool) -> ir.Formula:
        args = tuple(self.walk(a, pos) for a in g.args)
        return ir.Or(args, g.span) if pos else ir.And(args, g.span)

    def walk_Implies(self, g: ir.Implies, pos: bool) -> ir.Formula:
        # a -> b  ==  not a or b ;  not (a -> b)  ==  a and not b
        if pos:
            return ir.Or((self.walk(g.lhs, False), self.walk(g.rhs, True)), g.span)
        return ir.And((self.walk(g.lhs, True), self.walk(g.rhs, False)), g.span)

    def walk_Iff(self, g: ir.Iff, pos: bool) -> ir.Formula:
        # a <-> b == (not a or b) and (a or not b); its negation == (a or b) and (not a or not b)
        a, b = g.lhs, g.rhs
        if pos:
            left = ir.Or((self.walk(a, False), self.walk(b, True)), g.span)
            right = ir.Or((self.walk(a, True), self.walk(b, False)), g.span)
        else:
            left = ir.Or((self.walk(a, True), self.walk(b, True)), g.span)
            right = ir.Or((self.walk(a, False), self.walk(b, False)), g.span)
        return ir.And((left, right), g.span)

    def walk_Quant(self, g: ir.Quant, pos: bool) -> ir.Formula:
        return ir.Quant(g.universal == pos, g.var, g.set_name, self.walk(g.body, pos), g.span)


def nnf(f: ir.Formula) -> ir.Formula:
    """The negation normal form of ``f`` (truth and margin are preserved exactly)."""
    return _NNF().walk(f, True)


class _IsNNF(Walker[bool]):
    def walk_BoolConst(self, f: ir.BoolConst) -> bool:
        return True

    walk_Compare = walk_BoolConst

    def walk_And(self, f: ir.And | ir.Or) -> bool:
        return all(self.walk(a) for a in f.args)

    walk_Or = walk_And

    def walk_Quant(self, f: ir.Quant) -> bool:
        return self.walk(f.body)

    def _no(self, f: ir.Formula) -> bool:
        return False

    walk_Not = walk_Implies = walk_Iff = _no


def is_nnf(f: ir.Formula) -> bool:
    """True when ``f`` has no ``not``, ``->`` or ``<->``."""
    return _IsNNF().walk(f)
