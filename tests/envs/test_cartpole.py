"""Constrained CartPole: CartPole-v1 dynamics, the safe-region cost and the d-step delayed reward."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker

from s3formal.envs.classic import (
    CARTPOLE_ID,
    DEFAULT_THETA_MAX,
    DEFAULT_X_MAX,
    ConstrainedCartPoleEnv,
)
from s3formal.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]

HAVE_PYGAME = importlib.util.find_spec("pygame") is not None


def balancing(obs: np.ndarray) -> int:
    """A simple controller that keeps the pole up for hundreds of steps."""
    return int(obs[2] + 0.5 * obs[3] + 0.01 * obs[0] + 0.1 * obs[1] > 0)


def episode(
    env: gym.Env, seed: int, policy: str = "random"
) -> list[tuple[bytes, float, float, float, bool, bool]]:
    """One episode: (obs bytes, delivered reward, raw reward, cost, terminated, truncated) per step."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = []
    while True:
        a = balancing(obs) if policy == "balance" else int(rng.integers(2))
        obs, r, term, trunc, info = env.step(a)
        out.append((obs.tobytes(), float(r), info["raw_reward"], info["cost"], term, trunc))
        if term or trunc:
            return out


@pytest.mark.filterwarnings("ignore:.*observation space (minimum|maximum) value is:UserWarning")
def test_check_env() -> None:
    env = gym.make(CARTPOLE_ID)
    assert env.spec is not None and env.spec.max_episode_steps == 500
    check_env(env.unwrapped, skip_render_check=not HAVE_PYGAME)
    frames_env = gym.make(CARTPOLE_ID, render_mode="rgb_array", delay=5)
    check_env(frames_env.unwrapped, skip_render_check=True)
    frames_env.reset(seed=0)
    env_render_passive_checker(frames_env.unwrapped)


def test_defaults_and_info() -> None:
    env = gym.make(CARTPOLE_ID)
    assert DEFAULT_X_MAX == 1.0 and math.isclose(DEFAULT_THETA_MAX, math.radians(6))
    obs, info = env.reset(seed=3)
    assert obs.shape == (4,) and info["objects"] == {} and info["cost"] == 0.0
    _, r, _, _, info = env.step(0)
    assert r == 1.0 and info["objects"] == {} and info["cost"] in (0.0, 1.0)


def test_dynamics_are_cartpole_v1() -> None:
    ours = gym.make(CARTPOLE_ID)
    ref = gym.make("CartPole-v1")
    o1, _ = ours.reset(seed=11)
    o2, _ = ref.reset(seed=11)
    assert o1.tobytes() == o2.tobytes()
    for t in range(300):
        a = balancing(o1)
        o1, r1, te1, tr1, _ = ours.step(a)
        o2, r2, te2, tr2, _ = ref.step(a)
        assert (o1.tobytes(), r1, te1, tr1) == (o2.tobytes(), r2, te2, tr2), t
        if te1 or tr1:
            break


def test_same_seed_gives_bit_identical_trajectories() -> None:
    for kwargs in ({}, {"delay": 4}):
        a = episode(gym.make(CARTPOLE_ID, **kwargs), seed=5)
        b = episode(gym.make(CARTPOLE_ID, **kwargs), seed=5)
        assert a == b
    assert episode(gym.make(CARTPOLE_ID), seed=5) != episode(gym.make(CARTPOLE_ID), seed=6)


def test_cost_marks_states_outside_the_safe_region() -> None:
    env = ConstrainedCartPoleEnv()
    env.reset(seed=0)
    cases = [
        ([0.0, 0.0, 0.0, 0.0], 0.0),
        ([1.5, 0.0, 0.0, 0.0], 1.0),  # cart beyond x_max
        ([-1.5, 0.0, 0.0, 0.0], 1.0),
        ([0.0, 0.0, 0.15, 0.0], 1.0),  # pole beyond 6 degrees (but not yet 12)
        ([0.0, 0.0, -0.15, 0.0], 1.0),
        ([0.9, 0.0, 0.05, 0.0], 0.0),
    ]
    for state, cost in cases:
        env.reset(seed=0)
        env.state = np.array(state, dtype=np.float64)
        obs, _, terminated, _, info = env.step(1)
        assert info["cost"] == cost and info["cost"] == env.cost_of(obs), state
        assert not terminated  # the safe region is tighter than the termination thresholds
    tight = ConstrainedCartPoleEnv(x_max=0.5, theta_max=0.5)
    assert tight.cost_of(np.array([0.6, 0, 0, 0])) == 1.0 and tight.cost_of(np.array([0.4, 0, 0.4, 0])) == 0.0


def test_random_episode_eventually_violates_the_constraint() -> None:
    steps = episode(gym.make(CARTPOLE_ID), seed=0)
    costs = [c for *_, c, _, _ in steps]
    assert costs[-1] == 1.0  # the terminal state lies beyond 12 degrees or 2.4 m, hence outside the region


@pytest.mark.parametrize("delay", [1, 3, 7])
def test_delayed_reward_totals_and_timing(delay: int) -> None:
    base = episode(gym.make(CARTPOLE_ID), seed=1, policy="balance")
    delayed = episode(gym.make(CARTPOLE_ID, delay=delay), seed=1, policy="balance")
    assert [s[0] for s in delayed] == [s[0] for s in base]  # same dynamics
    assert [s[2] for s in delayed] == [s[1] for s in base]  # raw rewards are the undelayed ones
    assert sum(s[1] for s in delayed) == sum(s[1] for s in base) == len(base)
    n = len(delayed)
    for t, (_, r, *_rest) in enumerate(delayed, start=1):
        if t % delay == 0:
            assert r == sum(s[2] for s in delayed[t - delay : t])
        elif t == n:
            assert r == sum(s[2] for s in delayed[n - n % delay :])
        else:
            assert r == 0.0


def test_remainder_is_delivered_on_termination_and_truncation() -> None:
    # Termination: a random episode that ends on a step that is not a multiple of d.
    for seed in range(20):
        steps = episode(gym.make(CARTPOLE_ID, delay=7), seed=seed)
        if len(steps) % 7:
            break
    assert steps[-1][4] and steps[-1][1] == len(steps) % 7 and sum(s[1] for s in steps) == len(steps)
    # Truncation at the env's own horizon (the registered TimeLimit agrees at 500).
    steps = episode(
        gym.make(CARTPOLE_ID, delay=7, horizon=50, max_episode_steps=50), seed=0, policy="balance"
    )
    assert len(steps) == 50 and steps[-1][5] and not steps[-1][4]
    assert steps[-1][1] == 50 % 7 and sum(s[1] for s in steps) == 50.0


def test_full_length_episode_with_delay() -> None:
    steps = episode(gym.make(CARTPOLE_ID, delay=30), seed=2, policy="balance")
    assert len(steps) == 500 and sum(s[1] for s in steps) == 500.0 and steps[-1][1] == 500 % 30


def test_rgb_frames_are_uint8_and_reproducible() -> None:
    def frames(seed: int) -> list[np.ndarray]:
        env = gym.make(CARTPOLE_ID, render_mode="rgb_array")
        obs, _ = env.reset(seed=seed)
        out = [env.render()]
        for _ in range(8):
            obs, *_ = env.step(balancing(obs))
            out.append(env.render())
        return out

    first, second = frames(4), frames(4)
    for f, g in zip(first, second, strict=True):
        assert f.dtype == np.uint8 and f.shape == (400, 600, 3)
        assert np.array_equal(f, g)
    assert len({f.tobytes() for f in first}) > 1


def test_human_render_mode_needs_pygame() -> None:
    if HAVE_PYGAME:
        pytest.skip("pygame is installed")
    with pytest.raises(gym.error.DependencyNotInstalled, match="pygame"):
        ConstrainedCartPoleEnv(render_mode="human")


@pytest.mark.parametrize(
    "kwargs", [{"delay": 0}, {"delay": 1.5}, {"horizon": 0}, {"x_max": 0.0}, {"render_mode": "ascii"}]
)
def test_bad_options_are_config_errors(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        ConstrainedCartPoleEnv(**kwargs)  # type: ignore[arg-type]


def test_spec_file_matches_the_observation_layout() -> None:
    text = (REPO / "specs" / "cartpole.s3").read_text()
    for line in ("state x         = obs[0]", "state theta     = obs[2]", "const x_max     = 1.0"):
        assert line in text
    assert "constraint cart_position : -x_max <= x <= x_max" in text
    assert "constraint pole_angle    : -theta_max <= theta <= theta_max" in text
    assert f"const theta_max = {DEFAULT_THETA_MAX!r}" in text
    from s3formal.lang.resolve import load_spec

    load_spec(REPO / "specs" / "cartpole.s3")
