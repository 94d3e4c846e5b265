"""System III's constraint reward for any gymnasium env, as a wrapper (e.g. for Stable-Baselines3's PPO).

:class:`System3RewardWrapper` adds ``weight * (r_c - shift)`` to the env's reward, where ``r_c`` is the
constraint reward (s3formal.distance.reward: ``graded`` by default, ``binary``, ``margin``) of the forward
model's *prediction* of the next state, as in System III (system3.py):

    r_t = r_e,t + weight * (r_c(f(s_t, a_t), L_t) - shift)

* ``f(s, a) = s + g_phi(s, enc(a))`` is the same :class:`~s3formal.rl.model.ForwardModel`, trained online
  from the transitions the wrapper sees: every ``update_every`` steps (K, default 256) it takes
  ``epochs`` passes of minibatches over the last ``buffer_size`` real transitions (Adam, ``lr``); so the
  model's cost is paid in batches, not per step. Episode ends are handled by gymnasium's ``reset``: the final
  transition of an episode is a real one (its true final observation) and is kept.
* ``L_t`` is the layout ``info["objects"]`` returned with the step (as System III's), checked against the
  spec on the first reset.
* ``info`` gets ``env_reward`` (``r_e``), ``constraint_reward`` (``r_c``) and ``predicted_holds``.

It is an ordinary ``gymnasium.Wrapper``, so ``stable_baselines3.PPO("MlpPolicy", wrapper)`` (or a
``DummyVecEnv`` of wrappers) uses it unchanged; SB3 itself is optional (``pip install s3formal[sb3]``).
System III's second term, ``lambda * L_constraint`` through the policy, needs the policy's gradient and is
not part of a reward wrapper: with an off-the-shelf learner only the reward term applies.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from s3formal.errors import ConfigError, InputError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.lang.resolve import Spec, load_spec
from s3formal.rl.constraint import make_constraint_reward
from s3formal.rl.model import ForwardModel
from s3formal.rl.nets import action_dim, encode_actions

__all__ = ["System3RewardWrapper"]


def _objects(info: Mapping[str, Any]) -> dict[str, Any]:
    objs = info.get("objects", {})
    return {k: v for k, v in objs.items() if not k.startswith("_")} if isinstance(objs, dict) else {}


class System3RewardWrapper(gym.Wrapper):
    """Adds System III's constraint reward on the forward model's predicted next state (module docstring)."""

    def __init__(
        self,
        env: gym.Env,
        spec: str | os.PathLike[str] | Spec | CompiledSpec,
        reward: str = "graded",
        scale: float = 1.0,
        weight: float = 1.0,
        shift: float = 0.0,
        model_hidden: tuple[int, ...] = (64, 64),
        lr: float = 1e-3,
        update_every: int = 256,
        epochs: int = 4,
        batch_size: int = 64,
        buffer_size: int = 4096,
        seed: int = 0,
    ) -> None:
        super().__init__(env)
        if isinstance(spec, CompiledSpec):
            self.safety_spec = spec
        else:
            self.safety_spec = CompiledSpec(spec if isinstance(spec, Spec) else load_spec(str(spec)))
        if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
            raise ConfigError("env: System3RewardWrapper needs a flat Box observation space")
        for name, v in (("update_every", update_every), ("epochs", epochs), ("batch_size", batch_size)):
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{name}: must be an integer >= 1, got {v!r}")
        if buffer_size < update_every:
            raise ConfigError(f"buffer_size: must be >= update_every ({update_every}), got {buffer_size}")
        self.reward_fn = make_constraint_reward(reward, scale)
        self.weight, self.shift = float(weight), float(shift)
        self.update_every, self.epochs, self.batch_size = update_every, epochs, batch_size
        self.obs_dim = int(env.observation_space.shape[0])
        if self.safety_spec.spec.obs_size > self.obs_dim:
            raise ConfigError(
                f"spec: reads obs[{self.safety_spec.spec.obs_size - 1}] but the env has {self.obs_dim}"
            )
        self._gen = torch.Generator().manual_seed(seed)
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.model = ForwardModel(self.obs_dim, env.action_space, tuple(model_hidden))
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=lr)
        adim = action_dim(env.action_space)
        self._s = torch.zeros(buffer_size, self.obs_dim)
        self._a = torch.zeros(buffer_size, adim)
        self._s2 = torch.zeros(buffer_size, self.obs_dim)
        self._n, self._head, self._since = 0, 0, 0
        self._obs: np.ndarray | None = None
        self._checked = False
        self.model_losses: list[float] = []  # the mean minibatch loss of each model update

    # -- gymnasium ------------------------------------------------------------------------------------
    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = np.asarray(obs, dtype=np.float32)
        if not self._checked:  # the spec must read what the env gives
            try:
                self.safety_spec.evaluate(torch.as_tensor(self._obs)[None], self._batched(_objects(info)))
            except InputError as err:
                raise ConfigError(f"spec: does not fit the env: {err}") from None
            self._checked = True
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("step() before reset()")
        obs, r_e, terminated, truncated, info = self.env.step(action)
        s = torch.as_tensor(self._obs)[None]
        a = self._encode(action)
        with torch.no_grad():
            pred = self.model(s, s, a)
            objects = self._batched(_objects(info))
            r_c = float(self.reward_fn(self.safety_spec, pred, objects)[0])
            holds = bool(self.safety_spec.evaluate(pred, objects).holds[0])
        nxt = np.asarray(obs, dtype=np.float32)
        self._store(s[0], a[0], torch.as_tensor(nxt))
        self._obs = nxt
        info = dict(info, env_reward=float(r_e), constraint_reward=r_c, predicted_holds=holds)
        return obs, float(r_e) + self.weight * (r_c - self.shift), terminated, truncated, info

    # -- the forward model ----------------------------------------------------------------------------
    def _encode(self, action: Any) -> torch.Tensor:
        space = self.env.action_space
        if isinstance(space, gym.spaces.Discrete):
            return encode_actions(space, torch.as_tensor([int(action) - int(space.start)]))
        return torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, -1))

    def _batched(self, objects: Mapping[str, Any]) -> dict[str, Any]:
        return {k: torch.as_tensor(np.asarray(v, dtype=np.float64))[None] for k, v in objects.items()}

    def _store(self, s: torch.Tensor, a: torch.Tensor, s2: torch.Tensor) -> None:
        i = self._head
        self._s[i], self._a[i], self._s2[i] = s, a, s2
        cap = self._s.shape[0]
        self._head, self._n = (i + 1) % cap, min(self._n + 1, cap)
        self._since += 1
        if self._since >= self.update_every:
            self._since = 0
            self.update_model()

    def update_model(self) -> float:
        """``epochs`` passes of minibatch Adam steps on the model's loss (the squared error of the
        standardised delta, ``ForwardModel.loss``) over the stored transitions, after merging the new
        deltas' statistics."""
        n = self._n
        s, a, s2 = self._s[:n], self._a[:n], self._s2[:n]
        new = min(self.update_every, n)  # the transitions stored since the last update: their deltas
        recent = (torch.arange(self._head - new, self._head) % self._s.shape[0]) if new else None
        if recent is not None:
            self.model.update_stats(s2[recent] - s[recent])
        losses = []
        for _ in range(self.epochs):
            perm = torch.randperm(n, generator=self._gen)
            for start in range(0, n, self.batch_size):
                idx = perm[start : start + self.batch_size]
                loss = self.model.loss(s[idx], s[idx], a[idx], s2[idx])
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                losses.append(loss.item())
        self.model_losses.append(float(np.mean(losses)))
        return self.model_losses[-1]
