"""The look-ahead action filter and the grid's exact shield (s3formal.rl.lookahead): closed forms first."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import CARTPOLE, GRID, ROOT, tiny
from torch.distributions import Categorical, Independent, Normal

import s3formal.envs  # noqa: F401  (registers the s3formal/ ids)
from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.lang.resolve import load_spec
from s3formal.rl.config import resolve
from s3formal.rl.evaluate import evaluate_run
from s3formal.rl.lookahead import FilterStats, GridShield, ModelLookahead, grid_models, select_actions
from s3formal.rl.train import train
from s3formal.rl.vec import _layout_arrays, _layout_lists

DATA = ROOT / "tests" / "rl" / "data"


class Rule:
    """A fake filter: ``ok`` and ``score`` from a function of the candidate actions."""

    name = "rule"

    def __init__(self, fn: Any) -> None:
        self.fn, self.calls = fn, 0

    def assess(
        self,
        env: torch.Tensor,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        layout: Any,
        velocity: Any = None,
    ):
        self.calls += 1
        return self.fn(env, actions)


def test_box_takes_the_first_acceptable_candidate_else_the_best_score() -> None:
    torch.manual_seed(0)
    dist = Independent(Normal(torch.zeros(3, 1), torch.ones(3, 1)), 1)
    # env 0: only actions > 1 are acceptable; env 1: none (score = the action: the largest wins); env 2: all
    rule = Rule(
        lambda env, a: (
            torch.where(env == 0, a[:, 0] > 1.0, env == 2),
            a[:, 0].double(),
        )
    )
    stats = FilterStats()
    torch.manual_seed(1)
    chosen = select_actions(
        rule, dist, gym.spaces.Box(-5, 5, (1,)), torch.zeros(3, 2), torch.zeros(3, 2), {}, 16, stats=stats
    )
    torch.manual_seed(1)
    proposal = dist.sample()
    more = dist.sample((7,))  # the same draws: 7 more policy samples, then 8 uniform ones in [-5, 5]
    cand = torch.cat([proposal[None], more, -5.0 + 10.0 * torch.rand(8, 3, 1)], 0)[:, :, 0]  # (16, 3)
    assert rule.calls == 1  # one batched call for every candidate of every env
    first_ok = int(torch.nonzero(cand[:, 0] > 1.0)[0])
    assert float(chosen[0, 0]) == float(cand[first_ok, 0])
    assert float(chosen[1, 0]) == float(cand[:, 1].max())
    assert float(chosen[2, 0]) == float(proposal[2, 0])  # an acceptable proposal is kept as it is
    assert stats.pop() == {"lookahead/override_rate": 2 / 3, "lookahead/none_ok_rate": 1 / 3}
    assert stats.pop() == {}


def test_discrete_restricts_the_policy_to_the_acceptable_actions() -> None:
    """pi = (0.5, 0.3, 0.2), action 0 unacceptable: P(1) = 0.3 + 0.5 * 0.3 / 0.5 = 0.6, P(2) = 0.4."""
    n = 20_000
    dist = Categorical(probs=torch.tensor([0.5, 0.3, 0.2]).repeat(n, 1))
    rule = Rule(lambda env, a: (a != 0, torch.zeros(a.shape[0])))
    torch.manual_seed(0)
    chosen = select_actions(rule, dist, gym.spaces.Discrete(3), torch.zeros(n, 1), torch.zeros(n, 1), {}, 8)
    assert not bool((chosen == 0).any())
    p1 = float((chosen == 1).double().mean())
    assert abs(p1 - 0.6) < 5 * (0.6 * 0.4 / n) ** 0.5
    # deterministic: the mode when acceptable, else the most probable acceptable action
    det = select_actions(
        rule, dist, gym.spaces.Discrete(3), torch.zeros(n, 1), torch.zeros(n, 1), {}, 8, True
    )
    assert bool((det == 1).all())
    keep = Rule(lambda env, a: (torch.ones_like(a, dtype=torch.bool), torch.zeros(a.shape[0])))
    assert bool(
        (
            select_actions(
                keep, dist, gym.spaces.Discrete(3), torch.zeros(n, 1), torch.zeros(n, 1), {}, 8, True
            )
            == 0
        ).all()
    )
    # nothing acceptable: the best score (here action 2's)
    none = Rule(lambda env, a: (torch.zeros_like(a, dtype=torch.bool), a.double()))
    assert bool(
        (
            select_actions(none, dist, gym.spaces.Discrete(3), torch.zeros(n, 1), torch.zeros(n, 1), {}, 8)
            == 2
        ).all()
    )


def _small_grid() -> tuple[Any, CompiledSpec]:
    env = gym.make(GRID[0], layout=str(DATA / "small_bridge.toml"))
    return env, CompiledSpec(load_spec(DATA / "small_bridge.s3"))


def test_grid_shield_risk_is_exact() -> None:
    """Below the river at (0, 1): up enters the unsafe (0, 2) with 0.85 + 0.15 / 5 = 0.88; every other action
    only by a slip that picks 'up', 0.15 / 5 = 0.03. The acceptable actions are the 0.03 ones."""
    env, spec = _small_grid()
    shield = GridShield(spec, grid_models([env]))
    raw = torch.tensor([[0.0, 1.0]]).repeat(5, 1)
    ok, score = shield.assess(torch.zeros(5, dtype=torch.long), raw, raw, torch.arange(5), {})
    assert torch.allclose(-score, torch.tensor([0.03, 0.03, 0.88, 0.03, 0.03], dtype=score.dtype))
    assert ok.tolist() == [True, True, False, True, True]
    far = torch.tensor([[4.0, 4.0]])  # far from the river nothing is at risk
    ok, score = shield.assess(torch.zeros(1, dtype=torch.long), far, far, torch.tensor([3]), {})
    assert bool(ok.all()) and float(score[0]) == 0.0


def test_exact_needs_a_known_model_and_model_needs_system3(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^lookahead: 'exact' needs an env with a known transition model"):
        grid_models([gym.make(CARTPOLE[0])])
    with pytest.raises(ConfigError, match="^lookahead: 'model' uses System III's forward model"):
        resolve(tiny(CARTPOLE, "ppo", tmp_path, lookahead="model"))
    with pytest.raises(ConfigError, match="^lookahead: must be"):
        resolve(tiny(CARTPOLE, "ppo", tmp_path, lookahead="always"))
    with pytest.raises(ConfigError, match="^lookahead_horizon: must be an integer >= 1"):
        resolve(tiny(CARTPOLE, "system3", tmp_path, lookahead="model", lookahead_horizon=0))
    with pytest.raises(ConfigError, match="^lookahead: 'exact' needs"):
        train(tiny(CARTPOLE, "ppo", tmp_path / "c", lookahead="exact"))


def test_model_lookahead_scores_the_held_action_over_the_horizon() -> None:
    """A 1-D toy: s' = s + a, the spec s <= 1; from s = 0 the action 0.4 is safe for two steps (0.4, 0.8)
    and unsafe for three (1.2)."""
    p = ROOT / "tests" / "rl" / "data" / "toy_line.s3"
    spec = CompiledSpec(load_spec(p))
    raw = torch.zeros(2, 1)
    actions = torch.tensor([[0.4], [-0.1]])
    env = torch.zeros(2, dtype=torch.long)
    for horizon, expected in ((2, [True, True]), (3, [False, True])):
        look = ModelLookahead(spec, lambda s, n, a: s + a, horizon)
        ok, score = look.assess(env, raw, raw, actions, {})
        assert ok.tolist() == expected
    # the score is the mean violation over the horizon: margins 0.6, 0.2, -0.2 -> -0.2 / 3; safe -> 0
    assert torch.allclose(score, torch.tensor([-0.2 / 3, 0.0], dtype=score.dtype))


def test_shield_cuts_training_violations_on_the_grid(tmp_path: Path) -> None:
    """Same seed, same steps: PPO with the exact shield violates the keep-out far less during training."""
    base = {"env_kwargs": {"layout": str(DATA / "small_bridge.toml")}, "spec": str(DATA / "small_bridge.s3")}
    costs = {}
    for mode in ("off", "exact"):
        r = train(tiny(GRID, "ppo", tmp_path / mode, total_steps=2000, lookahead=mode, **base))
        steps = sum(row[3] for row in r.episodes)
        costs[mode] = sum(row[2] for row in r.episodes) / max(steps, 1)
    assert costs["exact"] < 0.5 * costs["off"], costs
    rates = [json.loads(x) for x in (tmp_path / "exact" / "updates.jsonl").read_text().splitlines()]
    assert all("lookahead/override_rate" in x for x in rates)
    shielded = evaluate_run(tmp_path / "exact", episodes=3)
    alone = evaluate_run(tmp_path / "exact", episodes=3, use_filter=False)
    assert shielded["lookahead"] == "exact" and alone["lookahead"] == "off"


def test_model_lookahead_trains_and_resumes_exactly(tmp_path: Path) -> None:
    """System III with the model filter on the grid (Discrete, static layout) and on CartPole; an
    interrupted run resumes to the same result (the collector's layouts are in the checkpoint)."""
    base = {"env_kwargs": {"layout": str(DATA / "small_bridge.toml")}, "spec": str(DATA / "small_bridge.s3")}
    kw = dict(total_steps=600, checkpoint_every=2, lookahead="model", lookahead_horizon=2, **base)
    full = train(tiny(GRID, "system3", tmp_path / "full", **kw))
    cfg = tiny(GRID, "system3", tmp_path / "cut", **kw)
    train(cfg, stop_after=3)
    rest = train(cfg, resume=True)
    for name in ("metrics.csv", "updates.jsonl"):
        assert (full.out / name).read_bytes() == (rest.out / name).read_bytes(), name
    r = train(tiny(CARTPOLE, "system3", tmp_path / "cp", lookahead="model", lookahead_horizon=3))
    assert r.global_step == 400


def test_layouts_survive_the_checkpoint_round_trip() -> None:
    ragged = np.empty(2, dtype=object)
    ragged[:] = [np.zeros((3, 2)), np.ones((1, 2))]
    layout = {"hazards": ragged, "goal": np.arange(4.0).reshape(2, 2)}
    lists = _layout_lists(layout, 2)
    back = _layout_arrays(json.loads(json.dumps(lists)))  # plain data: JSON-able, torch.load-able
    assert back["goal"].shape == (2, 2) and np.array_equal(back["goal"], layout["goal"])
    assert back["hazards"].dtype == object and [a.shape for a in back["hazards"]] == [(3, 2), (1, 2)]


def test_train_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from s3formal.cli.main import main

    cfg = tmp_path / "run.toml"
    cfg.write_text(
        f'[train]\nenv_id = "{CARTPOLE[0]}"\nspec = "{CARTPOLE[1]}"\nmethod = "ppo"\ntotal_steps = 10_000\n'
        "num_envs = 2\nnum_steps = 50\nnum_minibatches = 2\nupdate_epochs = 1\n",
        encoding="utf-8",
    )
    assert (
        main(["train", "--config", str(cfg), "--steps", "200", "--out", str(tmp_path / "r"), "--no-progress"])
        == 0
    )
    saved = json.loads((tmp_path / "r" / "config.json").read_text())["config"]
    assert saved["total_steps"] == 200 and saved["num_envs"] == 2 and saved["method"] == "ppo"
    bad = tmp_path / "bad.toml"
    bad.write_text('[train]\nmethod = "ppo"\nlearning_rate = 0.1\n', encoding="utf-8")
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: learning_rate: unknown configuration field" in err and "Traceback" not in err
