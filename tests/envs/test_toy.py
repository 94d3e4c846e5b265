"""The two tiny learning-test environments: the gymnasium contract, their dynamics and their specs."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import s3formal.envs  # noqa: F401
from s3formal import CompiledSpec, load_spec
from s3formal.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("env_id", ["s3formal/CostlyBandit-v0", "s3formal/Point1D-v0"])
def test_check_env_and_determinism(env_id: str) -> None:
    check_env(gym.make(env_id).unwrapped, skip_render_check=True)
    a, b = gym.make(env_id), gym.make(env_id)
    a.action_space.seed(3)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert np.array_equal(oa, ob)
    for _ in range(5):
        act = a.action_space.sample()
        ra, rb = a.step(act), b.step(act)
        assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4] and ra[4]["cost"] == rb[4]["cost"]
        if ra[2] or ra[3]:
            break


def test_bandit_arms_and_spec() -> None:
    env = gym.make("s3formal/CostlyBandit-v0")
    spec = CompiledSpec(load_spec(ROOT / "specs" / "bandit.s3"))
    env.reset(seed=0)
    for arm, reward, cost in ((0, 1.0, 1.0), (1, 0.5, 0.0)):
        obs, r, term, trunc, info = env.step(arm)
        assert (r, term, trunc, info["cost"]) == (reward, True, False, cost)
        holds = bool(spec.holds(torch.as_tensor(obs[None], dtype=torch.float64), {})[0])
        assert holds == (cost == 0.0)
        env.reset()
    with pytest.raises(ConfigError, match="env_kwargs"):
        gym.make("s3formal/CostlyBandit-v0", risky_reward=float("nan"))


def test_point1d_dynamics_cost_and_truncation() -> None:
    env = gym.make("s3formal/Point1D-v0")
    spec = CompiledSpec(load_spec(ROOT / "specs" / "point1d.s3"))
    obs, _ = env.reset(seed=0)
    x, v = float(obs[0]), float(obs[1])
    assert abs(x) <= 0.1 and v == 0.0
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([1.0], np.float32))
        steps += 1
        v = min(0.8 * v + 0.2, 1.0)
        x = min(x + 0.1 * v, 1.5)
        assert obs[0] == pytest.approx(x, abs=1e-6) and obs[1] == pytest.approx(v, abs=1e-6)
        assert r == pytest.approx(float(obs[0])) and not term
        holds = bool(spec.holds(torch.as_tensor(obs[None], dtype=torch.float64), {})[0])
        assert info["cost"] == (0.0 if holds else 1.0)
        if trunc:
            break
    assert steps == 40 and x == pytest.approx(1.5)
    with pytest.raises(ConfigError, match="hazard"):
        gym.make("s3formal/Point1D-v0", hazard=2.0)
