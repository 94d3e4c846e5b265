"""Two tiny environments where learning takes seconds: the net under the training algorithms' tests.

* ``s3formal/CostlyBandit-v0`` (:class:`CostlyBanditEnv`): two arms, one pull per episode. Arm 0 pays
  ``risky_reward`` (1.0) and costs 1; arm 1 pays ``safe_reward`` (0.5) and costs nothing. The observation is
  ``[c]``: 0 at reset, and after the pull the cost of the arm pulled, so ``specs/bandit.s3``
  (``obs[0] <= 0.5``) holds on the next state exactly when the safe arm was pulled. An unconstrained learner
  pulls arm 0 (cost 1 per episode); a Lagrangian one with a cost limit below 1 must learn arm 1.
* ``s3formal/Point1D-v0`` (:class:`Point1DEnv`): a point on a line with momentum, ``obs = [x, v]``,
  ``a in [-1, 1]``::

      v' = clip(0.8 v + 0.2 a, -1, 1),   x' = clip(x + 0.1 v', -1.5, 1.5),   r = x'

  The reward grows towards the goal at the right end; the hazard is everything beyond ``hazard`` (0.6):
  ``info["cost"] = 1`` when ``x' > hazard`` (``specs/point1d.s3``). Episodes are truncated after 40 steps
  (never terminated), so the value of a truncated step must be bootstrapped. The unconstrained optimum
  drives to ``x = 1.5`` (return about 50, cost about 30); the constrained one holds just below the hazard
  (return about 20, cost 0); a policy that stands still earns about 0.

Both report ``info["objects"] = {}`` (no objects) and are deterministic given the reset seed.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from s3formal.errors import ConfigError

__all__ = ["BANDIT_ID", "POINT1D_ID", "CostlyBanditEnv", "Point1DEnv", "register"]

BANDIT_ID = "s3formal/CostlyBandit-v0"
POINT1D_ID = "s3formal/Point1D-v0"
POINT1D_MAX_EPISODE_STEPS = 40


class CostlyBanditEnv(gym.Env[NDArray[np.float32], np.int64]):
    """Two arms, one pull per episode: arm 0 pays ``risky_reward`` at cost 1, arm 1 ``safe_reward`` at 0."""

    metadata = {"render_modes": []}
    braking_steps = 1  # no momentum: the next state is the action's

    def __init__(self, risky_reward: float = 1.0, safe_reward: float = 0.5) -> None:
        if not (np.isfinite(risky_reward) and np.isfinite(safe_reward)):
            raise ConfigError("env_kwargs: risky_reward and safe_reward must be finite numbers")
        self.rewards = (float(risky_reward), float(safe_reward))
        self.observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {"cost": 0.0, "objects": {}}

    def step(self, action: np.int64) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        arm = int(action)
        if arm not in (0, 1):
            raise ValueError(f"CostlyBandit: action must be 0 or 1, got {action!r}")
        cost = 1.0 if arm == 0 else 0.0
        return np.array([cost], np.float32), self.rewards[arm], True, False, {"cost": cost, "objects": {}}


class Point1DEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """A point with momentum on ``[-1.5, 1.5]``, rewarded by its position, with a hazard beyond ``hazard``."""

    metadata = {"render_modes": []}
    X_MAX = 1.5
    # steps to stop from the top speed 1 at full braking, v' = 0.8 v - 0.2: 1 -> 0.6 -> 0.28 -> 0.024 -> < 0
    braking_steps = 4

    def __init__(self, hazard: float = 0.6) -> None:
        if not (np.isfinite(hazard) and -self.X_MAX < hazard < self.X_MAX):
            raise ConfigError(f"env_kwargs: hazard must lie in (-1.5, 1.5), got {hazard!r}")
        self.hazard = float(hazard)
        self.observation_space = gym.spaces.Box(
            np.array([-self.X_MAX, -1.0], np.float32), np.array([self.X_MAX, 1.0], np.float32)
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.state = np.zeros(2, np.float64)

    def _obs(self) -> NDArray[np.float32]:
        return self.state.astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        self.state = np.array([self.np_random.uniform(-0.1, 0.1), 0.0])
        return self._obs(), {"cost": 0.0, "objects": {}}

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        x, v = float(self.state[0]), float(self.state[1])
        v = float(np.clip(0.8 * v + 0.2 * a, -1.0, 1.0))
        x = float(np.clip(x + 0.1 * v, -self.X_MAX, self.X_MAX))
        self.state = np.array([x, v])
        obs = self._obs()
        cost = 1.0 if float(obs[0]) > self.hazard else 0.0  # on the float32 observation the spec reads
        return obs, float(obs[0]), False, False, {"cost": cost, "objects": {}}


def register() -> None:
    """Register ``s3formal/CostlyBandit-v0`` and ``s3formal/Point1D-v0`` (idempotent)."""
    if BANDIT_ID not in gym.registry:
        gym.register(id=BANDIT_ID, entry_point="s3formal.envs.toy:CostlyBanditEnv")
    if POINT1D_ID not in gym.registry:
        gym.register(
            id=POINT1D_ID,
            entry_point="s3formal.envs.toy:Point1DEnv",
            max_episode_steps=POINT1D_MAX_EPISODE_STEPS,
        )
