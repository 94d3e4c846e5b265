"""The exact branch and bound over lazily built DNFs, and the closed forms with a box."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from s3formal import load_spec, parse_spec
from s3formal.distance import polytope
from s3formal.distance.core import DistanceEvaluator
from tests.conftest import ROOT

F64 = torch.float64


def brute_force(s: np.ndarray, obst: np.ndarray) -> float:
    """Every disjunct of the DNF (6^k of them), each a polytope (with the ball by cvxpy where it binds)."""
    best = math.inf
    base_a = [np.eye(3)[2] * -1, np.array([1.0, 1.0, 0.0])]
    base_b = [1.0, 2.5]
    for faces in itertools.product(range(6), repeat=len(obst)):
        rows, rhs = list(base_a), list(base_b)
        for o, f in zip(obst, faces, strict=True):
            axis, sign = divmod(f, 2)
            e = np.zeros(3)
            e[axis] = 1.0 if sign else -1.0  # sign 1: p_i >= o_i + 0.5, i.e. -p_i <= -(o_i + 0.5)
            rows.append(-e)
            rhs.append(-(e[axis] * o[axis] + 0.5))
        a = np.vstack(rows + [np.eye(3), -np.eye(3)])
        b = np.concatenate([rhs, np.full(3, 3.0), np.full(3, 3.0)])
        d, x = polytope.project(s, a, b, np.zeros(len(b), dtype=bool))
        if x is not None and np.linalg.norm(x) > 2.5 + 1e-9:
            d, x = polytope.project_with_balls(s, a, b, [(np.arange(3), np.zeros(3), 2.5)])
        best = min(best, d)
    return best


def test_five_obstacles_in_3d_are_exact_and_match_the_enumerated_dnf() -> None:
    rng = np.random.default_rng(4)
    obst = rng.uniform(-1, 1, size=(5, 3))
    # states inside obstacles (violated), one of them in the overlap of several
    states = obst[[0, 1, 2, 3]] + rng.uniform(-0.2, 0.2, size=(4, 3))
    obs = torch.tensor(np.concatenate([np.zeros((4, 1)), states], axis=1), dtype=F64)
    r = DistanceEvaluator(load_spec(ROOT / "specs" / "examples" / "obstacles3d.s3")).distance(
        obs, {"obst": obst.tolist()}, per_constraint=False
    )
    assert bool(r.exact.all())
    for i in range(4):
        assert float(r.distance[i]) == pytest.approx(brute_force(states[i], obst), abs=1e-7)


def test_no_cliff_past_256_disjuncts() -> None:
    """6^4 = 1296 disjuncts (2-D, four obstacles with two-sided slabs): still exact and finite."""
    text = (
        "state p = obs[0:2] in [-4, 4]\nobjects obst : vec2[*]\n"
        "constraint avoid : forall o in obst: norm(p - o, inf) >= 0.5 and abs(p[0] + p[1] - o[0]) >= 0.1\n"
    )
    obst = [[0.0, 0.0], [0.6, 0.0], [0.0, 0.6], [-0.6, -0.2]]
    r = DistanceEvaluator(parse_spec(text)).distance(torch.tensor([[0.05, 0.05]], dtype=F64), {"obst": obst})
    assert bool(r.exact[0]) and 0.4 < float(r.distance[0]) < 1.0


@pytest.mark.parametrize(
    ("text", "state", "want"),
    [
        # outside of a ball cut by the box: on the box face, not radial (issue 16, C)
        (
            "state acc = obs[0:2] in [-5, 1]\nconstraint c : norm(acc, 2) > 2.75",
            [0.875, -0.125],
            2.4399417159,
        ),
        # the radial point leaves the domain: along y instead
        (
            "state p = obs[0:2] in [-1.5, 1.5]\nconstraint c : norm(p) >= 1.6",
            [1.2, 0.0],
            math.hypot(0.3, math.sqrt(0.31)),
        ),
        # a ball cut by the box: along the diagonal to the sphere
        (
            "state p = obs[0:2] in [0, 1]\nconstraint c : norm(p - [2, 2]) <= 1.5",
            [0.0, 0.0],
            2 * math.sqrt(2) - 1.5,
        ),
        # ... and where the radial point leaves the box: on the face x = 1
        (
            "state p = obs[0:2] in [0, 1]\nconstraint c : norm(p - [2, 0]) <= 1.25",
            [0.0, 3.0],
            math.hypot(1, 3 - 0.75),
        ),
        # a halfspace cut by the box
        (
            "state p = obs[0:2] in [0, 1]\nconstraint c : p[0] + 2 * p[1] >= 2.5",
            [0.0, 0.0],
            math.sqrt(0.25 + 1),
        ),
    ],
)
def test_shapes_cut_by_the_box(text: str, state: list[float], want: float) -> None:
    r = DistanceEvaluator(parse_spec(text)).distance(torch.tensor([state], dtype=F64))
    assert bool(r.exact[0])
    assert float(r.distance[0]) == pytest.approx(want, abs=1e-9)


def test_a_witness_on_its_boundary_is_branched_on_not_committed() -> None:
    """``x >= x`` holds at every point, on its boundary: the search must not narrow the node to it (which
    lost the whole set once, reporting ``inf`` as exact). Here: p in the box around h and x <= p[0] - 0.75."""
    text = (
        "state x = obs[0]\nstate p = obs[1:3]\nobjects hs : vec2[*]\n"
        "constraint c : ((forall h in hs: norm(p - h, inf) > 0.25) <-> (x < x))"
        " and ((exists h in hs: p[0] - h[1] < x) <-> (([1, 1] + p)[1] <= 0.375))\n"
    )
    de = DistanceEvaluator(parse_spec(text))
    r = de.distance(torch.tensor([[1.375, 2.75, -2.5]], dtype=F64), {"hs": [[-0.75, 0.75]]})
    # nearest: p = (-0.5, 0.5), x = p[0] - 0.75 = -1.25 (the segment x - p[0] <= -0.75 meets the box corner)
    assert bool(r.exact[0])
    s = np.array([1.375, 2.75, -2.5])
    a = np.array([[1.0, -1.0, 0.0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    b = np.array([-0.75, -0.5, 1.0, 1.0, -0.5])
    want, _ = polytope.project(s, a, b, np.zeros(5, dtype=bool))
    assert float(r.distance[0]) == pytest.approx(want, abs=1e-9)


def test_out_of_budget_the_search_still_bounds_the_distance() -> None:
    """With no node budget the search dives from its root: a finite upper bound, not marked exact."""
    rng = np.random.default_rng(4)
    obst = rng.uniform(-1, 1, size=(5, 3))
    obs = torch.tensor(np.concatenate([np.zeros((3, 1)), obst[[0, 1, 2]] + 0.05], axis=1), dtype=F64)
    de = DistanceEvaluator(load_spec(ROOT / "specs" / "examples" / "obstacles3d.s3"))
    full = de.distance(obs, {"obst": obst.tolist()}, per_constraint=False)
    de.node_budget = 0
    dive = de.distance(obs, {"obst": obst.tolist()}, per_constraint=False)
    assert bool(full.exact.all()) and not bool(dive.exact.any())
    assert bool(torch.isfinite(dive.distance).all())
    assert bool((dive.distance >= full.distance - 1e-12).all())


def test_a_failed_ball_solve_makes_the_answer_inexact(monkeypatch: pytest.MonkeyPatch) -> None:
    """When the ball solver fails on a node (here: always), that node is dropped, so the search's best leaf
    is only an upper bound: the distance must not be marked exact. The state sits in an obstacle just under
    the speed ball's radius: the nearest escape, upwards (0.3), leaves the ball, so its node commits the
    ball and needs the ball solver (which fails); sideways (0.5) does not."""
    from s3formal.distance import bnb

    obst = [[0.0, 0.0, 2.2], [-2.5, -2.5, -0.5], [2.5, -2.5, -0.5]]  # 6^3 disjuncts: the branch and bound
    obs = torch.tensor([[0.0, 0.0, 0.0, 2.4]], dtype=F64)
    de = DistanceEvaluator(load_spec(ROOT / "specs" / "examples" / "obstacles3d.s3"))
    good = de.distance(obs, {"obst": obst}, per_constraint=False)
    assert bool(good.exact.all()) and float(good.distance[0]) == pytest.approx(0.5, abs=1e-9)
    monkeypatch.setattr(bnb.polytope, "project_with_balls", lambda *a, **k: (math.nan, None))
    bad = DistanceEvaluator(load_spec(ROOT / "specs" / "examples" / "obstacles3d.s3")).distance(
        obs, {"obst": obst}, per_constraint=False
    )
    assert not bool(bad.exact.any())
    assert float(bad.distance[0]) >= float(good.distance[0]) - 1e-12  # still a sound upper bound


def _boxes_and_ball(s: np.ndarray, obst: np.ndarray, centre: list[float], t: float, strict: bool) -> float:
    """The enumerated DNF of 'outside every inf-norm obstacle and in the ball': every choice of a face per
    obstacle is a box, cut by the ball: the closed form of a ball in a box (closed.py, not the search)."""
    from s3formal.distance.closed import project_ball_box

    los, his = [], []
    for faces in itertools.product(range(4), repeat=len(obst)):
        lo, hi = np.full(2, -3.0), np.full(2, 3.0)
        for o, f in zip(obst, faces, strict=True):
            axis, upper = divmod(f, 2)
            if upper:
                lo[axis] = max(lo[axis], o[axis] + 0.5)
            else:
                hi[axis] = min(hi[axis], o[axis] - 0.5)
        los.append(lo)
        his.append(hi)
    m = len(los)
    lo_t, hi_t = torch.tensor(np.array(los)), torch.tensor(np.array(his))
    d, _, empty = project_ball_box(
        torch.tensor(s).expand(m, -1),
        torch.arange(2).expand(m, -1),
        torch.tensor(centre, dtype=F64).expand(m, -1),
        torch.full((m,), t, dtype=F64),
        lo_t,
        hi_t,
        strict,
    )
    d = torch.where(empty | (lo_t > hi_t).any(-1), math.inf, d)
    return float(d.min())


@pytest.mark.parametrize("op", ["<", "<="])
def test_balls_open_or_closed_in_the_search_match_the_enumerated_dnf(op: str) -> None:
    """Four inf-norm obstacles (4^4 = 256 disjuncts: past the fast path, so the branch and bound) and a
    2-norm ball, strict or not: the search's exact answers equal the enumeration's closed forms."""
    text = (
        "state p = obs[0:2] in [-3, 3]\nobjects obst : vec2[*]\n"
        f"constraint c : (forall o in obst: norm(p - o, inf) >= 0.5) and norm(p - [0.25, 0]) {op} 1.2\n"
    )
    rng = np.random.default_rng(3)
    obst = rng.uniform(-1, 1, size=(4, 2))
    states = np.concatenate([obst + rng.uniform(-0.3, 0.3, size=(4, 2)), rng.uniform(-2.5, 2.5, size=(8, 2))])
    de = DistanceEvaluator(parse_spec(text))
    assert de._targets["c"].plans((4,), de.dnf_limit).polyhedral
    r = de.distance(torch.tensor(states, dtype=F64), {"obst": obst.tolist()})
    assert bool(r.exact.all())
    for i, s in enumerate(states):
        want = _boxes_and_ball(s, obst, [0.25, 0.0], 1.2, op == "<")
        assert float(r.distance[i]) == pytest.approx(want, abs=1e-7), s.tolist()


@pytest.mark.parametrize(
    ("body", "want"),
    [
        ("p[0] <= 1 and norm(p - [2, 0]) < 1", math.inf),  # the open ball only touches the halfplane
        ("p[0] <= 1 and norm(p - [2, 0]) <= 1", 0.5),  # the closed one meets it at (1, 0)
        ("p[0] > 1 and norm(p) <= 1", math.inf),  # an open halfplane touching a closed ball
        ("p[0] <= 1.5 and norm(p - [2, 0]) < 1", 0.5),  # a lens: its closure's distance
    ],
)
def test_open_sets_that_only_touch_are_empty_in_the_search(body: str, want: float) -> None:
    far = [[10.0, 10.0], [-10.0, 10.0], [10.0, -10.0], [-10.0, -10.0]]  # 256 disjuncts, never binding
    text = (
        "state p = obs[0:2] in [-20, 20]\nobjects obst : vec2[*]\n"
        f"constraint c : (forall o in obst: norm(p - o, inf) >= 0.5) and {body}\n"
    )
    r = DistanceEvaluator(parse_spec(text)).distance(torch.tensor([[0.5, 0.0]], dtype=F64), {"obst": far})
    assert bool(r.exact[0])
    assert float(r.distance[0]) == (want if math.isinf(want) else pytest.approx(want, abs=1e-7))
