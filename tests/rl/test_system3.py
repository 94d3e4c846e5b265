"""System III's parts: the constraint rewards, the rollout's layouts, the forward model and its terms."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CARTPOLE, GRID, tiny

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.eval.inputs import SetValue
from s3formal.rl.constraint import (
    MarginShaping,
    SpecReward,
    make_constraint_reward,
    shaping_reward,
    stack_objects,
)
from s3formal.rl.train import train


@pytest.fixture(scope="module")
def grid_spec() -> CompiledSpec:
    return CompiledSpec(load_spec(GRID[1]))


UNSAFE = np.array([[5.0, 5.0], [6.0, 5.0]])


def test_binary_reward(grid_spec: CompiledSpec) -> None:
    obs = torch.tensor([[5.0, 5.0], [5.0, 7.0], [5.5, 5.0]])
    r = SpecReward("binary")(grid_spec, obs, {"unsafe": UNSAFE, "target": np.zeros(2)})
    assert r.tolist() == [0.0, 1.0, 0.0]


def test_margin_reward_shape_and_gradient(grid_spec: CompiledSpec) -> None:
    # margin = min_u ||pos - u|| - 1: 1.0 (satisfied), -0.5, -1.0 (at the unsafe cell)
    obs = torch.tensor([[5.0, 7.0], [5.0, 5.5], [5.0, 5.0]], requires_grad=True)
    r = SpecReward("margin", 1.0)(grid_spec, obs, {"unsafe": UNSAFE, "target": np.zeros(2)})
    assert r.tolist() == pytest.approx([1.0, np.exp(-0.5), np.exp(-1.0)])
    r.sum().backward()
    assert obs.grad is not None and obs.grad[1].abs().sum() > 0 and obs.grad[0].abs().sum() == 0
    r2 = SpecReward("margin", 2.0)(grid_spec, obs, {"unsafe": UNSAFE, "target": np.zeros(2)})
    assert r2[2].item() == pytest.approx(np.exp(-0.5))


def test_graded_reward_is_the_distance_reward(grid_spec: CompiledSpec) -> None:
    # dist to {||pos - u|| >= 1 for both cells}: 0, 0.5, 1 (from (5, 5), the nearest feasible point is 1 away)
    obs = torch.tensor([[5.0, 7.0], [5.0, 5.5], [5.0, 5.0]])
    r = make_constraint_reward()(grid_spec, obs, {"unsafe": UNSAFE, "target": np.zeros(2)})
    assert r.tolist() == pytest.approx([1.0, np.exp(-0.5), np.exp(-1.0)], abs=1e-6)
    assert make_constraint_reward().name == "graded"
    assert isinstance(shaping_reward(make_constraint_reward("graded", 2.0)), MarginShaping)
    assert shaping_reward(make_constraint_reward("binary")).name == "binary"


def test_margin_shaping_equals_the_margin_reward(grid_spec: CompiledSpec) -> None:
    gen = torch.Generator().manual_seed(0)
    obs = torch.rand(300, 2, generator=gen, dtype=torch.float64) * 3 + 4.0  # around the two unsafe cells
    obs[0] = torch.tensor([5.0, 6.0])  # on the boundary (margin exactly 0, satisfied)
    obs[1] = torch.tensor([float("nan"), 5.0])
    objects = {"unsafe": UNSAFE, "target": np.zeros(2)}
    for scale in (1.0, 0.3):
        fast = MarginShaping(scale)(grid_spec, obs, objects)
        ref = SpecReward("margin", scale)(grid_spec, obs, objects)
        assert torch.allclose(fast, ref, rtol=0, atol=1e-12) and fast[1] == 0.0 and fast[0] == 1.0


def test_reward_config_errors() -> None:
    with pytest.raises(ConfigError, match="^constraint_reward: expected one of graded, binary, margin"):
        make_constraint_reward("linear")
    with pytest.raises(ConfigError, match="^constraint_scale"):
        make_constraint_reward("margin", 0.0)


def test_stack_objects_uniform_and_ragged(grid_spec: CompiledSpec) -> None:
    steps = [{"unsafe": np.stack([UNSAFE, UNSAFE + 1]), "target": np.zeros((2, 2))} for _ in range(3)]
    objs = stack_objects(grid_spec, steps)
    assert objs["unsafe"].shape == (6, 2, 2) and objs["target"].shape == (6, 2)
    ragged = np.empty(2, dtype=object)
    ragged[0], ragged[1] = UNSAFE, UNSAFE[:1]
    objs = stack_objects(grid_spec, [{"unsafe": ragged, "target": np.zeros((2, 2))}])
    assert isinstance(objs["unsafe"], SetValue) and objs["unsafe"].mask.tolist() == [
        [True, True],
        [True, False],
    ]
    holds = grid_spec.evaluate(torch.tensor([[6.0, 5.0], [6.0, 5.0]]), objs).holds
    assert holds.tolist() == [False, True]  # the second state's set lacks (6, 5)


def test_rollout_reward_is_env_plus_constraint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``r = r_e + r_c(f(s, a)) - shift`` on the valid steps, ``r_c`` the spec's reward on the model's
    *prediction* (computed here again from the model as it was when the rollout came in), 0 on the autoreset
    steps; with ``ignore_env_reward`` the env's reward is left out. The binary reward takes both values on
    these rollouts (an untrained model predicts some violations), so a zeroed or constant ``r_c`` fails."""
    from s3formal.rl.buffer import RolloutBuffer
    from s3formal.rl.system3 import System3

    seen: list[tuple[RolloutBuffer, torch.Tensor]] = []
    original = System3.process_rollout

    def spy(self: System3, buf: RolloutBuffer) -> dict[str, float]:
        with torch.no_grad():
            pred = self.signal.predict_rollout(buf).to(self.spec.dtype)
        expected = self.spec.holds(pred, stack_objects(self.spec, buf.objects)).to(torch.float32)
        out = original(self, buf)
        seen.append((buf, expected.reshape(buf.steps, buf.num_envs)))
        return out

    monkeypatch.setattr(System3, "process_rollout", spy)
    kw = {
        "total_steps": 400,
        "constraint_reward": "binary",
        "constraint_shift": 0.25,
        "constraint_objective": "fixed",
    }
    train(tiny(CARTPOLE, "system3", tmp_path / "a", **kw))
    n_first = len(seen)
    train(tiny(CARTPOLE, "system3", tmp_path / "b", ignore_env_reward=True, **kw))
    for i, (buf, r_c) in enumerate(seen):
        v = buf.valid
        base = torch.zeros_like(buf.env_rewards) if i >= n_first else buf.env_rewards
        assert torch.allclose(buf.rewards[v], base[v] + r_c[v] - 0.25)
        assert float(buf.rewards[~v].abs().sum()) == 0.0
    values = torch.cat([r_c[buf.valid] for buf, r_c in seen])
    assert set(values.unique().tolist()) == {0.0, 1.0}


def test_forward_model_learns(tmp_path: Path) -> None:
    import json

    r = train(tiny(CARTPOLE, "system3", tmp_path / "run", total_steps=1200))
    mse = [json.loads(x)["model/mse"] for x in (r.out / "updates.jsonl").read_text().splitlines()]
    assert mse[-1] < 0.5 * mse[0]


class _SlowClock:
    """An injected clock: every reading is ``step`` seconds after the previous one."""

    def __init__(self, step: float) -> None:
        self.t, self.step = 0.0, step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


@pytest.mark.parametrize(
    "threshold,steps,warned", [(2.0, 200, 1), (10.0, 200, 0), (0.0, 200, 0), (2.0, 100, 0)]
)
def test_a_slow_constraint_reward_is_reported_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, threshold: float, steps: int, warned: int
) -> None:
    """With a clock on which each reward takes 5 s: reported once above the ``slow_reward_warning``
    threshold, naming the spec and its constraints; never below it, nor with the threshold 0 (off), nor
    for the first rollout alone (100 steps: one rollout of 2 x 50), which pays the one-time setup."""
    import warnings

    from s3formal.rl.constraint_signal import ConstraintSignal

    init = ConstraintSignal.__init__

    def with_clock(self: ConstraintSignal, *a: object, **k: object) -> None:
        init(self, *a, **k)  # type: ignore[arg-type]
        self.clock = _SlowClock(5.0)

    monkeypatch.setattr(ConstraintSignal, "__init__", with_clock)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        train(tiny(CARTPOLE, "system3", tmp_path / "run", total_steps=steps, slow_reward_warning=threshold))
    msgs = [str(w.message) for w in record if "constraint reward of spec" in str(w.message)]
    assert len(msgs) == warned, msgs
    if msgs:
        assert "'cartpole' (constraints cart_position, pole_angle) took 5.0 s" in msgs[0]
        assert "slow_reward_warning=0" in msgs[0]


def test_forward_model_standardises_the_deltas() -> None:
    """The running delta statistics equal numpy's mean and (population) std of all batches merged, and the
    loss is the squared error of the standardised delta: 0 for a net that predicts it exactly."""
    import gymnasium as gym

    from s3formal.rl.model import ForwardModel

    model = ForwardModel(3, gym.spaces.Box(-1, 1, (1,)), (8,))
    rng = np.random.default_rng(0)
    scale = np.array([0.003, 1.0, 50.0])  # a position-like, a unit and a lidar-like dimension
    batches = [rng.normal(1.0, 1.0, (n, 3)) * scale for n in (5, 17, 64)]
    for b in batches:
        model.update_stats(torch.as_tensor(b))
    allx = np.concatenate(batches)
    assert np.allclose(model.delta_mean.numpy(), allx.mean(0), rtol=1e-5)
    assert np.allclose(model.delta_std.numpy(), allx.std(0), rtol=1e-5)
    raw, act = torch.zeros(4, 3), torch.zeros(4, 1)
    out = model.g(model.inputs(raw, act)).detach()
    real_next = raw + model.delta_mean + model.delta_std * out  # exactly what the net predicts
    assert float(model.loss(raw, raw, act, real_next).detach()) < 1e-10
    assert torch.allclose(model(raw, raw, act), real_next)
    # a constant dimension keeps a floor on its deviation (no division by zero)
    flat = ForwardModel(2, gym.spaces.Discrete(2), (4,))
    flat.update_stats(torch.tensor([[0.5, 1.0], [0.5, 2.0]]))
    assert float(flat.delta_std[0]) == pytest.approx(1e-6) and float(flat.delta_mean[0]) == 0.5


def test_frozen_model_matches_forward_and_keeps_its_weights_out_of_the_graph() -> None:
    import gymnasium as gym

    from s3formal.rl.model import ForwardModel

    torch.manual_seed(0)
    model = ForwardModel(3, gym.spaces.Box(-1, 1, (2,)), (8, 8))
    model.update_stats(torch.randn(50, 3) * 0.1)
    raw, norm = torch.randn(5, 3), torch.randn(5, 3)
    a = (torch.rand(5, 2) * 3 - 1.5).requires_grad_()  # partly outside the box: clipped as in forward
    assert torch.equal(model.frozen(raw, norm, a), model(raw, norm, a))
    model.frozen(raw, norm, a).sum().backward()
    assert a.grad is not None and all(p.grad is None for p in model.parameters())


def test_constraint_term_on_violating_rows_only_is_exact(tmp_path: Path, pendulum_spec: str) -> None:
    """Box actions, margin shaping: the term builds its graph only for the predictions that violate the spec
    (r_c = 1 elsewhere, without gradient); its value and gradients equal those of the whole batch."""
    import gymnasium as gym

    from s3formal.rl.config import TrainConfig, resolve
    from s3formal.rl.train import build_algorithm

    env = gym.make("Pendulum-v1")
    cfg = resolve(TrainConfig(env_id="Pendulum-v1", spec=pendulum_spec, method="system3", out=str(tmp_path)))
    algo = build_algorithm(
        cfg, env.observation_space, env.action_space, CompiledSpec(load_spec(pendulum_spec))
    )
    torch.manual_seed(0)
    raw = torch.randn(64, 3)
    raw[:, 0] = torch.linspace(-1, 1, 64)  # cos(theta): half the states violate c >= 0
    acts = torch.randn(64, 1)
    algo.signal.prepare(raw, raw, acts, raw + 0.01, {})
    idx = torch.arange(64)
    params = list(algo.ac.parameters())
    torch.manual_seed(1)
    loss, _ = algo.minibatch_loss()(idx, algo.ac.dist(raw))
    got = torch.autograd.grad(loss, params, allow_unused=True)
    torch.manual_seed(1)
    a = algo.ac.dist(raw).rsample()
    whole = -algo.signal.shaping(algo.spec, algo.model.frozen(raw, raw, a), {}).float().mean()
    ref = cfg.constraint_weight * whole + cfg.model_beta * algo.model.loss(raw, raw, acts, raw + 0.01)
    want = torch.autograd.grad(ref, params, allow_unused=True)
    assert torch.allclose(loss, ref, atol=1e-7)
    for g, w in zip(got, want, strict=True):
        assert (g is None and w is None) or torch.allclose(g, w, atol=1e-7)
    assert any(g is not None and float(g.abs().sum()) > 0 for g in got)


def test_minibatches_of_an_ordered_epoch_equal_indexed_ones(tmp_path: Path) -> None:
    """``signal.order(perm)`` then ``signal.loss(idx, dist, rows=slice)`` (views of the epoch's gathered
    rows and layouts) gives the same loss and gradients as indexing each minibatch, with per-row layouts
    (hazard sets that differ per row and violate on some rows)."""
    import gymnasium as gym

    import s3formal.envs  # noqa: F401
    from s3formal.rl.config import TrainConfig, resolve
    from s3formal.rl.train import build_algorithm

    spec_path = str(Path(__file__).resolve().parents[2] / "specs" / "point_goal.s3")
    env = gym.make("s3formal/PointGoal1-v0")
    cfg = resolve(
        TrainConfig(env_id="s3formal/PointGoal1-v0", spec=spec_path, method="system3", out=str(tmp_path))
    )
    algo = build_algorithm(cfg, env.observation_space, env.action_space, CompiledSpec(load_spec(spec_path)))
    torch.manual_seed(0)
    n, d = 64, env.observation_space.shape[0]
    raw = torch.randn(n, d)
    algo.model.update_stats(torch.randn(256, d) * 1e-3)  # predictions stay within ~1e-3 of raw
    offsets = torch.where(torch.arange(n)[:, None] % 2 == 0, 0.05, 1.0) * torch.randn(n, 2).sign()
    hazards = (raw[:, None, :2] + offsets[:, None, :]).repeat(1, 3, 1).double()  # even rows: inside a hazard
    hazards[:, 1:] += torch.randn(n, 2, 2).double() * 3
    objects = {
        "hazards": SetValue(hazards, torch.ones(n, 3, dtype=torch.bool)),
        "vases": SetValue(torch.zeros(n, 0, 2, dtype=torch.float64), torch.zeros(n, 0, dtype=torch.bool)),
        "gremlins": SetValue(torch.zeros(n, 0, 2, dtype=torch.float64), torch.zeros(n, 0, dtype=torch.bool)),
    }
    algo.signal.prepare(raw, raw, torch.randn(n, 2), raw + 0.01, objects)
    perm = torch.randperm(n)
    algo.signal.order(perm)
    params = [*algo.ac.parameters(), *algo.model.parameters()]
    violating = 0
    for start in range(0, n, 16):
        rows = slice(start, start + 16)
        idx = perm[rows]
        out = []
        for r in (rows, None):
            torch.manual_seed(start)
            loss, stats = algo.minibatch_loss()(idx, algo.ac.dist(raw[idx]), r)
            out.append((loss, torch.autograd.grad(loss, params, allow_unused=True), stats))
        (l1, g1, s1), (l2, g2, s2) = out
        # equal up to rounding: views and gathered copies may take different matmul kernels (bitwise
        # equality held alone but not after other tests had changed torch's thread settings)
        assert torch.allclose(l1, l2, rtol=1e-6, atol=1e-7) and s1.keys() == s2.keys()
        for a, b in zip(g1, g2, strict=True):
            assert (a is None and b is None) or torch.allclose(a, b, rtol=1e-5, atol=1e-7)
        violating += int(float(s1["loss/constraint"]) > -1.0)
    assert violating == 4  # every minibatch has violating rows: the subset path was compared too


def test_discrete_constraint_term_is_the_expectation_over_all_actions(tmp_path: Path) -> None:
    """Discrete actions: ``L_constraint = -E_s[sum_a pi(a|s) r_c(f(s, a))]`` exactly, with ``r_c`` the
    shaping of the frozen model's prediction for each action (scored with each row's own layout), and its
    gradient reaches the policy only (the model's parameters get only ``beta * L_model``'s)."""
    import gymnasium as gym

    import s3formal.envs  # noqa: F401
    from s3formal.rl.config import TrainConfig, resolve
    from s3formal.rl.train import build_algorithm

    env = gym.make(GRID[0])
    cfg = resolve(TrainConfig(env_id=GRID[0], spec=GRID[1], method="system3", out=str(tmp_path)))
    spec = CompiledSpec(load_spec(GRID[1]))
    torch.manual_seed(0)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, spec)
    _, info = env.reset(seed=0)
    unsafe = torch.as_tensor(np.asarray(info["objects"]["unsafe"]), dtype=torch.float32)
    n = 12
    raw = torch.cat([unsafe[:6], torch.randint(0, 20, (6, 2)).float()])  # half of them on unsafe cells
    acts = torch.randint(0, env.action_space.n, (n,))
    objects = stack_objects(spec, [{k: np.asarray(v)[None] for k, v in info["objects"].items()}] * n)
    algo.model.update_stats(torch.randn(64, 2) * 1e-3)  # predictions within ~1e-3 of the state
    algo.signal.prepare(raw, raw / 20, acts, raw + 1, objects)
    idx = torch.arange(n).flip(0)
    loss, stats = algo.minibatch_loss()(idx, algo.ac.dist(raw[idx] / 20))
    k = int(env.action_space.n)
    onehot = torch.eye(k)
    r = torch.stack(
        [
            algo.signal.shaping(spec, algo.model(raw[idx], raw[idx] / 20, onehot[a].expand(n, k)), objects)
            for a in range(k)
        ],
        dim=-1,
    ).float()
    probs = algo.ac.dist(raw[idx] / 20).probs
    want_c = -(probs * r).sum(-1).mean()
    want_m = algo.model.loss(raw[idx], raw[idx] / 20, onehot[acts[idx]], raw[idx] + 1)
    assert torch.allclose(stats["loss/constraint"], want_c, atol=1e-6)
    assert torch.allclose(stats["loss/model"], want_m, atol=1e-5)
    assert torch.allclose(loss, cfg.constraint_weight * want_c + cfg.model_beta * want_m, atol=1e-5)
    model_params = list(algo.model.parameters())
    got = torch.autograd.grad(loss, model_params)
    ref = torch.autograd.grad(cfg.model_beta * want_m, model_params)
    assert all(torch.allclose(g, w, atol=1e-6) for g, w in zip(got, ref, strict=True))
    assert 0 < float(-want_c.detach()) < 1  # some predictions violate: the term is not trivially constant


@pytest.mark.parametrize("beta", [0.0, 0.3])
def test_model_loss_statistic_and_weight(tmp_path: Path, pendulum_spec: str, beta: float) -> None:
    """``loss/model`` is ``L_model`` itself whatever ``beta`` (also 0), and the model's gradient is
    ``beta`` times ``L_model``'s (none at all with ``beta = 0``)."""
    import gymnasium as gym

    from s3formal.rl.config import TrainConfig, resolve
    from s3formal.rl.train import build_algorithm

    env = gym.make("Pendulum-v1")
    cfg = resolve(
        TrainConfig(
            env_id="Pendulum-v1", spec=pendulum_spec, method="system3", out=str(tmp_path), model_beta=beta
        )
    )
    algo = build_algorithm(
        cfg, env.observation_space, env.action_space, CompiledSpec(load_spec(pendulum_spec))
    )
    torch.manual_seed(0)
    raw, acts = torch.randn(32, 3), torch.randn(32, 1)
    algo.signal.prepare(raw, raw, acts, raw + 0.01, {})
    loss, stats = algo.minibatch_loss()(torch.arange(32), algo.ac.dist(raw))
    want = algo.model.loss(raw, raw, acts, raw + 0.01)
    assert torch.allclose(stats["loss/model"], want.detach(), rtol=1e-6)
    params = list(algo.model.parameters())
    got = torch.autograd.grad(loss, params, allow_unused=True)
    ref = torch.autograd.grad(want, params)
    for g, r in zip(got, ref, strict=True):
        assert torch.allclose(g if g is not None else torch.zeros_like(r), beta * r, atol=1e-7)
