"""Property-based tests of the semantic laws, over random well-typed formulas, states and layouts."""

from __future__ import annotations

import math

import torch
from hypothesis import assume, given
from hypothesis import strategies as st

from s3formal.eval.evaluator import CompiledSpec
from s3formal.eval.inputs import pad_sets
from s3formal.lang import ir
from s3formal.lang.nnf import is_nnf, nnf
from s3formal.lang.parser import parse
from s3formal.lang.printer import print_formula, print_module
from s3formal.lang.resolve import parse_spec
from tests.strategies import formula, layout, smooth_finite, spec_text, state


def _compile(f: ir.Formula) -> CompiledSpec:
    return CompiledSpec(parse_spec(spec_text(f)))


def _objects(lay: dict[str, object]) -> dict[str, object]:
    return {"g": lay["g"], "H": pad_sets([lay["H"]], 2), "K": [lay["K"]]}


@given(formula())
def test_print_then_parse_is_identity(f: ir.Formula) -> None:
    text = spec_text(f)
    m = parse(text)
    assert m.decls[-1].formula == f  # type: ignore[attr-defined]
    assert parse(print_module(m)) == m


@given(formula(), state(), layout())
def test_margin_sign_is_sound(f: ir.Formula, s: list[float], lay: dict[str, object]) -> None:
    ev = _compile(f).evaluate(torch.tensor([s], dtype=torch.float64), _objects(lay))
    rho, holds = float(ev.margin[0]), bool(ev.holds[0])
    assert bool(_compile(f).holds(torch.tensor([s], dtype=torch.float64), _objects(lay))[0]) == holds
    if rho > 0:
        assert holds
    if rho < 0:
        assert not holds


@given(formula(), state(), layout(), st.sampled_from([1e-3, 0.05, 0.5, 2.0]))
def test_smooth_margin_is_a_sound_lower_bound(
    f: ir.Formula, s: list[float], lay: dict[str, object], tau: float
) -> None:
    cs = _compile(f)
    obs = torch.tensor([s], dtype=torch.float64)
    objs = _objects(lay)
    rho = float(cs.margin(obs, objs)[0])
    smooth = float(cs.smooth_margin(obs, objs, tau=tau)[0])
    assert smooth <= rho or smooth - rho <= 1e-12 * max(1.0, abs(rho)), (smooth, rho)
    if smooth > 0:
        assert bool(cs.holds(obs, objs)[0])


@given(formula())
def test_nnf_has_no_negations_and_keeps_margin(f: ir.Formula) -> None:
    spec = parse_spec(spec_text(f))
    c = spec.constraints[0]
    g = nnf(c.formula)
    assert is_nnf(g)
    obs = torch.tensor([[0.5, -1.25, 1.0, 2.0], [2.0, 0.0, -0.5, 0.25]], dtype=torch.float64)
    objs = {"g": [1.0, -1.0], "H": [[0.0, 0.0], [1.0, 2.0]], "K": [[0.5, 0.5], [-1.0, 0.0]]}
    a = CompiledSpec(spec).evaluate(obs, objs)
    from dataclasses import replace

    spec2 = replace(spec, constraints=(replace(c, formula=g),))
    b = CompiledSpec(spec2).evaluate(obs, objs)
    assert torch.equal(a.margin, b.margin)
    assert torch.equal(a.holds, b.holds)


@given(formula(), st.lists(st.tuples(state(), layout()), min_size=2, max_size=5))
def test_batched_equals_one_at_a_time(
    f: ir.Formula, rows: list[tuple[list[float], dict[str, object]]]
) -> None:
    cs = _compile(f)
    obs = torch.tensor([s for s, _ in rows], dtype=torch.float64)
    objs = {
        "g": torch.tensor([lay["g"] for _, lay in rows], dtype=torch.float64),
        "H": pad_sets([lay["H"] for _, lay in rows], 2),
        "K": torch.tensor([lay["K"] for _, lay in rows], dtype=torch.float64),
    }
    batched = cs.evaluate(obs, objs)
    for i, (s, lay) in enumerate(rows):
        one = cs.evaluate(torch.tensor([s], dtype=torch.float64), _objects(lay))
        assert bool(one.holds[0]) == bool(batched.holds[i])
        a, b = float(one.margin[0]), float(batched.margin[i])
        assert a == b or (math.isnan(a) and math.isnan(b)), (a, b)


@given(formula(), state(), layout())
def test_evaluation_is_pure(f: ir.Formula, s: list[float], lay: dict[str, object]) -> None:
    cs = _compile(f)
    obs = torch.tensor([s], dtype=torch.float64)
    first = cs.evaluate(obs, _objects(lay))
    second = cs.evaluate(obs.clone(), _objects(lay))
    assert torch.equal(first.margin, second.margin)
    assert torch.equal(first.holds, second.holds)
    assert print_formula(f) == print_formula(f)


@given(formula(depth=2), state(smooth_finite), layout(smooth_finite))
def test_gradient_matches_finite_differences(f: ir.Formula, s: list[float], lay: dict[str, object]) -> None:
    cs = _compile(f)
    objs = _objects(lay)
    obs = torch.tensor([s], dtype=torch.float64, requires_grad=True)
    rho = cs.margin(obs, objs)
    assume(bool(torch.isfinite(rho).all()) and rho.requires_grad)
    (grad,) = torch.autograd.grad(rho.sum(), obs)
    h = 1e-6

    def grad_at(x: torch.Tensor) -> torch.Tensor | None:
        x = x.detach().requires_grad_(True)
        m = cs.margin(x, objs)
        if not m.requires_grad:
            return None
        return torch.autograd.grad(m.sum(), x)[0]

    for k in range(obs.shape[1]):
        e = torch.zeros_like(obs)
        e[0, k] = h
        with torch.no_grad():
            up = float(cs.margin(obs + e, objs)[0])
            down = float(cs.margin(obs - e, objs)[0])
        if not (math.isfinite(up) and math.isfinite(down)):
            continue
        # only where the margin is smooth around the point: the same gradient on both sides (a kink closer
        # than h, where autograd rightly returns one side's derivative, is skipped)
        g_up, g_down = grad_at(obs + e), grad_at(obs - e)
        if g_up is None or g_down is None:
            continue
        if not (torch.allclose(g_up, grad, atol=1e-9) and torch.allclose(g_down, grad, atol=1e-9)):
            continue
        central = (up - down) / (2 * h)
        assert abs(float(grad[0, k]) - central) <= 1e-4 * (1 + abs(central)), (k, float(grad[0, k]), central)
