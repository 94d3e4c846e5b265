"""The on-policy rollout buffer: ``T`` steps of ``N`` envs, with a reward and a cost channel.

Index ``[t, i]`` is step ``t`` of env ``i``. ``raw_obs[t]`` is the raw observation the step was taken from
and ``raw_obs[t + 1]`` the one it returned (``raw_obs`` has ``T + 1`` rows), which in gymnasium's
``NEXT_STEP`` autoreset mode is always the real next state. ``valid[t, i]`` is false on the autoreset step
that follows an episode end (the env ignored the action and returned the reset observation with reward 0):
those entries are excluded from every loss and statistic.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = ["RolloutBuffer"]


@dataclass
class RolloutBuffer:
    raw_obs: torch.Tensor  # (T + 1, N, D) raw observations, float32
    obs: torch.Tensor  # (T, N, D) normalised observations the policy saw
    actions: torch.Tensor  # (T, N) action indices, or (T, N, d) unclipped continuous actions
    logprobs: torch.Tensor  # (T, N) log pi_old(a_t | s_t)
    env_rewards: torch.Tensor  # (T, N) r_e as the env gave it
    costs: torch.Tensor  # (T, N) info["cost"]
    values: torch.Tensor  # (T, N) V(s_t)
    cost_values: torch.Tensor  # (T, N) V_C(s_t)
    terminated: torch.Tensor  # (T, N) bool
    truncated: torch.Tensor  # (T, N) bool
    valid: torch.Tensor  # (T, N) bool: false on autoreset steps
    last_value: torch.Tensor  # (N,) V of the observation returned by the last step
    last_cost_value: torch.Tensor  # (N,)
    objects: Sequence[
        Mapping[str, Any]
    ]  # per step, info["objects"] as the vector env gave it (after the step)
    rewards: torch.Tensor = field(
        init=False
    )  # (T, N) the reward trained on (r_e, or r_e + r_c for System III's fixed objective)
    train_costs: torch.Tensor = field(
        init=False
    )  # (T, N) the cost the cost critic learns (info["cost"], or System III's predicted 1 - r_c)
    advantages: torch.Tensor = field(init=False)
    returns: torch.Tensor = field(init=False)
    cost_advantages: torch.Tensor = field(init=False)
    cost_returns: torch.Tensor = field(init=False)
    next_holds: torch.Tensor | None = None  # (T, N) the spec on the real next state (for statistics)
    layouts: dict[str, Any] | None = None  # ``objects`` stacked to T * N layouts (constraint.stack_objects)
    # (T, N[, d]) the actions ``logprobs`` are of where they are not ``actions`` (a filter's "proposal"
    # credit: the policy's own samples; ``actions`` holds what the env executed); None: ``actions``
    proposals: torch.Tensor | None = None

    def __post_init__(self) -> None:
        self.rewards = self.env_rewards.clone()
        self.train_costs = self.costs.clone()
        zeros = torch.zeros_like(self.values)
        self.advantages, self.returns = zeros, zeros.clone()
        self.cost_advantages, self.cost_returns = zeros.clone(), zeros.clone()

    @property
    def steps(self) -> int:
        return int(self.values.shape[0])

    @property
    def num_envs(self) -> int:
        return int(self.values.shape[1])

    @property
    def next_raw_obs(self) -> torch.Tensor:
        """``(T, N, D)``: the observation each step returned (the real next state)."""
        return self.raw_obs[1:]

    def flat(self, name: str) -> torch.Tensor:
        """A ``(T, N, ...)`` field flattened to ``(T * N, ...)``."""
        t: torch.Tensor = getattr(self, name)
        return t.reshape(-1, *t.shape[2:])

    def policy_actions(self) -> torch.Tensor:
        """``(T * N, ...)``: the actions the policy's log-probabilities are of (what the update's ratio and
        score function take): ``proposals`` when the collection kept them, else ``actions``."""
        return self.flat("proposals" if self.proposals is not None else "actions")

    def valid_indices(self) -> torch.Tensor:
        """Flat indices of the valid (learnable) transitions."""
        return torch.nonzero(self.valid.reshape(-1), as_tuple=False).squeeze(-1)
