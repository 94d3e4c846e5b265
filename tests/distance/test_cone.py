"""The outside of a cone (``1.75 * w < norm(a) - 1``, issue 16 C): exact, against a brute force over the
cone's boundary that shares nothing with the engine's method (the boundary parametrised by the norm's
coordinates, a dense grid, then Nelder-Mead from the best grid points)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from s3formal import parse_spec
from s3formal.distance.core import DistanceEvaluator
from tests.distance.reference import sampled_upper_bound

F64 = torch.float64
Boundary = Callable[[np.ndarray], np.ndarray]


def brute_force(s: np.ndarray, boundary: Boundary, apexes: list[np.ndarray], span: float = 8.0) -> float:
    """min over the parameters ``a`` (2-D) of ``||boundary(a) - s||``: a 161 x 161 grid around the
    state's own parameters and 0, the apexes (where the boundary has a kink), then Nelder-Mead from the
    four best grid points."""
    g = np.linspace(-span, span, 161)
    aa = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    pts = np.array([boundary(a) for a in aa])
    d = np.linalg.norm(pts - s, axis=1)
    best = min([float(d.min())] + [float(np.linalg.norm(boundary(a) - s)) for a in apexes])
    for i in np.argsort(d)[:4]:
        r = minimize(
            lambda a: float(np.linalg.norm(boundary(a) - s)),
            aa[i],
            method="Nelder-Mead",
            options={"xatol": 1e-13, "fatol": 1e-15, "maxiter": 40000},
        )
        best = min(best, float(r.fun))
    return best


# (spec, the boundary point for the parameters a (the norm's coordinates), the apexes' parameters)
CASES: list[tuple[str, Boundary, list[np.ndarray]]] = [
    (  # the issue's atom: ||a|| = 1.75 w + 1
        "state w = obs[0]\nstate a = obs[1:3]\nconstraint c : 1.75 * w < norm(a) - 1",
        lambda a: np.array([(np.linalg.norm(a) - 1) / 1.75, a[0], a[1]]),
        [np.zeros(2)],
    ),
    (  # a centre, and a level that reads the norm's own coordinates: ||a - g|| = 0.5 a0 + 2 w - 1
        "state w = obs[0]\nstate a = obs[1:3]\n"
        "constraint c : norm(a - [0.5, -0.25]) + 1 >= 0.5 * a[0] + 2 * w",
        lambda a: np.array([(np.linalg.norm(a - [0.5, -0.25]) - 0.5 * a[0] + 1) / 2, a[0], a[1]]),
        [np.array([0.5, -0.25])],
    ),
    (  # a wide cone, the level written on the right: ||a|| = 0.2 w + 0.9
        "state w = obs[0]\nstate a = obs[1:3]\nconstraint c : norm(a) >= 0.2 * w + 0.9",
        lambda a: np.array([(np.linalg.norm(a) - 0.9) / 0.2, a[0], a[1]]),
        [np.zeros(2)],
    ),
]


@pytest.mark.parametrize(("text", "boundary", "apexes"), CASES)
def test_outside_of_a_cone_is_exact(text: str, boundary: Boundary, apexes: list[np.ndarray]) -> None:
    spec = parse_spec(text)
    de = DistanceEvaluator(spec)
    rng = np.random.default_rng(11)
    states = rng.uniform([-0.5, -1.5, -1.5], [6, 1.5, 1.5], size=(24, 3))  # mostly inside the cones
    states[:4, 1:] = [[0.0, 0.0], [0.5, -0.25], [1e-9, 0.0], [0.3, 0.4]]  # on the axes, near the apex
    obs = torch.tensor(states, dtype=F64)
    r = de.distance(obs)
    holds = de.compiled.holds(obs)
    checked = 0
    for i, s in enumerate(states):
        d = float(r.distance[i])
        assert bool(r.exact[i]), (text, s.tolist(), d)
        if bool(holds[i]):
            assert d == 0.0
            continue
        want = brute_force(s, boundary, apexes)
        assert d == pytest.approx(want, abs=1e-9), (text, s.tolist())
        checked += 1
    assert checked >= 10


def test_the_issue_case_against_the_sampling_reference() -> None:
    """Against tests/distance/reference.py too: never above a sampled satisfying point, and close to it."""
    text = "state w = obs[0]\nstate a = obs[1:3]\nconstraint c : 1.75 * w < norm(a) - 1"
    spec = parse_spec(text)
    de = DistanceEvaluator(spec)
    for state in ([1.0, 0.3, 0.2], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.5, -0.5, 1.0]):
        r = de.distance(torch.tensor([state], dtype=F64))
        d = float(r.distance[0])
        ub = sampled_upper_bound(spec, {}, state, n=20000)
        assert bool(r.exact[0]) and d <= ub + 1e-9 and ub - d < 0.05
    # the answer at (2, 0, 0): the nearest point of the boundary line ||a|| = 1.75 w + 1 in a plane of w
    r = de.distance(torch.tensor([[2.0, 0.0, 0.0]], dtype=F64))
    assert float(r.distance[0]) == pytest.approx(4.5 / math.hypot(1.0, 1.75), abs=1e-12)


def test_a_cone_cut_by_the_domain_is_sound() -> None:
    """Where the cone's nearest point leaves the domain the answer is an upper bound (not exact), never
    below the distance without the domain; where it stays inside, exact and equal to it."""
    atom = "constraint c : 1.75 * w < norm(a) - 1"
    free = DistanceEvaluator(parse_spec(f"state w = obs[0]\nstate a = obs[1:3]\n{atom}"))
    cut = DistanceEvaluator(
        parse_spec(f"state w = obs[0] in [-0.25, 3]\nstate a = obs[1:3] in [-1, 1]\n{atom}")
    )
    rng = np.random.default_rng(5)
    obs = torch.tensor(rng.uniform([-0.2, -0.9, -0.9], [2.5, 0.9, 0.9], size=(60, 3)), dtype=F64)
    a, b = free.distance(obs), cut.distance(obs)
    assert bool((b.distance >= a.distance - 1e-12).all())
    same = b.exact & torch.isfinite(b.distance)
    close = (b.distance - a.distance).abs() <= 1e-9
    assert bool(same.any()) and bool(close[same & (a.distance < 0.1)].all())


def test_a_norm_plus_a_number_is_the_outside_of_a_ball() -> None:
    """``norm(a) - 1 >= 0.5`` is ``norm(a) >= 1.5``: the closed form, exact."""
    de = DistanceEvaluator(parse_spec("state a = obs[0:2]\nconstraint c : norm(a) - 1 >= 0.5"))
    r = de.distance(torch.tensor([[0.3, 0.4], [0.0, 0.0]], dtype=F64))
    assert r.distance.tolist() == pytest.approx([1.0, 1.5], abs=1e-12) and bool(r.exact.all())
    de = DistanceEvaluator(parse_spec("state a = obs[0:2]\nconstraint c : norm(a - [1, 0]) + 0.5 <= 1"))
    r = de.distance(torch.tensor([[3.0, 0.0]], dtype=F64))
    assert float(r.distance[0]) == pytest.approx(1.5, abs=1e-12) and bool(r.exact[0])
