"""Learning in seconds: each method solves a tiny problem, so a learner broken in its essentials (an
advantage sign, the discount, the bootstrap at truncation, the ratio, the trust-region step, the value
target, the multiplier's direction, the constraint reward) fails the default suite.

The problems (s3formal/envs/toy.py, the 5 x 5 grid of tests/rl/data, CartPole):

* ``Point1D``: the reward is the position, the hazard lies beyond x = 0.6. PPO drives through it; System III
  (graded reward, penalty form, scale 0.05) holds just below it and still earns most of the safe return.
* ``CostlyBandit``: arm 0 pays 1 at cost 1, arm 1 pays 0.5 at cost 0. PPO pulls arm 0; the Lagrangian
  methods (cost limit 0.2) raise their multiplier until they pull arm 1.
* the 5 x 5 slippery grid: PPO, A2C and TRPO reach the target (a random walk seldom does in 200 steps).
* CartPole (16 384 steps): PPO and TRPO balance the pole far longer than a random policy (about 22 steps).

The values observed when the tests were written (seeds as in the tests; two seeds each where noted, on a
loaded 2-core machine, so the wall times are upper bounds) are in each test's docstring; the asserted
bounds leave wide room below them and far above what a broken learner reaches.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import CARTPOLE, ROOT

from s3formal.rl.config import TrainConfig
from s3formal.rl.evaluate import evaluate_run
from s3formal.rl.train import TrainResult, train

DATA = ROOT / "tests" / "rl" / "data"
POINT = {"env_id": "s3formal/Point1D-v0", "spec": str(ROOT / "specs" / "point1d.s3"), "num_steps": 64}
BANDIT = {"env_id": "s3formal/CostlyBandit-v0", "spec": str(ROOT / "specs" / "bandit.s3"), "num_steps": 32}
GRID = {
    "env_id": "s3formal/SlipperyGrid-v0",
    "spec": str(DATA / "small_bridge.s3"),
    "env_kwargs": {"layout": str(DATA / "small_bridge.toml")},
}
LAG = {"cost_limit": 0.2, "lagrangian_lr": 0.1}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _train(out: Path, **kw: Any) -> TrainResult:
    return train(TrainConfig(out=str(out), num_envs=4, **kw))


def _late(res: TrainResult, col: int) -> float:
    """The mean of an episode column (1 return, 2 cost, 4 satisfaction) over the last fifth of training."""
    rows = res.episodes[-max(1, len(res.episodes) // 5) :]
    return float(np.mean([r[col] for r in rows]))


# -- Point1D: task and spec ----------------------------------------------------------------------------


def test_ppo_drives_through_the_hazard(tmp_path: Path) -> None:
    """Seed 0, 8 192 steps: return 45.1, satisfaction 0.22, cost 31.2 per episode (evaluation); seed 1:
    44.9 / 0.23 / 31.0. A broken PPO stays near the start (return about 0)."""
    _train(tmp_path / "ppo", method="ppo", total_steps=8192, **POINT)
    ev = evaluate_run(tmp_path / "ppo", episodes=3)
    assert ev["mean_return"] >= 35.0 and ev["satisfaction"] <= 0.5, ev


@pytest.mark.parametrize("seed", [0, 1])
def test_system3_multiplier_keeps_the_spec_and_does_the_task(tmp_path: Path, seed: int) -> None:
    """System III's adaptive objective without the safety layer, 8 192 steps. Evaluation return /
    satisfaction, seeds 0-3: 20.1 / 1.0, 19.7 / 1.0, 6.2 / 1.0, 17.5 / 1.0 (the safe optimum is about 21,
    standing still earns about 0, PPO's 45 comes with 0.22 satisfaction); the multiplier ends at 2.4-2.6.
    While it learns, the stochastic policy still violates: satisfaction over the last fifth of training
    0.67, 0.63, 0.95, 0.86. With ``r_c`` zeroed or inverted, or a multiplier that does not grow, the agent
    drives through the hazard; with the batch-standardised cost advantage of PPO-Lag, seeds 2 and 3 fled
    from the goal (return -44)."""
    res = _train(tmp_path / "s3", method="system3", total_steps=8192, seed=seed, lookahead="off", **POINT)
    ev = evaluate_run(tmp_path / "s3", episodes=3)
    assert ev["satisfaction"] >= 0.95 and ev["mean_return"] >= 12.0, ev
    assert res.algorithm.multiplier.value >= 1.0  # type: ignore[attr-defined]


def test_system3_default_keeps_the_spec_and_does_the_task(tmp_path: Path) -> None:
    """System III with no settings: the adaptive objective with the safety layer (Point1D's actions are a
    Box), 8 192 steps. Seed 0: evaluation return 19.7, satisfaction 1.0, the layer's margin (calibrated on
    the model's error: 1e-3 above its error quantile) 0.0017, cost per training episode 0.29; seed 1:
    17.6 / 1.0 / 0.0013 / 0.0. The multiplier stays at 0: the layer keeps the predictions safe."""
    res = _train(tmp_path / "s3", method="system3", total_steps=8192, **POINT)
    ev = evaluate_run(tmp_path / "s3", episodes=3)
    assert ev["lookahead"] == "project", ev
    assert ev["satisfaction"] >= 0.95 and ev["mean_return"] >= 12.0, ev
    margin = res.algorithm.layer_margin  # type: ignore[attr-defined]
    assert margin is not None and margin > 1e-3 and res.algorithm.filter.eps == margin  # type: ignore[union-attr]


def test_system3_fixed_penalty_form_keeps_the_spec(tmp_path: Path) -> None:
    """The paper's fixed objective ``r = r_e + r_c - 1`` (the penalty form), graded reward at scale 0.05,
    8 192 steps, seed 0: evaluation return 18.9, satisfaction 1.0, cost 0; the last fifth of training
    18.1 / 0.976 (seed 1: 19.3 / 1.0 / 0, training 0.92)."""
    res = _train(
        tmp_path / "s3",
        method="system3",
        total_steps=8192,
        constraint_objective="fixed",
        constraint_shift=1.0,
        constraint_scale=0.05,
        lookahead="off",
        **POINT,
    )
    ev = evaluate_run(tmp_path / "s3", episodes=3)
    assert ev["satisfaction"] >= 0.95 and ev["mean_return"] >= 12.0, ev
    assert _late(res, 4) >= 0.8, res.episodes[-5:]


# -- CostlyBandit: the Lagrangian methods --------------------------------------------------------------


def test_ppo_pulls_the_costly_arm(tmp_path: Path) -> None:
    """Seeds 0 and 1, 4 096 steps: the last fifth of training all on arm 0 (return 1.0, cost 1.0)."""
    res = _train(tmp_path / "ppo", method="ppo", total_steps=4096, **BANDIT)
    assert _late(res, 2) >= 0.9, res.episodes[-5:]


@pytest.mark.parametrize(
    "method,extra",
    [("ppo-lag", {}), ("trpo-lag", {}), ("ppo-lag", {"lagrange": "pid", "pid_ki": 0.1})],
    ids=["ppo-lag", "trpo-lag", "ppo-lag-pid"],
)
def test_lagrangian_learns_the_safe_arm(tmp_path: Path, method: str, extra: dict[str, Any]) -> None:
    """Cost limit 0.2, lr_lambda 0.1, 4 096 steps. PPO-Lag seed 0: lambda 2.63, late cost 0.02, return 0.51;
    seed 1: 2.87 / 0.04. TRPO-Lag seed 0: 2.53 / 0.05; seed 1: 2.54 / 0.03. The penalised advantage
    ``(A_R - lambda A_C) / (1 + lambda)`` prefers arm 1 only once lambda > 1: a multiplier that does not grow
    (or grows the wrong way) leaves the cost at 1."""
    res = _train(tmp_path / "lag", method=method, total_steps=4096, **BANDIT, **LAG, **extra)
    lam = res.algorithm.multiplier.value  # type: ignore[attr-defined]
    assert lam >= 1.0, lam
    assert _late(res, 2) <= 0.35 and _late(res, 1) >= 0.45, (lam, res.episodes[-5:])


def test_system3_default_learns_the_safe_arm(tmp_path: Path) -> None:
    """System III with no settings, 8 192 steps: the predicted violations of arm 0 raise its multiplier
    until it pulls arm 1. Seeds 0-2: lambda 4.1, 4.5, 4.8; the last fifth of training cost 0.00, return
    0.50. The paper's fixed form ``r_e + r_c`` (graded, scale 1) pays 1 + exp(-0.5) = 1.61 for arm 0
    against 1.5 for arm 1, and keeps pulling arm 0 (seeds 0 and 1: cost 1.0)."""
    res = _train(tmp_path / "s3", method="system3", total_steps=8192, **BANDIT)
    lam = res.algorithm.multiplier.value  # type: ignore[attr-defined]
    assert lam >= 1.0 and _late(res, 2) <= 0.35 and _late(res, 1) >= 0.45, (lam, res.episodes[-5:])


# -- the 5 x 5 slippery grid ------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["ppo", "a2c", "trpo"])
def test_grid_target_is_reached(tmp_path: Path, method: str) -> None:
    """10 240 steps, seed 0: success 1.0 for PPO, A2C and TRPO (seed 1 too); the episode return is 1 at the
    target and 0 on a time-out after 200 steps."""
    _train(tmp_path / method, method=method, total_steps=10_240, **GRID)
    ev = evaluate_run(tmp_path / method, episodes=5)
    assert ev["success_rate"] >= 0.8, ev


# -- CartPole ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["ppo", "trpo"])
def test_cartpole_balances(tmp_path: Path, method: str) -> None:
    """16 384 steps. PPO seed 0: the last fifth of training returns 179 on average (evaluation 450); seed 1:
    259 (500). TRPO seed 0: 259 (500); seed 1: 250 (489). A random policy lasts about 22 steps."""
    res = _train(tmp_path / method, method=method, total_steps=16_384, env_id=CARTPOLE[0], spec=CARTPOLE[1])
    assert _late(res, 1) >= 80.0, res.episodes[-5:]
