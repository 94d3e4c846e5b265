"""The safety layer's projection QP (s3formal.rl.qp): exact against closed forms and against cvxpy, and the
layer's correction when two constraints are active at once."""

from __future__ import annotations

import cvxpy as cp
import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from s3formal import CompiledSpec, parse_spec
from s3formal.rl.qp import min_norm_point
from s3formal.rl.safety_layer import SafetyLayer


def test_one_row_is_dalals_closed_form() -> None:
    g = torch.tensor([[[0.02, -0.01]], [[0.3, 0.4]], [[1.0, 0.0]]], dtype=torch.float64)
    e = torch.tensor([[0.005], [-0.2], [0.25]], dtype=torch.float64)
    res = min_norm_point(g, e)
    expect = (e.clamp(min=0) / g.square().sum(-1)) * g.squeeze(1)
    assert res.found.all()
    assert torch.allclose(res.d, expect, atol=1e-12)
    assert torch.equal(res.d[1], torch.zeros(2, dtype=torch.float64))  # already satisfied: no step


def test_two_active_rows_and_an_infeasible_pair() -> None:
    # d0 <= -0.7 and d0 + 2 d1 <= -2.5 (as -d0 >= 0.7, -d0 - 2 d1 >= 2.5): both active at (-0.7, -0.9)
    g = torch.tensor([[[-1.0, 0.0], [-1.0, -2.0]], [[1.0, 0.0], [-1.0, 0.0]]], dtype=torch.float64)
    e = torch.tensor([[0.7, 2.5], [1.0, 1.0]], dtype=torch.float64)  # second: d0 >= 1 and d0 <= -1
    res = min_norm_point(g, e)
    assert res.found.tolist() == [True, False]
    assert torch.allclose(res.d[0], torch.tensor([-0.7, -0.9], dtype=torch.float64), atol=1e-12)


def test_zero_rows_are_ignored() -> None:
    g = torch.tensor([[[0.0, 0.0], [0.0, 2.0]]], dtype=torch.float64)
    res = min_norm_point(g, torch.tensor([[-1.0, 1.0]], dtype=torch.float64))
    assert res.found.all() and torch.allclose(res.d, torch.tensor([[0.0, 0.5]], dtype=torch.float64))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), rows=st.integers(1, 4), dim=st.integers(1, 4))
def test_matches_cvxpy(seed: int, rows: int, dim: int) -> None:
    """Random polyhedra (feasible or not): the same verdict as cvxpy's, and a feasible point no farther than
    cvxpy's (whose interior-point answer is accurate to about 1e-5), close to it."""
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(rows, dim)) * rng.uniform(0.01, 1.0)
    e = rng.normal(size=rows) * 0.5
    res = min_norm_point(torch.tensor(g)[None], torch.tensor(e)[None])
    d = cp.Variable(dim)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(d)), [g @ d >= e])
    prob.solve(solver=cp.CLARABEL)
    if prob.status == cp.OPTIMAL:
        ours, theirs = res.d[0].numpy(), d.value
        scale = max(1.0, float(np.abs(theirs).max()))
        assert bool(res.found[0])
        assert (g @ ours >= e - 1e-8 * np.linalg.norm(g, axis=1)).all()
        assert np.linalg.norm(ours) <= np.linalg.norm(theirs) + 1e-7 * scale
        np.testing.assert_allclose(ours, theirs, atol=1e-3 * scale)
    elif prob.status == cp.INFEASIBLE:
        assert not bool(res.found[0])


TWO_WALLS = CompiledSpec(
    parse_spec(
        "spec two_walls\n"
        "state x = obs[0] in [-2, 2]\n"
        "state y = obs[1] in [-2, 2]\n"
        "constraint wall : x <= 0.48\n"
        "constraint ramp : x + 2 * y <= 1.0\n"
    )
)


def plane(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """A point moved by a tenth of its action per step."""
    return raw + 0.1 * torch.clamp(a, -1.0, 1.0)


def test_layer_finds_the_nearest_action_with_two_active_constraints() -> None:
    """From (0.45, 0.25) the proposal (1, 1) breaks both constraints. In action space they read
    a0 <= 0.29 and a0 + 2 a1 <= 0.49 (eps = 1e-3); the nearest safe action has both active, (0.29, 0.10).
    Projecting on the most violated constraint first and then on the other ends at (0.29, 0.0), farther."""
    layer = SafetyLayer(TWO_WALLS, plane, gym.spaces.Box(-1.0, 1.0, (2,), np.float32), eps=1e-3)
    raw = torch.tensor([[0.45, 0.25], [0.0, 0.0]])
    out, corrected, still = layer.correct(raw, raw, torch.tensor([[1.0, 1.0], [0.5, -0.5]]), {})
    assert corrected.tolist() == [True, False] and not bool(still.any())
    assert out[0].tolist() == pytest.approx([0.29, 0.10], abs=1e-5)
    assert out[1].tolist() == [0.5, -0.5]


def test_layer_iterates_to_the_nearest_action_of_a_nonlinear_model() -> None:
    """With ``x' = x + 0.1 tanh(a)`` the wall x <= 0.48 reads tanh(a0) <= 0.29 (eps = 1e-3): the nearest
    safe action is (atanh(0.29), 0.5). One linearisation overshoots it; the rounds, each linearised at the
    last iterate and centred on the proposal, converge to it."""

    def bent(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return raw + 0.1 * torch.tanh(a)

    spec = CompiledSpec(parse_spec("spec wall\nstate x = obs[0] in [-2, 2]\nstate y = obs[1] in [-2, 2]\n"
                                   "constraint wall : x <= 0.48\n"))
    layer = SafetyLayer(spec, bent, gym.spaces.Box(-1.0, 1.0, (2,), np.float32), eps=1e-3)
    raw = torch.tensor([[0.45, 0.0]])
    out, corrected, still = layer.correct(raw, raw, torch.tensor([[1.0, 0.5]]), {})
    assert corrected.tolist() == [True] and not bool(still.any())
    assert out[0].tolist() == pytest.approx([float(np.arctanh(0.29)), 0.5], abs=1e-4)


def test_layer_searches_the_box_where_linearisation_cannot_move() -> None:
    """Inside the wall (x = 0.5 > 0.48) with a model that only a strong reverse moves,
    ``x' = x - 0.1 relu(-a0 - 0.5)``: at the proposal (1, 0) the margin's gradient is zero, so no
    linearised step moves the action, but every a0 <= -0.7 is safe (the reverse corners give x' = 0.45).
    The layer's search of the box finds such an action."""

    def reverse_only(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        dx = -0.1 * torch.relu(-a[:, 0] - 0.5)
        return raw + torch.stack([dx, torch.zeros_like(dx)], -1)

    spec = CompiledSpec(parse_spec("spec wall\nstate x = obs[0] in [-2, 2]\nstate y = obs[1] in [-2, 2]\n"
                                   "constraint wall : x <= 0.48\n"))
    layer = SafetyLayer(spec, reverse_only, gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
    raw = torch.tensor([[0.5, 0.0]])
    out, corrected, still = layer.correct(raw, raw, torch.tensor([[1.0, 0.0]]), {})
    assert corrected.tolist() == [True] and not bool(still.any())
    assert float(reverse_only(raw, raw, out)[0, 0]) <= 0.48
    assert float(out[0, 0]) <= -0.7 + 1e-6


def _one_set_at_a_time(g: np.ndarray, e: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The enumeration written as a loop over the row sets (the solver batches the sets of one size)."""
    import itertools

    from s3formal.rl.qp import _equality_point

    k, r, a = g.shape
    norm = np.sqrt(np.square(g).sum(-1))
    scale = np.where(norm > 0, norm, 1.0)
    gs, es = g / scale[..., None], e / scale
    best = np.zeros((k, a))
    best_norm = np.where((es <= tol).all(1), 0.0, np.inf)
    for size in range(1, min(a, r) + 1):
        for rows in itertools.combinations(range(r), size):
            d, valid = _equality_point(gs[:, list(rows)], es[:, list(rows)])
            ok = valid & ((gs @ d[..., None])[..., 0] >= es - tol).all(1)
            n = np.sqrt(np.square(d).sum(-1))
            better = ok & (n < best_norm)
            best = np.where(better[:, None], d, best)
            best_norm = np.where(better, n, best_norm)
    return best, np.isfinite(best_norm)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(1, 12), rows=st.integers(1, 5), dim=st.integers(1, 4))
def test_the_batched_enumeration_is_the_loop_over_row_sets(seed: int, k: int, rows: int, dim: int) -> None:
    """Bit for bit: the same candidates, the same first least norm (zero rows included)."""
    gen = torch.Generator().manual_seed(seed)
    g = torch.randn(k, rows, dim, generator=gen, dtype=torch.float64)
    g = g * torch.rand(k, rows, 1, generator=gen, dtype=torch.float64)
    g[torch.rand(k, rows, generator=gen) < 0.2] = 0.0
    e = torch.randn(k, rows, generator=gen, dtype=torch.float64) * 0.5
    d, found = _one_set_at_a_time(g.numpy(), e.numpy())
    res = min_norm_point(g, e)
    assert res.d.dtype == torch.float64 and res.found.dtype == torch.bool
    assert np.array_equal(res.found.numpy(), found) and np.array_equal(res.d.numpy(), d)
