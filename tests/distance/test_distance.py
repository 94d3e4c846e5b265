"""The distance to the feasible set: closed forms, the cvxpy path, soundness, and the graded reward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from s3formal import parse_spec
from s3formal.distance import convex as convex_mod
from s3formal.distance.convex import ConvexDisjunct
from s3formal.distance.core import DistanceEvaluator
from s3formal.distance.reward import ConstraintReward, RewardConfig
from s3formal.errors import ConfigError, SolverError
from s3formal.lang.normal import dnf
from tests.strategies import DECLS, formula, layout, spec_text

F64 = torch.float64


def dist(
    spec_text_: str, obs: list[list[float]], objects: dict[str, object] | None = None
) -> tuple[list[float], list[bool]]:
    r = DistanceEvaluator(parse_spec(spec_text_)).distance(torch.tensor(obs, dtype=F64), objects or {})
    return r.distance.tolist(), r.exact.tolist()


def test_closed_forms_of_halfspace_box_ball_and_outside() -> None:
    d, e = dist("state p = obs[0:2]\nconstraint c : p[0] + p[1] <= 1", [[2, 2], [0, 0]])
    assert d[0] == pytest.approx(3 / math.sqrt(2), abs=1e-12) and d[1] == 0 and all(e)
    d, e = dist("state p = obs[0:2]\nconstraint c : norm(p - [1, 1]) <= 1", [[4, 5], [1, 1.5]])
    assert d[0] == pytest.approx(4.0, abs=1e-12) and d[1] == 0 and all(e)
    d, e = dist("state p = obs[0:2]\nconstraint c : norm(p, inf) <= 1", [[3, 0.5], [2, -2]])
    assert d == pytest.approx([2.0, math.sqrt(2)], abs=1e-12) and all(e)
    d, e = dist("state p = obs[0:2]\nconstraint c : norm(p) >= 2", [[0.5, 0], [0, 0], [3, 3]])
    assert d == pytest.approx([1.5, 2.0, 0.0], abs=1e-12) and all(e)
    d, e = dist("state p = obs[0:2]\nconstraint c : norm(p, 1) >= 2", [[0.5, 0.5]])
    assert d[0] == pytest.approx(1 / math.sqrt(2), abs=1e-12) and all(e)
    d, e = dist("state p = obs[0:2]\nconstraint c : norm(p, inf) >= 2", [[0.5, 1.5]])
    assert d[0] == pytest.approx(0.5, abs=1e-12) and all(e)


def test_domain_is_part_of_the_question() -> None:
    # outside the ball, but the radial point (2, 0) leaves the domain [-1.5, 1.5]: the answer moves along y
    d, e = dist("state p = obs[0:2] in [-1.5, 1.5]\nconstraint c : norm(p) >= 1.5", [[1.0, 0.0]])
    assert d[0] <= math.hypot(1.5 - 1.0, 0) + 1e-9 or not e[0]
    d, e = dist("state x = obs[0] in [-1, 1]\nconstraint c : x >= 2", [[0.0]])
    assert d == [math.inf] and e == [True]


def test_convex_path_matches_closed_forms_to_1e6() -> None:
    rng = np.random.default_rng(7)
    spec = parse_spec(
        "state p = obs[0:2]\nobject g : vec2\nconstraint c : norm(p - g) <= 1.25 and p[0] <= 100"
    )
    atoms = dnf(spec.constraints[0].formula)[0]
    cv = ConvexDisjunct(atoms, [0, 1], [(-math.inf, math.inf)] * 2, chunk=16)
    s = rng.uniform(-5, 5, size=(40, 2))
    g = rng.uniform(-2, 2, size=(40, 2))
    got = cv.solve(s, {("g", -1): g})
    want = np.maximum(np.linalg.norm(s - g, axis=1) - 1.25, 0)
    assert np.allclose(got, want, atol=1e-6)


def test_infeasible_formula_has_infinite_distance() -> None:
    d, e = dist(
        "state x = obs[0]\nstate y = obs[1]\nconstraint c : x <= 0 and x >= 1 and y <= 2", [[0.5, 0.0]]
    )
    assert d == [math.inf] and e == [True]


def test_reverse_convex_conjunction_over_hazards() -> None:
    text = (
        "state pos = obs[0:2] in [-3, 3]\nobjects hazards : vec2[*]\n"
        "constraint avoid : forall h in hazards: norm(pos - h) >= 0.5"
    )
    hz = [[0.0, 0.0], [0.3, 0.0], [3.0, 3.0]]
    d, e = dist(text, [[0.0, 0.0], [0.1, 0.0], [2.9, 2.9], [0.3, 0.1]], {"hazards": hz})
    assert d[0] == pytest.approx(0.5) and e[0]  # along -x; +x is blocked by the second hazard
    assert d[1] == pytest.approx(math.hypot(0.05, math.sqrt(0.25 - 0.15**2)))  # where the two circles cross
    assert d[2] == pytest.approx(0.5 - math.hypot(0.1, 0.1)) and e[2]
    assert d[3] == pytest.approx(0.4) and e[3]


def test_solver_failure_inside_the_evaluator_is_reported_not_fatal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(convex_mod, "SOLVERS", ("NOT_A_SOLVER",))
    de = DistanceEvaluator(
        parse_spec("state p = obs[0:2]\nconstraint c : norm(p) <= 1 and p[0] + p[1] >= 1.2")
    )
    r = de.distance(torch.tensor([[2.0, 0.0]], dtype=F64))
    assert r.warnings and "constraint 'c' (line 2)" in r.warnings[0] and "[2., 0.]" in r.warnings[0]
    # no longer exact: a verified upper bound (here +inf: no candidate point satisfies both atoms)
    assert not bool(r.exact[0]) and float(r.distance[0]) >= 1.0


def test_nan_and_satisfied_states() -> None:
    d, e = dist("state x = obs[0]\nconstraint c : x <= 1", [[math.nan], [0.0], [1.0], [3.0]])
    assert d == [math.inf, 0.0, 0.0, 2.0] and all(e)


def test_solver_failures_retry_then_raise(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = parse_spec("state p = obs[0:2]\nconstraint c : norm(p) <= 1 and p[0] <= 0.5")
    atoms = dnf(spec.constraints[0].formula)[0]
    cv = ConvexDisjunct(atoms, [0, 1], [(-math.inf, math.inf)] * 2, chunk=4)
    monkeypatch.setattr(convex_mod, "SOLVERS", ("NOT_A_SOLVER", "SCS"))
    assert cv.solve(np.array([[2.0, 0.0]]), {})[0] == pytest.approx(1.5, abs=1e-3)
    monkeypatch.setattr(convex_mod, "SOLVERS", ("NOT_A_SOLVER",))
    with pytest.raises(SolverError, match=r"the formula: distance of the state \[2., 0.\]"):
        cv.solve(np.array([[2.0, 0.0]]), {})


# -- properties over random formulas ----------------------------------------------------------------------

states = st.lists(
    st.lists(st.floats(-4, 4).map(lambda v: round(v * 8) / 8), min_size=4, max_size=4), min_size=1, max_size=4
)


@settings(max_examples=25, deadline=None)
@given(formula(depth=2), states, layout())
def test_distance_is_zero_exactly_on_satisfying_states(f, obs, lay) -> None:  # type: ignore[no-untyped-def]
    spec = parse_spec(spec_text(f))
    de = DistanceEvaluator(spec)
    objs = {"g": lay["g"], "H": [lay["H"]] * len(obs) if False else lay["H"], "K": lay["K"]}
    t = torch.tensor(obs, dtype=F64)
    r = de.distance(t, objs)
    holds = de.compiled.evaluate(t, objs).holds
    d = r.distance
    assert bool(((d == 0) | ~holds).all()) and bool((d[holds] == 0).all())
    # positive where violated, unless the state lies on the boundary of the feasible set (then 0 is right)
    margins = de.compiled.evaluate(t, objs).margin
    assert bool(((d > 0) | holds | (margins == 0)).all())


@settings(max_examples=20, deadline=None)
@given(formula(depth=2), layout(), st.integers(0, 2**31 - 1))
def test_distance_never_exceeds_a_sampled_satisfying_state(f, lay, seed) -> None:  # type: ignore[no-untyped-def]
    spec = parse_spec(spec_text(f))
    de = DistanceEvaluator(spec)
    objs = {"g": lay["g"], "H": lay["H"], "K": lay["K"]}
    gen = torch.Generator().manual_seed(seed)
    s = torch.rand(3, 4, generator=gen, dtype=F64) * 4 - 2
    samples = torch.rand(300, 4, generator=gen, dtype=F64) * 4 - 2
    ok = de.compiled.evaluate(samples, objs).holds
    r = de.distance(s, objs)
    c = spec.constraints[0]
    cols = [k for name in c.states for k in range(spec.state(name).start, spec.state(name).end)]
    res = r.constraints["phi"]
    for i in range(3):
        if not bool(ok.any()):
            break
        nearest = float(torch.linalg.vector_norm(samples[ok][:, cols] - s[i, cols], dim=-1).min())
        got = float(res.distance[i])
        if bool(res.exact[i]):  # a guarantee: nothing satisfying is closer than an exact distance
            assert got <= nearest + 1e-6
        else:  # an upper bound from a heuristic search: held to a quality bar, not a guarantee
            assert got <= 1.1 * nearest + 1e-6


def test_distance_is_1_lipschitz_where_exact() -> None:
    text = DECLS + "constraint phi : norm(p - g) <= 1 or (x <= 0.5 and x >= -0.5)\n"
    spec = parse_spec(text)
    de = DistanceEvaluator(spec)
    gen = torch.Generator().manual_seed(3)
    a = torch.rand(64, 4, generator=gen, dtype=F64) * 6 - 3
    b = a + (torch.rand(64, 4, generator=gen, dtype=F64) - 0.5) * 0.2
    objs = {"g": [1.0, -1.0], "H": [], "K": [[0, 0], [1, 1]]}
    ra, rb = de.distance(a, objs).constraints["phi"], de.distance(b, objs).constraints["phi"]
    both = ra.exact & rb.exact
    cols = [0, 2, 3]
    step = torch.linalg.vector_norm(a[:, cols] - b[:, cols], dim=-1)
    assert bool(both.all())
    assert bool(((ra.distance - rb.distance).abs() <= step + 1e-6).all())


# -- the reward -------------------------------------------------------------------------------------------


def test_graded_reward_is_in_0_1_and_1_exactly_when_satisfied() -> None:
    spec = parse_spec(
        "state p = obs[0:2]\nobjects H : vec2[*]\nconstraint c : forall h in H: norm(p - h) >= 0.5"
    )
    obs = torch.tensor([[0.0, 0.0], [0.25, 0.0], [2.0, 2.0], [0.5, 0.0]], dtype=F64)
    r = ConstraintReward(spec)(obs, {"H": [[0.0, 0.0]]})
    assert r.reward.tolist() == pytest.approx([math.exp(-0.5), math.exp(-0.25), 1.0, 1.0])
    assert r.holds.tolist() == [False, False, True, True]
    assert bool(((r.reward > 0) & (r.reward <= 1)).all())
    b = ConstraintReward(spec, RewardConfig("binary"))(obs, {"H": [[0.0, 0.0]]})
    assert b.reward.tolist() == [0.0, 0.0, 1.0, 1.0]
    m = ConstraintReward(spec, RewardConfig("margin", scale=0.5))(obs, {"H": [[0.0, 0.0]]})
    assert m.reward.tolist() == pytest.approx([math.exp(-1.0), math.exp(-0.5), 1.0, 1.0])


def test_spec_distance_alone_equals_the_full_report() -> None:
    """``per_constraint=False`` solves only the conjunction: the same spec distance (and graded reward) as
    the full report, with no per-constraint entries; a one-constraint spec keeps its one entry."""
    text = (
        "state p = obs[0:2] in [-3, 3]\nobjects H : vec2[*]\nobjects G : vec2[*]\n"
        "constraint h : forall x in H: norm(p - x) >= 0.5\nconstraint g : forall x in G: norm(p - x) >= 0.3"
    )
    obs = torch.tensor([[0.0, 0.0], [0.2, 0.1], [2.0, 2.0], [1.1, 1.0], [math.nan, 0.0]], dtype=F64)
    lay = {"H": [[0.0, 0.0], [0.3, 0.0]], "G": [[1.0, 1.0]]}
    de = DistanceEvaluator(parse_spec(text))
    full, alone = de.distance(obs, lay), de.distance(obs, lay, per_constraint=False)
    assert set(full.constraints) == {"h", "g"} and not alone.constraints
    assert torch.equal(full.distance, alone.distance) and torch.equal(full.exact, alone.exact)
    assert float(full.distance[2]) == 0.0 and float(full.distance[4]) == math.inf
    assert float(full.distance[0]) > 0 and float(full.distance[3]) > 0
    r = ConstraintReward(parse_spec(text))
    assert torch.equal(r(obs, lay).reward, r(obs, lay, per_constraint=False).reward)
    one = DistanceEvaluator(parse_spec(text.rsplit("\n", 1)[0]))
    assert set(one.distance(obs, lay, per_constraint=False).constraints) == {"h"}


def test_holds_is_the_exact_truth_even_at_distance_zero() -> None:
    """On the boundary of a strict inequality the distance is (about) 0 but the state does not satisfy the
    spec: ``holds`` of the distance and of the graded reward is the exact truth, not ``distance == 0``."""
    spec = parse_spec("state x = obs[0]\nconstraint lt : x < 1\nconstraint ge : x >= -5")
    obs = torch.tensor([[1.0], [0.5], [2.0], [-6.0]], dtype=F64)
    d = DistanceEvaluator(spec).distance(obs, {}, per_constraint=False)
    assert d.distance.tolist() == pytest.approx([0.0, 0.0, 1.0, 1.0], abs=1e-6)
    assert d.holds is not None and d.holds.tolist() == [False, True, False, False]
    r = ConstraintReward(spec)(obs, {})
    assert r.holds.tolist() == [False, True, False, False]
    assert r.reward.tolist()[:2] == pytest.approx([1.0, 1.0], abs=1e-6)


def test_reward_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="reward.mode"):
        RewardConfig("fancy")
    with pytest.raises(ConfigError, match="reward.scale"):
        RewardConfig("graded", scale=0)
    with pytest.raises(ConfigError, match="unknown field 'temperature'"):
        RewardConfig.from_mapping({"temperature": 1})
