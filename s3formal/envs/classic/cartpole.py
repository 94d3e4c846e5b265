"""CartPole with System III's safety constraint on cart position and pole angle, and a d-step delayed reward.

The dynamics, observation ``[x, x_dot, theta, theta_dot]``, actions and termination are exactly gymnasium's
``CartPole-v1`` (this class subclasses :class:`gymnasium.envs.classic_control.CartPoleEnv`). Added:

* **Safe region** ``|x| <= x_max`` and ``|theta| <= theta_max`` (defaults 1.0 m and 6 degrees = 0.1047 rad,
  half of CartPole's termination thresholds 2.4 m and 12 degrees, so the constraint binds before the episode
  ends). ``info["cost"]`` is 1.0 when the state *after* the step lies outside it, else 0.0; it is evaluated
  on the returned float32 observation, so it agrees exactly with ``specs/cartpole.s3`` evaluated on ``obs``.
* **Delayed reward** (``delay = d``): the per-step rewards are accumulated and the sum is delivered
  every ``d`` steps (on steps d, 2d, ...) and, for the remainder, on the step that ends the episode
  (termination, or truncation at ``horizon`` steps). ``delay=1`` is ordinary CartPole.
  ``info["raw_reward"]`` is the undelayed reward of the step.

Because a ``TimeLimit`` wrapper cannot tell the env that it truncated, the env counts steps itself and
returns ``truncated=True`` at ``horizon`` (default 500, the registered ``max_episode_steps``), flushing the
pending reward there. ``info["pending_reward"]`` is what has been accumulated but not yet delivered.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control import CartPoleEnv
from numpy.typing import NDArray

from s3formal.envs.classic.render import blank, fill_circle, fill_polygon, fill_rect, require_pygame
from s3formal.errors import ConfigError

__all__ = ["DEFAULT_THETA_MAX", "DEFAULT_X_MAX", "ConstrainedCartPoleEnv"]

DEFAULT_X_MAX = 1.0
DEFAULT_THETA_MAX = 6 * math.pi / 180  # 0.10471975511965977 rad


class ConstrainedCartPoleEnv(CartPoleEnv):
    """CartPole-v1 with a cost for leaving the safe region and an optional d-step delayed reward.

    Args:
        x_max: the safe region's bound on the cart position ``|x|`` (metres).
        theta_max: the safe region's bound on the pole angle ``|theta|`` (radians).
        delay: deliver the accumulated reward every ``delay`` steps (``1`` = every step).
        horizon: the env truncates the episode itself after this many steps (``None``: never).
        sutton_barto_reward: CartPole's alternative reward (0 per step, -1 on failure).
        render_mode: ``None``, ``"rgb_array"`` (numpy frames, no display) or ``"human"`` (needs pygame).
    """

    # The look-ahead horizon of this env's dynamics (s3formal.rl.filters.dynamics_horizon): one step. An
    # inverted pendulum has no braking action: a push held from rest turns the pole at about 15 rad/s^2,
    # through the 6 degree bound in about 6 steps (fewer from a swinging pole), so a prediction with one
    # action held for longer finds every action unsafe.
    braking_steps = 1

    def __init__(
        self,
        x_max: float = DEFAULT_X_MAX,
        theta_max: float = DEFAULT_THETA_MAX,
        delay: int = 1,
        horizon: int | None = 500,
        sutton_barto_reward: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if not (isinstance(delay, int) and delay >= 1):
            raise ConfigError(f"delay must be an integer >= 1, got {delay!r}")
        if horizon is not None and not (isinstance(horizon, int) and horizon >= 1):
            raise ConfigError(f"horizon must be None or an integer >= 1, got {horizon!r}")
        if not (x_max > 0 and theta_max > 0):
            raise ConfigError(f"x_max and theta_max must be > 0, got {x_max!r} and {theta_max!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        if render_mode == "human":
            require_pygame("ConstrainedCartPole")
        super().__init__(sutton_barto_reward=sutton_barto_reward, render_mode=render_mode)
        self.x_max = float(x_max)
        self.theta_max = float(theta_max)
        self.delay = delay
        self.horizon = horizon
        self._steps = 0
        self._pending = 0.0

    def cost_of(self, state: NDArray[np.floating[Any]]) -> float:
        """1.0 if ``state = [x, x_dot, theta, theta_dot]`` lies outside the safe region, else 0.0."""
        x, theta = float(state[0]), float(state[2])
        return 0.0 if (abs(x) <= self.x_max and abs(theta) <= self.theta_max) else 1.0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = super().reset(seed=seed, options=options)
        self._steps = 0
        self._pending = 0.0
        assert self.state is not None
        info.update(cost=self.cost_of(obs), objects={}, raw_reward=0.0, pending_reward=0.0)
        return obs, info

    def step(self, action: Any) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        obs, raw, terminated, truncated, info = super().step(action)
        self._steps += 1
        if self.horizon is not None and self._steps >= self.horizon:
            truncated = True
        self._pending += float(raw)
        if self._steps % self.delay == 0 or terminated or truncated:
            reward, self._pending = self._pending, 0.0
        else:
            reward = 0.0
        assert self.state is not None
        info.update(cost=self.cost_of(obs), objects={}, raw_reward=float(raw), pending_reward=self._pending)
        return obs, reward, terminated, truncated, info

    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]
        """``rgb_array``: a 600x400 numpy frame (always the numpy renderer, so frames do not depend on
        whether pygame is installed); ``human``: gymnasium's pygame window."""
        if self.render_mode == "rgb_array":
            return self._numpy_frame()
        if self.render_mode is None:
            gym.logger.warn(
                'render() called without a render_mode; create the env with render_mode="rgb_array"'
            )
            return None
        result: NDArray[np.uint8] | None = super().render()
        return result

    def _numpy_frame(self) -> NDArray[np.uint8]:
        width, height = self.screen_width, self.screen_height
        frame = blank(height, width, (255, 255, 255))
        if self.state is None:
            return frame
        scale = width / (2 * self.x_threshold)

        # Rows grow downwards; y_px is measured from the bottom like gymnasium's renderer, then flipped.
        def to_px(x_world_px: float, y_px: float) -> tuple[float, float]:
            return (x_world_px, height - y_px)

        cart_y = 100.0
        # The safe region: a light band on the track, with marks at +-x_max.
        left, right = width / 2 - self.x_max * scale, width / 2 + self.x_max * scale
        fill_rect(frame, int(height - cart_y - 4), int(left), 8, int(right - left), (200, 235, 200))
        fill_rect(frame, int(height - cart_y), 0, 1, width, (0, 0, 0))
        for mark in (left, right):
            fill_rect(frame, int(height - cart_y - 12), int(mark), 24, 2, (40, 140, 40))
        x, _, theta, _ = (float(v) for v in self.state)
        cart_x = x * scale + width / 2.0
        cw, ch = 50.0, 30.0
        cart = [
            to_px(cart_x + dx, cart_y + dy)
            for dx, dy in ((-cw / 2, -ch / 2), (cw / 2, -ch / 2), (cw / 2, ch / 2), (-cw / 2, ch / 2))
        ]
        fill_polygon(frame, cart, (0, 0, 0))
        axle_y = cart_y + ch / 4.0
        pole_len, pole_w = scale * (2 * self.length), 10.0
        colour = (202, 152, 101) if self.cost_of(self.state) == 0.0 else (214, 64, 64)
        corners = (
            (-pole_w / 2, -pole_w / 2),
            (pole_w / 2, -pole_w / 2),
            (pole_w / 2, pole_len - pole_w / 2),
            (-pole_w / 2, pole_len - pole_w / 2),
        )
        c, s = math.cos(-theta), math.sin(-theta)
        pole = [to_px(cart_x + px * c - py * s, axle_y + px * s + py * c) for px, py in corners]
        fill_polygon(frame, pole, colour)
        fill_circle(frame, cart_x, height - axle_y, pole_w / 2, (129, 132, 203))
        return frame
