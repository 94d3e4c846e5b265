"""IR walkers: dispatch by node type, unknown nodes are errors, the identity rebuild, chain links."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import pytest
from hypothesis import given, settings

from s3formal.check import witness
from s3formal.cli.normalize_cmd import readable
from s3formal.errors import UnknownNode
from s3formal.lang import ir
from s3formal.lang.nnf import nnf
from s3formal.lang.normal import expand, substitute
from s3formal.lang.printer import print_formula
from s3formal.lang.resolve import parse_spec
from s3formal.lang.walk import DagWalker, Rebuild, Walker, comparisons
from tests.strategies import formula, spec_text

_PT = witness.Point(
    states={"x": Fraction(1, 2), "y": Fraction(-3, 4), "p": [Fraction(1), Fraction(-1, 4)]},
    objects={"g": [Fraction(0), Fraction(3, 2)]},
    sets={"H": [[Fraction(1, 4), Fraction(j)] for j in range(3)], "K": [[Fraction(-1), Fraction(1, 2)]] * 2},
)


@dataclass(frozen=True)
class Alien(ir.Expr):
    """A node no pass knows."""


@dataclass(frozen=True)
class AlienFormula(ir.Formula):
    pass


def test_dispatch_by_type_and_shared_rules() -> None:
    class Depth(Walker[int]):
        def walk_Num(self, e: ir.Num) -> int:
            return 0

        def walk_Neg(self, e: ir.Neg | ir.Index) -> int:
            return 1 + self.walk(e.arg if isinstance(e, ir.Neg) else e.base)

        walk_Index = walk_Neg

    assert Depth().walk(ir.Neg(ir.Index(ir.Neg(ir.Num(1.0)), 0))) == 3
    with pytest.raises(UnknownNode, match="Depth has no rule for the IR node StateRef"):
        Depth().walk(ir.Neg(ir.StateRef("x", 0, None)))


def test_a_rule_for_no_node_is_rejected_when_the_class_is_made() -> None:
    with pytest.raises(TypeError, match="there is no IR node Nmu"):

        class Typo(Walker[int]):
            def walk_Nmu(self, e: ir.Num) -> int:
                return 0


def test_unknown_nodes_are_errors_never_passed_through() -> None:
    inner = ir.BinOp("+", Alien(), ir.Num(1.0))
    with pytest.raises(UnknownNode):
        substitute(inner, "h", ir.Num(0.0))
    with pytest.raises(UnknownNode):
        readable(ir.Neg(Alien()))
    with pytest.raises(UnknownNode):
        expand(ir.And((AlienFormula(), ir.BoolConst(True))), {}, {})
    with pytest.raises(UnknownNode):
        nnf(ir.Not(AlienFormula()))
    with pytest.raises(UnknownNode):
        print_formula(ir.Compare(("<=",), (Alien(), ir.Num(0.0))))


def test_dag_walker_visits_a_shared_node_once() -> None:
    seen: list[ir.Formula] = []

    class Count(DagWalker[int]):
        def walk_BoolConst(self, f: ir.BoolConst) -> int:
            seen.append(f)
            return 1

        def walk_And(self, f: ir.And) -> int:
            return sum(self.walk(a) for a in f.args)

    t = ir.BoolConst(True)
    assert Count().walk(ir.And((t, ir.And((t, t))))) == 3 and seen == [t]
    shared = ir.Iff(ir.Compare(("<",), (ir.Num(0.0), ir.Num(1.0))), ir.BoolConst(False))
    out = nnf(ir.And((shared, shared)))
    assert isinstance(out, ir.And) and out.args[0] is out.args[1]  # nnf keeps sharing


@settings(max_examples=60, deadline=None)
@given(formula(depth=3))
def test_rebuild_is_the_identity(f: ir.Formula) -> None:
    resolved = parse_spec(spec_text(f)).constraints[0].formula
    assert Rebuild().formula(resolved) == resolved


@settings(max_examples=60, deadline=None)
@given(formula(depth=2))
def test_a_chain_holds_exactly_when_its_links_do(f: ir.Formula) -> None:
    """Over the expanded formula's chains, ``ir.links`` and the exact evaluator."""
    spec = parse_spec(spec_text(f))
    g = expand(spec.constraints[0].formula, {"H": 3, "K": 2}, {"H": 2, "K": 2})
    for chain in comparisons(g):
        parts = ir.links(chain)
        assert len(parts) == len(chain.ops) and all(len(p.ops) == 1 for p in parts)
        assert all(p.span == chain.span for p in parts)
        truths = [witness.holds(p, _PT) for p in parts]
        assert witness.holds(chain, _PT) == (None if None in truths and False not in truths else all(truths))


@settings(max_examples=80, deadline=None)
@given(formula(depth=3))
def test_expansion_and_nnf_keep_the_exact_truth(f: ir.Formula) -> None:
    """``expand`` (through ``substitute``) and ``nnf`` are walkers that keep the truth at every point."""
    g = parse_spec(spec_text(f)).constraints[0].formula
    truth = witness.holds(g, _PT)
    e = expand(g, {"H": 3, "K": 2}, {"H": 2, "K": 2})
    assert witness.holds(e, _PT) == truth
    assert witness.holds(nnf(g), _PT) == truth and witness.holds(nnf(e), _PT) == truth


def test_children_of_an_unknown_node_is_an_error() -> None:
    assert ir.children(ir.BinOp("+", ir.Num(1.0), ir.Num(2.0))) == (ir.Num(1.0), ir.Num(2.0))
    assert ir.children(ir.StateRef("x", 0, None)) == ()
    with pytest.raises(UnknownNode):
        ir.children(Alien())
    with pytest.raises(UnknownNode):
        ir.is_ground(ir.Neg(Alien()))


def test_the_torch_compiler_rejects_unknown_nodes() -> None:
    import dataclasses

    import torch

    from s3formal.eval.compiler import FormulaCompiler
    from s3formal.eval.reads import unpropagated_reads

    comp = FormulaCompiler(torch.float64)
    bad = ir.Compare(("<=",), (ir.Neg(Alien()), ir.Num(0.0)))
    for compile_ in (comp.margin, comp.truth, FormulaCompiler(torch.float64, tau=0.1).margin):
        with pytest.raises(UnknownNode):
            compile_(ir.And((ir.BoolConst(True), bad)))
        with pytest.raises(UnknownNode):
            compile_(ir.Not(AlienFormula()))
        with pytest.raises(UnknownNode):  # an expression where a formula belongs
            compile_(ir.Num(1.0))  # type: ignore[arg-type]
    with pytest.raises(UnknownNode):
        comp.expr(ir.BinOp("+", ir.Num(1.0), Alien()), ())
    with pytest.raises(UnknownNode):  # a formula where an expression belongs
        comp.expr(ir.BoolConst(True), ())  # type: ignore[arg-type]
    spec = parse_spec("state x = obs[0]\nconstraint c : x <= 1\n")
    with pytest.raises(UnknownNode):
        unpropagated_reads(dataclasses.replace(spec.constraints[0], formula=ir.Or((bad, bad))), spec)
