"""Learning, not just running: PPO solves CartPole (slow; run with ``pytest -m slow tests/rl``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import CARTPOLE

from s3formal.rl.config import TrainConfig
from s3formal.rl.train import train


def _cartpole(method: str, out: Path) -> TrainConfig:
    """The CartPole budget and hyper-parameters both learning tests share (CleanRL's for CartPole)."""
    return TrainConfig(
        env_id=CARTPOLE[0],
        spec=CARTPOLE[1],
        method=method,
        total_steps=120_000,
        num_envs=4,
        num_steps=128,
        lr=2.5e-4,
        anneal_lr=True,
        update_epochs=4,
        ent_coef=0.01,
        seed=0,
        out=str(out),
    )


def _last_returns(cfg: TrainConfig) -> list[float]:
    return [row[1] for row in train(cfg).episodes[-20:]]


@pytest.mark.slow
def test_ppo_solves_cartpole(tmp_path: Path) -> None:
    returns = _last_returns(_cartpole("ppo", tmp_path / "run"))
    assert np.mean(returns) >= 195.0, returns


@pytest.mark.slow
def test_system3_solves_cartpole(tmp_path: Path) -> None:
    """System III (graded constraint reward, the default) on PPO learns CartPole as well (seed 0: mean
    return of the last 20 episodes 215 when this test was written; PPO alone: 310)."""
    cfg = _cartpole("system3", tmp_path / "run")
    cfg.preset = "paper"  # what this test measured; the recommended preset is not yet measured at this budget
    returns = _last_returns(cfg)
    assert np.mean(returns) >= 195.0, returns
