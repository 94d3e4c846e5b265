"""Actor-critic networks for ``Discrete`` and ``Box`` action spaces, a cost critic, and the action encoding.

CleanRL's recipe: tanh MLPs with orthogonal initialisation (gain sqrt(2) on hidden layers, 0.01 on the
policy head, 1 on value heads), a categorical policy for ``Discrete(n)`` and a diagonal Gaussian with a
state-independent log standard deviation for ``Box`` (sampled actions are stored unclipped and clipped to
the bounds only when sent to the env).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Distribution, Independent, Normal

from s3formal.errors import ConfigError

__all__ = ["ActorCritic", "Critic", "action_dim", "encode_actions", "mlp"]


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(sizes: Sequence[int], out_gain: float, act: type[nn.Module] = nn.Tanh) -> nn.Sequential:
    """``sizes[0] -> ... -> sizes[-1]``, ``act`` between layers, none after the last."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        last = i == len(sizes) - 2
        layers.append(_init(nn.Linear(sizes[i], sizes[i + 1]), out_gain if last else math.sqrt(2)))
        if not last:
            layers.append(act())
    return nn.Sequential(*layers)


def action_dim(space: gym.Space) -> int:
    """Width of the action encoding: ``n`` (one-hot) for ``Discrete(n)``, the size for ``Box``."""
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n)
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape))
    raise ConfigError(f"env: action space {space} is not supported (only Discrete and Box)")


def encode_actions(space: gym.Space, actions: torch.Tensor) -> torch.Tensor:
    """``(B,)`` discrete action indices (``0..n-1``, as the policy samples them) as one-hot ``(B, n)``
    floats; ``(B, d)`` continuous actions as they are."""
    if isinstance(space, gym.spaces.Discrete):
        return nn.functional.one_hot(actions.long(), int(space.n)).float()
    return actions.float().reshape(actions.shape[0], -1)


class Critic(nn.Module):
    """A state-value network ``V(s)`` (used for the reward critic and, separately, the cost critic)."""

    def __init__(self, obs_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden, 1], out_gain=1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


class ActorCritic(nn.Module):
    """Policy ``pi(a|s)`` and value ``V(s)`` in separate MLPs (no shared trunk)."""

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, hidden: Sequence[int]) -> None:
        super().__init__()
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise ConfigError(f"env: observation space {obs_space} is not supported (only flat Box)")
        obs_dim = int(obs_space.shape[0])
        self.action_space = action_space
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.actor = mlp([obs_dim, *hidden, action_dim(action_space)], out_gain=0.01)
        self.log_std = None if self.discrete else nn.Parameter(torch.zeros(action_dim(action_space)))
        self.critic = Critic(obs_dim, hidden)

    def dist(self, obs: torch.Tensor) -> Distribution:
        """The policy's distribution. Argument validation is off: the parameters come from the network (finite
        logits, positive scales by construction), and the checks cost about 5% of a small PPO's step."""
        out = self.actor(obs)
        if self.discrete:
            return Categorical(logits=out, validate_args=False)
        assert self.log_std is not None
        scale = self.log_std.expand_as(out).exp()
        return Independent(Normal(out, scale, validate_args=False), 1, validate_args=False)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs)

    def act(self, obs: torch.Tensor, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample (or take the mode of) the policy: the actions and their log-probabilities."""
        d = self.dist(obs)
        if not deterministic:
            a = d.sample()
        elif isinstance(d, Categorical):
            a = d.probs.argmax(-1)
        else:
            a = d.mean
        return a, d.log_prob(a)

    def env_actions(self, actions: torch.Tensor) -> np.ndarray:
        """Actions as the env takes them: ints (offset by ``start``), or floats clipped to the bounds."""
        a = actions.detach().cpu().numpy()
        if isinstance(self.action_space, gym.spaces.Discrete):
            return a.astype(np.int64) + int(self.action_space.start)
        assert isinstance(self.action_space, gym.spaces.Box)
        a = a.reshape((a.shape[0], *self.action_space.shape))
        return np.clip(a, self.action_space.low, self.action_space.high).astype(self.action_space.dtype)
