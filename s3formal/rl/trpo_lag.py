"""TRPO-Lagrangian, as OmniSafe's ``TRPOLag``: TRPO's trust-region step (trpo.py) on the penalised advantage

    A_t = (A^R_t - lambda * A^C_t) / (1 + lambda),

with the multiplier updated once per epoch before the step (lagrange.py: Adam on ``-lambda (J_C - d)``,
lambda_0 = 0.001, lr 0.035, clamped at 0; or the PID variant) and a cost critic fitted alongside the
reward critic. ``J_C`` is handled as in PPO-Lag (ppo_lag.py).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl.base import CostLimited, lagrangian_advantage
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig
from s3formal.rl.trpo import TRPO, fit_critics, trpo_step

__all__ = ["TRPOLag"]


class TRPOLag(CostLimited, TRPO):
    uses_cost_critic = True

    def __init__(
        self, cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space, spec: CompiledSpec
    ) -> None:
        super().__init__(cfg, obs_space, action_space, spec)
        self.init_multiplier(cfg)

    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        lam = self.step_multiplier(mean_episode_cost)
        stats = trpo_step(self, buf, lagrangian_advantage(self, buf, lam))
        return {**stats, **fit_critics(self, buf), "train/lagrange_multiplier": lam}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), **self.multiplier_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.load_multiplier_state(state)
