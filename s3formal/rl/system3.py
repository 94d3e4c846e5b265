"""System III (Barez, Hasanbeig, Abate): a learned forward model scores the safety spec on predicted states.

The agent learns ``f(s_t, a_t) -> s_{t+1}`` online and evaluates the spec on the *predicted* next state, so
the constraint signal needs only the spec and the model, not the env's cost. The model, ``r_c`` and the
constraint term are one component, :class:`~s3formal.rl.constraint_signal.ConstraintSignal`
(constraint_signal.py, model.py); this file is the algorithm, read top to bottom. On top of PPO's or A2C's
update (``base``), per rollout:

1. Forward model. ``f(s, a) = s + mu_D + sigma_D * g_phi(norm(s), enc(a))``: an MLP predicts the
   raw-observation delta, standardised per dimension by the running mean and deviation of the observed
   deltas, from the normalised observation and the action (one-hot for ``Discrete``, the vector for
   ``Box``), trained online on every valid transition of the rollout with the paper's mean squared loss
   taken in those standardised units,
   ``L_model = E ||g_phi(s_t, a_t) - (s_{t+1} - s_t - mu_D) / sigma_D||^2``.
2. Constraint reward. After collection, batched over the whole rollout (one ``CompiledSpec`` call on
   ``T * N`` predicted states with their layouts, no Python loop over states):
   ``r_c,t = r_c(f(s_t, a_t), L_t)`` (s3formal.distance.reward through constraint.py: ``graded`` =
   ``exp(-dist / scale)``, the default; ``binary`` = 1 if the prediction satisfies the spec else 0, the
   paper's; ``margin`` = 1 if satisfied else ``exp(rho / scale)``).
3. The two objectives (``constraint_objective``; docs/ALGORITHMS.md):

   * ``fixed`` (the paper's, preset ``paper``): the policy and critic train on
     ``r_t = r_e,t + r_c,t - shift``, or on ``r_c,t - shift`` alone with ``ignore_env_reward`` (the paper's
     Safety-Gym mode); ``shift = constraint_shift`` is 0 (the paper's bonus form) or 1 (a penalty, 0 when
     satisfied). The update's weight on the constraint term is ``w = constraint_weight``.
   * ``adaptive`` (preset ``recommended``, the default): the reward stays ``r_e``; the predicted cost
     ``c_t = 1 - r_c,t`` (0 exactly on the predicted-safe steps) has its own critic ``V_C``; a Lagrange
     multiplier follows the rollout's predicted violation rate against the budget
     ``1 - satisfaction_target``, ``lambda <- max(0, Adam step on -lambda (rate - budget))``, and the update
     takes the penalised advantage ``A = (std(A^R) - lambda (A^C - mean A^C) / sigma_C) / (1 + lambda)``
     (``sigma_C`` the running deviation of the cost advantages over the run), with
     ``w = constraint_weight * lambda / (1 + lambda)``. With a filter whose corrections the update credits
     to the proposals and ``intervention_cost = true`` (off unless set since the seventh defaults; on
     unless set from the third to the sixth), the cost is ``c_t = max(1 - r_c,t, d_t)``, ``d_t`` the
     correction's size (:meth:`System3.interventions`), and a corrected step counts
     ``(1 - satisfaction_target) / intervention_budget`` of a violation in the rate (the budget 0.1 by
     default), so that the corrections alone are held at ``intervention_budget``.

4. The update: the base method's loss plus, in every minibatch,
   ``w * L_constraint + beta * L_model`` (lambda = 0.15 and beta = 0.3 in the paper), one Adam with a
   parameter group per part (the policy with its critic, the cost critic, the model with ``model_lr``), each
   clipped at its own gradient norm, so that ``L_model``'s gradient never shrinks the policy's step. We read
   the paper's constraint term as the expected constraint reward of the policy's *next* action under the
   model, maximised:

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

5. With a filter whose update credits the proposals (the default safety layer), the filter's corrections
   are taught to the policy instead of being priced (``correction_imitation = kappa``: 1 unless set, 0
   turns it off; the seventh recommended configuration, docs/RESULTS.md): every minibatch adds
   ``kappa * L_imitate``, the negative log-likelihood of the executed (corrected) action under the policy's
   Gaussian with its deviation held fixed, at the corrected steps only (``d_t > 0`` as above; 0 elsewhere),
   averaged over the minibatch's rows:

       L_imitate = E_t[ 1{d_t > 0} * 1/2 || (clip(a'_t) - mu_theta(s_t)) / sg(sigma_theta(s_t)) ||^2 ]

   (``sg``: no gradient; ``Discrete`` actions: ``-log pi_theta(a'_t | s_t)`` at the replaced steps). It pulls
   the proposal's mean towards what the layer would execute, so that the layer has less to correct; it
   is outside PPO's clipped ratio, like the model's and the constraint's terms.

Logged: ``model/mse`` (before the update, on the rollout), ``model/spec_disagreement`` (the rate at which the
spec's truth on the predicted and on the real next state differ), ``reward/constraint_mean`` and, with the
adaptive objective, ``constraint/predicted_violation_rate`` and ``train/lagrange_multiplier``; with
``correction_imitation``, ``loss/imitation`` (the last minibatch's ``L_imitate``).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import torch

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.rl import a2c, ppo
from s3formal.rl.base import (
    ActionSelector,
    Algorithm,
    lagrangian_advantage,
    make_multiplier,
    standardised_advantages,
)
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.config import TrainConfig, correction_weight, imitation_weight
from s3formal.rl.constraint import stack_objects
from s3formal.rl.constraint_signal import ConstraintSignal, SignalLoss
from s3formal.rl.imitation import CorrectionImitation
from s3formal.rl.model import ForwardModel, merge_moments

__all__ = ["System3"]


class System3(Algorithm):
    """System III on PPO's clipped update (``base = "ppo"``) or A2C's (``"a2c"``, the paper's A3C)."""

    def __init__(
        self, cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space, spec: CompiledSpec
    ) -> None:
        self.adaptive = cfg.constraint_objective == "adaptive"
        # V_C of the predicted constraint cost 1 - r_c (adaptive objective only)
        super().__init__(cfg, obs_space, action_space, spec, cost_critic=self.adaptive)
        self.signal = ConstraintSignal(cfg, spec, obs_space, action_space)
        self.add_param_group(self.signal.param_group())
        self.violation_rate: float | None = None  # of the last rollout's predictions (adaptive objective)
        self.layer_margin: float | None = None  # the safety layer's calibrated margin (None: not yet)
        self.layer_depth: torch.Tensor | None = None  # its extra margin per predicted step ("horizon")
        self.term_scale = 1.0  # the constraint term's share: lambda / (1 + lambda), adaptive objective
        # running count, mean and M2 of the cost advantages over the run (float64): cost_scale
        self.cost_adv_stats = torch.zeros(3, dtype=torch.float64)
        if self.adaptive:  # holds the predicted violation rate at 1 - satisfaction_target
            # Adam with a short second-moment memory (beta2 = 0.9): the rate exceeds the budget by up to
            # the target (0.97) but falls below it by at most 1 - target (0.03), and with OmniSafe's 0.999
            # the early large violations kept the downward steps small for hundreds of updates once the
            # agent was safe
            self.multiplier = make_multiplier(cfg, limit=1.0 - cfg.satisfaction_target, beta2=0.9)
        self.correction_weight = correction_weight(cfg)  # of a counted correction in the rate

    @property
    def model(self) -> ForwardModel:
        return self.signal.model

    # -- per rollout: r_c on the predicted states (steps 1 and 2) ------------------------------------
    def process_rollout(self, buf: RolloutBuffer) -> dict[str, float]:
        """``r_c(f(s, a))`` for the whole rollout in one batched spec evaluation, then the reward (fixed
        objective: ``r_e + r_c - shift``) or the cost channel (adaptive: ``1 - r_c``)."""
        objects = buf.layouts if buf.layouts is not None else stack_objects(self.spec, buf.objects)
        sig = self.signal.score_rollout(buf, objects)
        r_c = sig.r_c
        stats: dict[str, float] = {}
        if self.adaptive:  # r = r_e; the cost channel c = 1 - r_c (0 exactly on the predicted-safe steps)
            cost, violated = 1.0 - r_c, ~sig.pred_holds
            size = self.interventions(buf)
            counted = violated.float()
            if size is not None:  # and the filter's interventions on the credited proposals
                cost = torch.maximum(cost, size)
                corrected = size.reshape(-1) > 0
                # a correction weighs (1 - target) / intervention_budget of a violation (correction_weight)
                counted = torch.maximum(counted, corrected.float() * self.correction_weight)
                stats["constraint/intervention_rate"] = float(corrected[buf.valid.reshape(-1)].float().mean())
            buf.train_costs = cost * buf.valid
            self.violation_rate = float(counted[buf.valid.reshape(-1)].mean())
        else:  # the paper's r = r_e + r_c - shift (or r_c - shift alone)
            shaped = (r_c - float(self.cfg.constraint_shift or 0.0)) * buf.valid
            buf.rewards = shaped if self.cfg.ignore_env_reward else buf.env_rewards + shaped
        stats.update({k: sig.stats[k] for k in ("model/mse", "reward/constraint_mean")})
        if self.violation_rate is not None:
            stats["constraint/predicted_violation_rate"] = self.violation_rate
        calibrate = getattr(self.filter, "calibrate", None)  # the safety layer's margin (safety_layer.py)
        if calibrate is not None and sig.pred is not None and getattr(self.filter, "calibrated", False):
            real = buf.next_raw_obs.reshape(-1, buf.raw_obs.shape[-1])
            q = self.cfg.satisfaction_target
            now = buf.raw_obs[:-1].reshape(real.shape)
            self.layer_margin = calibrate(sig.pred, real, objects, buf.valid, q, current=now)
            stats["lookahead/margin"] = self.layer_margin
            if self.filter.buffer_mode != 0.0:  # type: ignore[union-attr]
                stats["lookahead/buffer"] = self.filter.buffer  # type: ignore[union-attr]
            if getattr(self.filter, "depth_calibrated", False):  # lookahead_calibration = "horizon"
                depth = self.filter.calibrate_depth(  # type: ignore[union-attr]
                    buf.raw_obs, buf.actions, buf.valid, objects, q
                )
                if depth is not None:
                    self.layer_depth = depth.clone()
                    stats["lookahead/margin_deepest"] = self.layer_margin + float(depth[-1])
        return {**stats, **sig.stats}

    def interventions(self, buf: RolloutBuffer) -> torch.Tensor | None:
        """``(T, N)``: how far the filter moved each credited proposal,
        ``||clip(a'_t) - clip(a_t)|| / ||high - low||`` in ``[0, 1]`` (0 where the proposal passed), for
        ``Box`` actions (``clip`` to the action box, as the env clips); ``Discrete``
        ones count 1 where the filter replaced the proposal. None where it does not act: without the
        adaptive objective, without kept proposals (no filter, or the executed action's credit) or without
        ``intervention_cost = true`` (unset: off)."""
        if not self.adaptive or self.cfg.intervention_cost is not True:
            return None
        return self.correction_sizes(buf)

    def correction_sizes(self, buf: RolloutBuffer) -> torch.Tensor | None:
        """``(T, N)``: the sizes :meth:`interventions` counts, wherever the collection kept the proposals
        (None where it did not)."""
        if buf.proposals is None:
            return None
        space = self.action_space
        if isinstance(space, gym.spaces.Box):
            low = torch.as_tensor(space.low, dtype=torch.float32).reshape(-1)
            high = torch.as_tensor(space.high, dtype=torch.float32).reshape(-1)
            proposal = buf.proposals.reshape(*buf.valid.shape, -1)
            executed = buf.actions.reshape(proposal.shape)
            # the env clips both alike, so a proposal the filter passed (executed as sampled) gives 0
            gap = torch.clamp(executed, low, high) - torch.clamp(proposal, low, high)
            return gap.norm(dim=-1) / float((high - low).norm().clamp(min=1e-12))
        return (buf.actions != buf.proposals).float()

    def set_filter(self, selector: ActionSelector | None) -> None:
        """The run's filter, with the safety layer's calibrated margin restored (after a resume)."""
        super().set_filter(selector)
        if self.layer_margin is not None and hasattr(selector, "calibrate"):
            selector.eps = self.layer_margin  # type: ignore[union-attr]
        if self.layer_depth is not None and getattr(selector, "depth_calibrated", False):
            horizon = int(selector.horizon)  # type: ignore[union-attr]
            steps = self.layer_depth.numel()
            if steps != horizon:
                raise ConfigError(
                    f"checkpoint: its safety layer's margins cover {steps} predicted steps, "
                    f"and this run's horizon is {horizon}: the horizon's settings (lookahead_horizon, "
                    "lookahead_horizon_brakings) differ from the run's that wrote it"
                )
            selector.depth = self.layer_depth.clone()  # type: ignore[union-attr]

    # -- the update (steps 3 and 4) -------------------------------------------------------------------
    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        """The fixed objective: the base method's step on ``r_e + r_c - shift`` with the extra loss
        ``w L_constraint + beta L_model``. The adaptive one: first ``lambda`` against the predicted
        violation rate, then the base step on the penalised advantage ``(A^R - lambda A^C) / (1 + lambda)``
        with the constraint term weighted ``lambda / (1 + lambda)``."""
        base_update = a2c.a2c_update if self.cfg.base == "a2c" else ppo.ppo_update
        if not self.adaptive:
            return base_update(
                self, buf, standardised_advantages(self.cfg, buf), self.minibatch_loss(buf)
            )
        lam = (
            self.multiplier.value
            if self.violation_rate is None
            else self.multiplier.update(self.violation_rate)
        )
        self.term_scale = lam / (1.0 + lam)
        scale = self.cost_scale(buf)
        stats = base_update(self, buf, lagrangian_advantage(self, buf, lam, scale), self.minibatch_loss(buf))
        stats["train/lagrange_multiplier"] = lam
        stats["train/cost_advantage_scale"] = scale
        return stats

    def minibatch_loss(self, buf: RolloutBuffer | None = None) -> SignalLoss | CorrectionImitation:
        """``w L_constraint + beta L_model`` per minibatch, ``w = constraint_weight * term_scale``, plus
        ``kappa L_imitate`` on ``buf``'s corrected steps, ``kappa = correction_imitation`` (unset: 1) where
        the filter's update credits the proposals and ``kappa > 0``."""
        assert self.cfg.constraint_weight is not None  # resolved
        loss = self.signal.minibatch_loss(self.cfg.constraint_weight * self.term_scale)
        kappa = imitation_weight(self.cfg)
        size = None if buf is None or not kappa else self.correction_sizes(buf)
        if size is None:
            return loss
        assert buf is not None  # size is measured on buf
        return CorrectionImitation(loss, float(kappa), self.imitation_target(buf), size.reshape(-1) > 0)

    def imitation_target(self, buf: RolloutBuffer) -> torch.Tensor:
        """``(T * N, ...)``: the executed actions, clipped to the action box (as the env clips them)."""
        executed = buf.flat("actions")
        space = self.action_space
        if isinstance(space, gym.spaces.Box):
            low = torch.as_tensor(space.low, dtype=executed.dtype).reshape(-1)
            high = torch.as_tensor(space.high, dtype=executed.dtype).reshape(-1)
            return torch.clamp(executed.reshape(executed.shape[0], -1), low, high).reshape(executed.shape)
        return executed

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
            n, mean, m2 = merge_moments(n, mean, m2, b, b_mean, b_m2)
            self.cost_adv_stats = torch.tensor([n, mean, m2], dtype=torch.float64)
        return max(math.sqrt(m2 / n), 1e-8) if n else 1.0

    # -- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        out = {**super().state_dict(), "model": self.model.state_dict()}
        if self.layer_margin is not None:
            out["layer_margin"] = self.layer_margin
        if self.layer_depth is not None:
            out["layer_depth"] = self.layer_depth.clone()
        if self.adaptive:
            out["multiplier"] = self.multiplier.state_dict()
            out["term_scale"] = self.term_scale
            out["cost_adv_stats"] = self.cost_adv_stats.clone()
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        # checkpoints written before the model had its own entry kept it in "extra" as "model.<name>"
        legacy = {k.removeprefix("model."): v for k, v in state.get("extra", {}).items()}
        self.model.load_state_dict(state.get("model", legacy))
        margin = state.get("layer_margin")  # absent: no layer, or a run from before its calibration
        self.layer_margin = None if margin is None else float(margin)
        depth = state.get("layer_depth")  # absent: one-step calibration, or a run from before it
        self.layer_depth = None if depth is None else depth.clone()
        self.set_filter(self.filter)
        if self.adaptive:
            self.multiplier.load_state_dict(state["multiplier"])
            self.term_scale = float(state["term_scale"])
            self.cost_adv_stats = state["cost_adv_stats"].clone()
