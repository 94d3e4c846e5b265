"""Unit tests of batched evaluation: shapes, masks, dtypes, NaN, infinities, gradients, fused mode."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import torch

from s3formal import CompiledSpec, InputError, parse_spec
from s3formal.eval.inputs import Batch, SetValue, pad_sets

SPEC = """\
state pos = obs[0:2] in [-3, 3]
state vel = obs[2:4]
objects hazards : vec2[*]
objects pillars : vec2[2]
object goal : vec2
constraint avoid : forall h in hazards: norm(pos - h) >= 0.5
constraint pillars_clear : forall p in pillars: norm(pos - p, 1) >= 1
constraint speed : norm(vel, inf) <= 1
constraint near : norm(pos - goal) <= 1 -> norm(vel) <= 0.25
"""


@pytest.fixture(scope="module")
def cs() -> CompiledSpec:
    return CompiledSpec(parse_spec(SPEC))


def layout(hazards: object = ((3.0, 4.0),)) -> dict[str, object]:
    return {"hazards": [list(h) for h in hazards], "pillars": [[2.0, 0.0], [-2.0, 0.0]], "goal": [0.0, 3.0]}


def test_hand_computed_margins(cs: CompiledSpec) -> None:
    ev = cs.evaluate(torch.tensor([[0.0, 0.0, 0.5, -0.75]], dtype=torch.float64), layout())
    m = {k: float(v.margin[0]) for k, v in ev.constraints.items()}
    assert m == {"avoid": 4.5, "pillars_clear": 1.0, "speed": 0.25, "near": 2.0}
    assert bool(ev.holds[0]) and float(ev.margin[0]) == 0.25 and bool(ev.in_domain[0])


def test_sets_of_different_sizes_in_one_batch(cs: CompiledSpec) -> None:
    obs = torch.zeros(3, 4, dtype=torch.float64)
    hz = pad_sets([[[0.0, 0.25]], [], [[3.0, 4.0], [0.0, -1.0]]], 2)
    lay = {"hazards": hz, "pillars": [[2.0, 0.0], [-2.0, 0.0]], "goal": [0.0, 3.0]}
    margins = cs.evaluate(obs, lay).constraints["avoid"].margin.tolist()
    assert margins == [-0.25, math.inf, 0.5]


def test_masked_slots_are_never_read(cs: CompiledSpec) -> None:
    values = torch.tensor([[[math.nan, math.nan], [3.0, 4.0]]], dtype=torch.float64)
    mask = torch.tensor([[False, True]])
    lay = layout()
    lay["hazards"] = SetValue(values, mask)
    ev = cs.evaluate(torch.zeros(1, 4, dtype=torch.float64), lay)
    assert float(ev.constraints["avoid"].margin[0]) == 4.5 and not bool(ev.bad[0])


def test_nan_violates_only_the_constraints_that_read_it(cs: CompiledSpec) -> None:
    ev = cs.evaluate(torch.tensor([[0.0, 0.0, math.nan, 0.0]], dtype=torch.float64), layout())
    c = ev.constraints
    assert float(c["speed"].margin[0]) == -math.inf and not bool(c["speed"].holds[0])
    assert float(c["near"].margin[0]) == -math.inf  # reads vel, even though its premise is false
    assert bool(c["avoid"].holds[0]) and float(c["avoid"].margin[0]) == 4.5
    assert bool(ev.bad_inputs["vel"][0]) and not bool(ev.bad_inputs["pos"][0])


def test_nan_in_unused_component_and_true_disjunct() -> None:
    spec = parse_spec("state p = obs[0:2]\nconstraint c : p[0] <= 1 or true")
    cs = CompiledSpec(spec)
    ev = cs.evaluate(torch.tensor([[0.0, math.nan], [0.0, 0.0]], dtype=torch.float64))
    assert ev.margin.tolist() == [-math.inf, math.inf]
    assert ev.holds.tolist() == [False, True]


def test_nan_in_a_component_an_index_of_a_compound_vector_drops() -> None:
    """``(p + g)[0]`` reads one component of ``p`` and ``g``: a NaN in the other still violates."""
    spec = parse_spec("state p = obs[0:2]\nobject g : vec2\nconstraint c : (p + g)[0] <= 1")
    obs = torch.tensor([[0.0, math.nan], [math.nan, 0.0], [0.0, 0.0]], dtype=torch.float64)
    ev = CompiledSpec(spec).evaluate(obs, {"g": [0.5, 0.0]})
    assert ev.margin.tolist() == [-math.inf, -math.inf, 0.5]
    assert ev.holds.tolist() == [False, False, True]
    ev = CompiledSpec(spec).evaluate(obs[2:], {"g": [0.5, math.nan]})
    assert ev.margin.tolist() == [-math.inf] and ev.holds.tolist() == [False]


def test_nan_in_state_under_empty_quantifier_still_violates() -> None:
    cs = CompiledSpec(
        parse_spec("state x = obs[0]\nobjects H : real[*]\nconstraint c : forall h in H: x <= h")
    )
    ev = cs.evaluate(torch.tensor([[math.nan]], dtype=torch.float64), {"H": []})
    assert float(ev.margin[0]) == -math.inf and not bool(ev.holds[0])
    ok = cs.evaluate(torch.tensor([[0.0]], dtype=torch.float64), {"H": []})
    assert float(ok.margin[0]) == math.inf and bool(ok.holds[0])


def test_undefined_arithmetic_counts_as_a_bad_value() -> None:
    cs = CompiledSpec(parse_spec("state x = obs[0]\nconstraint c : x - x <= 1"))
    ev = cs.evaluate(torch.tensor([[math.inf], [2.0]], dtype=torch.float64))
    assert ev.margin.tolist() == [-math.inf, 1.0] and ev.holds.tolist() == [False, True]


def test_boundary_is_decided_by_the_exact_comparison() -> None:
    cs = CompiledSpec(parse_spec("state x = obs[0]\nconstraint le : x <= 1\nconstraint lt : x < 1"))
    ev = cs.evaluate(torch.tensor([[1.0]], dtype=torch.float64))
    assert bool(ev.constraints["le"].holds[0]) and not bool(ev.constraints["lt"].holds[0])
    assert float(ev.constraints["le"].margin[0]) == 0.0 == float(ev.constraints["lt"].margin[0])


def test_float32_on_request(cs: CompiledSpec) -> None:
    cs32 = CompiledSpec(cs.spec, dtype=torch.float32)
    m = cs32.margin(torch.tensor([[0.0, 0.0, 0.5, -0.75]]), layout())
    assert m.dtype == torch.float32 and float(m[0]) == 0.25


def test_gradients_flow_to_state_and_objects(cs: CompiledSpec) -> None:
    obs = torch.tensor([[0.0, 0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    h = torch.tensor([[[0.0, 0.25]]], dtype=torch.float64, requires_grad=True)
    lay = layout()
    lay["hazards"] = h
    rho = cs.constraint_margins(obs, lay)[:, 0]
    rho.sum().backward()
    assert obs.grad is not None and h.grad is not None
    assert obs.grad[0, :2].tolist() == [0.0, -1.0] and h.grad[0, 0].tolist() == [0.0, 1.0]


def test_input_errors_are_clear(cs: CompiledSpec) -> None:
    with pytest.raises(InputError, match="goal"):
        cs.evaluate(torch.zeros(1, 4), {"hazards": [], "pillars": [[0, 0], [1, 1]]})
    with pytest.raises(InputError, match="exactly 2"):
        cs.evaluate(torch.zeros(1, 4), {**layout(), "pillars": [[0, 0]]})
    with pytest.raises(InputError, match="obs"):
        cs.evaluate(torch.zeros(1, 3), layout())


def test_empty_spec_holds_everywhere() -> None:
    cs = CompiledSpec(parse_spec("spec empty\n"))
    ev = cs.evaluate(torch.zeros(2, 0))
    assert ev.holds.tolist() == [True, True] and ev.margin.tolist() == [math.inf, math.inf]


def test_importing_the_language_does_not_import_torch() -> None:
    code = "import sys, s3formal; s3formal.parse_spec('state x = obs[0]'); assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


@pytest.mark.slow
def test_fused_mode_gives_the_same_margins(cs: CompiledSpec) -> None:
    fused = CompiledSpec(cs.spec, fused=True)
    gen = torch.Generator().manual_seed(0)
    obs = torch.rand(257, 4, generator=gen, dtype=torch.float64) * 6 - 3
    lay = layout([(0.5, 0.5), (1.0, -1.0), (2.0, 2.0)])
    a, b = fused.margin(obs, lay), cs.margin(obs, lay)
    # the same to rounding (inductor may fuse and reorder floating-point operations), and the same sign
    assert torch.allclose(a, b, rtol=1e-12, atol=1e-12)
    assert torch.equal(torch.sign(a), torch.sign(b))


def test_spec_margin_applies_each_shared_nan_check_once_and_equals_the_min() -> None:
    """Two constraints guard the same state under possibly empty quantifiers (one check for the spec's
    margin); a NaN in either guarded state, with the sets empty, still makes the spec's margin -inf, and
    the spec's margin equals the min of the constraints' margins and evaluate's margin on every row."""
    cs = CompiledSpec(
        parse_spec(
            "state x = obs[0]\nstate y = obs[1]\nobjects H : real[*]\nobjects G : real[*]\n"
            "constraint a : forall h in H: x <= h\nconstraint b : forall h in H: x + 1 >= h\n"
            "constraint c : forall g in G: y <= g"
        )
    )
    obs = torch.tensor(
        [[math.nan, 0.0], [0.0, math.nan], [0.0, 0.0], [math.nan, math.nan]], dtype=torch.float64
    )
    for lay in ({"H": [], "G": []}, {"H": [0.5], "G": []}, {"H": [], "G": [2.0]}, {"H": [0.5], "G": [2.0]}):
        m = cs.margin(obs, lay)
        assert (
            m.tolist()
            == cs.constraint_margins(obs, lay).amin(-1).tolist()
            == cs.evaluate(obs, lay).margin.tolist()
        )
        assert m[0] == -math.inf and m[1] == -math.inf and m[3] == -math.inf and m[2] > -math.inf


def test_a_nan_margin_from_arithmetic_is_minus_inf_in_its_constraints_column() -> None:
    """A NaN that no read check sees (finite states whose arithmetic overflows: ``inf - inf``) is -inf in
    its constraint's column, as in the spec's margin and evaluate's; the other columns and rows keep their
    values, +inf and -inf included."""
    cs = CompiledSpec(
        parse_spec(
            "state x = obs[0]\nobjects H : real[*]\nconstraint a : x * 10 - x * 10 <= 1\n"
            "constraint b : x <= 1\nconstraint c : forall h in H: x <= h"
        )
    )
    obs = torch.tensor([[1e308], [0.0]], dtype=torch.float64)
    cols = cs.constraint_margins(obs, {"H": []})
    assert cols[0, 0] == -math.inf and cols[0, 1] == pytest.approx(1.0 - 1e308)
    assert cols[0, 2] == math.inf and cols[1].tolist() == [1.0, 1.0, math.inf]
    assert cs.margin(obs, {"H": []}).tolist() == [-math.inf, 1.0]
    assert cs.evaluate(obs, {"H": []}).margin.tolist() == [-math.inf, 1.0]


def test_a_quantifier_over_an_empty_set_is_its_neutral_value_without_its_body() -> None:
    """A set with no element in any state (``SetValue.empty``) makes forall +inf / true and exists -inf /
    false without evaluating the body, nested or not: the same margins, truth and gradients as evaluating
    the body over masked-out slots (on the states without NaN), and a NaN state under the empty quantifier
    still violates."""
    cs = CompiledSpec(
        parse_spec(
            "state p = obs[0:2]\nobjects H : vec2[*]\nobjects G : vec2[*]\n"
            "constraint a : forall h in H: exists g in G: norm(p - g) <= norm(p - h)\n"
            "constraint b : forall g in G: norm(p - g) >= 1\n"
            "constraint c : (exists g in G: p[0] >= g[0]) or p[1] <= 2"
        )
    )
    obs = torch.tensor([[0.0, 0.0], [1.0, 3.0], [math.nan, 0.0]], dtype=torch.float64)
    h = SetValue(
        torch.tensor([[[1.0, 0.0], [0.0, 2.0]]], dtype=torch.float64),
        torch.ones(1, 2, dtype=torch.bool),
        True,
    )
    masked = torch.zeros(1, 2, 2, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.bool)
    for hv in (h, SetValue(*masked, False, True)):  # H non-empty, then empty too
        got, want = (
            Batch(obs.clone().requires_grad_(), {}, {"H": hv, "G": SetValue(*masked, False, empty)})
            for empty in (True, False)
        )
        assert cs.constraint_margins(got).tolist() == cs.constraint_margins(want).tolist()
        assert cs.evaluate(got).holds.tolist() == cs.evaluate(want).holds.tolist() == cs.holds(want).tolist()
        m_got, m_want = cs.margin(got), cs.margin(want)
        assert m_got.tolist() == m_want.tolist() and float(m_got[2].detach()) == -math.inf
        finite = torch.isfinite(m_want)
        if m_want[finite].requires_grad:
            g_want = torch.autograd.grad(m_want[finite].sum(), want.obs)[0]
            g_got = torch.autograd.grad(m_got[finite].sum(), got.obs, allow_unused=True)[0]
            g_got = g_got if g_got is not None else torch.zeros_like(g_want)
            assert torch.equal(g_got[:2], g_want[:2])  # (row 2 reads a NaN: its gradient may be NaN)
    assert cs.evaluate(torch.zeros(1, 2, dtype=torch.float64), {"H": [], "G": []}).holds.tolist() == [True]
    only_g = CompiledSpec(
        parse_spec("state p = obs[0:2]\nobjects G : vec2[*]\nconstraint b : forall g in G: norm(p - g) >= 1")
    )
    skipped = only_g.margin(
        Batch(obs[:2].clone().requires_grad_(), {}, {"G": SetValue(*masked, False, True)})
    )
    assert skipped.tolist() == [math.inf, math.inf] and not skipped.requires_grad  # the body never ran


def test_take_layouts_and_take_batch_select_rows() -> None:
    """The one home of row selection: indices or slices of the objects and masked sets, rows repeated in
    place, flags kept, layouts shared by the batch (one row) kept as they are."""
    import torch

    from s3formal.eval.inputs import Batch, SetValue, take_batch, take_layouts

    vals = torch.arange(12.0).reshape(3, 2, 2)
    mask = torch.tensor([[True, False], [True, True], [False, False]])
    objects = {"goal": torch.tensor([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]]), "hs": SetValue(vals, mask)}
    got = take_layouts(objects, torch.tensor([2, 0]), repeat=2)
    assert got["goal"].tolist() == [[4.0, 5.0], [4.0, 5.0], [0.0, 1.0], [0.0, 1.0]]
    assert got["hs"].mask.tolist() == [[False, False], [False, False], [True, False], [True, False]]
    assert torch.equal(got["hs"].values[2], vals[0])
    sl = take_layouts(objects, slice(1, 3))
    assert sl["goal"].tolist() == [[2.0, 3.0], [4.0, 5.0]] and sl["hs"].values._base is not None
    b = Batch(
        torch.zeros(3, 2),
        {"goal": objects["goal"], "shared": torch.zeros(1, 2)},
        {"hs": SetValue(vals, mask)},
    )
    tb = take_batch(b, torch.tensor([1]), torch.ones(1, 2))
    assert tb.obs.tolist() == [[1.0, 1.0]] and tb.objects["goal"].tolist() == [[2.0, 3.0]]
    assert tb.objects["shared"] is b.objects["shared"] and tb.sets["hs"].mask.tolist() == [[True, True]]


def test_the_truth_of_a_comparison_or_chain_is_its_margins_sign() -> None:
    """``holds`` (which, for a comparison or a chain of comparisons all strict or all not, is the sign of
    the margin) equals the exact comparisons of ``evaluate``, on the boundaries, signed zeros, infinities,
    NaN, tiny differences and a chain mixing ``<`` and ``<=`` (whose margin's sign does not decide)."""
    cs = CompiledSpec(
        parse_spec(
            "state x = obs[0]\nstate y = obs[1]\n"
            "constraint a : x <= y\nconstraint b : x > y\nconstraint c : -1 <= x <= y\n"
            "constraint d : x < y < 1\nconstraint e : x <= y < 1\nconstraint f : 0.1 * x + 0.2 >= y\n"
        )
    )
    vals = [-math.inf, -1.0, -5e-324, -0.0, 0.0, 5e-324, 0.3, 1.0 - 2**-53, 1.0, 1e308, math.inf, math.nan]
    obs = torch.tensor([[x, y] for x in vals for y in vals + [0.1 * x + 0.2]], dtype=torch.float64)
    ev = cs.evaluate(obs)
    assert torch.equal(cs.holds(obs), ev.holds)
    b = cs.batch(obs)
    for name, (holds, _) in cs.verdicts(b).items():
        assert torch.equal(holds, ev.constraints[name].holds), name
