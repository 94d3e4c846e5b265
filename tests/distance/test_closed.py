"""The closed forms with a box (s3formal/distance/closed.py) against brute force in 2-D: the boundary of
the set sampled finely (the circle and the box's edges), and cvxpy for the convex ones."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
import torch

from s3formal.distance.closed import project_ball_box, project_outside_box, project_slab_box

F64 = torch.float64


def boundary_points(c: np.ndarray, t: float, lo: np.ndarray, hi: np.ndarray, k: int = 20000) -> np.ndarray:
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    circle = c + max(t, 0.0) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    u = np.linspace(0, 1, k)
    edges = [np.stack([lo[0] + u * (hi[0] - lo[0]), np.full(k, y)], axis=1) for y in (lo[1], hi[1])] + [
        np.stack([np.full(k, x), lo[1] + u * (hi[1] - lo[1])], axis=1) for x in (lo[0], hi[0])
    ]
    corners = []  # where the circle meets the box's lines (the optimum is often there: sample them exactly)
    for axis in (0, 1):
        for v in (lo[axis], hi[axis]):
            h = t * t - (v - c[axis]) ** 2
            if t > 0 and h >= 0:
                for sign in (1.0, -1.0):
                    p = np.empty(2)
                    p[axis], p[1 - axis] = v, c[1 - axis] + sign * math.sqrt(h)
                    corners.append(p)
    corners += [np.array([x, y]) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
    return np.concatenate([circle, *edges, np.array(corners)])


def cases(seed: int) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-2, 0, size=2)
    hi = lo + rng.uniform(0.2, 3, size=2)
    c = rng.uniform(-2, 2, size=2)
    t = float(rng.uniform(-0.5, 2.5))
    s = rng.uniform(-3, 3, size=2)
    return s, c, t, lo, hi


@pytest.mark.parametrize("seed", range(60))
def test_outside_of_a_ball_in_a_box(seed: int) -> None:
    s, c, t, lo, hi = cases(seed)
    pts = boundary_points(c, t, lo, hi)
    inside_box = ((pts >= lo - 1e-12) & (pts <= hi + 1e-12)).all(1)
    outside = np.linalg.norm(pts - c, axis=1) >= t - 1e-12
    feasible = pts[inside_box & outside]
    if ((s >= lo) & (s <= hi)).all() and np.linalg.norm(s - c) >= t:
        want = 0.0
    else:
        want = float(np.linalg.norm(feasible - s, axis=1).min()) if len(feasible) else math.inf
    d, _, _, _ = project_outside_box(
        torch.tensor(s, dtype=F64).unsqueeze(0),
        torch.tensor([[0, 1]]),
        torch.tensor(c, dtype=F64).unsqueeze(0),
        torch.tensor([t], dtype=F64),
        torch.tensor(lo, dtype=F64).unsqueeze(0),
        torch.tensor(hi, dtype=F64).unsqueeze(0),
    )
    got = float(d[0])
    if math.isinf(want):
        assert got == math.inf
    else:
        assert want - 1e-6 <= got <= want + 1e-9, (got, want)


@pytest.mark.parametrize("seed", range(40))
def test_ball_and_slab_in_a_box_match_cvxpy(seed: int) -> None:
    s, c, t, lo, hi = cases(seed)
    t = abs(t) + 0.05  # (a negative radius is an empty ball: covered by the differential test)
    tt = lambda v: torch.tensor(v, dtype=F64).unsqueeze(0)  # noqa: E731
    x = cp.Variable(2)
    box = [x >= lo, x <= hi]
    for kind in ("ball", "slab"):
        if kind == "ball":
            d, _, _ = project_ball_box(
                tt(s), torch.tensor([[0, 1]]), tt(c), torch.tensor([t], dtype=F64), tt(lo), tt(hi)
            )
            cons = [cp.norm(x - c) <= t]
        else:
            w = c / max(np.linalg.norm(c), 1e-3)
            a, b = -abs(t), abs(t) * 0.5
            d, _, _ = project_slab_box(
                tt(s), tt(w), torch.tensor([a], dtype=F64), torch.tensor([b], dtype=F64), tt(lo), tt(hi)
            )
            cons = [w @ x >= a, w @ x <= b]
        prob = cp.Problem(cp.Minimize(cp.sum_squares(x - s)), box + cons)  # smooth at distance 0
        prob.solve(solver="CLARABEL")
        assert prob.status in (cp.OPTIMAL, cp.INFEASIBLE)
        want = math.sqrt(max(prob.value, 0.0)) if prob.status == cp.OPTIMAL else math.inf
        got = float(d[0])
        if math.isinf(want) or math.isinf(got):
            assert math.isinf(want) and math.isinf(got), (kind, got, want)
        else:
            assert got == pytest.approx(want, abs=1e-6), (kind, got, want)
