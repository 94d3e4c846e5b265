"""What every algorithm shares: the networks, acting, advantage preparation, checkpoint state.

An algorithm is built from the resolved :class:`~s3formal.rl.config.TrainConfig`, the env's spaces and the
compiled spec; the runner (:mod:`s3formal.rl.train`) calls, per update::

    buf = collector.collect(algo.act, algo.to_env, T)     # on-policy rollout
    stats = algo.process_rollout(buf)                    # System III: r = r_e + r_c on predicted states
    algo.compute_advantages(buf)                         # GAE for the reward and the cost channel
    stats |= algo.update(buf, mean_episode_cost)         # the method's own update (ppo.py, trpo.py, ...)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Distribution

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig
from s3formal.rl.gae import gae
from s3formal.rl.lagrange import Lagrange, Multiplier, PIDLagrange, penalised_advantage
from s3formal.rl.lookahead import ActionFilter, FilterStats, GridShield, grid_models, select_actions
from s3formal.rl.nets import ActorCritic, Critic
from s3formal.rl.safety_layer import SafetyLayer

__all__ = ["Algorithm", "CostLimited", "lagrangian_advantage", "make_multiplier", "standardise"]


def standardise(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    return (x - x.mean()) / (x.std(unbiased=False) + eps) if x.numel() > 1 else x - x.mean()


def lagrangian_advantage(
    algo: Algorithm, buf: RolloutBuffer, lam: float, cost_scale: float | None = None
) -> torch.Tensor:
    """The flat penalised advantage ``(A^R - lambda A^C) / (1 + lambda)``. With ``norm_adv``, ``A^R`` is
    standardised over the valid entries first, and ``A^C`` centred and divided by its own standard
    deviation over the batch (OmniSafe's PPO-Lag and TRPO-Lag), or by ``cost_scale`` when given (System III:
    the running deviation over the whole run, see ``System3Mixin.cost_scale``)."""
    adv_r, adv_c = buf.flat("advantages").clone(), buf.flat("cost_advantages").clone()
    if algo.cfg.norm_adv:
        v = buf.valid_indices()
        adv_r[v] = standardise(adv_r[v])
        c = adv_c[v]
        adv_c[v] = standardise(c) if cost_scale is None else (c - c.mean()) / cost_scale
    return penalised_advantage(adv_r, adv_c, lam)


def make_multiplier(cfg: TrainConfig, limit: float | None = None, beta2: float = 0.999) -> Multiplier:
    """The multiplier of ``cfg.lagrange`` against ``limit`` (default: ``cfg.cost_limit``); ``beta2``: the
    Adam multiplier's second-moment decay."""
    d = cfg.cost_limit if limit is None else limit
    if cfg.lagrange == "pid":
        return PIDLagrange(d, cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, init=cfg.lagrangian_init)
    assert cfg.lagrangian_lr is not None
    return Lagrange(d, cfg.lagrangian_init, cfg.lagrangian_lr, beta2=beta2)


class Algorithm:
    """Actor-critic state shared by every method; subclasses implement :meth:`update`."""

    uses_cost_critic = False

    def __init__(
        self, cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space, spec: CompiledSpec
    ) -> None:
        self.cfg, self.spec = cfg, spec
        self.obs_space, self.action_space = obs_space, action_space
        self.ac = ActorCritic(obs_space, action_space, cfg.hidden)
        obs_dim = int(obs_space.shape[0])  # type: ignore[index]
        self.cost_critic: Critic | None = Critic(obs_dim, cfg.hidden) if self.uses_cost_critic else None
        self.extra = nn.ModuleDict()  # further trainable modules (System III's forward model)
        self.filter: ActionFilter | SafetyLayer | None = None  # set by attach_filter
        self.filter_stats = FilterStats()
        self.obs_norm: Callable[[torch.Tensor], torch.Tensor] | None = None  # raw -> the policy's input
        self.build()

    def attach_filter(
        self, envs: list[Any], obs_norm: Callable[[torch.Tensor], torch.Tensor] | None = None
    ) -> None:
        """Build and keep the look-ahead filter of ``cfg.lookahead`` for ``envs``; ``obs_norm`` is the run's
        observation normaliser (a multi-step model look-ahead feeds its predictions through it)."""
        self.obs_norm = obs_norm
        self.filter = self.make_filter(envs)

    def build(self) -> None:
        """Create the optimiser (after subclasses have added their modules): one Adam whose parameter
        groups each have their own learning rate and gradient-norm bound (:meth:`param_groups`)."""
        groups = self.param_groups()
        for g in groups:
            g["base_lr"] = g["lr"]  # set_lr scales every group's own rate
        # fused: one kernel over every parameter tensor; on CPU "foreach" still dispatches about ten ops per
        # tensor and step (290 us against 100 us per step for PPO + System III's 19 tensors here)
        self.optimizer = torch.optim.Adam(groups, lr=groups[0]["lr"], eps=1e-5, fused=True)

    def param_groups(self) -> list[dict[str, Any]]:
        """The optimiser's groups, each clipped on its own at ``max_grad_norm``: the policy with its reward
        critic (as CleanRL's PPO), then the cost critic when there is one (as OmniSafe's Lagrangian methods,
        which give it its own optimiser); subclasses add theirs (System III's forward model)."""
        cfg = self.cfg
        assert cfg.lr is not None
        groups = [{"params": list(self.ac.parameters()), "lr": cfg.lr, "max_grad_norm": cfg.max_grad_norm}]
        groups[0]["name"] = "policy"
        if self.cost_critic is not None:
            params = list(self.cost_critic.parameters())
            groups.append(
                {"params": params, "lr": cfg.lr, "max_grad_norm": cfg.max_grad_norm, "name": "cost"}
            )
        return groups

    def clip_gradients(self) -> None:
        """Clip the gradient norm of each parameter group at the group's own bound, so that one group's
        gradients (the forward model's loss) never change the size of another's step (the policy's)."""
        for g in self.optimizer.param_groups:
            nn.utils.clip_grad_norm_(g["params"], g["max_grad_norm"])

    # -- acting ---------------------------------------------------------------------------------------
    def act(
        self, obs: torch.Tensor, raw: torch.Tensor | None = None, layout: Mapping[str, Any] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample the policy on the normalised ``obs``: actions, their log-probs, values, cost values. With a
        look-ahead filter and the raw observations and layouts, the filtered actions (s3formal.rl.lookahead);
        their log-probs are the policy's."""
        if self.filter is not None and raw is not None and layout is not None:
            d = self.ac.dist(obs)
            a = self.filtered(d, obs, raw, layout, deterministic=False)
            logp = d.log_prob(a)
        else:
            a, logp = self.ac.act(obs)
        v = self.ac.value(obs)
        cv = self.cost_critic(obs) if self.cost_critic is not None else torch.zeros_like(v)
        return a, logp, v, cv

    def filtered(
        self,
        dist: Distribution,
        obs: torch.Tensor,
        raw: torch.Tensor,
        layout: Mapping[str, Any],
        deterministic: bool = False,
    ) -> torch.Tensor:
        """The look-ahead filter's choice among the policy's candidate actions, or the safety layer's
        correction of the policy's proposal (``lookahead = "project"``)."""
        assert self.filter is not None
        if isinstance(self.filter, SafetyLayer):
            return self.filter.select(dist, raw, obs, layout, deterministic, self.filter_stats)
        return select_actions(
            self.filter,
            dist,
            self.action_space,
            raw,
            obs,
            layout,
            self.cfg.lookahead_samples,
            deterministic,
            self.filter_stats,
        )

    def policy_actions(
        self,
        obs: torch.Tensor,
        raw: torch.Tensor | None = None,
        layout: Mapping[str, Any] | None = None,
        deterministic: bool = True,
        use_filter: bool = True,
    ) -> torch.Tensor:
        """The actions of a trained agent (evaluation): the policy's mode, or its sample, through the
        look-ahead filter when the run has one, ``use_filter`` and the raw observations and layouts."""
        if use_filter and self.filter is not None and raw is not None and layout is not None:
            return self.filtered(self.ac.dist(obs), obs, raw, layout, deterministic)
        return self.ac.act(obs, deterministic)[0]

    def make_filter(self, envs: list[Any]) -> ActionFilter | SafetyLayer | None:
        """The run's look-ahead filter (``cfg.lookahead``) for ``envs`` (the gymnasium envs it acts in)."""
        if self.cfg.lookahead == "exact":
            return GridShield(self.spec, grid_models(envs))
        if self.cfg.lookahead in ("model", "project"):
            raise ConfigError(
                f"lookahead: {self.cfg.lookahead!r} needs System III's forward model (method = system3)"
            )
        return None

    def to_env(self, actions: torch.Tensor) -> np.ndarray:
        return self.ac.env_actions(actions)

    # -- per rollout ----------------------------------------------------------------------------------
    def process_rollout(self, buf: RolloutBuffer) -> dict[str, float]:
        return {}

    def compute_advantages(self, buf: RolloutBuffer) -> None:
        """GAE(gamma, lambda) on ``buf.rewards`` and, with a cost critic, on ``buf.train_costs``."""
        g, lam = self.cfg.gamma, self.cfg.gae_lambda
        buf.advantages, buf.returns = gae(
            buf.rewards, buf.values, buf.last_value, buf.terminated, buf.truncated, g, lam
        )
        if self.cost_critic is not None:
            buf.cost_advantages, buf.cost_returns = gae(
                buf.train_costs, buf.cost_values, buf.last_cost_value, buf.terminated, buf.truncated, g, lam
            )

    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        raise NotImplementedError

    def order_rows(self, perm: torch.Tensor) -> None:
        """The update's next minibatches are consecutive slices of the flat transitions ``perm`` (an
        epoch): :meth:`extra_loss` may gather its per-transition data in that order once (System III)."""

    def extra_loss(
        self, buf: RolloutBuffer, idx: torch.Tensor, dist: Any = None, rows: slice | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """A further loss term on the flat transitions ``idx`` (valid ones: the callers draw them from
        ``buf.valid_indices()``), added to the update's loss (System III); ``dist`` is the policy's
        distribution on ``obs[idx]`` when the caller has it (else recomputed); ``rows``, when given, says that
        ``idx`` is ``perm[rows]`` of the last :meth:`order_rows`. The statistics are 0-d tensors; the caller
        converts those of its last call (no sync per minibatch)."""
        return torch.zeros(()), {}

    def scale_lr(self, fraction: float) -> None:
        """Set every group's learning rate to ``fraction`` of its configured one (linear annealing)."""
        for group in self.optimizer.param_groups:
            group["lr"] = group["base_lr"] * fraction

    # -- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "ac": self.ac.state_dict(),
            "extra": self.extra.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }
        if self.cost_critic is not None:
            out["cost_critic"] = self.cost_critic.state_dict()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.ac.load_state_dict(state["ac"])
        self.extra.load_state_dict(state["extra"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.cost_critic is not None:
            self.cost_critic.load_state_dict(state["cost_critic"])


class CostLimited:
    """The Lagrange multiplier's bookkeeping shared by PPO-Lag and TRPO-Lag (docs/ALGORITHMS.md): one update
    per epoch from the epoch's mean episode cost, or the last known one when the epoch finished none."""

    multiplier: Multiplier
    last_cost: float | None

    def init_multiplier(self, cfg: TrainConfig, limit: float | None = None) -> None:
        self.multiplier = make_multiplier(cfg, limit)
        self.last_cost = None

    def step_multiplier(self, mean_episode_cost: float | None) -> float:
        """Update lambda against the cost limit and return its new value."""
        if mean_episode_cost is not None:
            self.last_cost = mean_episode_cost
        if self.last_cost is not None:
            self.multiplier.update(self.last_cost)
        return self.multiplier.value

    def multiplier_state(self) -> dict[str, Any]:
        return {"multiplier": self.multiplier.state_dict(), "last_cost": self.last_cost}

    def load_multiplier_state(self, state: dict[str, Any]) -> None:
        self.multiplier.load_state_dict(state["multiplier"])
        self.last_cost = state["last_cost"]
