"""What every algorithm shares: the networks, acting, advantage preparation, checkpoint state.

An algorithm is built from the resolved :class:`~s3formal.rl.config.TrainConfig`, the env's spaces and the
compiled spec; the runner (:mod:`s3formal.rl.train`) calls, per update::

    buf = collector.collect(algo.act, algo.to_env, T)     # on-policy rollout
    stats = algo.process_rollout(buf)                    # System III: r = r_e + r_c on predicted states
    algo.compute_advantages(buf)                         # GAE for the reward and the cost channel
    stats |= algo.update(buf, mean_episode_cost)         # the method's own update (ppo.py, trpo.py, ...)

The run's look-ahead filter, when it has one, is built by the runner (filters.py) and handed in as
``algo.filter`` (an :class:`ActionSelector`); an update that adds a loss term to every minibatch (System III)
passes an :class:`ExtraLoss` to PPO's or A2C's update function.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Distribution

from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig
from s3formal.rl.gae import gae
from s3formal.rl.lagrange import Lagrange, Multiplier, PIDLagrange, penalised_advantage
from s3formal.rl.nets import ActorCritic, Critic

__all__ = [
    "ActionSelector",
    "Algorithm",
    "CostLimited",
    "ExtraLoss",
    "lagrangian_advantage",
    "make_multiplier",
    "standardise",
    "standardised_advantages",
]


class ActionSelector(Protocol):
    """A look-ahead filter (lookahead.py, safety_layer.py): the actions of ``N`` envs chosen with the policy's
    distribution ``dist``, their raw and normalised observations, the vector env's layouts and the moving
    objects' velocities (motion.py) or None; ``stats`` counts the steps and interventions (``pop`` gives
    the rates to log). ``proposal``: the policy's sample when the caller drew it. ``credit`` (set by
    filters.make_filter): which action the update's log-probabilities are of where the filter changed it,
    ``"executed"`` or ``"proposal"``."""

    name: str
    credit: str

    @property
    def stats(self) -> Any: ...

    def select(
        self,
        dist: Distribution,
        raw: torch.Tensor,
        norm: torch.Tensor,
        layout: Mapping[str, Any],
        deterministic: bool = False,
        *,
        velocity: Mapping[str, Any] | None = None,
        proposal: torch.Tensor | None = None,
    ) -> torch.Tensor: ...


class ExtraLoss(Protocol):
    """A further loss term on every minibatch of PPO's and A2C's updates (System III's ``w L_constraint + beta
    L_model``, constraint_signal.py): ``order(perm)`` once per epoch, with the epoch's order of the flat
    transitions; then ``loss(idx, dist, rows)`` per minibatch of the valid transitions ``idx`` (``perm[rows]``
    when ``rows`` is given), ``dist`` the policy's distribution on them. The statistics are 0-d tensors; the
    caller converts those of its last call (no sync per minibatch)."""

    def order(self, perm: torch.Tensor) -> None: ...

    def __call__(
        self, idx: torch.Tensor, dist: Distribution, rows: slice | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]: ...


def standardise(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    return (x - x.mean()) / (x.std(unbiased=False) + eps) if x.numel() > 1 else x - x.mean()


def standardised_advantages(cfg: TrainConfig, buf: RolloutBuffer) -> torch.Tensor:
    """The flat reward advantages, standardised over the valid entries when ``cfg.norm_adv``."""
    adv = buf.flat("advantages")
    if cfg.norm_adv:
        v = buf.valid_indices()
        adv = adv.clone()
        adv[v] = standardise(adv[v])
    return adv


def lagrangian_advantage(
    algo: Algorithm, buf: RolloutBuffer, lam: float, cost_scale: float | None = None
) -> torch.Tensor:
    """The flat penalised advantage ``(A^R - lambda A^C) / (1 + lambda)``. With ``norm_adv``, ``A^R`` is
    standardised over the valid entries first, and ``A^C`` centred and divided by its own standard
    deviation over the batch (OmniSafe's PPO-Lag and TRPO-Lag), or by ``cost_scale`` when given (System III:
    the running deviation over the whole run, see ``System3.cost_scale``)."""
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
    upper = cfg.lagrangian_upper_bound
    if cfg.lagrange == "pid":
        pid = PIDLagrange(d, cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, init=cfg.lagrangian_init)
        if upper is not None:  # None: the PID multiplier's own bound of 100
            pid.upper_bound = upper
        return pid
    assert cfg.lagrangian_lr is not None
    return Lagrange(d, cfg.lagrangian_init, cfg.lagrangian_lr, upper_bound=upper, beta2=beta2)


class Algorithm:
    """Actor-critic state shared by every method; subclasses implement :meth:`update`. ``cost_critic``:
    whether the method fits a cost critic ``V_C`` (default: the class's ``uses_cost_critic``)."""

    uses_cost_critic = False

    def __init__(
        self,
        cfg: TrainConfig,
        obs_space: gym.Space,
        action_space: gym.Space,
        spec: CompiledSpec,
        cost_critic: bool | None = None,
    ) -> None:
        self.cfg, self.spec = cfg, spec
        self.obs_space, self.action_space = obs_space, action_space
        self.ac = ActorCritic(obs_space, action_space, cfg.hidden)
        obs_dim = int(obs_space.shape[0])  # type: ignore[index]
        with_cost = self.uses_cost_critic if cost_critic is None else cost_critic
        self.cost_critic: Critic | None = Critic(obs_dim, cfg.hidden) if with_cost else None
        self.filter: ActionSelector | None = None  # the run's look-ahead filter (filters.make_filter)
        self.optimizer = self.make_optimizer()

    def make_optimizer(self) -> torch.optim.Optimizer:
        """One Adam whose parameter groups each have their own learning rate and gradient-norm bound
        (:meth:`param_groups`); it needs only the networks made above (TRPO's critics-only Adam overrides
        it)."""
        groups = self.param_groups()
        for g in groups:
            g["base_lr"] = g["lr"]  # scale_lr scales every group's own rate
        # fused: one kernel over every parameter tensor; on CPU "foreach" still dispatches about ten ops per
        # tensor and step (290 us against 100 us per step for PPO + System III's 19 tensors here)
        return torch.optim.Adam(groups, lr=groups[0]["lr"], eps=1e-5, fused=True)

    def param_groups(self) -> list[dict[str, Any]]:
        """The optimiser's groups, each clipped on its own at ``max_grad_norm``: the policy with its reward
        critic (as CleanRL's PPO), then the cost critic when there is one (as OmniSafe's Lagrangian methods,
        which give it its own optimiser). Further modules join with :meth:`add_param_group`."""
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

    def add_param_group(self, group: dict[str, Any]) -> None:
        """Add a module's group (``params``, ``lr``, ``max_grad_norm``, ``name``) to the optimiser: System
        III's forward model, with its own learning rate and gradient clip."""
        self.optimizer.add_param_group({**group, "base_lr": group["lr"]})

    def clip_gradients(self) -> None:
        """Clip the gradient norm of each parameter group at the group's own bound, so that one group's
        gradients (the forward model's loss) never change the size of another's step (the policy's)."""
        for g in self.optimizer.param_groups:
            nn.utils.clip_grad_norm_(g["params"], g["max_grad_norm"])

    # -- acting ---------------------------------------------------------------------------------------
    def act(
        self,
        obs: torch.Tensor,
        raw: torch.Tensor | None = None,
        layout: Mapping[str, Any] | None = None,
        velocity: Mapping[str, Any] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Sample the policy on the normalised ``obs``: the actions to execute, the log-probs the update
        takes, values, cost values, and the actions those log-probs are of when they are not the executed
        ones (else None). With a look-ahead filter and the raw observations and layouts (and the moving
        objects' ``velocity``), the executed actions are the filtered ones (s3formal.rl.lookahead,
        safety_layer.py); with the filter's ``credit = "executed"`` the log-probs are the policy's of them,
        with ``"proposal"`` those of the policy's own sample, which is returned last (the filter is then
        part of the env)."""
        proposal: torch.Tensor | None = None
        if self.filter is not None and raw is not None and layout is not None:
            d = self.ac.dist(obs)
            sample = d.sample()
            a = self.filter.select(d, raw, obs, layout, False, velocity=velocity, proposal=sample)
            if self.filter.credit == "proposal":
                proposal, logp = sample, d.log_prob(sample)
            else:
                logp = d.log_prob(a)
        else:
            a, logp = self.ac.act(obs)
        v = self.ac.value(obs)
        cv = self.cost_critic(obs) if self.cost_critic is not None else torch.zeros_like(v)
        return a, logp, v, cv, proposal

    def policy_actions(
        self,
        obs: torch.Tensor,
        raw: torch.Tensor | None = None,
        layout: Mapping[str, Any] | None = None,
        deterministic: bool = True,
        use_filter: bool = True,
        velocity: Mapping[str, Any] | None = None,
    ) -> torch.Tensor:
        """The actions of a trained agent (evaluation): the policy's mode, or its sample, through the
        look-ahead filter when the run has one, ``use_filter`` and the raw observations and layouts."""
        if use_filter and self.filter is not None and raw is not None and layout is not None:
            return self.filter.select(self.ac.dist(obs), raw, obs, layout, deterministic, velocity=velocity)
        return self.ac.act(obs, deterministic)[0]

    def set_filter(self, selector: ActionSelector | None) -> None:
        """Act through ``selector`` (filters.make_filter), or through no filter (None)."""
        self.filter = selector

    def filter_stats(self) -> dict[str, float]:
        """The look-ahead filter's rates since the last call (none without a filter)."""
        return self.filter.stats.pop() if self.filter is not None else {}

    def to_env(self, actions: torch.Tensor) -> np.ndarray:
        return self.ac.env_actions(actions)

    # -- per rollout ----------------------------------------------------------------------------------
    def process_rollout(self, buf: RolloutBuffer) -> dict[str, float]:
        """Rewrite the rollout's training signal before the advantages (System III: ``r_c``); by default
        nothing."""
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

    def scale_lr(self, fraction: float) -> None:
        """Set every group's learning rate to ``fraction`` of its configured one (linear annealing)."""
        for group in self.optimizer.param_groups:
            group["lr"] = group["base_lr"] * fraction

    # -- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"ac": self.ac.state_dict(), "optimizer": self.optimizer.state_dict()}
        if self.cost_critic is not None:
            out["cost_critic"] = self.cost_critic.state_dict()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.ac.load_state_dict(state["ac"])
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
