"""PPO with the clipped surrogate (Schulman et al. 2017), CleanRL style.

Per update, on the rollout's valid transitions (the autoreset steps are masked out):

    ratio_t  = pi_theta(a_t | s_t) / pi_old(a_t | s_t)
    L^CLIP   = -E[ min(ratio_t * A_t, clip(ratio_t, 1 - eps, 1 + eps) * A_t) ]              (eps = clip_coef)
    L^V      = 1/2 E[ max((V(s_t) - R_t)^2, (V_old + clip(V - V_old, -eps, eps) - R_t)^2) ]   (clip_vloss)
    loss     = L^CLIP + vf_coef * L^V - ent_coef * H[pi(.|s_t)]  (+ vf_coef * L^{V_C} with a cost critic)
                      (+ an optional extra term per minibatch: System III's w * L_c + beta * L_model)

``update_epochs`` passes over the batch in ``num_minibatches`` shuffled minibatches, Adam (lr 3e-4,
eps 1e-5), gradient-norm clipping at ``max_grad_norm`` per parameter group (System III's forward model is
its own group, so its loss never changes the size of the policy's step), optional early stop at
``target_kl`` on the estimator ``E[(ratio - 1) - log ratio]``. Advantages are standardised over the
whole batch (``norm_adv``).
:func:`ppo_update` is shared with PPO-Lag (``ppo_lag.py``), which passes the penalised advantage.
"""

from __future__ import annotations

import math

import torch

from s3formal.rl.base import Algorithm, ExtraLoss, standardised_advantages
from s3formal.rl.buffer import RolloutBuffer

__all__ = ["PPO", "ppo_update"]


def _value_loss(
    new: torch.Tensor, old: torch.Tensor, target: torch.Tensor, clip: float | None
) -> torch.Tensor:
    unclipped = (new - target).square()
    if clip is None:
        return 0.5 * unclipped.mean()
    clipped = (old + torch.clamp(new - old, -clip, clip) - target).square()
    return 0.5 * torch.max(unclipped, clipped).mean()


def ppo_update(
    algo: Algorithm, buf: RolloutBuffer, advantages: torch.Tensor, extra: ExtraLoss | None = None
) -> dict[str, float]:
    """The clipped-surrogate update on the flat ``advantages`` (``(T * N,)``, already standardised);
    ``extra``: a further loss term added to every minibatch's loss (System III's, constraint_signal.py)."""
    cfg = algo.cfg
    obs, actions, old_logp = buf.flat("obs"), buf.policy_actions(), buf.flat("logprobs")
    old_v, ret = buf.flat("values"), buf.flat("returns")
    old_cv, cret = buf.flat("cost_values"), buf.flat("cost_returns")
    valid = buf.valid_indices()
    mb_size = max(1, math.ceil(valid.numel() / cfg.num_minibatches))
    vclip = cfg.clip_coef if cfg.clip_vloss else None
    stats: dict[str, float] = {}
    extra_stats: dict[str, torch.Tensor] = {}
    clipfracs: list[float] = []
    for _epoch in range(cfg.update_epochs):
        perm = valid[torch.randperm(valid.numel())]
        if extra is not None:
            extra.order(perm)
        for start in range(0, perm.numel(), mb_size):
            rows = slice(start, start + mb_size)
            mb = perm[rows]
            dist = algo.ac.dist(obs[mb])
            new_logp = dist.log_prob(actions[mb])
            logratio = new_logp - old_logp[mb]
            ratio = logratio.exp()
            with torch.no_grad():
                approx_kl = ((ratio - 1) - logratio).mean()
                clipfracs.append(((ratio - 1.0).abs() > cfg.clip_coef).float().mean().item())
            adv = advantages[mb]
            # L^CLIP: the pessimistic (max of the two negated) surrogate
            pg_loss = torch.max(
                -adv * ratio, -adv * torch.clamp(ratio, 1 - cfg.clip_coef, 1 + cfg.clip_coef)
            ).mean()
            v_loss = _value_loss(algo.ac.value(obs[mb]), old_v[mb], ret[mb], vclip)
            entropy = dist.entropy().mean()
            loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy
            if algo.cost_critic is not None:
                cv_loss = _value_loss(algo.cost_critic(obs[mb]), old_cv[mb], cret[mb], vclip)
                loss = loss + cfg.vf_coef * cv_loss
                stats["loss/cost_value"] = cv_loss.item()
            if extra is not None:
                extra_loss, extra_stats = extra(mb, dist, rows)
                loss = loss + extra_loss
            algo.optimizer.zero_grad()
            loss.backward()
            algo.clip_gradients()  # per parameter group: the model's loss never shrinks the policy's step
            algo.optimizer.step()
        if cfg.target_kl is not None and approx_kl.item() > cfg.target_kl:
            break
    stats.update({k: float(v) for k, v in extra_stats.items()})  # the last minibatch's
    stats.update(
        {
            "loss/policy": pg_loss.item(),
            "loss/value": v_loss.item(),
            "loss/entropy": entropy.item(),
            "train/approx_kl": approx_kl.item(),
            "train/clipfrac": float(sum(clipfracs) / max(1, len(clipfracs))),
        }
    )
    return stats


class PPO(Algorithm):
    """Unconstrained PPO on the (possibly System III-shaped) reward."""

    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        return ppo_update(self, buf, standardised_advantages(self.cfg, buf))
