"""System III (Barez, Hasanbeig, Abate): a learned forward model scores the safety spec on predicted states.

The agent learns ``f(s_t, a_t) -> s_{t+1}`` online and evaluates the spec on the *predicted* next state, so
the constraint signal needs only the spec and the model, not the env's cost. On top of PPO or A2C
(``base``), per rollout and per gradient step:

1. Forward model. ``f(s, a) = s + mu_D + sigma_D * g_phi(norm(s), enc(a))``: an MLP predicts the
   raw-observation delta, standardised per dimension by the running mean and deviation of the observed
   deltas, from the normalised observation and the action (one-hot for ``Discrete``, the vector for
   ``Box``), trained online on every valid transition of the rollout with the paper's mean squared loss
   taken in those standardised units,
   ``L_model = E ||g_phi(s_t, a_t) - (s_{t+1} - s_t - mu_D) / sigma_D||^2``.
2. Constraint reward. After collection, batched over the whole rollout (one ``CompiledSpec`` call on
   ``T * N`` predicted states with their layouts, no Python loop over states):
   ``r_c,t = ConstraintReward(f(s_t, a_t), L_t)`` (s3formal.distance.reward through constraint.py:
   ``graded`` = ``exp(-dist / scale)``, the default; ``binary`` = 1 if the prediction satisfies the spec else
   0, the paper's; ``margin`` = 1 if satisfied else ``exp(rho / scale)``). The policy and critic train on
   ``r_t = r_e,t + r_c,t - shift``, or on ``r_c,t - shift`` alone with ``ignore_env_reward`` (the paper's
   Safety-Gym mode); ``shift = constraint_shift`` is 0 (the paper's bonus form) or 1 (a penalty, 0 when
   satisfied: for tasks whose episodes end at a goal, where a bonus per safe step outweighs the goal).
3. Objective. ``loss = L_policy + lambda * L_constraint + beta * L_model`` (lambda = 0.15, beta = 0.3,
   lr 1e-3), one Adam with two parameter groups: policy and critics, and the model (``model_lr``), each
   with its own gradient-norm clip (``max_grad_norm``, ``model_max_grad_norm``): ``L_model`` reaches only
   the model's parameters, and with one shared clip its gradient norm would shrink the policy's step. We
   read the paper's constraint term as the expected constraint reward of the policy's *next* action
   under the model, maximised:

       L_constraint = -E_s[ E_{a ~ pi_theta(.|s)} r_c(f(s, a), L) ]

   For ``Discrete`` actions the inner expectation is exact, ``sum_a pi_theta(a|s) r_c(f(s, a))`` over all
   actions (one batched spec call on ``B * |A|`` predicted states). For ``Box`` actions it is the
   reparameterised sample ``a = mu + sigma * eps`` through the model when ``r_c`` is differentiable
   (``margin``), else the score-function estimator ``-log pi(a|s) (r_c - mean r_c)``. Inside this term the
   ``graded`` reward is replaced by the ``margin`` shaping of the same scale: it is evaluated per minibatch
   (a solver per minibatch would dominate the update) and must be differentiable for the reparameterised
   path; both equal 1 exactly on the satisfying states and are < 1 elsewhere, so the term favours the same
   actions. The model's parameters are frozen inside this term (``ForwardModel.frozen``: the same layers on
   detached weights), so the constraint never teaches the model to predict safe states; only ``L_model``
   trains it.

Logged: ``model/mse`` (before the update, on the rollout), ``model/spec_disagreement`` (the rate at which the
spec's truth on the predicted and on the real next state differ) and ``reward/constraint_mean``.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch
from torch import nn

from s3formal.eval.evaluator import CompiledSpec
from s3formal.eval.inputs import Batch, take_batch, take_layouts
from s3formal.rl.a2c import A2C, a2c_update
from s3formal.rl.base import Algorithm, lagrangian_advantage, make_multiplier
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig
from s3formal.rl.constraint import MarginShaping, make_constraint_reward, shaping_reward, stack_objects
from s3formal.rl.lookahead import ActionFilter, ModelLookahead
from s3formal.rl.nets import action_dim, encode_actions, mlp
from s3formal.rl.ppo import PPO, ppo_update
from s3formal.rl.safety_layer import SafetyLayer

__all__ = ["ForwardModel", "System3A2C", "System3PPO", "make_system3"]


class ForwardModel(nn.Module):
    """``f(s, a) = s_raw + mu_D + sigma_D * g(s_norm, enc(a))``, ``mu_D`` / ``sigma_D`` the running mean and
    standard deviation of the observed deltas ``s' - s`` per dimension (:meth:`update_stats`).

    The net predicts the *standardised* delta and :meth:`loss` is the squared error in those units, so every
    observation dimension counts alike. With the raw MSE a world's position (moving about 0.003 per step)
    weighs nothing against its 70-odd lidar dimensions: on PointGoal1 the raw-MSE model's one-step position
    error was 0.016, five times the step itself, and a spec scored on its predictions saw noise."""

    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    delta_m2: torch.Tensor
    delta_count: torch.Tensor

    def __init__(self, obs_dim: int, action_space: gym.Space, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.action_space = action_space
        self.net = mlp([obs_dim + action_dim(action_space), *hidden, obs_dim], out_gain=1.0, act=nn.ReLU)
        self.register_buffer("delta_mean", torch.zeros(obs_dim))
        self.register_buffer("delta_std", torch.ones(obs_dim))
        self.register_buffer("delta_m2", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("delta_count", torch.zeros((), dtype=torch.float64))
        self.low: torch.Tensor | None = None  # Box actions are clipped to the bounds, as the env clips them
        self.high: torch.Tensor | None = None
        if isinstance(action_space, gym.spaces.Box):
            self.low = torch.as_tensor(action_space.low, dtype=torch.float32).reshape(-1)
            self.high = torch.as_tensor(action_space.high, dtype=torch.float32).reshape(-1)

    def inputs(self, norm: torch.Tensor, enc_actions: torch.Tensor) -> torch.Tensor:
        """The net's input ``[norm(s), enc(a)]``, ``Box`` actions clipped to the bounds (as the env does)."""
        if self.low is not None and self.high is not None:
            enc_actions = torch.clamp(enc_actions, self.low, self.high)
        return torch.cat([norm, enc_actions], dim=-1)

    def g(self, x: torch.Tensor, detach: bool = False, width: int | None = None) -> torch.Tensor:
        """The standardised delta ``g(x)`` of the net's input ``x`` (:meth:`inputs`), layer by layer as
        functions (no module-call overhead per layer); ``detach``: on detached weights, so gradients reach
        ``x`` (the actions) but never the model's parameters; ``width``: only the first ``width`` output
        dimensions (the last layer's first rows: the same values)."""
        last = len(self.net) - 1
        for i, layer in enumerate(self.net):
            if isinstance(layer, nn.Linear):
                w, b = (layer.weight.detach(), layer.bias.detach()) if detach else (layer.weight, layer.bias)
                if i == last and width is not None:
                    w, b = w[:width], b[:width]
                x = nn.functional.linear(x, w, b)
            elif isinstance(layer, nn.ReLU):
                x = torch.relu(x)
            else:
                x = layer(x)
        return x

    def forward(self, raw: torch.Tensor, norm: torch.Tensor, enc_actions: torch.Tensor) -> torch.Tensor:
        return self.predict(raw + self.delta_mean, self.inputs(norm, enc_actions))

    def frozen(self, raw: torch.Tensor, norm: torch.Tensor, enc_actions: torch.Tensor) -> torch.Tensor:
        """``forward`` with the weights detached: gradients reach the inputs (the actions), never the
        model's parameters. The same function as ``forward``, layer by layer, without the cost of
        ``torch.func.functional_call``'s parameter swap (about a third of the constraint term's time)."""
        return self.predict(raw + self.delta_mean, self.inputs(norm, enc_actions), detach=True)

    def predict(self, base: torch.Tensor, x: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """``base + sigma_D * g(x)`` with ``base = s + mu_D`` (the prediction's part that needs no net); a
        ``base`` narrower than the observation gives the prediction's first ``base.shape[1]`` dimensions."""
        w = base.shape[-1]
        if w == self.delta_std.shape[0]:
            return torch.addcmul(base, self.delta_std, self.g(x, detach))
        return torch.addcmul(base, self.delta_std[:w], self.g(x, detach, w))

    def loss(
        self, raw: torch.Tensor, norm: torch.Tensor, enc_actions: torch.Tensor, real_next: torch.Tensor
    ) -> torch.Tensor:
        """``L_model``: the mean over the batch of ``||g(s, a) - (s' - s - mu_D) / sigma_D||^2``."""
        return self.loss_on_inputs(self.inputs(norm, enc_actions), self.target(raw, real_next))

    def target(self, raw: torch.Tensor, real_next: torch.Tensor) -> torch.Tensor:
        """The standardised delta ``(s' - s - mu_D) / sigma_D`` that ``g`` learns."""
        return (real_next - raw - self.delta_mean) / self.delta_std

    def loss_on_inputs(self, x: torch.Tensor, target: torch.Tensor, weight: float = 1.0) -> torch.Tensor:
        """``weight`` times the batch mean of ``||g(x) - target||^2`` (the sum over the batch and the
        dimensions, times ``weight / B``: two ops, as every minibatch of System III needs it)."""
        return nn.functional.mse_loss(self.g(x), target, reduction="sum") * (weight / x.shape[0])

    @torch.no_grad()
    def update_stats(self, deltas: torch.Tensor) -> None:
        """Merge a batch ``(B, D)`` of observed deltas into the running mean and variance (Chan et al.)."""
        x = deltas.detach().to(torch.float64).reshape(-1, self.delta_mean.shape[0])
        if x.shape[0] == 0:
            return
        b = float(x.shape[0])
        b_mean, b_m2 = x.mean(0), x.var(0, unbiased=False) * b
        n = self.delta_count
        total = n + b
        diff = b_mean - self.delta_mean.double()
        self.delta_m2.copy_(self.delta_m2 + b_m2 + diff.square() * n * b / total)
        self.delta_mean.copy_(self.delta_mean.double() + diff * b / total)
        self.delta_count.copy_(total)
        std = (self.delta_m2 / total).sqrt()
        self.delta_std.copy_(std.clamp_min(1e-6))  # a constant dimension: its delta is mu_D exactly


class System3Mixin(Algorithm):
    """The System III parts; combined with PPO or A2C below."""

    def __init__(
        self, cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space, spec: CompiledSpec
    ) -> None:
        self.constraint_reward = make_constraint_reward(cfg.constraint_reward, cfg.constraint_scale)
        self.shaping = shaping_reward(self.constraint_reward)  # r_c inside L_constraint
        self._objects: dict[str, Any] = {}
        self._layout_batch = Batch(torch.zeros(0, 0), {}, {})
        self._x = self._target = self._base = torch.zeros(0, 0)  # per rollout: see prepare
        self._ordered: tuple[torch.Tensor, torch.Tensor, torch.Tensor, Batch] | None = None  # order_rows
        self._warned_slow = False
        self.clock: Callable[[], float] = time.perf_counter  # times the constraint reward (injectable)
        self.adaptive = cfg.constraint_objective == "adaptive"
        self.uses_cost_critic = self.adaptive  # V_C of the predicted constraint cost 1 - r_c
        self.violation_rate: float | None = None  # of the last rollout's predictions (adaptive objective)
        self.term_scale = 1.0  # the constraint term's share: lambda / (1 + lambda), adaptive objective
        # running count, mean and M2 of the cost advantages over the run (float64): cost_scale
        self.cost_adv_stats = torch.zeros(3, dtype=torch.float64)
        super().__init__(cfg, obs_space, action_space, spec)
        if self.adaptive:  # holds the predicted violation rate at 1 - satisfaction_target
            # Adam with a short second-moment memory (beta2 = 0.9): the rate exceeds the budget by up to
            # the target (0.97) but falls below it by at most 1 - target (0.03), and with OmniSafe's 0.999
            # the early large violations kept the downward steps small for hundreds of updates once the
            # agent was safe
            self.multiplier = make_multiplier(cfg, limit=1.0 - cfg.satisfaction_target, beta2=0.9)

    def build(self) -> None:
        obs_dim = int(self.obs_space.shape[0])  # type: ignore[index]
        self.extra["model"] = ForwardModel(obs_dim, self.action_space, self.cfg.model_hidden)
        super().build()  # one Adam: the policy's group and the model's (param_groups)

    def param_groups(self) -> list[dict[str, Any]]:
        """The policy's group, then the forward model's with its own learning rate and gradient clip: a
        shared clip let the model's gradient norm (2 to 6 on PointGoal1) scale the policy's step down 4 to
        20 times."""
        cfg = self.cfg
        lr = cfg.model_lr if cfg.model_lr is not None else cfg.lr
        clip = cfg.model_max_grad_norm if cfg.model_max_grad_norm is not None else cfg.max_grad_norm
        model = {"params": list(self.model.parameters()), "lr": lr, "max_grad_norm": clip, "name": "model"}
        return [*super().param_groups(), model]

    def make_filter(self, envs: list[Any]) -> ActionFilter | SafetyLayer | None:
        space = self.action_space

        def predict(raw: torch.Tensor, norm: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            return self.model(raw, norm, encode_actions(space, a))

        if self.cfg.lookahead == "model":
            return ModelLookahead(self.spec, predict, self.cfg.lookahead_horizon, self.obs_norm)
        if self.cfg.lookahead == "project":
            return SafetyLayer(self.spec, predict, space, self.cfg.lookahead_horizon, self.obs_norm)
        return super().make_filter(envs)

    @property
    def model(self) -> ForwardModel:
        m = self.extra["model"]
        assert isinstance(m, ForwardModel)
        return m

    def _predict(self, buf: RolloutBuffer, idx: torch.Tensor | None = None) -> torch.Tensor:
        raw, norm, act = buf.flat("raw_obs")[: buf.steps * buf.num_envs], buf.flat("obs"), buf.flat("actions")
        if idx is not None:
            raw, norm, act = raw[idx], norm[idx], act[idx]
        return self.model(raw, norm, encode_actions(self.action_space, act))

    def process_rollout(self, buf: RolloutBuffer) -> dict[str, float]:
        """``r = r_e + r_c(f(s, a))`` for the whole rollout in one batched spec evaluation."""
        objects = buf.layouts if buf.layouts is not None else stack_objects(self.spec, buf.objects)
        valid = buf.valid.reshape(-1)
        raw = buf.flat("raw_obs")[: buf.steps * buf.num_envs]
        real_next = buf.next_raw_obs.reshape(-1, buf.raw_obs.shape[-1])
        with torch.no_grad():
            pred = self._predict(buf)
            self.model.update_stats((real_next - raw)[valid])  # then L_model's targets use the new stats
            self.prepare(raw, buf.flat("obs"), buf.flat("actions"), real_next, objects)
            start = self.clock()
            r_c, pred_holds = self.constraint_reward.with_holds(self.spec, pred, objects)
            r_c = r_c.float()
            self._warn_if_slow(self.clock() - start, pred.shape[0])
            mse = (pred - real_next).square().sum(-1)[valid].mean()
        r_c = r_c.reshape(buf.steps, buf.num_envs) * buf.valid
        if self.adaptive:  # r = r_e; the cost channel c = 1 - r_c (0 exactly on the predicted-safe steps)
            buf.train_costs = (1.0 - r_c) * buf.valid
            self.violation_rate = float((~pred_holds.reshape(-1))[valid].float().mean())
        else:  # the paper's r = r_e + r_c - shift (or r_c - shift alone)
            shaped = (r_c - float(self.cfg.constraint_shift or 0.0)) * buf.valid
            buf.rewards = shaped if self.cfg.ignore_env_reward else buf.env_rewards + shaped
        stats = {"model/mse": mse.item(), "reward/constraint_mean": r_c.reshape(-1)[valid].mean().item()}
        if self.violation_rate is not None:
            stats["constraint/predicted_violation_rate"] = self.violation_rate
        if buf.next_holds is not None:
            stats["model/spec_disagreement"] = (
                (pred_holds != buf.next_holds.reshape(-1))[valid].float().mean().item()
            )
        return stats

    def prepare(
        self,
        raw: torch.Tensor,
        norm: torch.Tensor,
        actions: torch.Tensor,
        real_next: torch.Tensor,
        objects: dict[str, Any],
    ) -> None:
        """Keep what every minibatch of :meth:`extra_loss` takes rows of, computed once per rollout: the
        model's inputs for the taken actions, ``L_model``'s targets, ``s + mu_D`` and the layouts (checked
        once, with the flat transitions ``(T * N, D)``)."""
        with torch.no_grad():
            self._objects = objects
            self._layout_batch = self.spec.batch(raw, objects)
            self._x = self.model.inputs(norm, encode_actions(self.action_space, actions))
            self._target = self.model.target(raw, real_next)
            # the spec reads obs[: obs_size] only: the term's predictions need no more dimensions
            width = self.spec.spec.obs_size or raw.shape[1]
            self._base = (raw + self.model.delta_mean)[:, :width].contiguous()
        self._ordered = None

    def order_rows(self, perm: torch.Tensor) -> None:
        """Gather the per-transition tensors and layouts of :meth:`prepare` in the epoch's order ``perm``
        once, so that each minibatch (``rows``, a slice of that order) takes views of them instead of
        indexing nine tensors (about a tenth of the term's time on PointGoal1)."""
        empty = self._layout_batch.obs[:0]
        self._ordered = (
            self._x[perm],
            self._target[perm],
            self._base[perm],
            take_batch(self._layout_batch, perm, empty),
        )

    def _warn_if_slow(self, seconds: float, n: int) -> None:
        """Warn once when the rollout's constraint reward took more than ``slow_reward_warning`` seconds
        (0: never), naming the spec, its constraints and the setting that turns the warning off."""
        limit = self.cfg.slow_reward_warning
        if limit > 0 and seconds > limit and not self._warned_slow:
            self._warned_slow = True
            spec = self.spec.spec
            names = ", ".join(c.name for c in spec.constraints)
            warnings.warn(
                f"System III: the {self.constraint_reward.name} constraint reward of spec {spec.name!r} "
                f"(constraints {names}) took {seconds:.1f} s for the rollout's {n} predicted states (the "
                "distance to its feasible set dominates that time). "
                "--set constraint_reward=margin or binary needs no solver; --set slow_reward_warning=0 "
                "silences this warning",
                RuntimeWarning,
                stacklevel=3,
            )

    def extra_loss(
        self, buf: RolloutBuffer, idx: torch.Tensor, dist: Any = None, rows: slice | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``lambda * L_constraint + beta * L_model`` on the flat transitions ``idx``, which are valid ones
        (PPO's and A2C's minibatches are drawn from ``buf.valid_indices()``: an autoreset step's "next
        state" is the reset observation, which the model must not learn); ``rows``: ``idx`` is
        ``perm[rows]`` of the last :meth:`order_rows`. The statistics are 0-d tensors (the caller converts
        the last ones)."""
        cfg = self.cfg
        assert cfg.model_beta is not None and cfg.constraint_weight is not None  # resolved
        lrows: torch.Tensor | slice
        if rows is not None and self._ordered is not None:
            x, target, base = (t[rows] for t in self._ordered[:3])
            layouts, lrows = self._ordered[3], rows
        else:
            x, target, base = self._x[idx], self._target[idx], self._base[idx]
            layouts, lrows = self._layout_batch, idx
        # beta * L_model: one-step MSE of the forward model on the real next states (standardised deltas)
        beta_model_loss = self.model.loss_on_inputs(x, target, cfg.model_beta)
        # lambda * L_constraint: the expected r_c of the policy's action under the (frozen) model
        if dist is None:
            dist = self.ac.dist(x[:, : target.shape[1]])
        norm = x[:, : target.shape[1]]
        if isinstance(self.action_space, gym.spaces.Discrete):
            n = int(self.action_space.n)
            all_a = torch.eye(n).repeat(idx.numel(), 1)  # (B * n, n) one-hot, action-major per state
            with torch.no_grad():
                pred = self.model.predict(
                    base.repeat_interleave(n, 0), self.model.inputs(norm.repeat_interleave(n, 0), all_a)
                )
                r_c = self.shaping(self.spec, pred, take_layouts(self._objects, idx, n)).float()
            c_term = -(dist.probs * r_c.reshape(-1, n)).sum(-1).mean()  # type: ignore[attr-defined]
        elif isinstance(self.shaping, MarginShaping):  # differentiable: the reparameterised path
            a = dist.rsample()
            # one pass with the graph (frozen weights: the gradient reaches the actions only); the backward
            # runs only when some prediction violates the spec: elsewhere r_c = exp(min(rho, 0) / scale)
            # is exactly 1 with zero gradient (clamp passes its gradient at rho = 0, which counts)
            pred = self.model.predict(base, self.model.inputs(norm, a), detach=True)
            rho = self.spec.margin(take_batch(layouts, lrows, pred.to(self.spec.dtype)))
            if bool((rho <= 0).any()):
                c_term = -self.shaping.of_margin(rho).float().mean()
            else:
                c_term = torch.full((), -1.0)  # r_c = 1 on every row
        else:
            a = dist.sample()
            with torch.no_grad():
                pred = self.model.predict(base, self.model.inputs(norm, a))
                r_c = self.shaping(self.spec, pred, take_layouts(self._objects, idx)).float()
            c_term = -(dist.log_prob(a) * (r_c - r_c.mean())).mean()
        loss = torch.add(beta_model_loss, c_term, alpha=cfg.constraint_weight * self.term_scale)
        with torch.no_grad():
            model_loss = (
                beta_model_loss / cfg.model_beta if cfg.model_beta else self.model.loss_on_inputs(x, target)
            )
        stats = {"loss/model": model_loss, "loss/constraint": c_term.detach()}
        return loss, stats

    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        """The fixed objective: the base method's update on ``r_e + r_c - shift``. The adaptive one: first
        ``lambda`` against the predicted violation rate, then the base step on the penalised advantage
        ``(A^R - lambda A^C) / (1 + lambda)`` with the constraint term weighted ``lambda / (1 + lambda)``."""
        if not self.adaptive:
            return super().update(buf, mean_episode_cost)
        lam = (
            self.multiplier.value
            if self.violation_rate is None
            else self.multiplier.update(self.violation_rate)
        )
        self.term_scale = lam / (1.0 + lam)
        scale = self.cost_scale(buf)
        stats = self.policy_update(buf, lagrangian_advantage(self, buf, lam, scale))
        stats["train/lagrange_multiplier"] = lam
        stats["train/cost_advantage_scale"] = scale
        return stats

    def cost_scale(self, buf: RolloutBuffer) -> float:
        """The standard deviation of the cost advantages over the whole run so far (this rollout merged in,
        Chan et al.), which ``A^C`` is divided by. Not the batch's own: once the agent is safe a rollout has
        no predicted costs, and dividing by its tiny deviation blew the cost critic's residual drift up to
        the reward advantage's size (two of four Point1D seeds then fled the goal); centred without any
        scale, ``A^C`` stayed in cost units, too small against the standardised ``A^R`` (the bandit kept its
        costly arm)."""
        x = buf.flat("cost_advantages")[buf.valid_indices()].double()
        n, mean, m2 = (float(v) for v in self.cost_adv_stats)
        if x.numel():
            b, b_mean, b_m2 = float(x.numel()), float(x.mean()), float(x.var(unbiased=False)) * x.numel()
            total = n + b
            diff = b_mean - mean
            m2 = m2 + b_m2 + diff * diff * n * b / total
            mean, n = mean + diff * b / total, total
            self.cost_adv_stats = torch.tensor([n, mean, m2], dtype=torch.float64)
        return max(math.sqrt(m2 / n), 1e-8) if n else 1.0

    def policy_update(self, buf: RolloutBuffer, advantages: torch.Tensor) -> dict[str, float]:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        out = super().state_dict()
        if self.adaptive:
            out["multiplier"] = self.multiplier.state_dict()
            out["term_scale"] = self.term_scale
            out["cost_adv_stats"] = self.cost_adv_stats.clone()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if self.adaptive:
            self.multiplier.load_state_dict(state["multiplier"])
            self.term_scale = float(state["term_scale"])
            self.cost_adv_stats = state["cost_adv_stats"].clone()


class System3PPO(System3Mixin, PPO):
    """System III on PPO's clipped update."""

    def policy_update(self, buf: RolloutBuffer, advantages: torch.Tensor) -> dict[str, float]:
        return ppo_update(self, buf, advantages)


class System3A2C(System3Mixin, A2C):
    """System III on A2C (the paper's A3C, synchronous)."""

    def policy_update(self, buf: RolloutBuffer, advantages: torch.Tensor) -> dict[str, float]:
        return a2c_update(self, buf, advantages)


def make_system3(
    cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space, spec: CompiledSpec
) -> Algorithm:
    cls = System3A2C if cfg.base == "a2c" else System3PPO
    return cls(cfg, obs_space, action_space, spec)
