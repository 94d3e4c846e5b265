"""The minimal wrong answers found by differential testing (issue 16), each with its right answer."""

from __future__ import annotations

import math

import pytest
import torch

from s3formal import parse_spec
from s3formal.distance.core import DistanceEvaluator

F64 = torch.float64


def run(text: str, obs: list[list[float]], objects: dict[str, object] | None = None):  # type: ignore[no-untyped-def]
    de = DistanceEvaluator(parse_spec(text))
    t = torch.tensor(obs, dtype=F64)
    return de.distance(t, objects or {}), de.compiled.evaluate(t, objects or {})


# -- A: a NaN behind an index of a compound vector expression --------------------------------------------


@pytest.mark.parametrize(
    ("text", "obs", "objects"),
    [
        ("state p = obs[0:2]\nconstraint c : (2 * p)[1] <= 1", [[math.nan, 0.0]], {}),
        ("state g = obs[0:2]\nconstraint c : ([1, 1] + g)[0] <= 5", [[0.0, math.nan]], {}),
        (
            "objects hs : vec2[*]\nstate x = obs[0]\nconstraint c : forall h in hs: (2 * h)[0] <= 5",
            [[0.0]],
            {"hs": [[0.0, math.nan]]},
        ),
        ("state p = obs[0:2]\nconstraint c : [p[0], 1][1] <= 5", [[math.nan, 0.0]], {}),
    ],
)
def test_nan_behind_an_index_is_read(text: str, obs: list[list[float]], objects: dict[str, object]) -> None:
    d, ev = run(text, obs, objects)
    assert ev.holds.tolist() == [False] and ev.margin.tolist() == [-math.inf]
    assert d.distance.tolist() == [math.inf] and d.holds.tolist() == [False]
    # the state without the NaN is fine
    clean = [[0.0 if math.isnan(v) else v for v in row] for row in obs]
    objs = {k: [[0.0 if math.isnan(v) else v for v in e] for e in vs] for k, vs in objects.items()}  # type: ignore[attr-defined]
    _, ev2 = run(text, clean, objs)
    assert ev2.holds.tolist() == [True]


# -- B: strict comparisons: dist is over the satisfying set itself ----------------------------------------


@pytest.mark.parametrize(
    ("text", "obs", "want", "exact"),
    [
        # nothing in the domain satisfies x > 1 (check calls it a contradiction)
        ("state x = obs[0] in [-1, 1]\nconstraint c : x > 1", [-0.25], math.inf, True),
        # abs(spd) < spd is empty: only spd > 1.625 is left
        (
            "state spd = obs[0] in [-0.5, 6]\nconstraint c : abs(spd) < spd or spd > 1.625",
            [-0.25],
            1.875,
            True,
        ),
        ("state x = obs[0]\nconstraint c : x < x", [0.3], math.inf, True),
        # p * s > 0 with p >= 0 needs s > 0 (and p > 0): 0.625 away, not the 0.375 of p = 0
        (
            "state s = obs[0]\nstate p = obs[1] in [0, 4.5]\nconstraint c : p * s > 0",
            [-0.625, 0.375],
            0.625,
            False,
        ),
        # a strict bound that the domain allows: the infimum is the closure's distance
        ("state x = obs[0] in [-1, 1]\nconstraint c : x > 0.5", [-0.25], 0.75, True),
    ],
)
def test_strict_comparisons(text: str, obs: list[float], want: float, exact: bool) -> None:
    d, _ = run(text, [obs])
    got = float(d.distance[0])
    if math.isinf(want):
        assert got == want
    elif exact:
        assert got == pytest.approx(want, abs=1e-9)
    else:  # an upper bound, never below the infimum
        assert want - 1e-9 <= got <= want + 1e-3
    assert bool(d.exact[0]) or not exact


# -- D: odd powers keep their sign --------------------------------------------------------------------------


def test_odd_powers_keep_their_sign() -> None:
    d, _ = run("state v = obs[0] in [-4, 4]\nconstraint c : v ^ 3 <= -1", [[0.5]])
    assert float(d.distance[0]) == pytest.approx(1.5, abs=1e-9) and bool(d.exact[0])
    d, _ = run(
        "state v = obs[0] in [-4, 4]\nobject k : real\nconstraint c : k ^ 3 < 0 and v <= 1",
        [[2.0]],
        {"k": -0.5},
    )
    assert float(d.distance[0]) == pytest.approx(1.0, abs=1e-9) and bool(d.exact[0])
    d, _ = run("state v = obs[0] in [-4, 4]\nconstraint c : v * v * v <= -1", [[0.5]])
    assert 1.5 - 1e-9 <= float(d.distance[0]) <= 1.5 + 1e-6
    # a chain with a cube, and another coordinate
    d, _ = run("state x = obs[0]\nstate y = obs[1]\nconstraint c : -1 <= x ^ 3 <= 8 and y <= x", [[3.0, 4.0]])
    assert float(d.distance[0]) == pytest.approx(math.sqrt(5.0), abs=1e-9) and bool(d.exact[0])


# -- C: loose bounds, flags, and the conjunction's rounding ---------------------------------------------


def test_outside_of_a_ball_cut_by_the_domain() -> None:
    d, _ = run("state acc = obs[0:2] in [-5, 1]\nconstraint c : norm(acc, 2) > 2.75", [[0.875, -0.125]])
    want = math.hypot(1 - 0.875, -0.125 + math.sqrt(2.75**2 - 1))  # at (1, -2.5617)
    assert float(d.distance[0]) == pytest.approx(want, abs=1e-9) and bool(d.exact[0])


def test_piecewise_linear_and_squares_are_exact() -> None:
    d, _ = run("state u = obs[0]\nstate v = obs[1]\nconstraint c : min(u, v + u) <= u - 0.375", [[0.0, 2.0]])
    assert float(d.distance[0]) == pytest.approx(2.375, abs=1e-9) and bool(d.exact[0])
    d, _ = run("state x = obs[0]\nconstraint c : x * x >= 1", [[0.5]])
    assert float(d.distance[0]) == pytest.approx(0.5, abs=1e-9) and bool(d.exact[0])


def test_the_conjunction_is_never_nearer_than_a_conjunct() -> None:
    from s3formal import load_spec

    de = DistanceEvaluator(load_spec("specs/cartpole.s3"))
    gen = torch.Generator().manual_seed(0)
    obs = (torch.rand(512, 4, generator=gen, dtype=F64) - 0.5) * torch.tensor([6, 2, 0.5, 2], dtype=F64)
    r = de.distance(obs)
    assert bool(r.exact.all())
    for part in r.constraints.values():
        assert bool((r.distance >= part.distance).all())
    # the box's closed form: the clip
    lo = torch.tensor([-1.0, -math.inf, -0.10471975511965977, -math.inf], dtype=F64)
    hi = -lo
    dom = torch.tensor([2.4, math.inf, 0.20943951023931953, math.inf], dtype=F64)
    inside = (obs.abs() <= dom).all(-1)
    want = torch.linalg.vector_norm(obs - torch.maximum(torch.minimum(obs, hi), lo), dim=-1)
    assert torch.allclose(r.distance[inside], want[inside], atol=1e-12, rtol=0)


def test_an_empty_set_is_not_reached_through_a_tolerance() -> None:
    """``x > x * p[0]`` and ``x * p[0] >= x`` cannot both hold: a verification that accepted a rounding
    tolerance on the non-strict one found 'satisfying' points in a sliver of width 1e-13 (found by the
    differential test). The answer is inf."""
    text = (
        "state x = obs[0] in [-2.25, 0.625]\nstate p = obs[1:3] in [-2.125, -0.875]\n"
        "constraint c : not ((x > x * p[0]) -> ((x * p[0] >= x) <-> (([1, 1] + p)[0] > 1.0)))\n"
    )
    d, _ = run(text, [[0.25, 1.875, -2.0]])
    assert float(d.distance[0]) == math.inf


def test_solver_failures_in_the_convex_part_are_warnings(monkeypatch: pytest.MonkeyPatch) -> None:
    """A cvxpy failure on a non-convex disjunct's convex atoms is reported, never raised."""
    from s3formal.distance import convex as convex_mod

    monkeypatch.setattr(convex_mod, "SOLVERS", ("NOT_A_SOLVER",))
    d, _ = run("state p = obs[0:2]\nconstraint c : norm(p) <= 1 and p[0] * p[1] >= 0.3", [[2.0, 0.1]])
    assert d.warnings and not bool(d.exact[0]) and float(d.distance[0]) > 0


def test_the_whole_is_never_nearer_than_an_exact_constraint_by_rounding() -> None:
    """Constraint ``a``'s distance is read off its margin (one halfspace, no box), the whole spec's comes from
    the halfspace cut by the bound of ``b`` (another closed form): the two round differently, about half
    the time downwards, and the whole must still be at least each exact constraint's distance."""
    text = "state p = obs[0:2]\nconstraint a : p[0] + 3 * p[1] <= 1\nconstraint b : p[0] <= 30\n"
    de = DistanceEvaluator(parse_spec(text))
    gen = torch.Generator().manual_seed(0)
    obs = torch.rand(4000, 2, generator=gen, dtype=F64) * 10 - 5
    r = de.distance(obs)
    a = r.constraints["a"]
    assert bool(a.exact.all()) and bool(r.exact.all())
    assert bool((r.distance >= a.distance).all()) and bool((r.distance >= r.constraints["b"].distance).all())
    # and the whole is the halfspace's distance (the bound of b never binds here), to rounding
    assert torch.allclose(r.distance, a.distance, rtol=1e-14, atol=1e-15)
