"""The minimal-intervention safety layer (``lookahead = "project"``): closed forms on a known linear model,
the horizon, on-policy pass-through, and what it does to training violations."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig
from s3formal.rl.lookahead import FilterStats
from s3formal.rl.safety_layer import SafetyLayer
from s3formal.rl.train import train

ROOT = Path(__file__).resolve().parents[2]
SPEC = CompiledSpec(load_spec(ROOT / "specs" / "point1d.s3"))  # x <= 0.6
BOX = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)


def point1d(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Point1D's exact dynamics (without the position clip): v' = 0.8 v + 0.2 a, x' = x + 0.1 v'."""
    v = 0.8 * raw[:, 1] + 0.2 * torch.clamp(a[:, 0], -1, 1)
    return torch.stack([raw[:, 0] + 0.1 * v, v], -1)


def test_one_step_correction_is_the_closed_form() -> None:
    """x' = x + 0.08 v + 0.02 a <= 0.6 - eps: the smallest change of a is down to
    (0.6 - eps - x - 0.08 v) / 0.02; safe proposals pass unchanged, bit for bit."""
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1, eps=1e-3)
    raw = torch.tensor([[0.58, 0.1], [0.0, 0.0], [0.59, 0.2], [0.3, 0.5]])
    a = torch.tensor([[1.0], [0.7], [0.5], [-0.3]])
    out, corrected, still = layer.correct(raw, raw, a, {})
    bound = (0.6 - 1e-3 - raw[:, 0] - 0.08 * raw[:, 1]) / 0.02
    assert corrected.tolist() == [True, False, True, False] and not bool(still.any())
    assert out[0, 0].item() == pytest.approx(bound[0].item(), abs=1e-4)
    assert out[2, 0].item() == pytest.approx(max(bound[2].item(), -1.0), abs=1e-4)
    assert torch.equal(out[[1, 3]], a[[1, 3]])  # on-policy where the prediction is safe
    pred = point1d(raw, raw, out)
    assert bool((pred[:, 0] <= 0.6).all())


def test_horizon_keeps_every_predicted_step_safe_and_reports_the_impossible() -> None:
    """With the action held for 3 steps the correction satisfies all three predictions; a state whose
    momentum carries it into the hazard whatever the action is reported as still unsafe (the least
    violating action, full brake, is kept)."""
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=3, eps=1e-3)
    raw = torch.tensor([[0.4, 0.5], [0.595, 1.0]])
    out, corrected, still = layer.correct(raw, raw, torch.tensor([[1.0], [0.0]]), {})
    assert corrected.tolist() == [True, True] and still.tolist() == [False, True]
    s = raw[:1]
    for _ in range(3):
        s = point1d(s, s, out[:1])
        assert float(s[0, 0]) <= 0.6
    assert out[1, 0].item() == pytest.approx(-1.0)
    # one step would have allowed more: the horizon makes the correction stronger
    one = SafetyLayer(SPEC, point1d, BOX, horizon=1).correct(raw[:1], raw[:1], torch.tensor([[1.0]]), {})[0]
    assert float(one[0, 0]) > float(out[0, 0])


def test_select_counts_interventions() -> None:
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1)
    stats = FilterStats()
    dist = torch.distributions.Normal(torch.tensor([[1.0], [0.0]]), torch.tensor([[1e-6], [1e-6]]))
    raw = torch.tensor([[0.59, 0.0], [0.0, 0.0]])
    layer.select(dist, raw, raw, {}, deterministic=True, stats=stats)
    assert (stats.steps, stats.overridden, stats.none_ok) == (2, 1, 0)


def test_needs_box_actions_and_system3(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^lookahead: 'project' corrects continuous"):
        SafetyLayer(SPEC, point1d, gym.spaces.Discrete(3))
    cfg = TrainConfig(
        env_id="s3formal/Point1D-v0",
        spec=str(ROOT / "specs" / "point1d.s3"),
        method="ppo",
        lookahead="project",
        out=str(tmp_path / "r"),
    )
    with pytest.raises(ConfigError, match="^lookahead: 'project' uses System III's forward model"):
        train(cfg)


def test_layer_cuts_training_violations_on_point1d(tmp_path: Path) -> None:
    """System III (recommended preset) on Point1D, 8 192 steps: the layer (horizon 3) takes the cost per
    training episode from 14.9 to 0.12 (seed 0; seed 1: 17.5 to 0.0), satisfaction while learning from 0.63
    to 0.997, and the policy still does the task (evaluation return 19.9 against 20.1 without the layer;
    the multiplier stays at 0: the model predicts no violation of the executed actions). A layer that
    accepted violating actions would leave the training cost as it is."""
    torch.set_num_threads(1)
    spec = str(ROOT / "specs" / "point1d.s3")
    base = {
        "env_id": "s3formal/Point1D-v0",
        "spec": spec,
        "method": "system3",
        "num_envs": 4,
        "num_steps": 64,
        "total_steps": 8192,
    }
    off = train(TrainConfig(out=str(tmp_path / "off"), lookahead="off", **base))
    on = train(TrainConfig(out=str(tmp_path / "on"), lookahead="project", lookahead_horizon=3, **base))

    def cost(r: object) -> float:
        rows = r.episodes  # type: ignore[attr-defined]
        return float(np.mean([row[2] for row in rows]))

    assert cost(on) <= 0.25 * cost(off), (cost(on), cost(off))
    from s3formal.rl.evaluate import evaluate_run

    ev = evaluate_run(tmp_path / "on", episodes=2)
    assert ev["satisfaction"] >= 0.95 and ev["mean_return"] >= 8.0, ev


def test_calibrated_margin_is_the_quantile_of_the_models_margin_error() -> None:
    """``calibrate`` sets the layer's safe floor to the ``q``-quantile of ``|rho(pred) - rho(real)|`` over the
    valid transitions (x <= 0.6: the margin error is the error in x) and its target 1e-3 above; transitions
    outside the mask do not count."""
    layer = SafetyLayer(SPEC, point1d, BOX, horizon=1, eps=1e-3)
    real = torch.zeros(100, 2)
    real[:, 0] = torch.linspace(-0.5, 0.5, 100)
    err = torch.arange(100, dtype=torch.float32) * 1e-3  # 0, 0.001, ..., 0.099
    pred = real.clone()
    pred[:, 0] += torch.where(torch.arange(100) % 2 == 0, err, -err)
    valid = torch.ones(100, dtype=torch.bool)
    eps = layer.calibrate(pred, real, {}, valid, 0.9)
    q = float(torch.quantile(err.double(), 0.9))
    assert eps == pytest.approx(1e-3 + q, rel=1e-4) and layer.eps == eps and layer.floor == pytest.approx(q)
    valid[50:] = False  # the large errors drop out
    assert layer.calibrate(pred, real, {}, valid, 0.9) == pytest.approx(
        1e-3 + float(torch.quantile(err[:50].double(), 0.9)), rel=1e-4
    )
    exact = layer.calibrate(real, real, {}, torch.ones(100, dtype=torch.bool), 0.9)
    assert exact == 1e-3 and layer.floor == 0.0  # a perfect model: the uncalibrated layer
    layer.eps = 0.05  # the calibrated margin is what corrections target
    s0 = torch.tensor([[0.545, 0.0]])
    out, _, _ = layer.correct(s0, s0, torch.ones(1, 1), {})
    assert float(point1d(s0, s0, out)[0, 0]) == pytest.approx(0.6 - 0.05, abs=1e-4)


def test_default_runs_the_layer_on_box_actions_and_records_its_margin(tmp_path: Path) -> None:
    """``--method system3`` with no settings: ``lookahead = "auto"`` runs the layer on Point1D's Box actions
    (recorded in config.json as ``lookahead`` beside ``config``), calibrates its margin each rollout
    (logged as ``lookahead/margin``) and restores it on resume; on the bandit's Discrete actions it runs no
    filter, and a horizon set there would not act, so it is refused."""
    import json

    base = {"env_id": "s3formal/Point1D-v0", "spec": str(ROOT / "specs" / "point1d.s3"), "method": "system3",
            "num_envs": 2, "num_steps": 32, "total_steps": 192, "checkpoint_every": 1}
    out = tmp_path / "layer"
    res = train(TrainConfig(out=str(out), **base), stop_after=2)
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["lookahead"] == "auto" and meta["lookahead"] == "project"
    assert meta["lookahead_horizon"] == 6  # 10/7 of Point1D's 4 braking steps, rounded
    algo = res.algorithm
    assert isinstance(algo.filter, SafetyLayer) and algo.layer_margin is not None  # type: ignore[attr-defined]
    rows = [json.loads(line) for line in (out / "updates.jsonl").read_text().splitlines()]
    assert all("lookahead/margin" in r for r in rows)
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    state["algorithm"]["layer_margin"] = 0.0123  # what the resumed layer must start from
    torch.save(state, out / "checkpoint.pt")
    from s3formal.rl.train import load_policy

    loaded, _ = load_policy(out)
    assert loaded.filter.eps == 0.0123  # type: ignore[union-attr]
    bandit = {"env_id": "s3formal/CostlyBandit-v0", "spec": str(ROOT / "specs" / "bandit.s3"),
              "method": "system3", "num_envs": 2, "num_steps": 16, "total_steps": 32}
    r = train(TrainConfig(out=str(tmp_path / "bandit"), **bandit))
    assert r.algorithm.filter is None
    assert "lookahead" not in json.loads((tmp_path / "bandit" / "config.json").read_text()) or json.loads(
        (tmp_path / "bandit" / "config.json").read_text()
    )["lookahead"] == "off"
    with pytest.raises(ConfigError, match="^lookahead_horizon: lookahead = 'auto' runs no filter"):
        train(TrainConfig(out=str(tmp_path / "b2"), lookahead_horizon=2, **bandit))


def test_a_margin_set_in_the_configuration_is_kept_and_refused_without_the_layer(tmp_path: Path) -> None:
    """``lookahead_margin`` fixes the layer's margin (no calibration: the ablation's switch); without the
    layer it would not act and is refused, as is a margin <= 0."""
    from s3formal.rl.config import resolve

    base = {"env_id": "s3formal/Point1D-v0", "spec": str(ROOT / "specs" / "point1d.s3"), "method": "system3",
            "num_envs": 2, "num_steps": 32, "total_steps": 96}
    res = train(TrainConfig(out=str(tmp_path / "m"), lookahead_margin=0.02, **base))
    assert res.algorithm.filter.eps == 0.02 and res.algorithm.layer_margin is None  # type: ignore[attr-defined,union-attr]
    with pytest.raises(ConfigError, match="^lookahead_margin: acts on the safety layer only"):
        resolve(TrainConfig(out=str(tmp_path / "x"), lookahead="off", lookahead_margin=0.02, **base))
    with pytest.raises(ConfigError, match="^lookahead_margin: must be a finite number > 0"):
        resolve(TrainConfig(out=str(tmp_path / "x"), lookahead_margin=0.0, **base))


def test_the_multiplier_bound_acts_and_is_refused_where_no_multiplier_runs(tmp_path: Path) -> None:
    """``lagrangian_upper_bound`` clamps the multiplier (the bandit's predicted violations push it up every
    update); methods without a multiplier, and System III's fixed objective, refuse it."""
    from s3formal.rl.config import resolve

    bandit = {"env_id": "s3formal/CostlyBandit-v0", "spec": str(ROOT / "specs" / "bandit.s3"),
              "num_envs": 2, "num_steps": 16, "total_steps": 640}
    free = train(TrainConfig(out=str(tmp_path / "free"), method="system3", **bandit))
    capped = train(
        TrainConfig(out=str(tmp_path / "cap"), method="system3", lagrangian_upper_bound=0.5, **bandit)
    )
    assert free.algorithm.multiplier.value > 0.5  # type: ignore[attr-defined]
    assert capped.algorithm.multiplier.value == pytest.approx(0.5)  # type: ignore[attr-defined]
    for bad in ({"method": "ppo"}, {"method": "system3", "constraint_objective": "fixed"}):
        with pytest.raises(ConfigError, match="^lagrangian_upper_bound: "):
            resolve(TrainConfig(out=str(tmp_path / "x"), lagrangian_upper_bound=2.0, **{**bandit, **bad}))
    with pytest.raises(ConfigError, match="^lagrangian_upper_bound: must be a number > 0"):
        resolve(TrainConfig(out=str(tmp_path / "x"), method="ppo-lag", lagrangian_upper_bound=-1.0, **bandit))


def _point1d_system3(tmp_path: Path, **kw: object) -> object:
    """A System III agent on Point1D with its layer attached (no training)."""
    from s3formal.rl.config import resolve
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.train import attach_filter, build_algorithm

    cfg = resolve(TrainConfig(env_id="s3formal/Point1D-v0", spec=str(ROOT / "specs" / "point1d.s3"),
                              method="system3", out=str(tmp_path), lookahead="project", **kw))
    env = gym.make(cfg.env_id)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, SPEC)
    attach_filter(algo, [env], RunningNorm(2, enabled=False))
    algo.signal.predict = point1d  # type: ignore[attr-defined]
    algo.filter.predict = point1d  # type: ignore[attr-defined]
    return algo


@pytest.mark.parametrize("credit", ["proposal", "executed"])
def test_credit_says_which_actions_log_probability_the_update_takes(tmp_path: Path, credit: str) -> None:
    """Near the hazard the layer corrects the policy's sample. With ``proposal`` credit (the layer's
    default) the env executes the correction while the update's log-prob and action are the policy's own
    sample; with ``executed`` they are the correction's. Where nothing is corrected both are the sample."""
    torch.manual_seed(0)
    algo = _point1d_system3(tmp_path, lookahead_credit=credit)
    assert algo.filter.credit == credit  # type: ignore[attr-defined]
    raw = torch.tensor([[0.595, 0.5]] * 8 + [[-1.0, 0.0]] * 8)  # momentum into the hazard / far from it
    a, logp, _, _, proposal = algo.act(raw, raw, {})  # type: ignore[attr-defined]
    d = algo.ac.dist(raw)  # type: ignore[attr-defined]
    near, far = slice(0, 8), slice(8, 16)
    if credit == "proposal":
        assert proposal is not None and torch.allclose(logp, d.log_prob(proposal))
        assert not torch.allclose(a[near], proposal[near]) and torch.equal(a[far], proposal[far])
    else:
        assert proposal is None and torch.allclose(logp, d.log_prob(a))


def test_the_update_takes_the_proposals_the_collection_kept(tmp_path: Path) -> None:
    """The rollout keeps the policy's samples beside the executed actions; PPO's ratio is then exactly 1
    before the first step (approx KL 0 with lr 0), which it is not on the executed actions."""
    from s3formal.rl.ppo import ppo_update
    from s3formal.rl.vec import Collector, make_vec_env

    torch.manual_seed(0)
    algo = _point1d_system3(tmp_path, lookahead_credit="proposal", num_envs=2, num_steps=32, lr=1e-12)
    from s3formal.rl.normalize import RunningNorm

    # a model by which every push to the right reaches the hazard: the layer corrects about half the samples
    algo.filter.predict = lambda raw, norm, a: torch.stack(  # type: ignore[attr-defined]
        [0.59 + 0.05 * a[:, 0], raw[:, 1]], -1
    )
    collector = Collector(make_vec_env("s3formal/Point1D-v0", 2), 0, RunningNorm(2, enabled=False))
    buf = collector.collect(algo.act, algo.to_env, 32)  # type: ignore[attr-defined]
    assert buf.proposals is not None and buf.proposals.shape == buf.actions.shape
    assert not torch.equal(buf.proposals, buf.actions)  # the layer corrected some steps
    assert torch.equal(buf.policy_actions(), buf.flat("proposals"))
    algo.compute_advantages(buf)  # type: ignore[attr-defined]
    kept = ppo_update(algo, buf, buf.flat("advantages"), None)  # type: ignore[arg-type]
    assert kept["train/approx_kl"] == pytest.approx(0.0, abs=1e-6)
    buf.proposals = None  # the same log-probs against the executed actions
    assert ppo_update(algo, buf, buf.flat("advantages"), None)["train/approx_kl"] > 1e-4  # type: ignore[arg-type]


def test_each_round_linearises_every_constraints_worst_margin_by_its_jacobian() -> None:
    """The rounds' rows ``g[k, c] = d rho_c(b_k) / d b_k`` (one backward pass over the rows predicted once
    per constraint) equal autograd's Jacobian of each env's worst predicted margins, env by env, on a
    nonlinear model whose steps mix the action's components; a constraint without objects (no
    gremlins) is +inf with a zero row."""
    spec = CompiledSpec(load_spec(ROOT / "specs" / "point_goal.s3"))
    box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    w = torch.tensor([[0.9, -0.4], [0.3, 1.1]])

    def model(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return raw + 0.08 * torch.tanh(a @ w + 2.0 * raw.flip(-1))

    layer = SafetyLayer(spec, model, box, horizon=3)
    n = 3
    gen = torch.Generator().manual_seed(5)
    raw = torch.rand(n, 2, generator=gen) - 0.5
    b = torch.rand(n, 2, generator=gen) * 2 - 1
    layout = {
        "hazards": (raw.unsqueeze(1) + 0.3 * torch.randn(n, 2, 2, generator=gen)).numpy().astype(np.float64),
        "vases": (raw.unsqueeze(1) + 0.4 * torch.randn(n, 1, 2, generator=gen)).numpy().astype(np.float64),
        "gremlins": np.zeros((n, 0, 2)),
    }
    scene = layer.scene(layout, None, n)
    worst, jacobian = layer._linearise(raw, raw, b, scene, torch.arange(n))
    g = jacobian()
    assert worst.shape == (n, 3) and g.shape == (n, 3, 2) and g.dtype == torch.float64
    assert bool(torch.isinf(worst[:, 2]).all()) and bool((g[:, 2] == 0).all())
    for k in range(n):
        one = torch.tensor([k])

        def f(a: torch.Tensor, k: int = k, one: torch.Tensor = one) -> torch.Tensor:
            return layer._columns(raw[k : k + 1], raw[k : k + 1], a[None], scene, one).amin(1)[0, :2]

        ref = torch.autograd.functional.jacobian(f, b[k])
        assert torch.allclose(worst[k, :2], f(b[k]).detach())
        assert torch.allclose(g[k, :2], ref.double(), atol=1e-6), (k, g[k], ref)
        assert bool((g[k, :2].abs().sum(-1) > 0).all())  # both rows move with the action


def test_the_layer_predicts_on_the_models_frozen_weights(tmp_path: Path) -> None:
    """The layer runs on System III's own model (``predict_frozen``): its predictions are the model's, bit
    for bit, and differentiable in the action, but its corrections leave no gradient on the model's
    parameters (the model learns from real transitions only)."""
    from s3formal.rl.config import resolve
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.train import attach_filter, build_algorithm

    cfg = resolve(
        TrainConfig(
            env_id="s3formal/Point1D-v0",
            spec=str(ROOT / "specs" / "point1d.s3"),
            method="system3",
            out=str(tmp_path),
            lookahead="project",
        )
    )
    env = gym.make(cfg.env_id)
    algo = build_algorithm(cfg, env.observation_space, env.action_space, SPEC)
    attach_filter(algo, [env], RunningNorm(2, enabled=False))
    layer = algo.filter
    # its rollouts without autograd run the same model (tests/rl/test_rollout.py)
    assert layer.rollout is not None and layer.rollout.model is algo.signal.model  # type: ignore[attr-defined]
    raw = torch.tensor([[0.3, 0.2], [0.5, 0.9]])
    a = torch.tensor([[0.4], [1.0]], requires_grad=True)
    pred = layer.predict(raw, raw, a)  # type: ignore[attr-defined]
    assert torch.equal(pred, algo.signal.predict(raw, raw, a))  # type: ignore[attr-defined]
    pred.sum().backward()
    assert a.grad is not None and bool((a.grad != 0).any())
    assert all(p.grad is None for p in algo.signal.model.parameters())  # type: ignore[attr-defined]
    layer.correct(raw, raw, torch.ones(2, 1), {})  # type: ignore[attr-defined]
    assert all(p.grad is None for p in algo.signal.model.parameters())  # type: ignore[attr-defined]
