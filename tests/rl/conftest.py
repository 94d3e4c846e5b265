"""Helpers of the RL tests: tiny runs (a few hundred env steps)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

from s3formal.errors import ConfigError
from s3formal.rl.config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
GRID = ("s3formal/SlipperyGrid-v0", str(ROOT / "specs" / "slippery_grid.s3"))
CARTPOLE = ("s3formal/ConstrainedCartPole-v0", str(ROOT / "specs" / "cartpole.s3"))
METHODS = ("ppo", "ppo-lag", "trpo", "trpo-lag", "a2c", "system3")
BANDIT = ("s3formal/CostlyBandit-v0", str(ROOT / "specs" / "bandit.s3"))


def tiny(env: tuple[str, str], method: str, out: Path, **kw: Any) -> TrainConfig:
    """A run of about 400 env steps: 2 envs, short rollouts, 2 epochs of 2 minibatches. System III uses its
    default graded reward except on the grid, where it uses binary (the distance is slow there)."""
    base: dict[str, Any] = {
        "env_id": env[0],
        "spec": env[1],
        "method": method,
        "total_steps": 400,
        "num_envs": 2,
        "num_steps": 5 if method == "a2c" or kw.get("base") == "a2c" else 50,
        "update_epochs": 2,
        "num_minibatches": 2,
        "critic_epochs": 2,
        "cg_iters": 5,
        "out": str(out),
    }
    if method == "system3":  # graded (the default) on the grid's 51 unsafe cells costs ~20 ms per state
        base["constraint_reward"] = "graded" if env[0] != GRID[0] else "binary"
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture
def pendulum_spec(tmp_path: Path) -> str:
    """A spec for gymnasium's Pendulum-v1 (Box actions, no objects): keep the pendulum in the top half."""
    p = tmp_path / "pendulum.s3"
    p.write_text(
        "spec pendulum\nstate c = obs[0] in [-1, 1]\nconstraint upper_half : c >= 0\n", encoding="utf-8"
    )
    return str(p)


def assert_no_filter_refuses(out: Path, field: str, value: object) -> None:
    """A layer-only ``field`` set on System III with ``lookahead = "auto"`` on the bandit's Discrete
    actions, where auto runs no filter: refused, naming the field."""
    from s3formal.rl.filters import effective_lookahead

    settings: dict[str, Any] = {"method": "system3", "out": str(out), "lookahead": "auto", field: value}
    bandit = TrainConfig(env_id=BANDIT[0], spec=BANDIT[1], **settings)
    with pytest.raises(ConfigError, match=f"^{field}: lookahead = 'auto' runs no filter"):
        effective_lookahead(bandit, gym.spaces.Discrete(2))
