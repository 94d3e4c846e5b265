"""A2C with GAE: the synchronous form of A3C (Mnih et al. 2016), the base learner of the System III paper.

One gradient step per rollout of ``num_steps`` (default 5) steps in ``N`` envs, on all valid transitions:

    L = -E[ log pi_theta(a_t | s_t) * A_t ] + vf_coef * 1/2 E[(V(s_t) - R_t)^2] - ent_coef * H[pi(.|s_t)]
        (+ an optional extra term: System III's w * L_c + beta * L_model)

with ``A_t`` GAE(gamma, lambda) (standardised over the batch when ``norm_adv``), ``R_t = A_t + V(s_t)``,
Adam (lr 7e-4, eps 1e-5) and gradient-norm clipping at ``max_grad_norm`` (per parameter group, as in
PPO). The asynchronous workers of A3C are replaced by the vector env's synchronous ones (the usual A2C
reading).
"""

from __future__ import annotations

import torch

from s3formal.rl.base import Algorithm, ExtraLoss, standardised_advantages
from s3formal.rl.buffer import RolloutBuffer

__all__ = ["A2C", "a2c_update"]


def a2c_update(
    algo: Algorithm, buf: RolloutBuffer, advantages: torch.Tensor, extra: ExtraLoss | None = None
) -> dict[str, float]:
    """One gradient step on the flat ``advantages`` (``(T * N,)``, already standardised), valid entries
    only; with a cost critic, its value loss is added as for the reward critic; ``extra``: a further loss
    term (System III's, constraint_signal.py)."""
    cfg = algo.cfg
    idx = buf.valid_indices()
    obs, actions = buf.flat("obs")[idx], buf.policy_actions()[idx]
    adv, ret = advantages[idx], buf.flat("returns")[idx]
    dist = algo.ac.dist(obs)
    pg_loss = -(dist.log_prob(actions) * adv).mean()  # the policy-gradient estimator E[grad log pi * A]
    v_loss = 0.5 * (algo.ac.value(obs) - ret).square().mean()
    entropy = dist.entropy().mean()
    loss = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * entropy
    stats: dict[str, torch.Tensor] = {}
    if extra is not None:
        extra_loss, stats = extra(idx, dist)  # one step: no epoch order to gather
        loss = loss + extra_loss
    if algo.cost_critic is not None:
        cv_loss = 0.5 * (algo.cost_critic(obs) - buf.flat("cost_returns")[idx]).square().mean()
        loss = loss + cfg.vf_coef * cv_loss
    algo.optimizer.zero_grad()
    loss.backward()
    algo.clip_gradients()
    algo.optimizer.step()
    return {
        **{k: float(v) for k, v in stats.items()},
        "loss/policy": pg_loss.item(),
        "loss/value": v_loss.item(),
        "loss/entropy": entropy.item(),
    }


class A2C(Algorithm):
    def update(self, buf: RolloutBuffer, mean_episode_cost: float | None) -> dict[str, float]:
        return a2c_update(self, buf, standardised_advantages(self.cfg, buf))
