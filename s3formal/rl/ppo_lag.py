"""PPO-Lagrangian, as OmniSafe's ``PPOLag`` (Ray, Achiam, Amodei 2019).

Once per epoch (update), *before* the policy update:

    lambda <- max(0, Adam step on -lambda * (J_C - d))          (lagrange.py; J_C = mean episode cost)

then PPO's clipped update (ppo.py) on the penalised advantage, with a separate cost critic ``V_C`` fitted
to the cost returns by the same loss as the reward critic:

    A_t = (A^R_t - lambda * A^C_t) / (1 + lambda)

``A^R`` and ``A^C`` are GAE on the reward and the cost channel (gae.py); each is standardised over the
batch first (``norm_adv``). ``J_C`` is the mean cost of the episodes that finished during the last
rollout; when none did, the previous value is reused, and before the first finished episode there is no
update. Defaults: cost limit d = 25, lambda_0 = 0.001, lr_lambda = 0.035; ``lagrange="pid"`` swaps in the
PID multiplier.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl.base import Algorithm, CostLimited, lagrangian_advantage
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig
from s3formal.rl.ppo import ppo_update

__all__ = ["PPOLag", "lagrangian_advantage"]


class PPOLag(CostLimited, Algorithm):
    uses_cost_critic = True

    def __init__(
        self, cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space, spec: CompiledSpec
    ) -> None:
        super().__init__(cfg, obs_space, action_space, spec)
        self.init_multiplier(cfg)

    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        lam = self.step_multiplier(mean_episode_cost)
        stats = ppo_update(self, buf, lagrangian_advantage(self, buf, lam))
        stats["train/lagrange_multiplier"] = lam
        return stats

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), **self.multiplier_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.load_multiplier_state(state)
